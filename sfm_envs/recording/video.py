"""Writing the frames of a replay: an animated GIF or PNG frames (Pillow), or a video (ffmpeg).

MP4 (and ``.avi .mov .mkv .webm``) goes through imageio with imageio-ffmpeg, whose wheel ships
an ffmpeg binary, so it works without a system ffmpeg.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np


class VideoWriter:
    """Frames to ``.gif`` (Pillow), a directory of PNGs, or ``.mp4`` (imageio-ffmpeg's ffmpeg).

    Every ``stride``-th frame is kept (``wants()`` tells the caller whether to render the next
    one); PNGs are written as they come, GIF frames are kept palette-quantised in memory (about
    77 kB each at 320 x 240), so long GIFs are thinned to at most ``MAX_GIF_FRAMES``.
    """

    MAX_GIF_FRAMES = 1000

    def __init__(self, path: str | os.PathLike, fps: float, stride: int = 1) -> None:
        self.path = Path(path)
        self.fps = float(fps)
        if int(stride) < 1:
            raise ValueError(f"video stride={stride!r} must be >= 1.")
        self.stride = int(stride)
        suffix = self.path.suffix.lower()
        self._ffmpeg: Any = None
        if suffix in (".mp4", ".avi", ".mov", ".mkv", ".webm"):
            try:
                import imageio.v2 as imageio
                import imageio_ffmpeg  # noqa: F401
            except ImportError as exc:
                raise ValueError(
                    f"--video {self.path}: the video encoder is missing (imageio with "
                    "imageio-ffmpeg, dependencies of sfm-toolkit: reinstall it, or pip install "
                    "imageio imageio-ffmpeg), or write an animated GIF (--video out.gif) or PNG "
                    "frames (--video frames_dir/) with Pillow."
                ) from exc
            self.kind = "ffmpeg"
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._ffmpeg = imageio.get_writer(self.path, fps=self.fps / self.stride)
        elif suffix == ".gif":
            self.kind = "gif"
        elif suffix == "" or self.path.is_dir():
            self.kind = "png"
            self.path.mkdir(parents=True, exist_ok=True)
        else:
            raise ValueError(f"--video {self.path}: use .gif, .mp4 or a directory for PNGs.")
        self._gif: list[Any] = []
        self._seen = 0
        self.frames = 0

    def wants(self) -> bool:
        """Whether the next frame offered will be kept."""
        return self._seen % self.stride == 0

    def add(self, frame: np.ndarray | None) -> None:
        """Offer a ``uint8 (H, W, 3)`` frame (``None`` is ignored)."""
        keep = self.wants()
        self._seen += 1
        if frame is None or not keep:
            return
        from PIL import Image

        img = np.asarray(frame, dtype=np.uint8)
        if self.kind == "png":
            Image.fromarray(img).save(self.path / f"frame_{self.frames:05d}.png")
        elif self.kind == "gif":
            self._gif.append(Image.fromarray(img).quantize(colors=256))
        else:
            self._ffmpeg.append_data(img)
        self.frames += 1

    def close(self) -> None:
        """Finish the file; an error if no frame was written."""
        if self._ffmpeg is not None:
            self._ffmpeg.close()
        if self.frames == 0:
            raise RuntimeError("no frames were rendered; nothing to write.")
        if self.kind == "gif":
            self.path.parent.mkdir(parents=True, exist_ok=True)
            ms = max(20, int(round(1000.0 * self.stride / self.fps)))
            self._gif[0].save(self.path, save_all=True, append_images=self._gif[1:],
                              duration=ms, loop=0)
            self._gif = []
