"""Writing a list of RGB frames as a GIF (Pillow) or an MP4 (H.264 through PyAV, the ``video`` extra).

The one video writer of gshoi: ``gshoi dataset show --video`` (:mod:`gshoi.data.contact_sheet`)
and the simulated teleop run's video (``sim/video.py``) both use it. Files are written
atomically (:func:`gshoi.io.atomic_path`): a reader never sees a partial video.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from gshoi.errors import GshoiError, require
from gshoi.io import atomic_path

log = logging.getLogger(__name__)

__all__ = ["VIDEO_SUFFIXES", "check_video_path", "gif_frame", "write_mp4", "write_video"]

VIDEO_SUFFIXES = (".gif", ".mp4")
GIF_COLOURS = 128  # palette entries per GIF frame


def _mp4_writer_available() -> bool:
    try:
        import av  # noqa: F401

        return True
    except ImportError:
        return False


def check_video_path(path: str | Path, flag: str = "--video") -> Path:
    """The video path, or a :class:`GshoiError` (naming ``flag``) before any work if it cannot be
    written: not .gif/.mp4, MP4 without PyAV, or a folder that does not exist."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in VIDEO_SUFFIXES:
        raise GshoiError(f"{flag} {p}: use a .gif or .mp4 file name")
    if suffix == ".mp4" and not _mp4_writer_available():
        raise GshoiError(
            f"{flag} {p}: writing MP4 needs PyAV, which is not installed: pip install 'gshoi[video]' "
            "(or write a .gif, with Pillow)"
        )
    if not p.parent.exists():
        raise GshoiError(f"{flag} {p}: folder {p.parent} does not exist")
    return p


def gif_frame(rgb: Any):
    """An [H, W, 3] uint8 frame (or a PIL image) as a palette image for a GIF (quantised once, so
    a long recording can keep its frames small)."""
    from PIL import Image

    img = rgb if isinstance(rgb, Image.Image) else Image.fromarray(np.asarray(rgb, dtype=np.uint8)[..., :3])
    return img if img.mode == "P" else img.convert("RGB").quantize(colors=GIF_COLOURS)


def write_mp4(path: str | Path, frames: Sequence[np.ndarray], times: Sequence[float], fps: float) -> None:
    """Write RGB ``frames`` [H, W, 3] uint8 as an H.264 MP4 (PyAV); frame ``k`` is shown from
    ``times[k]`` (seconds, rounded to the 1/fps grid; a dropped snapshot is a longer frame)."""
    from fractions import Fraction

    av = require("av", "video")
    rate = Fraction(fps).limit_denominator(1001)
    h, w = np.asarray(frames[0]).shape[:2]
    with av.open(str(path), mode="w", format="mp4") as out:
        stream = out.add_stream("libx264", rate=rate)
        stream.width, stream.height, stream.pix_fmt = w, h, "yuv420p"
        stream.codec_context.time_base = 1 / rate
        stream.options = {"crf": "23", "preset": "veryfast"}
        last = -1
        for img, t in zip(frames, times, strict=True):
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(img, dtype=np.uint8), format="rgb24")
            last = frame.pts = max(last + 1, round((t - times[0]) * rate))
            frame.time_base = 1 / rate
            out.mux(stream.encode(frame))
        out.mux(stream.encode(None))


def write_video(
    path: str | Path, frames: Sequence[Any], fps: float, *, times: Sequence[float] | None = None
) -> Path:
    """Write ``frames`` ([H, W, 3] uint8 arrays or PIL images, all one size) to ``path`` (.gif or .mp4).

    GIF: one frame per 1/fps (Pillow, a palette per frame, looping). MP4: frames stamped at
    ``times`` (seconds; default ``k / fps``). MP4 needs an even width and height (yuv420p).
    """
    path = check_video_path(path)
    if not frames:
        raise GshoiError(f"{path}: no frames to write")
    if not (fps > 0 and np.isfinite(fps)):
        raise GshoiError(f"{path}: video fps must be positive, got {fps}")
    times = [k / fps for k in range(len(frames))] if times is None else list(times)
    if len(times) != len(frames):
        raise GshoiError(f"{path}: {len(frames)} frames but {len(times)} frame times")
    with atomic_path(path) as tmp:
        if path.suffix.lower() == ".gif":
            gif = [gif_frame(f) for f in frames]
            gif[0].save(tmp, format="GIF", save_all=True, append_images=gif[1:], duration=round(1000.0 / fps),
                        loop=0)  # fmt: skip
        else:
            rgb = [np.asarray(f.convert("RGB") if hasattr(f, "convert") else f) for f in frames]
            h, w = rgb[0].shape[:2]
            if w % 2 or h % 2:
                raise GshoiError(f"{path}: MP4 (H.264, yuv420p) needs an even width and height, got {w}x{h}")
            write_mp4(tmp, rgb, times, fps)
    log.debug("wrote %d frames to %s", len(frames), path)
    return path
