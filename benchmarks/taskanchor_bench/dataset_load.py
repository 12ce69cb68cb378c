"""How long writing and reading synthetic episodes takes (the trainer's loading cost).

    taskanchor-bench dataset-load --episodes 50 --frames 300 --size 96

Frames are render-like: a smooth gradient, a block moving across it, and pixel noise of
amplitude --noise (0..255; 255 gives uniform random images, PNG's worst case).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from taskanchor_data.reader import LeRobotDataset
from taskanchor_data.writer import DatasetWriter, StorageSettings


def synthetic_frames(rng: np.random.Generator, length: int, size: int, noise: int) -> list[dict]:
    """`length` frames in the simulator's schema with (size, size, 3) images for main and wrist."""
    yy, xx = np.mgrid[0:size, 0:size]
    background = np.stack([60 + xx, 80 + yy, 100 + (xx + yy) // 2], -1)  # (size, size, 3)
    frames = []
    for t in range(length):
        images = {}
        for cam in ("main", "wrist"):
            img = background + rng.integers(0, noise + 1, background.shape)
            x0 = (t * 2 + (cam == "wrist") * size // 2) % (size - size // 8)
            img[size // 4 : size // 2, x0 : x0 + size // 8] = (200, 40, 40)
            images[cam] = np.clip(img, 0, 255).astype(np.uint8)
        m = 4 * t // length
        frames.append(
            {
                "images": images,
                "state": rng.standard_normal(5).astype(np.float32),
                "action": rng.standard_normal(5).astype(np.float32),
                "milestone": m,
                "num_milestones": 4,
                "coordinate": m / 4,
                "success": True,
            }
        )
    return frames


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="taskanchor-bench dataset-load", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--size", type=int, default=96, help="image height and width")
    parser.add_argument("--noise", type=int, default=16, help="pixel noise amplitude, 0..255")
    parser.add_argument("--camera-dtype", choices=("image", "video"), default="image")
    args = parser.parse_args(argv)

    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "ds"
        write_s = 0.0
        storage = StorageSettings(camera_dtype=args.camera_dtype)
        with DatasetWriter(root, fps=10, storage=storage) as writer:
            for e in range(args.episodes):
                frames = synthetic_frames(rng, args.frames, args.size, args.noise)
                start = time.perf_counter()
                writer.add_episode(task=f"task {e % 2}", frames=frames)
                write_s += time.perf_counter() - start
        size_mb = sum(p.stat().st_size for p in root.rglob("*") if p.is_file()) / 1024**2

        start = time.perf_counter()
        ds = LeRobotDataset(root)
        frames = sum(ep.num_frames for ep in ds.episodes())
        read_s = time.perf_counter() - start
    images = frames * len(ds.camera_names)
    print(
        f"{args.episodes} episodes x {args.frames} frames x {len(ds.camera_names)} cameras "
        f"at {args.size}px ({args.camera_dtype}, noise {args.noise}): {size_mb:.1f} MB on disk\n"
        f"write {write_s:.2f} s ({write_s / images * 1e6:.0f} us/image), "
        f"read {read_s:.2f} s ({read_s / images * 1e6:.0f} us/image, "
        f"{frames / read_s:.0f} frames/s)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
