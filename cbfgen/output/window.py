"""A window that shows frames (``render_mode="human"`` of :mod:`cbfgen.gym`), on a matplotlib
interactive backend of its own.

cbfgen's figures are drawn on Agg canvases and pyplot is kept on Agg (:mod:`cbfgen.output.plots`),
so the window does not switch pyplot's backend: it makes one figure and gives it the canvas and
manager of the first interactive backend that can open here. Without a display (a headless run,
CI) there is no such backend: the window warns once and shows nothing, and nothing fails.
"""
from __future__ import annotations

import importlib
import os
import sys
import warnings

import numpy as np

__all__ = ["FrameWindow", "display_available"]

#: matplotlib's interactive backends, tried in this order.
_BACKENDS = ("tkagg", "qtagg", "gtk4agg", "gtk3agg", "wxagg", "macosx")


def display_available() -> bool:
    """Whether a window can open: a display on X11/Wayland, or macOS and Windows."""
    return sys.platform in ("darwin", "win32") or bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


class FrameWindow:
    """A window showing one RGB frame at a time.

    Parameters
    ----------
    title : str
        The window's title.
    """

    def __init__(self, title: str = "cbfgen"):
        self.title, self.manager, self.image, self._warned = title, None, None, False

    def _open(self, frame: np.ndarray) -> bool:
        from matplotlib.figure import Figure

        if not display_available():
            return False
        height, width = frame.shape[:2]
        for name in _BACKENDS:
            try:
                module = importlib.import_module(f"matplotlib.backends.backend_{name}")
                fig = Figure(figsize=(width / 100, height / 100), dpi=100)
                manager = module.FigureCanvas.new_manager(fig, 1)
            except Exception:  # noqa: BLE001 - a backend whose toolkit is missing or cannot connect
                continue
            ax = fig.add_axes((0, 0, 1, 1))
            ax.axis("off")
            self.image = ax.imshow(frame)
            manager.set_window_title(self.title)
            manager.show()
            self.manager = manager
            return True
        return False

    def show(self, frame: np.ndarray) -> bool:
        """Show ``frame``; False (with one warning) when no window can open here."""
        if self.manager is None and not self._open(frame):
            if not self._warned:
                warnings.warn("render_mode='human': no display or interactive matplotlib backend here, so no "
                              "window opens (use render_mode='rgb_array' for frames)", stacklevel=3)
                self._warned = True
            return False
        if self.image.get_array().shape == frame.shape:
            self.image.set_data(frame)
        canvas = self.manager.canvas
        canvas.draw_idle()
        canvas.flush_events()
        return True

    def close(self) -> None:
        """Close the window, if one opened."""
        if self.manager is not None:
            try:
                self.manager.destroy()
            except Exception:  # noqa: BLE001 - the user may have closed it already
                pass
            self.manager = None
