"""`taskanchor-train`: named recipes, their values on --dry-run, and settings that cannot train
refused before any data is read."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from taskanchor.policy import load_checkpoint
from taskanchor.policy.checkpoint import CONFIG_FILE, DEFAULT_DIR, SHIPPED_DIR
from taskanchor_train.cli import main
from taskanchor_train.config import RETIRED_PARAMETERS, RETIRED_SWITCHES
from taskanchor_train.recipes import RECIPES

# Options added after the shipped policy was trained, each off in the default recipe, as it was.
NEWER_SWITCHES = {"object_weight": 0.0, "counter_steps": 0, "precision": "fp32", "ema_decay": 0.0}
# ...and the parameters of those switches, which matter only when a switch is on
NEWER_PARAMETERS = (
    "counter_calls",
    "counter_hidden",
    "counter_batch",
    "counter_lr",
    "counter_weight_decay",
)


def _dry_run(*flags: str) -> dict:
    done = subprocess.run(
        [sys.executable, "-m", "taskanchor_train.cli", "--dry-run", *flags],
        capture_output=True,
        text=True,
        check=True,
        timeout=120,
    )
    return json.loads(done.stdout)


def test_the_default_recipe_prints_exactly_the_values_that_trained_the_shipped_policy():
    printed = _dry_run("--recipe", "default")
    shipped = json.loads((DEFAULT_DIR / CONFIG_FILE).read_text())
    training = shipped["training"]
    assert (training["recipe"], training["recipe_version"]) == ("default", printed["version"])
    assert printed["variant"] == shipped["variant"]
    assert printed["visual_skip"] == shipped["backbone"]["visual_skip"]
    recorded = dict(training["config"])
    # the record also names experiments removed since, each switched off in that run
    for switch, off in RETIRED_SWITCHES.items():
        assert recorded.pop(switch) == off, switch
    for parameter in RETIRED_PARAMETERS:
        recorded.pop(parameter)
    for switch, off in NEWER_SWITCHES.items():
        assert switch not in recorded and printed["config"].pop(switch) == off, switch
    for parameter in NEWER_PARAMETERS:
        assert parameter not in recorded and printed["config"].pop(parameter) is not None
    assert printed["config"] == recorded
    assert printed["overrides"] == {} == training["overrides"]


def test_overrides_are_applied_and_listed():
    printed = _dry_run("--recipe", "default", "--stage2-steps", "0")
    assert printed["config"]["stage2_steps"] == 0
    assert printed["config"]["adapter_warmup_steps"] == 0  # the warm-up fits in stage 2
    assert printed["overrides"] == {"stage2_steps": 0}


def test_every_suite_variant_is_a_recipe_with_the_defaults_budget():
    default = RECIPES["default"].config
    for name in ("reactive", "coord-only", "visual-only"):
        recipe = RECIPES[name]
        assert recipe.variant.value == name
        assert recipe.config.stage2_steps == default.stage2_steps
        assert (recipe.config.twin_weight > 0) == recipe.variant.uses_coordinate


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--recipe", "default", "--variant", "reactive"], "twins' loss needs a coordinate"),
        (["--recipe", "reactive", "--twin-weight", "1"], "twins' loss needs a coordinate"),
        (["--recipe", "default", "--pretrained", "x", "--stage2-steps", "0"], "nothing to"),
        (["--recipe", "default", "--pose-steps", "-1"], "pose_steps"),
        (["--recipe", "default", "--save-every", "0"], "--save-every must be >= 1"),
        (["--recipe", "default", "--resume", "elsewhere"], "--out must be the same"),
        (["--recipe", "default"], "--data and --out are required"),
    ],
)
def test_a_run_that_cannot_train_is_refused(tmp_path, capsys, flags, message):
    out = tmp_path / "run"
    data = ["--data", str(tmp_path / "none"), "--out", str(out)] if flags[-1] != "default" else []
    with pytest.raises(SystemExit) as exit_:
        main([*data, *flags])
    assert exit_.value.code == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_datasets_of_different_widths_are_refused_in_one_line(demos, wide_demos, tmp_path, capsys):
    flags = ["--data", str(demos), "--data", str(wide_demos), "--out", str(tmp_path / "run")]
    with pytest.raises(SystemExit) as exit_:
        main(["--recipe", "quick", *flags, "--no-progress"])
    assert exit_.value.code == 2
    assert "differ in their (state, action) widths" in capsys.readouterr().err


def test_an_unknown_recipe_names_the_known_ones(capsys):
    with pytest.raises(SystemExit):
        main(["--recipe", "fast", "--dry-run"])
    assert "default" in capsys.readouterr().err


def test_the_shipped_checkpoint_loads_with_its_retired_fields():
    assert load_checkpoint(DEFAULT_DIR).metadata.trained


def test_the_one_task_recipe_prints_exactly_the_values_that_trained_the_gates_policy():
    printed = _dry_run("--recipe", "one-task")
    training = json.loads((SHIPPED_DIR / "lift-three-times" / CONFIG_FILE).read_text())["training"]
    assert (training["recipe"], training["recipe_version"]) == ("one-task", printed["version"])
    assert printed["config"] == training["config"]
    assert printed["overrides"] == {} == training["overrides"]
