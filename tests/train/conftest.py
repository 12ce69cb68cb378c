import pytest

from taskanchor_sim.cli import main as sim


@pytest.fixture(scope="session")
def demos(tmp_path_factory):
    """One expert demonstration of every task, recorded as the training data set."""
    out = tmp_path_factory.mktemp("training") / "demos"
    assert sim(["record", "--task", "all", "--episodes", "1", "--out", str(out)]) == 0
    return out
