"""Episode videos: main and wrist views side by side, milestone drawn on every frame, H.264."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import av
import numpy as np
from PIL import Image, ImageDraw

BANNER = 20  # pixels of caption strip above the images


def compose_frame(
    main: np.ndarray, wrist: np.ndarray, milestone: int, num_milestones: int, scale: int = 3
) -> np.ndarray:
    """The two camera views, upscaled by `scale`, under a caption `m = i / M`."""
    views = np.concatenate([main, wrist], axis=1)
    image = Image.fromarray(views).resize(
        (views.shape[1] * scale, views.shape[0] * scale), Image.Resampling.NEAREST
    )
    canvas = Image.new("RGB", (image.width, image.height + BANNER), (0, 0, 0))
    canvas.paste(image, (0, BANNER))
    caption = f"milestone {milestone} / {num_milestones}   p* = {milestone / num_milestones:.2f}"
    ImageDraw.Draw(canvas).text((6, 4), caption, fill=(255, 255, 255))
    return np.asarray(canvas)


def write_mp4(path: str | Path, frames: Iterable[np.ndarray], fps: int = 10) -> int:
    """Encode RGB uint8 frames (all the same size) as H.264 mp4; returns the frame count."""
    count = 0
    with av.open(str(path), mode="w") as container:
        stream = None
        for frame in frames:
            height, width = frame.shape[:2]
            if stream is None:
                stream = container.add_stream("libx264", rate=fps)
                # yuv420p needs even sizes; pad by one pixel where needed.
                stream.width, stream.height = width + width % 2, height + height % 2
                stream.pix_fmt = "yuv420p"
            padded = np.pad(frame, ((0, height % 2), (0, width % 2), (0, 0)))
            for packet in stream.encode(av.VideoFrame.from_ndarray(padded, format="rgb24")):
                container.mux(packet)
            count += 1
        if stream is None:
            raise ValueError("no frames to write")
        for packet in stream.encode():
            container.mux(packet)
    return count
