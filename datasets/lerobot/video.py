"""MP4 streams of a LeRobot v3.0 export: one per camera, episodes appended one after another.

Encoded with PyAV as LeRobot's `encode_video_frames` does by default: libsvtav1, yuv420p, a
keyframe every 2 frames (fast random access), crf 30, preset 12. Frame k of a file has
presentation time k / fps, so an episode that starts at frame k0 of its file has
`from_timestamp = k0 / fps` there (what LeRobot adds to a frame's timestamp to find it).
A file is closed and the next one (chunk/file index) begun once it reaches `max_file_mb`.
"""

from __future__ import annotations

import dataclasses
import os
from fractions import Fraction

import numpy as np

VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
CODECS = ("libsvtav1", "h264", "hevc")


@dataclasses.dataclass(frozen=True)
class VideoOptions:
    """Encoder settings (LeRobot's defaults). codec: one of CODECS; gop: frames between keyframes;
    crf: quality (lower = better, larger); preset: libsvtav1 speed (0 slow .. 13 fast)."""

    codec: str = "libsvtav1"
    gop: int = 2
    crf: int = 30
    preset: int = 12

    def av_options(self) -> dict[str, str]:
        opts = {"g": str(self.gop), "crf": str(self.crf)}
        if self.codec == "libsvtav1":
            opts["preset"] = str(self.preset)
        return opts


def require_av():
    """The `av` module, or ImportError naming the extra that installs it."""
    try:
        import av
    except ImportError:
        raise ImportError("camera streams need PyAV: pip install 'radar-mjx[lerobot]'") from None
    return av


class VideoStream:
    """One camera's mp4 files under `root` (videos/<key>/chunk-XXX/file-YYY.mp4)."""

    def __init__(self, root: str, key: str, fps: int, height: int, width: int, options: VideoOptions,
                 *, max_file_mb: float, chunks_size: int):
        self.av = require_av()
        self.root, self.key, self.fps, self.height, self.width = root, key, fps, height, width
        self.options, self.max_file_mb, self.chunks_size = options, max_file_mb, chunks_size
        self.file_number = 0          # running count of files: chunk = n // chunks_size, file = n % chunks_size
        self.frames_in_file = 0
        self._container = None
        self._stream = None
        self._bytes = 0
        self.first_file: str | None = None

    def _path(self) -> str:
        return os.path.join(self.root, VIDEO_PATH.format(video_key=self.key,
                                                         chunk_index=self.file_number // self.chunks_size,
                                                         file_index=self.file_number % self.chunks_size))

    def _open(self) -> None:
        os.environ.setdefault("SVT_LOG", "1")      # SVT-AV1 prints its whole configuration at info level
        path = self._path()
        os.makedirs(os.path.dirname(path), exist_ok=True)
        self._container = self.av.open(path, "w")
        s = self._container.add_stream(self.options.codec, rate=self.fps, options=self.options.av_options())
        s.width, s.height, s.pix_fmt = self.width, self.height, "yuv420p"
        self._stream = s
        self.frames_in_file = 0
        self._bytes = 0                              # muxed so far (the encoder may hold packets back)
        self.first_file = self.first_file or path

    def _mux(self, packets) -> None:
        for pkt in packets:
            self._bytes += pkt.size
            self._container.mux(pkt)

    def _close_file(self) -> None:
        if self._container is None:
            return
        self._mux(self._stream.encode())        # flush the encoder
        self._container.close()
        self._container = self._stream = None
        self.file_number += 1

    def add_episode(self, frames: np.ndarray) -> dict:
        """Append frames [T, H, W, 3] uint8; returns the episode's videos/<key>/* columns."""
        frames = np.asarray(frames)
        if frames.dtype != np.uint8 or frames.shape[1:] != (self.height, self.width, 3):
            raise ValueError(f"{self.key}: frames must be [T, {self.height}, {self.width}, 3] uint8, "
                             f"got {list(frames.shape)} {frames.dtype}")
        if self._container is not None and self._bytes >= self.max_file_mb * 1024 ** 2:
            self._close_file()
        if self._container is None:
            self._open()
        chunk, file = self.file_number // self.chunks_size, self.file_number % self.chunks_size
        start = self.frames_in_file
        tb = Fraction(1, self.fps)
        for img in frames:
            f = self.av.VideoFrame.from_ndarray(img, format="rgb24")
            f.pts, f.time_base = self.frames_in_file, tb
            self._mux(self._stream.encode(f))
            self.frames_in_file += 1
        return {f"videos/{self.key}/chunk_index": chunk, f"videos/{self.key}/file_index": file,
                f"videos/{self.key}/from_timestamp": start / self.fps,
                f"videos/{self.key}/to_timestamp": self.frames_in_file / self.fps}

    def close(self) -> None:
        self._close_file()

    def info(self) -> dict:
        """The feature's `info` block of info.json, read back from the first file written."""
        if self.first_file is None:
            return {}
        with self.av.open(self.first_file) as c:
            s = c.streams.video[0]
            return {"video.height": s.height, "video.width": s.width, "video.codec": s.codec.canonical_name,
                    "video.pix_fmt": s.pix_fmt,
                    "video.is_depth_map": False, "video.fps": self.fps, "video.channels": 3, "has_audio": False}
