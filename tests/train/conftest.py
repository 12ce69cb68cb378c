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
    from taskanchor_data import DatasetWriter, LeRobotDataset
    from taskanchor_data.features import MOCAP_STATE_NAMES
    from taskanchor_sim.env import CONTROL_HZ, ROBOT_TYPE

    out = tmp_path_factory.mktemp("training") / "wide"
    names = (*MOCAP_STATE_NAMES, "extra_0", "extra_1")
    with DatasetWriter(out, fps=CONTROL_HZ, robot_type=ROBOT_TYPE, state_names=names) as writer:
        for episode in LeRobotDataset(demos).episodes(progress=False):
            state = np.concatenate([episode.state, episode.state[:, :2]], axis=1)
            frames = [
                {
                    "images": {c: episode.images[c][t] for c in episode.images},
                    "state": state[t],
                    "action": episode.action[t],
                    "milestone": int(episode.milestone[t]),
                    "num_milestones": episode.num_milestones,
                    "coordinate": float(episode.coordinate[t]),
                    "success": bool(episode.success),
                }
                for t in range(episode.num_frames)
            ]
            writer.add_episode(task=episode.task, frames=frames)
    return out
