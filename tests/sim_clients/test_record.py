import numpy as np
import pytest

from taskanchor_data import LeRobotDataset
from taskanchor_sim.cli import main
from taskanchor_sim.tasks import TASKS


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    out = tmp_path_factory.mktemp("demos") / "ds"
    assert main(["record", "--task", "ObserveAndPick", "--episodes", "2", "--out", str(out)]) == 0
    return out


def test_record_writes_labelled_demonstrations(recorded):
    dataset = LeRobotDataset(recorded)
    spec = TASKS["ObserveAndPick"]
    assert dataset.num_episodes == 2
    assert dataset.tasks == [spec.instruction]
    for episode in dataset.episodes():
        assert episode.success
        assert episode.num_milestones == spec.num_milestones
        assert np.all(np.diff(episode.milestone) >= 0)  # stages are only ever completed
        np.testing.assert_allclose(
            episode.coordinate, episode.milestone / spec.num_milestones, atol=1e-6
        )
        assert episode.images["main"].shape == (episode.num_frames, 96, 96, 3)


def test_record_is_deterministic(recorded, tmp_path):
    again = tmp_path / "again"
    assert main(["record", "--task", "ObserveAndPick", "--episodes", "2", "--out", str(again)]) == 0
    a, b = LeRobotDataset(recorded), LeRobotDataset(again)
    for i in range(2):
        ea, eb = a.episode(i), b.episode(i)
        assert np.array_equal(ea.images["main"], eb.images["main"])
        assert np.array_equal(ea.action, eb.action)


def test_record_refuses_an_existing_dataset(recorded):
    with pytest.raises(SystemExit, match="is not empty"):
        main(["record", "--task", "ObserveAndPick", "--episodes", "1", "--out", str(recorded)])
