"""The inference product stands alone: importing it loads nothing of the lab, and the console
commands of the Docker image run in an environment holding only what the image installs."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import tomllib
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
LAB = ("taskanchor_train", "taskanchor_sim", "taskanchor_data", "taskanchor_bench")
SIMULATOR = ("mujoco", "gymnasium")


def test_importing_the_product_imports_no_training_code_and_no_simulator():
    probe = (
        "import sys, taskanchor.serving, taskanchor.policy, taskanchor.cli; "
        "print(' '.join(sorted({m.split('.')[0] for m in sys.modules})))"
    )
    loaded = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True, timeout=120
    ).stdout.split()
    assert "taskanchor" in loaded
    assert not set(loaded) & {*LAB, *SIMULATOR}


def test_the_product_source_never_names_the_lab():
    for path in (ROOT / "server").rglob("*.py"):
        text = path.read_text()
        for name in LAB:
            assert name not in text, f"{path.relative_to(ROOT)} names {name}"


def _image_install_lines() -> list[list[str]]:
    """The Dockerfile's `pip install` commands after its COPY lines, as argument lists."""
    text = re.sub(r"\\\n", " ", (ROOT / "Dockerfile").read_text())
    commands = []
    for line in text.splitlines():
        match = re.match(r"\s*RUN\s+python -m pip install (.*)", line)
        if match:
            commands.append(match.group(1).split())
    return commands


def _console_scripts(package: str) -> list[str]:
    project = tomllib.loads((ROOT / package / "pyproject.toml").read_text())["project"]
    return list(project.get("scripts", {}))


@pytest.mark.timeout(900)
def test_every_console_command_of_the_image_runs_its_help_in_the_image_environment(tmp_path):
    copied = [
        rest.split()[0]
        for rest in re.findall(r"^COPY (.+)$", (ROOT / "Dockerfile").read_text(), re.M)
    ]
    for item in copied:  # the build context, as the image's COPY lines take it
        source = ROOT / item
        if source.is_dir():
            ignore = shutil.ignore_patterns("*.egg-info", "build", "__pycache__")
            shutil.copytree(source, tmp_path / item, ignore=ignore)
        else:
            shutil.copy(source, tmp_path / item)
    venv.create(tmp_path / "venv", with_pip=True)
    python = tmp_path / "venv" / "bin" / "python"
    for words in _image_install_lines():
        # the CPU image's torch index is PyPI's torch here: the pinned CPU build on this disk
        words = [w for w in words if "TORCH_INDEX_URL" not in w and w != "--index-url"]
        words = [w.strip('"') for w in words]
        done = subprocess.run(
            [python, "-m", "pip", "install", "-q", "--disable-pip-version-check", *words],
            cwd=tmp_path,
            capture_output=True,
            text=True,
            timeout=900,
        )
        assert done.returncode == 0, done.stderr[-3000:]
    installed = subprocess.run(
        [python, "-m", "pip", "list", "--format=freeze"], capture_output=True, text=True
    ).stdout.lower()
    for lab in ("taskanchor-train", "taskanchor-sim", "taskanchor-data", "mujoco", "gymnasium"):
        assert f"{lab}==" not in installed
    commands = [name for package in ("client", "server") for name in _console_scripts(package)]
    assert "taskanchor" in commands
    helps = [[name, "--help"] for name in commands]
    helps += [["taskanchor", sub, "--help"] for sub in ("serve", "adapter-info")]
    for argv in helps:
        done = subprocess.run(
            [tmp_path / "venv" / "bin" / argv[0], *argv[1:]],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert done.returncode == 0, f"{argv}: {done.stderr[-2000:]}"
        assert "usage" in done.stdout.lower()
