"""`LeRobotDataset`: a LeRobotDataset v3 folder read back as `EpisodeData`, episode by episode."""

from __future__ import annotations

import os
from collections.abc import Iterator
from itertools import groupby
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

from taskanchor_data.episode import EpisodeData
from taskanchor_data.errors import (
    DatasetFormatError,
    MissingAnnotationsError,
    missing_annotations_message,
)
from taskanchor_data.features import (
    ACTION,
    ANNOTATION_FEATURES,
    COORDINATE,
    EPISODE_INDEX,
    IMAGE_PREFIX,
    INDEX,
    MILESTONE,
    NUM_MILESTONES,
    OBJECTS,
    ON_PLAN,
    STATE,
    TASK_INDEX,
    TIMESTAMP,
    FeatureSpec,
    camera_names,
)
from taskanchor_data.frame_table import image_column, numeric_column
from taskanchor_data.info import DatasetInfo
from taskanchor_data.meta_tables import EpisodeRecord, read_episodes, read_tasks
from taskanchor_data.video import decode_video_frames


class LeRobotDataset:
    """A LeRobotDataset v3 folder on disk, read episode by episode.

    Opening reads and checks meta/ only; frames are read when an episode is asked for.
    Datasets without the annotation.* columns (plain LeRobot recordings) load too: their
    episodes have milestone = num_milestones = coordinate = None, and `require_annotations()`
    says what to add.
    """

    def __init__(self, root: str | Path, decode_threads: int | None = None) -> None:
        """decode_threads: threads decoding each episode's PNG frames (None: min(4, CPUs))."""
        if decode_threads is not None and decode_threads < 1:
            raise ValueError(f"decode_threads must be >= 1, got {decode_threads}")
        self.root = Path(root)
        self.decode_threads = decode_threads or min(4, os.cpu_count() or 1)
        self.info = DatasetInfo.load(self.root)
        self.tasks: list[str] = read_tasks(self.root)
        self._video_keys = [k for k, s in self.info.features.items() if s.dtype == "video"]
        records = read_episodes(self.root, self._video_keys)
        self._records = {r.episode_index: r for r in records}
        self._check_consistency(records)

    @property
    def num_episodes(self) -> int:
        return len(self._records)

    @property
    def num_frames(self) -> int:
        return self.info.total_frames

    @property
    def fps(self) -> int:
        return self.info.fps

    @property
    def robot_type(self) -> str | None:
        return self.info.robot_type

    @property
    def features(self) -> dict[str, FeatureSpec]:
        return dict(self.info.features)

    @property
    def camera_names(self) -> list[str]:
        return camera_names(self.info.features)

    @property
    def episode_indices(self) -> list[int]:
        return list(self._records)

    @property
    def has_annotations(self) -> bool:
        return MILESTONE in self.info.features

    def require_annotations(self) -> None:
        """Raise MissingAnnotationsError (saying what to add) unless frames carry milestones."""
        if not self.has_annotations:
            raise MissingAnnotationsError(missing_annotations_message(str(self.root)))

    def episode(self, episode_index: int) -> EpisodeData:
        """One episode; reads only the parquet row groups that hold it."""
        record = self._record(episode_index)
        path = self._data_path(record)
        rows = pq.read_table(path, filters=[(EPISODE_INDEX, "=", episode_index)])
        return self._episode(record, _episode_rows(rows, record, path))

    def episodes(self, progress: bool = False) -> Iterator[EpisodeData]:
        """All episodes in episode_index order, reading each data file once.

        progress: show a tqdm bar over episodes.
        """
        bar = tqdm(total=self.num_episodes, unit="episode", disable=not progress)
        with bar:
            by_file = groupby(self._records.values(), key=lambda r: r.data_slot)
            for _, group in by_file:
                records = list(group)
                path = self._data_path(records[0])
                table = pq.read_table(path)
                for record in records:
                    yield self._episode(record, _episode_rows(table, record, path))
                    bar.update()

    def __len__(self) -> int:
        return self.num_episodes

    def __repr__(self) -> str:
        return (
            f"LeRobotDataset({str(self.root)!r}, episodes={self.num_episodes}, "
            f"frames={self.num_frames}, cameras={self.camera_names}, fps={self.fps}, "
            f"annotations={self.has_annotations})"
        )

    def _record(self, episode_index: int) -> EpisodeRecord:
        if episode_index not in self._records:
            raise IndexError(
                f"episode {episode_index} is not in {self.root} "
                f"(episodes {min(self._records)}..{max(self._records)})"
            )
        return self._records[episode_index]

    def _data_path(self, record: EpisodeRecord) -> Path:
        path = self.root / record.data_slot.path(self.info.data_path)
        if not path.is_file():
            raise DatasetFormatError(f"episode {record.episode_index}: data file {path} is missing")
        return path

    def _episode(self, record: EpisodeRecord, rows: pa.Table) -> EpisodeData:
        features = self.info.features
        try:
            images = {cam: self._camera(cam, record, rows) for cam in self.camera_names}
            labels = {}
            if self.has_annotations:
                m_total = numeric_column(rows, NUM_MILESTONES, features[NUM_MILESTONES])
                if np.any(m_total != m_total[0]):
                    raise ValueError(f"{NUM_MILESTONES} changes within the episode")
                # cast: a hand-annotated dataset may declare int32 / float64 labels
                labels = {
                    "milestone": numeric_column(rows, MILESTONE, features[MILESTONE]).astype(
                        np.int64, copy=False
                    ),
                    "num_milestones": int(m_total[0]),
                    "coordinate": numeric_column(rows, COORDINATE, features[COORDINATE]).astype(
                        np.float32, copy=False
                    ),
                }
            if OBJECTS in features:
                labels["objects"] = numeric_column(rows, OBJECTS, features[OBJECTS]).astype(
                    np.float32, copy=False
                )
            if ON_PLAN in features:
                labels["on_plan"] = numeric_column(rows, ON_PLAN, features[ON_PLAN]).astype(
                    np.bool_, copy=False
                )
            task_index = int(rows.column(TASK_INDEX)[0].as_py())
            return EpisodeData(
                episode_index=record.episode_index,
                task=self.tasks[task_index],
                images=images,
                state=numeric_column(rows, STATE, features[STATE]).astype(np.float32, copy=False),
                action=numeric_column(rows, ACTION, features[ACTION]).astype(
                    np.float32, copy=False
                ),
                success=record.success,
                **labels,
            )
        except (ValueError, IndexError, KeyError) as err:
            raise DatasetFormatError(f"{self.root}, episode {record.episode_index}: {err}") from err

    def _camera(self, cam: str, record: EpisodeRecord, rows: pa.Table) -> np.ndarray:
        key = IMAGE_PREFIX + cam
        spec = self.info.features[key]
        if spec.dtype == "image":
            return image_column(rows, key, spec, self.decode_threads)
        segment = record.videos[key]
        path = self.root / segment.slot.path(self.info.video_path, video_key=key)
        if not path.is_file():
            raise ValueError(f"video file {path} is missing")
        timestamps = segment.from_timestamp + numeric_column(
            rows, TIMESTAMP, self.info.features[TIMESTAMP]
        )
        return decode_video_frames(path, timestamps.astype(np.float64), *spec.image_hw)

    def _check_consistency(self, records: list[EpisodeRecord]) -> None:
        where = f"{self.root}/meta"
        if len(self._records) != len(records):
            raise DatasetFormatError(f"{where}: duplicate episode_index rows in the episodes table")
        if len(records) != self.info.total_episodes:
            raise DatasetFormatError(
                f"{where}: info.json says total_episodes={self.info.total_episodes}, "
                f"the episodes table has {len(records)} rows"
            )
        frames = sum(r.length for r in records)
        if frames != self.info.total_frames:
            raise DatasetFormatError(
                f"{where}: info.json says total_frames={self.info.total_frames}, "
                f"the episodes add up to {frames}"
            )
        present = [k for k in ANNOTATION_FEATURES if k in self.info.features]
        if present and len(present) != len(ANNOTATION_FEATURES):
            raise DatasetFormatError(
                f"{where}/info.json lists {present} but not all of {list(ANNOTATION_FEATURES)}"
            )


def _episode_rows(table: pa.Table, record: EpisodeRecord, path: Path) -> pa.Table:
    """The rows of `record`'s episode in `table`, checked against the episodes table."""
    episode_index = table.column(EPISODE_INDEX).to_numpy()
    hits = np.flatnonzero(episode_index == record.episode_index)
    if len(hits) != record.length:
        raise DatasetFormatError(
            f"{path}: episode {record.episode_index} has {len(hits)} rows, "
            f"the episodes table says length={record.length}"
        )
    if hits[-1] - hits[0] + 1 != len(hits):
        raise DatasetFormatError(
            f"{path}: the rows of episode {record.episode_index} are not contiguous"
        )
    rows = table.slice(int(hits[0]), len(hits))
    index = rows.column(INDEX).to_numpy()
    if index[0] != record.from_index or index[-1] != record.to_index - 1:
        raise DatasetFormatError(
            f"{path}: episode {record.episode_index} has index {index[0]}..{index[-1]}, the "
            f"episodes table says {record.from_index}..{record.to_index - 1}"
        )
    return rows
