"""LeRobotDataset v3 writer and reader: round trip, metadata, rollover, plain datasets, errors."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from taskanchor_data import (
    DatasetFormatError,
    DatasetWriter,
    LeRobotDataset,
    MissingAnnotationsError,
    StorageSettings,
)
from taskanchor_data.stats import QUANTILE_KEYS

TASKS = ("put the block back where it was", "open the drawer you saw last")
H, W = 16, 24


def make_frames(
    rng: np.random.Generator, length: int, num_milestones: int = 3, success: bool = True
) -> list[dict[str, Any]]:
    """Frames in the simulator's schema: random images, milestones rising 0 -> M."""
    frames = []
    for t in range(length):
        m = min(num_milestones, t * (num_milestones + 1) // length)
        frames.append(
            {
                "images": {
                    "main": rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
                    "wrist": rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
                },
                "state": rng.standard_normal(5).astype(np.float32),
                "action": rng.standard_normal(5).astype(np.float32),
                "milestone": m,
                "num_milestones": num_milestones,
                "coordinate": m / num_milestones,
                "success": success,
            }
        )
    return frames


def make_episodes(seed: int = 0, lengths: tuple[int, ...] = (7, 1, 12, 4, 9)) -> list[tuple]:
    rng = np.random.default_rng(seed)
    return [
        (TASKS[i % 2], make_frames(rng, n, num_milestones=2 + i % 3, success=i % 3 != 1))
        for i, n in enumerate(lengths)
    ]


def write(root: Path, episodes: list[tuple], **kwargs: Any) -> Path:
    with DatasetWriter(root, fps=10, robot_type="taskanchor_mocap_gripper", **kwargs) as writer:
        for task, frames in episodes:
            writer.add_episode(task=task, frames=frames)
    return root


def assert_episode_equals(ep: Any, index: int, task: str, frames: list[dict]) -> None:
    assert ep.episode_index == index
    assert ep.task == task
    assert list(ep.images) == ["main", "wrist"]
    for cam in ("main", "wrist"):
        expected = np.stack([f["images"][cam] for f in frames])
        assert ep.images[cam].dtype == np.uint8
        np.testing.assert_array_equal(ep.images[cam], expected)
    for name in ("state", "action"):
        got = getattr(ep, name)
        assert got.dtype == np.float32
        np.testing.assert_array_equal(got, np.stack([f[name] for f in frames]))
    np.testing.assert_array_equal(ep.milestone, [f["milestone"] for f in frames])
    assert ep.milestone.dtype == np.int64
    assert ep.num_milestones == frames[0]["num_milestones"]
    np.testing.assert_array_equal(
        ep.coordinate, np.array([f["coordinate"] for f in frames], dtype=np.float32)
    )
    assert ep.success is frames[0]["success"]


def test_round_trip_is_bit_identical(tmp_path: Path) -> None:
    episodes = make_episodes()
    ds = LeRobotDataset(write(tmp_path / "ds", episodes))

    assert ds.num_episodes == len(episodes)
    assert ds.num_frames == sum(len(f) for _, f in episodes)
    assert ds.tasks == list(TASKS)
    assert ds.fps == 10
    assert ds.camera_names == ["main", "wrist"]
    assert ds.has_annotations
    read = list(ds.episodes(progress=True))
    assert len(read) == len(episodes)
    for i, (ep, (task, frames)) in enumerate(zip(read, episodes, strict=True)):
        assert_episode_equals(ep, i, task, frames)
    for i in (3, 0, 1):  # random access, out of order
        assert_episode_equals(ds.episode(i), i, *episodes[i])
    with pytest.raises(IndexError, match="episode 5 is not in"):
        ds.episode(5)
    for threads in (1, 3):  # serial and parallel PNG decoding agree
        assert_episode_equals(
            LeRobotDataset(ds.root, decode_threads=threads).episode(2), 2, *episodes[2]
        )


def test_metadata_matches_the_data(tmp_path: Path) -> None:
    episodes = make_episodes()
    root = write(tmp_path / "ds", episodes)
    info = json.loads((root / "meta/info.json").read_text())
    total = sum(len(f) for _, f in episodes)

    assert info["codebase_version"] == "v3.0"
    assert info["robot_type"] == "taskanchor_mocap_gripper"
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"]) == (5, total, 2)
    assert info["splits"] == {"train": "0:5"}
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["video_path"] is None
    features = info["features"]
    assert features["observation.images.main"] == {
        "dtype": "image",
        "shape": [H, W, 3],
        "names": ["height", "width", "channels"],
    }
    assert features["observation.state"]["names"] == ["x", "y", "z", "yaw", "opening"]
    assert features["action"]["names"] == ["x", "y", "z", "yaw", "grip"]
    expected_dtypes = {
        "observation.state": ("float32", [5]),
        "action": ("float32", [5]),
        "annotation.milestone": ("int64", [1]),
        "annotation.num_milestones": ("int64", [1]),
        "annotation.coordinate": ("float32", [1]),
        "timestamp": ("float32", [1]),
        "frame_index": ("int64", [1]),
        "episode_index": ("int64", [1]),
        "index": ("int64", [1]),
        "task_index": ("int64", [1]),
    }
    for key, (dtype, shape) in expected_dtypes.items():
        assert (features[key]["dtype"], features[key]["shape"]) == (dtype, shape), key

    data = pq.read_table(root / "data/chunk-000/file-000.parquet")
    assert set(data.column_names) == set(features)  # every column is described, and vice versa
    np.testing.assert_array_equal(data["index"].to_numpy(), np.arange(total))

    tasks = pq.read_table(root / "meta/tasks.parquet").to_pylist()
    assert tasks == [{"task_index": 0, "task": TASKS[0]}, {"task_index": 1, "task": TASKS[1]}]
    assert json.loads(pq.read_schema(root / "meta/tasks.parquet").metadata[b"pandas"])[
        "index_columns"
    ] == ["task"]

    eps = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    start = 0
    for i, (row, (task, frames)) in enumerate(zip(eps, episodes, strict=True)):
        assert row["episode_index"] == i
        assert row["tasks"] == [task]
        assert row["length"] == len(frames)
        assert (row["dataset_from_index"], row["dataset_to_index"]) == (start, start + len(frames))
        assert (row["data/chunk_index"], row["data/file_index"]) == (0, 0)
        assert row["success"] is frames[0]["success"]
        rows = data.slice(start, len(frames))
        assert set(rows["episode_index"].to_pylist()) == {i}
        assert rows["frame_index"].to_pylist() == list(range(len(frames)))
        assert set(rows["task_index"].to_pylist()) == {TASKS.index(task)}
        np.testing.assert_allclose(rows["timestamp"].to_numpy(), np.arange(len(frames)) / 10)
        assert row["stats/observation.state/count"] == [len(frames)]
        start += len(frames)

    stats = json.loads((root / "meta/stats.json").read_text())
    assert set(stats) == set(features)
    for key, s in stats.items():
        assert set(s) == {"min", "max", "mean", "std", "count", *QUANTILE_KEYS}, key
    state = np.concatenate([[f["state"] for f in frames] for _, frames in episodes])
    np.testing.assert_allclose(stats["observation.state"]["mean"], state.mean(0), rtol=1e-6)
    np.testing.assert_allclose(stats["observation.state"]["std"], state.std(0), rtol=1e-6)
    np.testing.assert_allclose(stats["observation.state"]["min"], state.min(0))
    assert stats["observation.state"]["count"] == [total]
    assert np.asarray(stats["observation.images.main"]["mean"]).shape == (3, 1, 1)
    assert np.min(stats["observation.images.main"]["min"]) >= 0.0
    assert np.max(stats["observation.images.main"]["max"]) <= 1.0


def test_data_files_roll_over_by_size(tmp_path: Path) -> None:
    episodes = make_episodes(seed=1, lengths=(6, 5, 8, 3, 7, 6, 4))
    storage = StorageSettings(data_files_size_in_mb=0.01, chunks_size=2)  # ~10 KB, 2 per chunk
    root = write(tmp_path / "ds", episodes, storage=storage)

    files = sorted(p.relative_to(root).as_posix() for p in root.glob("data/*/*.parquet"))
    assert len(files) >= 3
    assert files[:3] == [
        "data/chunk-000/file-000.parquet",
        "data/chunk-000/file-001.parquet",
        "data/chunk-001/file-000.parquet",
    ]
    eps = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    slots = [(r["data/chunk_index"], r["data/file_index"]) for r in eps]
    assert slots == sorted(slots) and len(set(slots)) == len(files)
    for row in eps:  # each episode sits whole in the file its row names
        path = (
            root
            / f"data/chunk-{row['data/chunk_index']:03d}/file-{row['data/file_index']:03d}.parquet"
        )
        index = pq.read_table(path, columns=["episode_index", "index"])
        mine = index.filter(pa.compute.equal(index["episode_index"], row["episode_index"]))
        assert mine["index"].to_pylist() == list(
            range(row["dataset_from_index"], row["dataset_to_index"])
        )
    ds = LeRobotDataset(root)
    for i, (ep, (task, frames)) in enumerate(zip(ds.episodes(), episodes, strict=True)):
        assert_episode_equals(ep, i, task, frames)
    assert_episode_equals(ds.episode(4), 4, *episodes[4])


def strip_annotations(root: Path) -> None:
    """Turn a written dataset into a plain LeRobot one: no annotation.* columns, no success,
    and tasks.parquet laid out as pandas writes it for LeRobot (task in __index_level_0__)."""
    info_path = root / "meta/info.json"
    info = json.loads(info_path.read_text())
    info["features"] = {k: v for k, v in info["features"].items() if not k.startswith("annot")}
    info_path.write_text(json.dumps(info))
    for path in root.glob("data/*/*.parquet"):
        table = pq.read_table(path)
        keep = [c for c in table.column_names if not c.startswith("annotation.")]
        pq.write_table(table.select(keep), path)
    eps_path = root / "meta/episodes/chunk-000/file-000.parquet"
    eps = pq.read_table(eps_path)
    pq.write_table(eps.drop_columns(["success"]), eps_path)
    tasks = pq.read_table(root / "meta/tasks.parquet")
    pq.write_table(
        tasks.rename_columns(["task_index", "__index_level_0__"]), root / "meta/tasks.parquet"
    )


def test_plain_lerobot_dataset_without_annotations_loads(tmp_path: Path) -> None:
    episodes = make_episodes(lengths=(5, 3))
    root = write(tmp_path / "ds", episodes)
    strip_annotations(root)

    ds = LeRobotDataset(root)
    assert not ds.has_annotations
    assert ds.tasks == list(TASKS)
    ep = ds.episode(1)
    assert ep.milestone is None and ep.num_milestones is None and ep.coordinate is None
    assert ep.success is None
    np.testing.assert_array_equal(ep.state, np.stack([f["state"] for f in episodes[1][1]]))
    with pytest.raises(MissingAnnotationsError, match=r"dataset has no milestone annotations \("):
        ds.require_annotations()
    with pytest.raises(MissingAnnotationsError, match=r"annotation\.milestone"):
        ep.require_annotations()


def render(episode: int, t: int) -> np.ndarray:
    """A render-like (32, 48, 3) frame: smooth gradient, a saturated block moving right."""
    yy, xx = np.mgrid[0:32, 0:48]
    image = np.stack([60 + 2 * xx + t, 80 + 2 * yy + 10 * episode, 100 + xx + yy], -1)
    x0 = 4 + 3 * t + 2 * episode
    image[8:20, x0 : x0 + 10] = (200, 40, 40)
    return image.astype(np.uint8)


def test_video_storage_round_trips_within_tolerance(tmp_path: Path) -> None:
    """H.264 (yuv420p) is lossy: frames come back within a few levels on average, labels exactly."""
    episodes = []
    for e, length in enumerate((6, 9, 4)):
        frames = make_frames(np.random.default_rng(e), length)
        for t, frame in enumerate(frames):
            frame["images"] = {"main": render(e, t), "wrist": render(e + 3, t)}
        episodes.append(("pick the cube", frames))
    root = write(tmp_path / "ds", episodes, storage=StorageSettings(camera_dtype="video"))

    assert sorted(p.relative_to(root).as_posix() for p in root.glob("videos/**/*.mp4")) == [
        "videos/observation.images.main/chunk-000/file-000.mp4",
        "videos/observation.images.wrist/chunk-000/file-000.mp4",
    ]
    info = json.loads((root / "meta/info.json").read_text())
    assert info["features"]["observation.images.main"]["dtype"] == "video"
    assert info["features"]["observation.images.main"]["info"]["video.codec"] == "h264"
    assert (
        "observation.images.main"
        not in pq.read_schema(root / "data/chunk-000/file-000.parquet").names
    )
    eps = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [r["videos/observation.images.main/from_timestamp"] for r in eps] == [0.0, 0.6, 1.5]

    ds = LeRobotDataset(root)
    for i in (1, 2, 0):
        ep, frames = ds.episode(i), episodes[i][1]
        for cam in ("main", "wrist"):
            expected = np.stack([f["images"][cam] for f in frames]).astype(np.int16)
            assert ep.images[cam].shape == expected.shape
            error = np.abs(ep.images[cam] - expected)
            assert error.mean() < 4.0, (i, cam)  # measured 2.6-2.8; one frame off gives ~6
        np.testing.assert_array_equal(ep.state, np.stack([f["state"] for f in frames]))
        np.testing.assert_array_equal(ep.milestone, [f["milestone"] for f in frames])


def test_existing_root_is_refused_unless_overwrite(tmp_path: Path) -> None:
    root = write(tmp_path / "ds", make_episodes(lengths=(2,)))
    with pytest.raises(FileExistsError, match="not empty"):
        DatasetWriter(root, fps=10)
    write(root, make_episodes(seed=3, lengths=(4, 2)), overwrite=True)
    assert LeRobotDataset(root).num_episodes == 2
    other = tmp_path / "home"
    other.mkdir()
    (other / "notes.txt").write_text("keep me")
    with pytest.raises(FileExistsError, match="refusing to delete"):
        DatasetWriter(other, fps=10, overwrite=True)
    assert (other / "notes.txt").exists()


def test_missing_info_json_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(
        DatasetFormatError, match=r"not a LeRobot dataset: meta/info\.json is missing"
    ):
        LeRobotDataset(tmp_path / "nowhere")


def test_wrong_codebase_version_is_a_clear_error(tmp_path: Path) -> None:
    root = write(tmp_path / "ds", make_episodes(lengths=(2,)))
    info = json.loads((root / "meta/info.json").read_text())
    info["codebase_version"] = "v2.1"
    (root / "meta/info.json").write_text(json.dumps(info))
    with pytest.raises(
        DatasetFormatError, match=r"codebase_version is 'v2.1'.*convert_dataset_v21"
    ):
        LeRobotDataset(root)


def test_missing_feature_in_info_is_a_clear_error(tmp_path: Path) -> None:
    root = write(tmp_path / "ds", make_episodes(lengths=(2,)))
    info = json.loads((root / "meta/info.json").read_text())
    del info["features"]["observation.state"]
    (root / "meta/info.json").write_text(json.dumps(info))
    with pytest.raises(DatasetFormatError, match=r"'features' lacks \['observation.state'\]"):
        LeRobotDataset(root)


@pytest.mark.parametrize(
    ("corrupt", "message"),
    [
        (
            lambda f: f["images"].update(main=np.zeros((H, W + 2, 3), np.uint8)),
            "frame 3 has images",
        ),
        (lambda f: f.update(state=np.zeros(4, np.float32)), "frame 3 has state of shape"),
        (lambda f: f["images"].pop("wrist"), "frame 3 has cameras"),
        (lambda f: f.update(success=False), "success is False at frame 3"),
        (lambda f: f.update(num_milestones=9), "num_milestones is 9 at frame 3"),
        (lambda f: f.update(coordinate=0.9), "coordinate must equal milestone / num_milestones"),
        (lambda f: f.update(milestone=7, coordinate=7 / 3), r"milestone must lie in \[0"),
    ],
)
def test_inconsistent_frames_are_rejected(tmp_path: Path, corrupt: Any, message: str) -> None:
    frames = make_frames(np.random.default_rng(0), 6)
    corrupt(frames[3])
    with DatasetWriter(tmp_path / "ds", fps=10) as writer:
        writer.add_episode(task=TASKS[0], frames=make_frames(np.random.default_rng(1), 3))
        with pytest.raises(ValueError, match=message):
            writer.add_episode(task=TASKS[0], frames=frames)
    assert LeRobotDataset(tmp_path / "ds").num_episodes == 1  # the rejected one left no trace


def test_empty_episode_and_bad_task_are_rejected(tmp_path: Path) -> None:
    with DatasetWriter(tmp_path / "ds", fps=10) as writer:
        with pytest.raises(ValueError, match="at least one frame"):
            writer.add_episode(task=TASKS[0], frames=[])
        with pytest.raises(ValueError, match="non-empty string"):
            writer.add_episode(task="", frames=make_frames(np.random.default_rng(0), 2))
        writer.add_episode(task=TASKS[0], frames=make_frames(np.random.default_rng(0), 2))


def test_episode_with_another_schema_is_rejected(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    other = make_frames(rng, 3)
    for frame in other:
        frame["images"]["main"] = np.zeros((H * 2, W, 3), np.uint8)
    with DatasetWriter(tmp_path / "ds", fps=10) as writer:
        writer.add_episode(task=TASKS[0], frames=make_frames(rng, 3))
        with pytest.raises(ValueError, match=r"observation.images.main: dataset \(16, 24, 3\)"):
            writer.add_episode(task=TASKS[0], frames=other)


def test_closing_without_episodes_is_an_error(tmp_path: Path) -> None:
    with (
        pytest.raises(ValueError, match="no episode was added"),
        DatasetWriter(tmp_path / "ds", fps=10),
    ):
        pass
    assert not (tmp_path / "ds/meta/info.json").exists()


def test_the_objects_target_round_trips_with_its_names(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    frames = make_frames(rng, 6)
    for frame in frames:
        frame["objects"] = rng.standard_normal(6).astype(np.float32)
    names = ("object0.x", "object0.y", "object0.z", "object1.x", "object1.y", "object1.z")
    ds = LeRobotDataset(write(tmp_path / "ds", [(TASKS[0], frames)], object_names=names))

    assert ds.features["annotation.objects"].names == names
    np.testing.assert_array_equal(ds.episode(0).objects, np.stack([f["objects"] for f in frames]))
    plain = LeRobotDataset(write(tmp_path / "plain", make_episodes()))
    assert "annotation.objects" not in plain.features and plain.episode(0).objects is None


def test_objects_without_their_names_are_refused_before_anything_is_written(
    tmp_path: Path,
) -> None:
    frames = make_frames(np.random.default_rng(0), 3)
    for frame in frames:
        frame["objects"] = np.zeros(3, np.float32)
    with DatasetWriter(tmp_path / "ds", fps=10) as writer:
        writer.add_episode(task=TASKS[0], frames=make_frames(np.random.default_rng(1), 3))
        with pytest.raises(ValueError, match=r"object has 3 dims but 0 object_names"):
            writer.add_episode(task=TASKS[0], frames=frames)
        assert writer.num_episodes == 1


def test_the_on_plan_flags_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    episodes = make_episodes(lengths=(6, 4))
    for _, frames in episodes:
        for frame in frames:
            frame["on_plan"] = bool(rng.random() < 0.5)
    ds = LeRobotDataset(write(tmp_path / "ds", episodes, on_plan=True))

    assert ds.features["annotation.on_plan"].dtype == "bool"
    assert ds.features["annotation.on_plan"].shape == (1,)
    for i, (_, frames) in enumerate(episodes):
        on_plan = ds.episode(i).on_plan
        assert on_plan.dtype == np.bool_
        np.testing.assert_array_equal(on_plan, [f["on_plan"] for f in frames])
    plain = LeRobotDataset(write(tmp_path / "plain", make_episodes()))
    assert "annotation.on_plan" not in plain.features and plain.episode(0).on_plan is None


def test_on_plan_and_a_writer_that_does_not_declare_it_are_refused(tmp_path: Path) -> None:
    flagged = make_frames(np.random.default_rng(0), 3)
    for frame in flagged:
        frame["on_plan"] = True
    with DatasetWriter(tmp_path / "plain", fps=10) as writer:
        writer.add_episode(task=TASKS[0], frames=make_frames(np.random.default_rng(1), 3))
        with pytest.raises(ValueError, match=r"carry on_plan, .* pass on_plan=True"):
            writer.add_episode(task=TASKS[0], frames=flagged)
        assert writer.num_episodes == 1
    with DatasetWriter(tmp_path / "flagged", fps=10, on_plan=True) as writer:
        writer.add_episode(task=TASKS[0], frames=flagged)
        with pytest.raises(ValueError, match=r"carry no on_plan, .*\(on_plan=True\)"):
            writer.add_episode(task=TASKS[0], frames=make_frames(np.random.default_rng(1), 3))
        assert writer.num_episodes == 1


def test_on_plan_on_some_frames_only_is_refused(tmp_path: Path) -> None:
    frames = make_frames(np.random.default_rng(0), 4)
    frames[0]["on_plan"] = True
    with DatasetWriter(tmp_path / "ds", fps=10, on_plan=True) as writer:
        with pytest.raises(ValueError, match=r"frame 1 has no on_plan but frame 0 has one"):
            writer.add_episode(task=TASKS[0], frames=frames)
        for frame in frames:
            frame["on_plan"] = 1
        with pytest.raises(ValueError, match=r"on_plan must be a bool, got 1 at frame 0"):
            writer.add_episode(task=TASKS[0], frames=frames)
        for frame in frames:
            frame["on_plan"] = np.bool_(False)  # numpy's bools are bools too
        writer.add_episode(task=TASKS[0], frames=frames)
    assert not LeRobotDataset(tmp_path / "ds").episode(0).on_plan.any()
