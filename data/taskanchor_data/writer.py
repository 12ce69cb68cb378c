"""`DatasetWriter`: episodes of frame dicts in, a LeRobotDataset v3 folder out."""

from __future__ import annotations

import json
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

import pyarrow.parquet as pq

from taskanchor_data.episode import EpisodeData, episode_from_frames
from taskanchor_data.features import (
    IMAGE_PREFIX,
    MOCAP_ACTION_NAMES,
    MOCAP_STATE_NAMES,
    FeatureSpec,
    camera_feature,
    dataset_features,
    parquet_schema,
)
from taskanchor_data.frame_table import episode_table, numeric_column
from taskanchor_data.info import DatasetInfo
from taskanchor_data.layout import (
    DATA_PATH,
    DEFAULT_CHUNK_SIZE,
    DEFAULT_DATA_FILE_SIZE_IN_MB,
    DEFAULT_VIDEO_FILE_SIZE_IN_MB,
    STATS_PATH,
    VIDEO_PATH,
    FileSlot,
)
from taskanchor_data.meta_tables import EpisodeRecord, write_episodes, write_tasks
from taskanchor_data.png import DEFAULT_COMPRESS_LEVEL
from taskanchor_data.stats import FeatureStats, merge_stats
from taskanchor_data.video import VideoFileWriter, VideoSettings

_DATASET_ENTRIES = {"meta", "data", "videos"}


@dataclass(frozen=True)
class StorageSettings:
    """How frames are stored on disk.

    camera_dtype: "image" stores each frame as lossless PNG bytes inside data/*.parquet;
        "video" stores H.264 mp4 files under videos/ (lossy, see VideoSettings; needs even H, W).
    """

    camera_dtype: str = "image"
    chunks_size: int = DEFAULT_CHUNK_SIZE  # files per chunk-XXX folder
    data_files_size_in_mb: float = DEFAULT_DATA_FILE_SIZE_IN_MB  # a data file rolls over past this
    video_files_size_in_mb: float = (
        DEFAULT_VIDEO_FILE_SIZE_IN_MB  # a video file rolls over past this
    )
    png_compress_level: int = DEFAULT_COMPRESS_LEVEL  # zlib level 0..9 of the PNG frames
    video: VideoSettings = field(default_factory=VideoSettings)

    def __post_init__(self) -> None:
        if self.camera_dtype not in ("image", "video"):
            raise ValueError(f"camera_dtype must be 'image' or 'video', got {self.camera_dtype!r}")
        if self.chunks_size < 1:
            raise ValueError(f"chunks_size must be >= 1, got {self.chunks_size}")
        if self.data_files_size_in_mb <= 0 or self.video_files_size_in_mb <= 0:
            raise ValueError("file size limits must be > 0 MB")
        if not 0 <= self.png_compress_level <= 9:
            raise ValueError(f"png_compress_level must be in [0, 9], got {self.png_compress_level}")


class DatasetWriter:
    """Writes episodes to `root` in the LeRobotDataset v3 layout; use as a context manager.

    Frames are streamed to disk as episodes arrive; the metadata (meta/*) is written by
    `close()`, meta/info.json last, so a folder without it is an unfinished dataset. On an
    exception inside the `with` block the episodes added so far are still finalized.

    root must not exist or be empty, unless overwrite=True, which deletes a previous dataset
    there (a folder holding only meta/, data/ and videos/); anything else is never deleted.
    Cameras, image sizes and state/action sizes are taken from the first episode.
    `object_names` name the values of the episodes' `objects` (a training target, recorded
    where the simulator knows it); episodes with objects need them. `on_plan=True` writes the
    episodes' `on_plan` flags (`annotation.on_plan`): then every episode needs them, and without
    it none may carry them.
    """

    def __init__(
        self,
        root: str | Path,
        fps: int,
        robot_type: str | None = None,
        *,
        overwrite: bool = False,
        storage: StorageSettings | None = None,
        state_names: Sequence[str] = MOCAP_STATE_NAMES,
        action_names: Sequence[str] = MOCAP_ACTION_NAMES,
        object_names: Sequence[str] = (),
        on_plan: bool = False,
    ) -> None:
        if int(fps) != fps or fps < 1:
            raise ValueError(f"fps must be a positive integer, got {fps}")
        self.root = Path(root)
        self.fps = int(fps)
        self.robot_type = robot_type
        self.storage = storage or StorageSettings()
        self._state_names = tuple(state_names)
        self._action_names = tuple(action_names)
        self._object_names = tuple(object_names)
        self._on_plan = on_plan
        _prepare_root(self.root, overwrite)
        self._features: dict[str, FeatureSpec] | None = None
        self._tasks: dict[str, int] = {}
        self._records: list[EpisodeRecord] = []
        self._stats: list[dict[str, FeatureStats]] = []
        self._total_frames = 0
        self._data_slot = FileSlot()
        self._data_file: pq.ParquetWriter | None = None
        self._data_bytes = 0
        self._videos: dict[str, VideoFileWriter] = {}
        self._closed = False

    @property
    def num_episodes(self) -> int:
        return len(self._records)

    def add_episode(self, task: str, frames: Sequence[Mapping[str, Any]]) -> int:
        """Append one episode (task instruction + frame dicts, see `episode_from_frames`).

        Returns its episode_index. Nothing is written when the frames are rejected.
        """
        if self._closed:
            raise RuntimeError("this DatasetWriter is closed")
        episode = episode_from_frames(len(self._records), task, frames)
        features = self._features_of(episode)
        if self._features is None:
            self._features = features
        elif features != self._features:
            raise ValueError(_schema_mismatch(episode.episode_index, self._features, features))
        task_index = self._tasks.setdefault(task, len(self._tasks))
        table = episode_table(
            episode,
            self._features,
            task_index=task_index,
            first_index=self._total_frames,
            fps=self.fps,
            compress_level=self.storage.png_compress_level,
        )
        self._write_rows(table)
        videos = {
            key: self._video_writer(key).add(episode.images[key.removeprefix(IMAGE_PREFIX)])
            for key, spec in self._features.items()
            if spec.dtype == "video"
        }
        self._stats.append(self._episode_stats(episode, table))
        self._records.append(
            EpisodeRecord(
                episode_index=episode.episode_index,
                tasks=(task,),
                length=episode.num_frames,
                data_slot=self._data_slot,
                from_index=self._total_frames,
                to_index=self._total_frames + episode.num_frames,
                videos=videos,
                success=episode.success,
            )
        )
        self._total_frames += episode.num_frames
        return episode.episode_index

    def close(self) -> None:
        """Finish the open files and write meta/. Raises ValueError if no episode was added."""
        if self._closed:
            return
        self._closed = True
        if self._data_file is not None:
            self._data_file.close()
        for video in self._videos.values():
            video.close()
        if self._features is None:
            raise ValueError(f"no episode was added, so no dataset was written to {self.root}")
        write_tasks(self.root, list(self._tasks))
        write_episodes(self.root, self._records, self._stats)
        stats = {key: s.to_json() for key, s in merge_stats(self._stats).items()}
        (self.root / STATS_PATH).write_text(json.dumps(stats, indent=4) + "\n")
        has_video = any(s.dtype == "video" for s in self._features.values())
        DatasetInfo(
            fps=self.fps,
            features=self._features,
            robot_type=self.robot_type,
            total_episodes=len(self._records),
            total_frames=self._total_frames,
            total_tasks=len(self._tasks),
            chunks_size=self.storage.chunks_size,
            data_files_size_in_mb=self.storage.data_files_size_in_mb,
            video_files_size_in_mb=self.storage.video_files_size_in_mb,
            video_path=VIDEO_PATH if has_video else None,
        ).save(self.root)

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None or self._records:
            self.close()
        else:
            self._closed = True  # failed before any episode: leave no half-written metadata

    def _features_of(self, episode: EpisodeData) -> dict[str, FeatureSpec]:
        cameras = {}
        for cam, images in episode.images.items():
            _, height, width, _ = images.shape
            video_info = None
            if self.storage.camera_dtype == "video":
                if height % 2 or width % 2:
                    raise ValueError(
                        f"camera {cam!r} is {height}x{width}; video storage (yuv420p) needs even "
                        "sizes, use StorageSettings(camera_dtype='image') for this camera size"
                    )
                video_info = self.storage.video.info(height, width, self.fps)
            cameras[cam] = camera_feature(height, width, self.storage.camera_dtype, video_info)
        named = [
            ("state", self._state_names, episode.state),
            ("action", self._action_names, episode.action),
        ]
        if episode.objects is not None:
            named.append(("object", self._object_names, episode.objects))
        for what, names, arr in named:
            if len(names) != arr.shape[1]:
                raise ValueError(
                    f"episode {episode.episode_index}: {what} has {arr.shape[1]} dims but "
                    f"{len(names)} {what}_names {names}; pass {what}_names to DatasetWriter"
                )
        if episode.on_plan is not None and not self._on_plan:
            raise ValueError(
                f"episode {episode.episode_index}: its frames carry on_plan, which this writer "
                "does not write; pass on_plan=True to DatasetWriter"
            )
        if episode.on_plan is None and self._on_plan:
            raise ValueError(
                f"episode {episode.episode_index}: its frames carry no on_plan, which this "
                "writer (on_plan=True) writes for every frame; flag each frame's 'on_plan'"
            )
        objects = self._object_names if episode.objects is not None else ()
        return dataset_features(
            cameras, self._state_names, self._action_names, objects, on_plan=self._on_plan
        )

    def _write_rows(self, table: Any) -> None:
        """Append the episode's rows as one row group, opening the next data file when the
        current one would grow past data_files_size_in_mb (episodes never span files)."""
        limit = self.storage.data_files_size_in_mb * 1024**2
        if self._data_file is not None and self._data_bytes + table.nbytes >= limit:
            self._data_file.close()
            self._data_file = None
            self._data_slot = self._data_slot.next(self.storage.chunks_size)
        if self._data_file is None:
            path = self.root / self._data_slot.path(DATA_PATH)
            path.parent.mkdir(parents=True, exist_ok=True)
            self._data_file = pq.ParquetWriter(path, parquet_schema(self._features))
            self._data_bytes = 0
        self._data_file.write_table(table)
        self._data_bytes += table.nbytes

    def _video_writer(self, key: str) -> VideoFileWriter:
        if key not in self._videos:
            self._videos[key] = VideoFileWriter(
                self.root,
                key,
                self.fps,
                self.storage.chunks_size,
                self.storage.video_files_size_in_mb,
                self.storage.video,
            )
        return self._videos[key]

    def _episode_stats(self, episode: EpisodeData, table: Any) -> dict[str, FeatureStats]:
        stats = {}
        for key, spec in self._features.items():
            if spec.is_visual:
                stats[key] = FeatureStats.of_images(episode.images[key.removeprefix(IMAGE_PREFIX)])
            else:
                stats[key] = FeatureStats.of_values(numeric_column(table, key, spec))
        return stats


def _prepare_root(root: Path, overwrite: bool) -> None:
    if root.exists() and not root.is_dir():
        raise FileExistsError(f"{root} exists and is not a folder")
    entries = {p.name for p in root.iterdir()} if root.exists() else set()
    if entries:
        if not overwrite:
            raise FileExistsError(
                f"{root} is not empty; choose a new folder or pass overwrite=True to replace "
                "a dataset there"
            )
        if not entries <= _DATASET_ENTRIES:
            raise FileExistsError(
                f"{root} holds {sorted(entries - _DATASET_ENTRIES)} besides a dataset; "
                "refusing to delete it even with overwrite=True"
            )
        shutil.rmtree(root)
    root.mkdir(parents=True, exist_ok=True)


def _schema_mismatch(
    episode_index: int, dataset: Mapping[str, FeatureSpec], episode: Mapping[str, FeatureSpec]
) -> str:
    diffs = [
        f"{key}: dataset {dataset[key].shape if key in dataset else 'absent'}, "
        f"episode {episode[key].shape if key in episode else 'absent'}"
        for key in sorted(set(dataset) | set(episode))
        if dataset.get(key) != episode.get(key)
    ]
    return (
        f"episode {episode_index} does not match the dataset's schema (set by episode 0): "
        + "; ".join(diffs)
    )
