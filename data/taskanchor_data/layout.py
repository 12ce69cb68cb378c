"""Where each file of a LeRobotDataset v3 lives under its root.

    meta/info.json                                   schema, fps, counts, path templates
    meta/stats.json                                  per-feature min/max/mean/std/count/q01..q99
    meta/tasks.parquet                               task string -> task_index
    meta/episodes/chunk-000/file-000.parquet         one row per episode
    data/chunk-{c:03d}/file-{f:03d}.parquet          frames of many episodes, rolled over by size
    videos/{key}/chunk-{c:03d}/file-{f:03d}.mp4      (video features only) many episodes per file

A chunk folder holds at most `chunks_size` files; file indices restart at 0 in the next chunk.
"""

from __future__ import annotations

from dataclasses import dataclass

CODEBASE_VERSION = "v3.0"

INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"
EPISODES_DIR = "meta/episodes"
EPISODES_PATH = EPISODES_DIR + "/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"

# LeRobot 0.4.4's defaults (lerobot.datasets.utils), so a dataset written here rolls over
# exactly where LeRobot's would: 1000 files a chunk, data files at 100 MB, video files at 200 MB.
DEFAULT_CHUNK_SIZE = 1000
DEFAULT_DATA_FILE_SIZE_IN_MB = 100
DEFAULT_VIDEO_FILE_SIZE_IN_MB = 200


@dataclass(frozen=True)
class FileSlot:
    """The (chunk, file) coordinates of one data, video or episodes file."""

    chunk_index: int = 0
    file_index: int = 0

    def __post_init__(self) -> None:
        if self.chunk_index < 0 or self.file_index < 0:
            raise ValueError(f"chunk and file indices must be >= 0, got {self}")

    def next(self, chunks_size: int) -> FileSlot:
        """The slot after this one: the next file, or file 0 of the next chunk when full."""
        if self.file_index + 1 >= chunks_size:
            return FileSlot(self.chunk_index + 1, 0)
        return FileSlot(self.chunk_index, self.file_index + 1)

    def path(self, template: str, **fields: str) -> str:
        """`template` (one of the *_PATH constants) filled in with this slot."""
        return template.format(chunk_index=self.chunk_index, file_index=self.file_index, **fields)
