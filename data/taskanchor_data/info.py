"""meta/info.json: the dataset's schema, fps, counts and path templates (`DatasetInfo`)."""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from taskanchor_data.errors import DatasetFormatError
from taskanchor_data.features import REQUIRED_FEATURES, FeatureSpec, camera_names
from taskanchor_data.layout import (
    CODEBASE_VERSION,
    DATA_PATH,
    DEFAULT_CHUNK_SIZE,
    DEFAULT_DATA_FILE_SIZE_IN_MB,
    DEFAULT_VIDEO_FILE_SIZE_IN_MB,
    INFO_PATH,
)

_REQUIRED_KEYS = ("codebase_version", "fps", "features", "total_episodes", "total_frames")


@dataclass(frozen=True)
class DatasetInfo:
    """The content of meta/info.json."""

    fps: int
    features: Mapping[str, FeatureSpec]
    robot_type: str | None = None
    total_episodes: int = 0
    total_frames: int = 0
    total_tasks: int = 0
    chunks_size: int = DEFAULT_CHUNK_SIZE
    data_files_size_in_mb: float = DEFAULT_DATA_FILE_SIZE_IN_MB
    video_files_size_in_mb: float = DEFAULT_VIDEO_FILE_SIZE_IN_MB
    data_path: str = DATA_PATH
    video_path: str | None = None
    codebase_version: str = CODEBASE_VERSION

    def __post_init__(self) -> None:
        if self.fps < 1:
            raise ValueError(f"fps must be >= 1, got {self.fps}")
        if self.chunks_size < 1:
            raise ValueError(f"chunks_size must be >= 1, got {self.chunks_size}")
        if self.data_files_size_in_mb <= 0 or self.video_files_size_in_mb <= 0:
            raise ValueError("data_files_size_in_mb and video_files_size_in_mb must be > 0")

    def to_json(self) -> dict[str, Any]:
        return {
            "codebase_version": self.codebase_version,
            "robot_type": self.robot_type,
            "total_episodes": self.total_episodes,
            "total_frames": self.total_frames,
            "total_tasks": self.total_tasks,
            "chunks_size": self.chunks_size,
            "data_files_size_in_mb": self.data_files_size_in_mb,
            "video_files_size_in_mb": self.video_files_size_in_mb,
            "fps": self.fps,
            "splits": {"train": f"0:{self.total_episodes}"},
            "data_path": self.data_path,
            "video_path": self.video_path,
            "features": {key: spec.to_json() for key, spec in self.features.items()},
        }

    def save(self, root: Path) -> None:
        path = root / INFO_PATH
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_json(), indent=4) + "\n")

    @classmethod
    def load(cls, root: Path) -> DatasetInfo:
        """Read and check root/meta/info.json; DatasetFormatError says what is wrong."""
        path = root / INFO_PATH
        if not path.is_file():
            raise DatasetFormatError(
                f"{root} is not a LeRobot dataset: {INFO_PATH} is missing "
                "(a dataset whose writer did not close also lacks it)"
            )
        try:
            raw = json.loads(path.read_text())
        except json.JSONDecodeError as err:
            raise DatasetFormatError(f"{path} is not valid JSON: {err}") from err
        missing = [k for k in _REQUIRED_KEYS if k not in raw]
        if missing:
            raise DatasetFormatError(f"{path} lacks the keys {missing}")
        _check_version(str(raw["codebase_version"]), path)
        if not isinstance(raw["features"], dict):
            raise DatasetFormatError(f"{path}: 'features' must be an object {{name: spec}}")
        features = {k: FeatureSpec.from_json(k, v) for k, v in raw["features"].items()}
        absent = [k for k in REQUIRED_FEATURES if k not in features]
        if absent:
            raise DatasetFormatError(f"{path}: 'features' lacks {absent}")
        if not camera_names(features):
            raise DatasetFormatError(
                f"{path}: no camera feature (observation.images.<name> of dtype image or video)"
            )
        if any(s.dtype == "video" for s in features.values()) and not raw.get("video_path"):
            raise DatasetFormatError(f"{path}: video features but no 'video_path'")
        try:
            return cls(
                fps=int(raw["fps"]),
                features=features,
                robot_type=raw.get("robot_type"),
                total_episodes=int(raw["total_episodes"]),
                total_frames=int(raw["total_frames"]),
                total_tasks=int(raw.get("total_tasks", 0)),
                chunks_size=int(raw.get("chunks_size", DEFAULT_CHUNK_SIZE)),
                data_files_size_in_mb=raw.get(
                    "data_files_size_in_mb", DEFAULT_DATA_FILE_SIZE_IN_MB
                ),
                video_files_size_in_mb=raw.get(
                    "video_files_size_in_mb", DEFAULT_VIDEO_FILE_SIZE_IN_MB
                ),
                data_path=str(raw.get("data_path", DATA_PATH)),
                video_path=raw.get("video_path") or None,
                codebase_version=str(raw["codebase_version"]),
            )
        except (TypeError, ValueError) as err:
            raise DatasetFormatError(f"{path}: {err}") from err


def _check_version(version: str, path: Path) -> None:
    if not version.startswith("v3."):
        hint = (
            " Convert it first with LeRobot: python -m "
            "lerobot.datasets.v30.convert_dataset_v21_to_v30 --repo-id=<id>"
            if version.startswith("v2.")
            else ""
        )
        raise DatasetFormatError(
            f"{path}: codebase_version is {version!r}; this reader reads LeRobotDataset "
            f"{CODEBASE_VERSION} (v3.x).{hint}"
        )
