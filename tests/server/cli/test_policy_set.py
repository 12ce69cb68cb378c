"""`taskanchor policy-set`: writes a set the server loads, refuses one that cannot route."""

import pytest
from support.tiny_policy import save_tiny_checkpoint

from taskanchor.cli import main
from taskanchor.policy import RoutedPolicy, load_policy


def test_a_written_set_loads_and_a_clashing_one_is_refused(tmp_path, capsys):
    save_tiny_checkpoint(tmp_path / "a", instructions=("lift the block",))
    save_tiny_checkpoint(tmp_path / "b", instructions=("stack the blocks",))
    save_tiny_checkpoint(tmp_path / "c", instructions=("lift the block",))
    out = tmp_path / "set"
    assert (
        main(["policy-set", "--out", str(out), f"a={tmp_path / 'a'}", f"b={tmp_path / 'b'}"]) == 0
    )
    assert isinstance(load_policy(out), RoutedPolicy)
    assert "b: stack the blocks" in capsys.readouterr().err
    clash = tmp_path / "clash"
    with pytest.raises(SystemExit, match="both take 'lift the block'"):
        main(["policy-set", "--out", str(clash), f"a={tmp_path / 'a'}", f"c={tmp_path / 'c'}"])
    assert not (clash / "policies.json").exists()
    with pytest.raises(SystemExit, match="is not NAME=CHECKPOINT"):
        main(["policy-set", "--out", str(clash), str(tmp_path / "a")])
