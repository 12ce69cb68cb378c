"""meta/tasks.parquet (task string -> task_index) and meta/episodes/*.parquet (one row per episode).

tasks.parquet has the columns `task_index` (int64) and `task` (string), with pandas metadata
making `task` the index, so `pandas.read_parquet` gives LeRobot's DataFrame indexed by task.
LeRobot's own files keep the task in `__index_level_0__`; the reader takes either.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from taskanchor_data.errors import DatasetFormatError
from taskanchor_data.layout import EPISODES_DIR, EPISODES_PATH, TASKS_PATH, FileSlot
from taskanchor_data.stats import FeatureStats
from taskanchor_data.video import VideoSegment

_TASK_COLUMNS = ("task", "__index_level_0__")
SUCCESS = "success"


@dataclass(frozen=True)
class EpisodeRecord:
    """One row of the episodes table: where an episode's frames are and what it was.

    Frames from_index .. to_index-1 (global `index`) live in the data file at `data_slot`;
    `videos` maps each video feature key to its segment of an mp4 file.
    """

    episode_index: int
    tasks: tuple[str, ...]
    length: int
    data_slot: FileSlot
    from_index: int
    to_index: int
    videos: Mapping[str, VideoSegment] = field(default_factory=dict)
    success: bool | None = None

    def __post_init__(self) -> None:
        if self.length < 1 or self.to_index - self.from_index != self.length:
            raise ValueError(
                f"episode {self.episode_index}: dataset_from_index={self.from_index}, "
                f"dataset_to_index={self.to_index} and length={self.length} disagree"
            )


def write_tasks(root: Path, tasks: Sequence[str]) -> None:
    """tasks[i] gets task_index i."""
    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
             "numpy_type": "int64", "metadata": None},
            {"name": "task", "field_name": "task", "pandas_type": "unicode",
             "numpy_type": "object", "metadata": None},
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
    }  # fmt: skip
    schema = pa.schema(
        [("task_index", pa.int64()), ("task", pa.string())],
        metadata={"pandas": json.dumps(pandas_meta)},
    )
    table = pa.table({"task_index": range(len(tasks)), "task": list(tasks)}, schema=schema)
    path = root / TASKS_PATH
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path)


def read_tasks(root: Path) -> list[str]:
    """Task strings ordered by task_index, which must run 0 .. n-1."""
    path = root / TASKS_PATH
    if not path.is_file():
        raise DatasetFormatError(f"{root}: {TASKS_PATH} is missing")
    table = pq.read_table(path)
    column = next((c for c in _TASK_COLUMNS if c in table.column_names), None)
    if column is None or "task_index" not in table.column_names:
        raise DatasetFormatError(
            f"{path}: needs a task_index column and a task string column "
            f"({' or '.join(_TASK_COLUMNS)})"
        )
    by_index = dict(zip(table["task_index"].to_pylist(), table[column].to_pylist(), strict=True))
    if sorted(by_index) != list(range(len(by_index))):
        raise DatasetFormatError(f"{path}: task_index must run 0 .. {len(by_index) - 1}")
    return [by_index[i] for i in range(len(by_index))]


def write_episodes(
    root: Path,
    records: Sequence[EpisodeRecord],
    stats: Sequence[Mapping[str, FeatureStats]],
) -> None:
    """All episode rows into meta/episodes/chunk-000/file-000.parquet, with per-episode stats
    as `stats/<feature>/<min|max|mean|std|count>` columns as LeRobot writes them."""
    rows = []
    for record, ep_stats in zip(records, stats, strict=True):
        row: dict[str, object] = {
            "episode_index": record.episode_index,
            "tasks": list(record.tasks),
            "length": record.length,
            "data/chunk_index": record.data_slot.chunk_index,
            "data/file_index": record.data_slot.file_index,
            "dataset_from_index": record.from_index,
            "dataset_to_index": record.to_index,
        }
        for key, seg in record.videos.items():
            row[f"videos/{key}/chunk_index"] = seg.slot.chunk_index
            row[f"videos/{key}/file_index"] = seg.slot.file_index
            row[f"videos/{key}/from_timestamp"] = seg.from_timestamp
            row[f"videos/{key}/to_timestamp"] = seg.to_timestamp
        row[SUCCESS] = record.success
        for key, feature_stats in ep_stats.items():
            for name, value in feature_stats.to_json().items():
                row[f"stats/{key}/{name}"] = value
        row["meta/episodes/chunk_index"] = 0
        row["meta/episodes/file_index"] = 0
        rows.append(row)
    path = root / FileSlot().path(EPISODES_PATH)
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_pylist(rows), path)


def read_episodes(root: Path, video_keys: Sequence[str]) -> list[EpisodeRecord]:
    """Every episode row under meta/episodes/, sorted by episode_index (stats columns skipped)."""
    paths = sorted((root / EPISODES_DIR).glob("*/*.parquet"))
    if not paths:
        raise DatasetFormatError(f"{root}: no episodes table under {EPISODES_DIR}/")
    records = []
    for path in paths:
        names = pq.read_schema(path).names
        table = pq.read_table(path, columns=[n for n in names if not n.startswith("stats/")])
        try:
            records.extend(_record(row, video_keys) for row in table.to_pylist())
        except (KeyError, TypeError, ValueError) as err:
            raise DatasetFormatError(f"{path}: bad episode row ({err!r})") from err
    records.sort(key=lambda r: r.episode_index)
    return records


def _record(row: dict, video_keys: Sequence[str]) -> EpisodeRecord:
    videos = {
        key: VideoSegment(
            FileSlot(row[f"videos/{key}/chunk_index"], row[f"videos/{key}/file_index"]),
            float(row[f"videos/{key}/from_timestamp"]),
            float(row[f"videos/{key}/to_timestamp"]),
        )
        for key in video_keys
    }
    success = row.get(SUCCESS)
    return EpisodeRecord(
        episode_index=int(row["episode_index"]),
        tasks=tuple(row.get("tasks") or ()),
        length=int(row["length"]),
        data_slot=FileSlot(int(row["data/chunk_index"]), int(row["data/file_index"])),
        from_index=int(row["dataset_from_index"]),
        to_index=int(row["dataset_to_index"]),
        videos=videos,
        success=None if success is None else bool(success),
    )
