"""Lossless PNG coding of RGB frames, the storage of LeRobot's dtype "image" features."""

from __future__ import annotations

import io
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from PIL import Image

# zlib level 1: sim renders compress almost as well as at the default 6, several times faster.
DEFAULT_COMPRESS_LEVEL = 1


def encode_png(image: np.ndarray, compress_level: int = DEFAULT_COMPRESS_LEVEL) -> bytes:
    """image (H, W, 3) uint8 -> PNG bytes."""
    buffer = io.BytesIO()
    Image.fromarray(image, mode="RGB").save(buffer, format="PNG", compress_level=compress_level)
    return buffer.getvalue()


def decode_pngs(
    blobs: Sequence[bytes | None], height: int, width: int, threads: int = 1
) -> np.ndarray:
    """PNG (or any PIL-readable) bytes of T frames -> (T, H, W, 3) uint8.

    threads > 1 decodes contiguous runs of frames in parallel (PIL releases the GIL while
    inflating). Raises ValueError naming the first bad frame: missing bytes or another size.
    """
    out = np.empty((len(blobs), height, width, 3), dtype=np.uint8)

    def decode_run(start: int, stop: int) -> None:
        for t in range(start, stop):
            out[t] = _decode(blobs[t], t, height, width)

    if threads <= 1 or len(blobs) < 2 * threads:
        decode_run(0, len(blobs))
    else:
        bounds = np.linspace(0, len(blobs), threads + 1).astype(int).tolist()
        with ThreadPoolExecutor(threads) as pool:
            list(pool.map(decode_run, bounds[:-1], bounds[1:]))  # list() re-raises errors
    return out


def _decode(blob: bytes | None, t: int, height: int, width: int) -> np.ndarray:
    if blob is None:
        raise ValueError(f"frame {t} has no image bytes (only images embedded in the parquet)")
    with Image.open(io.BytesIO(blob)) as img:
        rgb = img if img.mode == "RGB" else img.convert("RGB")
        if rgb.size != (width, height):
            raise ValueError(f"frame {t} is {rgb.size[1]}x{rgb.size[0]}, expected {height}x{width}")
        return np.asarray(rgb)
