"""The two errors a dataset user can meet that are not plain bad arguments."""

from __future__ import annotations


class DatasetFormatError(ValueError):
    """A folder on disk is not a readable LeRobot v3 dataset (missing or inconsistent files)."""


class MissingAnnotationsError(LookupError):
    """Milestone labels were requested from a dataset recorded without them."""


def missing_annotations_message(where: str) -> str:
    """What to add to a LeRobot recording so that `where` gets milestone labels."""
    return (
        f"{where}: dataset has no milestone annotations (annotation.milestone); add to every frame "
        "of data/*.parquet the int64 columns annotation.milestone (m, 0..M) and "
        "annotation.num_milestones (M), and the float32 column annotation.coordinate (m / M), and "
        "list the three under 'features' in meta/info.json with shape [1] "
        "(see the taskanchor_data module docstring)"
    )
