"""`taskanchor train` refuses settings that cannot train before it reads any data."""

from __future__ import annotations

import pytest

from taskanchor.cli import main


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--variant", "taskanchor", "--contrast-weight", "1", "--flow-samples", "2"], "flow_"),
        (["--variant", "visual-only", "--contrast-weight", "1"], "no coordinate to contrast"),
        (["--variant", "taskanchor", "--contrast-margin", "-1"], "contrast_margin"),
        (["--variant", "reactive", "--twin-weight", "1"], "no coordinate"),
        (["--variant", "reactive", "--pretrained", "x", "--stage2-steps", "0"], "nothing to"),
    ],
)
def test_a_stage_two_loss_that_cannot_train_is_refused(tmp_path, flags, message):
    argv = ["train", "--data", str(tmp_path / "none"), "--out", str(tmp_path / "run"), *flags]
    with pytest.raises(SystemExit, match=message):
        main(argv)
    assert not (tmp_path / "run").exists()
