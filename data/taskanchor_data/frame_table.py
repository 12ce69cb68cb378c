"""Rows of data/*.parquet: one episode's frames as an arrow table, and columns back to arrays."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pyarrow as pa

from taskanchor_data.episode import EpisodeData
from taskanchor_data.features import (
    ACTION,
    COORDINATE,
    EPISODE_INDEX,
    FRAME_INDEX,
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
    parquet_schema,
)
from taskanchor_data.png import decode_pngs, encode_png


def episode_table(
    episode: EpisodeData,
    features: Mapping[str, FeatureSpec],
    *,
    task_index: int,
    first_index: int,
    fps: int,
    compress_level: int,
) -> pa.Table:
    """The parquet rows of `episode`: T rows, global frame indices first_index .. first_index+T-1.

    Video features get no column (their frames go to mp4 files).
    """
    t = episode.num_frames
    frame_index = np.arange(t, dtype=np.int64)
    values: dict[str, np.ndarray] = {
        STATE: episode.state,
        ACTION: episode.action,
        MILESTONE: episode.milestone,
        NUM_MILESTONES: np.full(t, episode.num_milestones, dtype=np.int64),
        COORDINATE: episode.coordinate,
        TIMESTAMP: (frame_index / fps).astype(np.float32),
        FRAME_INDEX: frame_index,
        EPISODE_INDEX: np.full(t, episode.episode_index, dtype=np.int64),
        INDEX: first_index + frame_index,
        TASK_INDEX: np.full(t, task_index, dtype=np.int64),
    }
    if episode.objects is not None:
        values[OBJECTS] = episode.objects
    if episode.on_plan is not None:
        values[ON_PLAN] = episode.on_plan
    schema = parquet_schema(features)
    columns = []
    for field in schema:
        spec = features[field.name]
        if spec.dtype == "image":
            frames = episode.images[field.name.removeprefix(IMAGE_PREFIX)]
            columns.append(_png_column([encode_png(f, compress_level) for f in frames]))
        elif spec.shape == (1,):
            columns.append(pa.array(values[field.name], type=field.type))
        else:
            flat = pa.array(values[field.name].reshape(-1), type=field.type.value_type)
            columns.append(pa.FixedSizeListArray.from_arrays(flat, spec.shape[0]))
    return pa.Table.from_arrays(columns, schema=schema)


def numeric_column(table: pa.Table, key: str, spec: FeatureSpec) -> np.ndarray:
    """Column `key` as (T,) for a scalar feature or (T, n) for a vector feature.

    Accepts plain, fixed-size and large list columns, as LeRobot versions differ in which they
    write.
    """
    column = table.column(key).combine_chunks()
    if (
        pa.types.is_list(column.type)
        or pa.types.is_large_list(column.type)
        or (pa.types.is_fixed_size_list(column.type))
    ):
        values = column.flatten().to_numpy(zero_copy_only=False)
        values = values.reshape(len(column), -1)
        if spec.shape == (1,):
            values = values[:, 0]
    else:
        values = column.to_numpy(zero_copy_only=False)
    per_frame = () if spec.shape == (1,) else spec.shape
    if values.shape[1:] != per_frame:
        raise ValueError(
            f"column {key!r} has per-frame shape {values.shape[1:]}, info.json says {spec.shape}"
        )
    return values.astype(spec.dtype, copy=False)


def image_column(table: pa.Table, key: str, spec: FeatureSpec, threads: int = 1) -> np.ndarray:
    """Image column `key` ({bytes, path} structs) decoded to (T, H, W, 3) uint8."""
    column = table.column(key).combine_chunks()
    if not pa.types.is_struct(column.type) or column.type.get_field_index("bytes") < 0:
        raise ValueError(f"image column {key!r} is {column.type}, expected struct<bytes, path>")
    height, width = spec.image_hw
    try:
        return decode_pngs(column.field("bytes").to_pylist(), height, width, threads)
    except ValueError as err:
        raise ValueError(f"image column {key!r}: {err}") from err


def _png_column(blobs: list[bytes]) -> pa.StructArray:
    return pa.StructArray.from_arrays(
        [pa.array(blobs, type=pa.binary()), pa.nulls(len(blobs), type=pa.string())],
        names=["bytes", "path"],
    )
