"""``animation.gif`` and ``animation.mp4`` of a run: the frames of :mod:`cbfgen.output.frames`
written as a GIF by Pillow and as an MP4 by imageio through the ffmpeg that ``imageio-ffmpeg``
ships.

What to write is checked before a run starts (:func:`check_formats`): asking for a format with
no writer installed is one line and nothing written, not a failure after the run.
"""
from __future__ import annotations

import io
import os
import tempfile
from dataclasses import dataclass
from typing import Callable

import numpy as np

from cbfgen.output.frames import ring_picture, road_picture, scenario_frame
from cbfgen.output.rundata import ScenarioRun, TrafficRun

__all__ = ["AnimationError", "AnimationOptions", "FORMATS", "available_formats", "check_formats", "animate",
           "frame_samples"]

#: The formats ``--animation-format`` names, and what writes each.
FORMATS = ("gif", "mp4")
#: Colours of a GIF's one palette: enough for the kinds, the speed map and anti-aliased text;
#: fewer colours compress better (a 30 s scenario stays well under 5 MB).
PALETTE_COLORS = 96


class AnimationError(ValueError):
    """An animation that cannot be written (no writer for the format, bad options): one line."""


@dataclass(frozen=True)
class AnimationOptions:
    """How a run is animated.

    Attributes
    ----------
    formats : tuple of str
        Which files: ``"gif"`` and/or ``"mp4"``.
    fps : float
        Frames per second of the file (default 10).
    width : int
        Width of a frame in pixels (default 720; the height follows from the picture).
    speed : float
        Simulated seconds per second of animation (default 1: real time).
    """

    formats: tuple = ("gif",)
    fps: float = 10.0
    width: int = 720
    speed: float = 1.0

    def check(self) -> None:
        """Raise :class:`AnimationError` for options that make no animation."""
        if not (np.isfinite(self.fps) and 1 <= self.fps <= 60):
            raise AnimationError(f"--animation-fps must be between 1 and 60, got {self.fps:g}")
        if not (160 <= self.width <= 3840):
            raise AnimationError(f"--animation-width must be between 160 and 3840 pixels, got {self.width}")
        if not (np.isfinite(self.speed) and self.speed > 0):
            raise AnimationError(f"--animation-speed must be positive, got {self.speed:g}")
        check_formats(self.formats)


def available_formats() -> tuple:
    """The formats a writer is installed for: GIF with Pillow (which matplotlib needs, so always),
    MP4 with imageio and imageio-ffmpeg's ffmpeg (``pip install 'cbfgen[video]'``)."""
    try:
        import PIL  # noqa: F401
    except ImportError:
        return ()
    try:
        import imageio.v3  # noqa: F401
        import imageio_ffmpeg

        imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError, OSError):
        return ("gif",)
    return ("gif", "mp4")


def check_formats(formats) -> None:
    """Raise :class:`AnimationError` unless every format of ``formats`` can be written here."""
    have = available_formats()
    for fmt in formats:
        if fmt not in FORMATS:
            raise AnimationError(f"unknown animation format {fmt!r} (choose from {', '.join(FORMATS)})")
        if fmt not in have:
            need = "pillow" if fmt == "gif" else "imageio imageio-ffmpeg"
            raise AnimationError(f"no writer for {fmt.upper()} animations is installed: pip install {need} "
                                 "(or pip install 'cbfgen[video]')")


def frame_samples(t: np.ndarray, fps: float, speed: float) -> np.ndarray:
    """The samples shown, one per frame: the sample at or just before each frame's time."""
    frame_times = np.arange(0.0, float(t[-1] - t[0]) + 1e-9, speed / fps) + t[0]
    return np.clip(np.searchsorted(t, frame_times + 1e-9, side="right") - 1, 0, len(t) - 1)


def _palette(frames: list) -> tuple[bytes, np.ndarray]:
    """One palette for every frame of a GIF, and a lookup from 15-bit colour to its index.

    The pictures have few colours (kinds, lanes, text anti-aliasing); the palette is Pillow's
    median cut of a few frames side by side, and each frame is then mapped through a table, not
    quantized anew (which costs more than drawing it)."""
    from PIL import Image

    sample = np.concatenate(frames[:: max(1, len(frames) // 8)][:8], axis=1)
    quantized = Image.fromarray(sample).quantize(colors=PALETTE_COLORS, method=Image.Quantize.MEDIANCUT,
                                                 dither=Image.Dither.NONE)
    palette = np.array(quantized.getpalette()[: 3 * 256], dtype=np.int32).reshape(-1, 3)
    levels = (np.arange(32) * 8 + 4).astype(np.int32)
    grid = np.stack(np.meshgrid(levels, levels, levels, indexing="ij"), axis=-1).reshape(-1, 3)
    lut = np.empty(len(grid), dtype=np.uint8)
    for start in range(0, len(grid), 4096):  # nearest palette colour of every 15-bit colour
        block = grid[start:start + 4096]
        lut[start:start + 4096] = ((block[:, None, :] - palette[None, :, :]) ** 2).sum(-1).argmin(1)
    return palette.astype(np.uint8).tobytes(), lut


def _indexed(frame: np.ndarray, lut: np.ndarray) -> np.ndarray:
    f = frame.astype(np.int32) >> 3
    return lut[(f[..., 0] << 10) | (f[..., 1] << 5) | f[..., 2]]


def _gif(frames: list, fps: float) -> bytes:
    # Pillow's GIF writer, given frames already indexed to one palette. (imageio's Pillow plugin
    # would quantize every RGB frame anew, or remap the palette of each in Python: either costs
    # more than drawing the frames; this costs about 1 ms a frame.)
    from PIL import Image

    palette, lut = _palette(frames)
    height, width = frames[0].shape[:2]
    images = []
    for frame in frames:
        image = Image.frombytes("P", (width, height), _indexed(frame, lut).tobytes())
        image.putpalette(palette)
        images.append(image)
    buffer = io.BytesIO()  # each frame stored as the rectangle that changed (Pillow's default)
    images[0].save(buffer, format="GIF", save_all=True, append_images=images[1:], duration=round(1000 / fps),
                   loop=0, optimize=False)
    return buffer.getvalue()


def _mp4(frames: list, fps: float) -> bytes:
    import imageio.v3 as iio

    fd, path = tempfile.mkstemp(suffix=".mp4")  # ffmpeg writes a file
    os.close(fd)
    try:
        # yuv420p plays everywhere; quality 6 of 10 keeps a 30 s scenario near 1 MB
        iio.imwrite(path, np.stack(frames), plugin="FFMPEG", fps=fps, codec="libx264", quality=6,
                    pixelformat="yuv420p", macro_block_size=2, ffmpeg_log_level="error")
        with open(path, "rb") as f:
            return f.read()
    finally:
        os.unlink(path)


def animate(run: ScenarioRun | TrafficRun, options: AnimationOptions = AnimationOptions(),
            progress: Callable[[int], None] | None = None) -> dict[str, bytes]:
    """The animation files of a run: ``{"animation.gif": …, "animation.mp4": …}``.

    Parameters
    ----------
    run : ScenarioRun or TrafficRun
    options : AnimationOptions
    progress : callable, optional
        Called with the number of frames drawn since the last call (a progress bar's update).

    Raises
    ------
    AnimationError
        For options that make no animation or a format with no writer installed.
    """
    options.check()
    samples = frame_samples(run.t, options.fps, options.speed)
    if isinstance(run, TrafficRun):
        picture = ring_picture(run, options.width)
        draw = picture.draw
    else:
        picture = road_picture(run, options.width)
        draw = lambda k: scenario_frame(picture, run, k)  # noqa: E731
    frames = []
    for i, k in enumerate(samples):
        frames.append(draw(int(k)))
        if progress is not None and (i % 10 == 9 or i == len(samples) - 1):
            progress(10 if i % 10 == 9 else len(samples) % 10)
    files = {}
    if "gif" in options.formats:
        files["animation.gif"] = _gif(frames, options.fps)
    if "mp4" in options.formats:
        files["animation.mp4"] = _mp4(frames, options.fps)
    return files
