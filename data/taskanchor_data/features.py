"""The feature schema of a dataset: LeRobot feature names, `FeatureSpec`, and its arrow types.

A feature is one column of `data/*.parquet` (or one video stream for dtype "video"), described in
`meta/info.json` as `{dtype, shape, names}`. Shape (1,) features are scalar columns, shape (n,)
features fixed-size lists, image features `{bytes: PNG, path: null}` structs (the Hugging Face
`datasets.Image` layout), so both LeRobot and `datasets` decode them.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pyarrow as pa

from taskanchor_data.errors import DatasetFormatError

IMAGE_PREFIX = "observation.images."
STATE = "observation.state"
ACTION = "action"
TIMESTAMP = "timestamp"
FRAME_INDEX = "frame_index"
EPISODE_INDEX = "episode_index"
INDEX = "index"
TASK_INDEX = "task_index"
MILESTONE = "annotation.milestone"
NUM_MILESTONES = "annotation.num_milestones"
COORDINATE = "annotation.coordinate"
# Where the task's objects are relative to the gripper (metres): a training target only, never
# a policy input (docs/method.md section 5)
OBJECTS = "annotation.objects"
# Whether the arm executed the frame's label: False where a recording steered it off the
# labelling expert's plan (a miss made on purpose, a policy's step), so the chunk of labels
# from that frame was never followed
ON_PLAN = "annotation.on_plan"

INDEX_FEATURES = (TIMESTAMP, FRAME_INDEX, EPISODE_INDEX, INDEX, TASK_INDEX)
ANNOTATION_FEATURES = (MILESTONE, NUM_MILESTONES, COORDINATE)
REQUIRED_FEATURES = (STATE, ACTION, *INDEX_FEATURES)

# The suite's mocap gripper: end-effector pose plus finger opening (state) / grip command (action).
MOCAP_STATE_NAMES = ("x", "y", "z", "yaw", "opening")
MOCAP_ACTION_NAMES = ("x", "y", "z", "yaw", "grip")

VISUAL_DTYPES = ("image", "video")
IMAGE_NAMES = ("height", "width", "channels")
IMAGE_STRUCT = pa.struct([("bytes", pa.binary()), ("path", pa.string())])


@dataclass(frozen=True)
class FeatureSpec:
    """One entry of info.json's `features`.

    dtype: "image", "video", or a numpy dtype name ("float32", "int64", ...); datasets from
        other tools may hold further dtypes ("string", ...), which this package ignores.
    shape: (H, W, 3) for visual features, (n,) for vectors, (1,) for scalars.
    video_info: the `info` block LeRobot stores with a video feature (codec, pix_fmt, ...).
    """

    dtype: str
    shape: tuple[int, ...]
    names: tuple[str, ...] | None = None
    video_info: Mapping[str, Any] | None = None

    def __post_init__(self) -> None:
        # Only what this package reads is checked: other tools' features (strings, audio, ...)
        # may sit in a dataset's info.json and must not stop it from loading.
        if self.is_visual and (len(self.shape) != 3 or min(self.shape) < 1):
            raise ValueError(f"a {self.dtype} feature has shape (H, W, C), got {self.shape}")

    @property
    def is_visual(self) -> bool:
        return self.dtype in VISUAL_DTYPES

    @property
    def image_hw(self) -> tuple[int, int]:
        """(H, W) of a visual feature, whether info.json lists it channels-last or -first."""
        if self.names and self.names[0] in ("channel", "channels"):
            return self.shape[1], self.shape[2]
        return self.shape[0], self.shape[1]

    def arrow_type(self) -> pa.DataType:
        """The column type in data/*.parquet (video features have no column)."""
        if self.dtype == "image":
            return IMAGE_STRUCT
        if self.dtype == "video":
            raise ValueError("video features are stored in mp4 files, not parquet columns")
        scalar = pa.from_numpy_dtype(np.dtype(self.dtype))
        if self.shape == (1,):
            return scalar
        if len(self.shape) == 1:
            return pa.list_(scalar, self.shape[0])
        raise ValueError(f"only scalar and vector numeric features are supported, got {self.shape}")

    def hf_json(self) -> dict[str, Any]:
        """This feature as the `datasets.Features` JSON that `datasets` reads from parquet."""
        if self.dtype == "image":
            return {"_type": "Image"}
        value = {"dtype": self.dtype, "_type": "Value"}
        if self.shape == (1,):
            return value
        return {"feature": value, "length": self.shape[0], "_type": "Sequence"}

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "dtype": self.dtype,
            "shape": list(self.shape),
            "names": list(self.names) if self.names is not None else None,
        }
        if self.video_info is not None:
            out["info"] = dict(self.video_info)
        return out

    @classmethod
    def from_json(cls, key: str, raw: Any) -> FeatureSpec:
        """Parse info.json's entry for feature `key`; DatasetFormatError says what is wrong."""
        if not isinstance(raw, dict) or "dtype" not in raw or "shape" not in raw:
            raise DatasetFormatError(
                f"meta/info.json: feature {key!r} must be an object with 'dtype' and 'shape'"
            )
        names = raw.get("names")
        if isinstance(names, dict):  # some LeRobot datasets nest names, e.g. {"motors": [...]}
            names = next(iter(names.values()), None)
        try:
            return cls(
                dtype=str(raw["dtype"]),
                shape=tuple(int(d) for d in raw["shape"]),
                names=tuple(str(n) for n in names) if isinstance(names, list) else None,
                video_info=raw.get("info") if raw["dtype"] == "video" else None,
            )
        except (TypeError, ValueError) as err:
            raise DatasetFormatError(f"meta/info.json: feature {key!r} is invalid: {err}") from err


def scalar(dtype: str) -> FeatureSpec:
    return FeatureSpec(dtype=dtype, shape=(1,))


def vector(dtype: str, names: Sequence[str]) -> FeatureSpec:
    return FeatureSpec(dtype=dtype, shape=(len(names),), names=tuple(names))


def camera_feature(
    height: int, width: int, dtype: str, video_info: Mapping[str, Any] | None = None
) -> FeatureSpec:
    """A (height, width, 3) RGB camera stored as PNG images or as video."""
    return FeatureSpec(dtype, (height, width, 3), IMAGE_NAMES, video_info)


def dataset_features(
    cameras: Mapping[str, FeatureSpec],
    state_names: Sequence[str],
    action_names: Sequence[str],
    object_names: Sequence[str] = (),
    on_plan: bool = False,
) -> dict[str, FeatureSpec]:
    """The full, ordered feature set of a dataset written by this package.

    cameras: camera name (e.g. "main") -> its visual FeatureSpec.
    object_names: the names of `annotation.objects`' values; none: no such feature.
    on_plan: whether the dataset has the `annotation.on_plan` flag.
    """
    features = {IMAGE_PREFIX + name: spec for name, spec in cameras.items()}
    features[STATE] = vector("float32", state_names)
    features[ACTION] = vector("float32", action_names)
    features[MILESTONE] = scalar("int64")
    features[NUM_MILESTONES] = scalar("int64")
    features[COORDINATE] = scalar("float32")
    if object_names:
        features[OBJECTS] = vector("float32", object_names)
    if on_plan:
        features[ON_PLAN] = scalar("bool")  # LeRobot's own flags (next.done) are bool scalars
    features[TIMESTAMP] = scalar("float32")
    for key in (FRAME_INDEX, EPISODE_INDEX, INDEX, TASK_INDEX):
        features[key] = scalar("int64")
    return features


def camera_names(features: Mapping[str, FeatureSpec]) -> list[str]:
    """Camera names ("main", "wrist", ...) of the visual `observation.images.*` features."""
    return [
        key.removeprefix(IMAGE_PREFIX)
        for key, spec in features.items()
        if key.startswith(IMAGE_PREFIX) and spec.is_visual
    ]


def parquet_schema(features: Mapping[str, FeatureSpec]) -> pa.Schema:
    """The data/*.parquet schema, carrying `datasets` feature metadata so images decode there."""
    columns = {k: spec for k, spec in features.items() if spec.dtype != "video"}
    hf = {"info": {"features": {k: spec.hf_json() for k, spec in columns.items()}}}
    return pa.schema(
        [pa.field(k, spec.arrow_type()) for k, spec in columns.items()],
        metadata={"huggingface": json.dumps(hf)},
    )
