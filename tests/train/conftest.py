import numpy as np
import pytest

from taskanchor_sim.cli import main as sim


@pytest.fixture(scope="session")
def demos(tmp_path_factory):
    """One expert demonstration of every task, recorded as the training data set."""
    out = tmp_path_factory.mktemp("training") / "demos"
    assert sim(["record", "--task", "all", "--episodes", "1", "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="session")
def wide_demos(demos, tmp_path_factory):
    """`demos` with two more state dimensions: the recording of a robot with a wider state."""
    from taskanchor_data.features import MOCAP_STATE_NAMES

    out = tmp_path_factory.mktemp("training") / "wide"
    names = (*MOCAP_STATE_NAMES, "extra_0", "extra_1")
    wider = lambda frame: frame | {"state": np.concatenate([frame["state"], frame["state"][:2]])}  # noqa: E731
    _rewrite(demos, out, wider, state_names=names)
    return out


@pytest.fixture(scope="session")
def off_plan_demos(demos, tmp_path_factory):
    """`demos` with every frame marked off plan, as if the arm had never executed its labels."""
    out = tmp_path_factory.mktemp("training") / "off-plan"
    _rewrite(demos, out, lambda frame: frame | {"on_plan": False}, on_plan=True)
    return out


def _rewrite(demos, out, change, **writer_options):
    """`demos` written again to `out`, each frame through `change`."""
    from taskanchor_data import DatasetWriter, LeRobotDataset
    from taskanchor_sim.env import CONTROL_HZ, ROBOT_TYPE

    with DatasetWriter(out, fps=CONTROL_HZ, robot_type=ROBOT_TYPE, **writer_options) as writer:
        for episode in LeRobotDataset(demos).episodes(progress=False):
            frames = [
                change(
                    {
                        "images": {c: episode.images[c][t] for c in episode.images},
                        "state": episode.state[t],
                        "action": episode.action[t],
                        "milestone": int(episode.milestone[t]),
                        "num_milestones": episode.num_milestones,
                        "coordinate": float(episode.coordinate[t]),
                        "success": bool(episode.success),
                    }
                )
                for t in range(episode.num_frames)
            ]
            writer.add_episode(task=episode.task, frames=frames)
