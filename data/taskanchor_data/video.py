"""dtype "video" storage: many episodes of one camera per mp4 file, located by timestamps.

An episode's frames occupy [from_timestamp, to_timestamp) of its file; frame t sits at
from_timestamp + t / fps. H.264 in yuv420p is lossy: decoded frames differ from the written
ones by a few intensity levels, more at colour edges (see `VideoSettings`), so use dtype "image"
where bit-identical frames matter.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

import av
import numpy as np

from taskanchor_data.layout import VIDEO_PATH, FileSlot


@dataclass(frozen=True)
class VideoSettings:
    """Encoder settings of video features (LeRobot's pix_fmt; H.264 rather than its AV1 because
    it encodes several times faster on a CPU).

    Measured on a 32x48 gradient scene with a saturated red block moving across it
    (tests/sim_clients/test_dataset.py): yuv420p at crf 18 is off by 2.6 intensity levels (of 255)
    on average, 1.5 on the smooth background and up to ~90 at the block's edges, where 4:2:0
    chroma subsampling smears colour; yuv444p at crf 0 stays within 2 levels everywhere.
    """

    codec: str = "libx264"
    pix_fmt: str = "yuv420p"
    crf: int = 18  # x264 quality: 0 lossless (in YUV), 23 default, 51 worst
    gop: int = 10  # keyframe interval in frames; a seek decodes at most this many extra frames
    preset: str = "veryfast"

    def __post_init__(self) -> None:
        if not 0 <= self.crf <= 51:
            raise ValueError(f"crf must be in [0, 51], got {self.crf}")
        if self.gop < 1:
            raise ValueError(f"gop must be >= 1, got {self.gop}")
        av.codec.Codec(self.codec, "w")  # raises if this PyAV build lacks the encoder

    def info(self, height: int, width: int, fps: int) -> dict[str, Any]:
        """The `info` block LeRobot keeps with each video feature in meta/info.json."""
        return {
            "video.height": height,
            "video.width": width,
            "video.codec": av.codec.Codec(self.codec, "w").canonical_name,  # "h264"
            "video.pix_fmt": self.pix_fmt,
            "video.is_depth_map": False,
            "video.fps": fps,
            "video.channels": 3,
            "has_audio": False,
        }


@dataclass(frozen=True)
class VideoSegment:
    """Where one episode of one camera landed: file slot and time span in seconds."""

    slot: FileSlot
    from_timestamp: float
    to_timestamp: float


class VideoFileWriter:
    """Appends episodes of one camera to videos/{key}/chunk-XXX/file-YYY.mp4, rolling over
    to a new file once the current one holds `max_file_mb` of encoded video."""

    def __init__(
        self,
        root: Path,
        video_key: str,
        fps: int,
        chunks_size: int,
        max_file_mb: float,
        settings: VideoSettings,
    ) -> None:
        self._root = root
        self._key = video_key
        self._fps = fps
        self._chunks_size = chunks_size
        self._max_bytes = max_file_mb * 1024**2
        self._settings = settings
        self._slot = FileSlot()
        self._container: Any = None
        self._stream: Any = None
        self._frames_in_file = 0
        self._bytes_in_file = 0

    def add(self, images: np.ndarray) -> VideoSegment:
        """Encode one episode, images (T, H, W, 3) uint8; return where it was written."""
        if self._container is not None and self._bytes_in_file >= self._max_bytes:
            self._close_file()
            self._slot = self._slot.next(self._chunks_size)
        if self._container is None:
            self._open_file(images.shape[1], images.shape[2])
        start = self._frames_in_file
        for image in images:
            frame = av.VideoFrame.from_ndarray(image, format="rgb24")
            frame.pts = self._frames_in_file
            self._mux(self._stream.encode(frame))
            self._frames_in_file += 1
        return VideoSegment(self._slot, start / self._fps, self._frames_in_file / self._fps)

    def close(self) -> None:
        if self._container is not None:
            self._close_file()

    def _open_file(self, height: int, width: int) -> None:
        path = self._root / self._slot.path(VIDEO_PATH, video_key=self._key)
        path.parent.mkdir(parents=True, exist_ok=True)
        self._container = av.open(str(path), mode="w")
        s = self._settings
        options = {"crf": str(s.crf), "g": str(s.gop), "preset": s.preset}
        self._stream = self._container.add_stream(s.codec, rate=self._fps, options=options)
        self._stream.width, self._stream.height, self._stream.pix_fmt = width, height, s.pix_fmt
        self._stream.time_base = Fraction(1, self._fps)
        self._frames_in_file = 0
        self._bytes_in_file = 0

    def _mux(self, packets: list[Any]) -> None:
        for packet in packets:
            self._bytes_in_file += packet.size
            self._container.mux(packet)

    def _close_file(self) -> None:
        self._mux(self._stream.encode(None))  # flush the encoder's look-ahead
        self._container.close()
        self._container = self._stream = None


def decode_video_frames(path: Path, timestamps: np.ndarray, height: int, width: int) -> np.ndarray:
    """The frames of `path` nearest to `timestamps` (T,) seconds -> (T, H, W, 3) uint8.

    Timestamps must be increasing. A frame matches when it lies within half a frame period of
    the wanted time; ValueError names the first timestamp with no frame.
    """
    out = np.empty((len(timestamps), height, width, 3), dtype=np.uint8)
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        half_period = 0.5 / float(stream.average_rate or stream.guessed_rate)
        container.seek(int(timestamps[0] / stream.time_base), stream=stream, backward=True)
        t = 0
        for frame in container.decode(stream):
            if frame.time < timestamps[t] - half_period:
                continue
            if frame.time > timestamps[t] + half_period:
                break
            rgb = frame.to_ndarray(format="rgb24")
            if rgb.shape != (height, width, 3):
                raise ValueError(f"{path}: frames are {rgb.shape}, expected {(height, width, 3)}")
            out[t] = rgb
            t += 1
            if t == len(timestamps):
                return out
    raise ValueError(f"{path}: no frame at {timestamps[t]:.4f} s (frame {t} of the episode)")
