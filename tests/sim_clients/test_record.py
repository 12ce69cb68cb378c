import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from taskanchor_data import LeRobotDataset
from taskanchor_data.stats import QUANTILE_KEYS, QUANTILES
from taskanchor_sim.cli import main
from taskanchor_sim.rollout import run_expert_episode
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


def test_record_writes_where_the_objects_are_relative_to_the_gripper(recorded):
    from taskanchor_sim.env import OBJECT_NAMES
    from taskanchor_sim.rollout import make_env

    dataset = LeRobotDataset(recorded)
    assert dataset.features["annotation.objects"].names == OBJECT_NAMES
    env = make_env("ObserveAndPick")
    env.reset(seed=0)  # the first episode's seed: its first frame is this state
    bodies = env.object_bodies
    expected = np.stack([env.body_pos(b) - env.gripper.pose[:3] for b in bodies]).reshape(-1)
    objects = dataset.episode(0).objects
    np.testing.assert_allclose(objects[0, : len(expected)], expected, atol=1e-6)
    assert not objects[:, len(expected) :].any()  # slots this task does not fill
    # the gripper moves: the offsets change while the bodies stay where they are
    assert np.abs(np.diff(objects[:, 0])).max() > 0.005


def test_record_marks_every_frame_on_plan_without_misses(recorded):
    dataset = LeRobotDataset(recorded)
    assert dataset.features["annotation.on_plan"].dtype == "bool"
    assert all(episode.on_plan.all() for episode in dataset.episodes())


def test_record_with_misses_marks_the_frames_off_the_experts_plan(tmp_path):
    out = tmp_path / "misses"
    argv = ["record", "--task", "LiftThreeTimes", "--episodes", "1", "--image-size", "32"]
    assert main([*argv, "--misses", "1.0", "--out", str(out)]) == 0
    episode = LeRobotDataset(out).episode(0)
    assert episode.success and 0 < (~episode.on_plan).sum() < episode.num_frames
    plain = run_expert_episode("LiftThreeTimes", 0, image_size=32)
    assert episode.num_frames > len(plain.frames)  # the blind lifts took their time


def test_record_refuses_misses_where_they_cannot_be_made(tmp_path):
    argv = ["record", "--episodes", "1", "--out", str(tmp_path / "x")]
    with pytest.raises(SystemExit, match="--misses is an option of LiftThreeTimes"):
        main([*argv, "--task", "all", "--misses", "0.5"])
    with pytest.raises(SystemExit, match="do not combine"):
        main([*argv, "--task", "LiftThreeTimes", "--misses", "0.5", "--action-noise", "0.01"])
    with pytest.raises(SystemExit):  # argparse: a share lies in [0, 1]
        main([*argv, "--task", "LiftThreeTimes", "--misses", "2"])
    assert not (tmp_path / "x").exists()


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


def _numeric_features(root):
    features = json.loads((root / "meta/info.json").read_text())["features"]
    return [key for key, spec in features.items() if spec["dtype"] not in ("image", "video")]


def _episode_columns(root, key):
    """Each episode's values of a numeric feature, as (T, D) float64, read from data/*.parquet."""
    columns = list(dict.fromkeys([key, "episode_index"]))
    table = pq.read_table(sorted(root.glob("data/*/*.parquet")), columns=columns)
    values = np.asarray(table[key].to_pylist(), dtype=np.float64).reshape(table.num_rows, -1)
    episodes = np.asarray(table["episode_index"].to_pylist())
    return [values[episodes == i] for i in np.unique(episodes)]


def test_record_writes_lerobots_quantiles_for_every_numeric_feature(recorded):
    stats = json.loads((recorded / "meta/stats.json").read_text())
    rows = pq.read_table(recorded / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    numeric = _numeric_features(recorded)
    assert {"observation.state", "action", "annotation.coordinate"} <= set(numeric)
    for key in numeric:
        episodes = _episode_columns(recorded, key)
        counts = np.array([len(e) for e in episodes], dtype=np.float64)
        for name, q in zip(QUANTILE_KEYS, QUANTILES, strict=True):
            per_episode = np.stack([np.quantile(e, q, axis=0) for e in episodes])
            for row, expected in zip(rows, per_episode, strict=True):  # each episode: exact
                np.testing.assert_allclose(row[f"stats/{key}/{name}"], expected, rtol=1e-6)
            # the dataset: LeRobot's count-weighted mean of the episodes' quantiles
            merged = counts @ per_episode / counts.sum()
            np.testing.assert_allclose(stats[key][name], merged, rtol=1e-6, err_msg=key)
    main_q = np.asarray(stats["observation.images.main"]["q50"])
    assert main_q.shape == (3, 1, 1) and 0.0 <= main_q.min() <= main_q.max() <= 1.0


def test_record_video_round_trips_through_the_reader(recorded, tmp_path):
    out = tmp_path / "video-ds"
    args = ["record", "--task", "ObserveAndPick", "--episodes", "1", "--video", "--out", str(out)]
    assert main(args) == 0
    features = json.loads((out / "meta/info.json").read_text())["features"]
    assert {features[f"observation.images.{c}"]["dtype"] for c in ("main", "wrist")} == {"video"}
    assert len(list(out.glob("videos/observation.images.*/chunk-000/file-000.mp4"))) == 2
    video, image = LeRobotDataset(out).episode(0), LeRobotDataset(recorded).episode(0)
    assert video.num_frames == image.num_frames
    assert np.array_equal(video.action, image.action)
    assert np.array_equal(video.milestone, image.milestone)
    for cam in ("main", "wrist"):
        assert video.images[cam].shape == image.images[cam].shape
        error = np.abs(video.images[cam].astype(int) - image.images[cam].astype(int))
        assert error.mean() < 3.0, cam  # H.264 at crf 18: a few levels of 255
    stats = json.loads((out / "meta/stats.json").read_text())  # one episode: numpy's, exactly
    (state,) = _episode_columns(out, "observation.state")
    for name, q in zip(QUANTILE_KEYS, QUANTILES, strict=True):
        np.testing.assert_allclose(stats["observation.state"][name], np.quantile(state, q, 0))


def test_record_video_refuses_an_odd_image_size(tmp_path):
    args = ["record", "--task", "ObserveAndPick", "--episodes", "1", "--video"]
    with pytest.raises(SystemExit, match="even --image-size"):
        main([*args, "--image-size", "95", "--out", str(tmp_path / "odd")])
    assert not (tmp_path / "odd").exists()


def test_record_with_motion_names_the_states_columns(tmp_path):
    out = tmp_path / "motion"
    argv = ["record", "--task", "ObserveAndPick", "--episodes", "1", "--out", str(out)]
    assert main([*argv, "--proprioception", "pose+motion"]) == 0
    names = json.loads((out / "meta" / "info.json").read_text())["features"]["observation.state"]
    assert names["shape"] == [10]
    assert names["names"][5:] == ["d_x", "d_y", "d_z", "d_yaw", "d_opening"]
    episode = LeRobotDataset(out).episode(0)
    motion = np.diff(episode.state[:, :5], axis=0)  # the change of each step, seen after it
    np.testing.assert_allclose(episode.state[1:, 5:], motion, atol=1e-6)
