"""render_mode="human" for real: a window on a virtual X server (Xvfb).

A fresh ``Xvfb`` (a free display number, chosen by Xvfb itself with ``-displayfd``) runs for the
module; a child Python with ``DISPLAY`` set to it makes cbfgen/Influence-v0 with
``render_mode="human"`` and an ``rgb_array`` twin of the same episode, resets and steps both and
then waits. From outside, ``xwininfo -root -tree`` must list one top-level window titled with the
scenario's name, and its pixels (read from the X server by ``PIL.ImageGrab``) must be the frame the
twin draws for the same step; ``close()`` must take the window off the display while the child
still runs. Then ``check_env`` runs with ``render_mode="human"`` in the child, on the same display.
The window as seen is kept (``window-m1.png`` in the test's tmp folder, and in
$CBFGEN_TEST_ARTIFACTS when set).

The screen is 1440x960 at exactly 96 dpi (1440 px = 381 mm): matplotlib's Tk backend scales the
window by the screen's dpi / 96, so on this screen a frame is shown pixel for pixel.

Without Xvfb, xwininfo (x11-utils), tkinter, or a Pillow that can read an X display, these tests
skip with the reason (scripts/setup.sh installs xvfb and x11-utils as root where apt-get is
available), and the test summary says so in its warnings.
"""
from __future__ import annotations

import json
import os
import queue
import re
import select
import shutil
import subprocess
import sys
import threading
import time
import warnings

import numpy as np
import pytest

from support.paths import REPO

M1 = str(REPO / "objectives" / "m1.py")
TITLE = "m1"  # the window's title: the scenario's name
STEPS = 5


def _missing() -> str | None:
    """Why the window tests cannot run here, or None."""
    if shutil.which("Xvfb") is None:
        return "no Xvfb (Debian's xvfb: apt-get install xvfb, as scripts/setup.sh does as root)"
    if shutil.which("xwininfo") is None:
        return "no xwininfo (Debian's x11-utils: apt-get install x11-utils, as scripts/setup.sh does as root)"
    try:
        import tkinter  # noqa: F401 - matplotlib's TkAgg, the window's first backend
    except ImportError as e:
        return f"no tkinter ({e}): matplotlib's TkAgg window cannot open"
    try:
        import gymnasium  # noqa: F401
    except ImportError:
        return "gymnasium is not installed (pip install -e '.[gym]')"
    from PIL import features

    if not features.check("xcb"):
        return "Pillow without XCB support: the window's pixels cannot be read (PIL.ImageGrab.grab(xdisplay=...))"
    return None


MISSING = _missing()
if MISSING:  # said in the test summary (its warnings), not only with -rs
    warnings.warn(f"render_mode='human' window tests SKIPPED: {MISSING}", stacklevel=1)
pytestmark = pytest.mark.skipif(MISSING is not None, reason=f"render_mode='human' window: {MISSING}")

# The child: the env with render_mode="human" and its rgb_array twin, driven by lines on stdin.
CHILD = r"""
import json, sys, warnings
import numpy as np
import gymnasium
import cbfgen.gym  # registers the environment
from gymnasium.utils.env_checker import check_env

objective, frames, steps = sys.argv[1], sys.argv[2], int(sys.argv[3])
make = lambda mode: gymnasium.make("cbfgen/Influence-v0", objective=objective, horizon_s=0.3, render_mode=mode)
def say(**kw):
    print(json.dumps(kw), flush=True)

with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    human, twin = make("human"), make("rgb_array")
    human.reset(seed=0)
    twin.reset(seed=0)
    first = twin.render()
    returned = []
    for k in range(steps):
        action = np.array([-1.0, 0.5])
        human.step(action)
        twin.step(action)
        returned.append(human.render())
    np.savez(frames, first=first, last=twin.render())
say(shown=True, returned=[repr(r) for r in returned], warnings=[str(w.message) for w in caught])
sys.stdin.readline()
human.close()
say(closed=True)
sys.stdin.readline()
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    env = make("human").unwrapped
    check_env(env, skip_render_check=False)
say(check_env=True, warnings=[str(w.message) for w in caught])
sys.stdin.readline()
env.close()
say(closed=True)
sys.stdin.readline()
"""


@pytest.fixture(scope="module")
def display(tmp_path_factory):
    """A fresh Xvfb on a free display (Xvfb picks it: -displayfd), killed after the module."""
    log = tmp_path_factory.mktemp("xvfb") / "xvfb.stderr"
    read_fd, write_fd = os.pipe()
    with open(log, "w") as stderr:
        xvfb = subprocess.Popen(["Xvfb", "-displayfd", str(write_fd), "-screen", "0", "1440x960x24", "-dpi", "96",
                                 "-nolisten", "tcp"], pass_fds=(write_fd,), stdout=subprocess.DEVNULL, stderr=stderr)
    os.close(write_fd)
    try:
        number = b""
        deadline = time.monotonic() + 10.0
        while not number.endswith(b"\n") and time.monotonic() < deadline:
            if select.select([read_fd], [], [], 0.1)[0]:
                chunk = os.read(read_fd, 16)
                if not chunk:
                    break
                number += chunk
        if not number.strip().isdigit():
            xvfb.kill()
            xvfb.wait(5)
            pytest.skip(f"Xvfb did not start: {log.read_text(errors='replace')[-300:]}")
        yield f":{int(number)}"
    finally:
        os.close(read_fd)
        if xvfb.poll() is None:
            xvfb.terminate()
            try:
                xvfb.wait(5)
            except subprocess.TimeoutExpired:
                xvfb.kill()
                xvfb.wait(5)


class Child:
    """The child Python on ``display``: its stdout lines (JSON) read with a timeout."""

    def __init__(self, display: str, script, *args: str):
        env = {k: v for k, v in os.environ.items() if k != "WAYLAND_DISPLAY"}
        env["DISPLAY"] = display
        self.log = script.with_suffix(".stderr")
        with open(self.log, "w") as stderr:
            self.process = subprocess.Popen([sys.executable, str(script), *args], stdin=subprocess.PIPE,
                                            stdout=subprocess.PIPE, stderr=stderr, text=True, env=env)
        self.lines: queue.Queue = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.process.stdout:
            self.lines.put(line)
        self.lines.put(None)

    def expect(self, timeout_s: float = 60.0) -> dict:
        try:
            line = self.lines.get(timeout=timeout_s)
        except queue.Empty:
            line = None
        if line is None:
            self.process.kill()
            self.process.wait(10)
            raise AssertionError(f"the child said nothing; its stderr:\n{self.log.read_text()[-3000:]}")
        return json.loads(line)

    def go_on(self):
        self.process.stdin.write("\n")
        self.process.stdin.flush()

    def stop(self):
        if self.process.poll() is None:
            self.process.kill()
        self.process.wait(10)


def top_level_windows(display: str, title: str) -> list[str]:
    """The ids of the top-level windows named ``title`` on ``display``: the root's children in
    ``xwininfo -root -tree``, the lines indented by five spaces."""
    tree = subprocess.run(["xwininfo", "-root", "-tree", "-display", display], capture_output=True, text=True,
                          check=True, timeout=10).stdout
    return re.findall(rf"^ {{5}}(0x[0-9a-f]+) \"{re.escape(title)}\":", tree, flags=re.M)


def window_pixels(display: str, window: str) -> np.ndarray:
    """The pixels of ``window`` as the X server has them, (H, W, 3) uint8."""
    from PIL import ImageGrab

    info = subprocess.run(["xwininfo", "-id", window, "-display", display], capture_output=True, text=True,
                          check=True, timeout=10).stdout
    field = {name: int(re.search(rf"{name}:\s+(-?\d+)", info).group(1))
             for name in ("Absolute upper-left X", "Absolute upper-left Y", "Width", "Height")}
    assert "Map State: IsViewable" in info, info
    x, y = field["Absolute upper-left X"], field["Absolute upper-left Y"]
    grab = ImageGrab.grab(bbox=(x, y, x + field["Width"], y + field["Height"]), xdisplay=display)
    return np.asarray(grab.convert("RGB"))


def _keep(pixels: np.ndarray, path) -> None:
    """The window as seen, kept as an artefact (and in $CBFGEN_TEST_ARTIFACTS when set)."""
    from PIL import Image

    Image.fromarray(pixels).save(path)
    if os.environ.get("CBFGEN_TEST_ARTIFACTS"):
        os.makedirs(os.environ["CBFGEN_TEST_ARTIFACTS"], exist_ok=True)
        shutil.copy(path, os.environ["CBFGEN_TEST_ARTIFACTS"])


def _mismatch(shown: np.ndarray, frame: np.ndarray) -> float:
    """The fraction of ``frame``'s pixels that ``shown`` (cropped to it) has off by more than 8 levels."""
    return float((np.abs(shown.astype(int) - frame).max(axis=2) > 8).mean())


def test_human_opens_a_window_showing_the_frames_and_close_removes_it(display, tmp_path):
    script = tmp_path / "child.py"
    script.write_text(CHILD)
    frames = tmp_path / "frames.npz"
    child = Child(display, script, M1, str(frames), str(STEPS))
    try:
        said = child.expect()
        assert said["returned"] == ["None"] * STEPS  # render() of "human" returns None
        assert not [w for w in said["warnings"] if "no display" in w], said["warnings"]

        (window,) = top_level_windows(display, TITLE)  # exactly one window, with the scenario's name
        drawn = np.load(frames)
        first, last = drawn["first"], drawn["last"]
        shown = window_pixels(display, window)
        _keep(shown, tmp_path / "window-m1.png")
        height, width = last.shape[:2]
        # the canvas is at the window's top left (a toolbar, if any, goes below it)
        assert shown.shape[0] >= height and shown.shape[1] == width, (shown.shape, last.shape)
        canvas = shown[:height, :width]
        # the window shows the frame of the last step, not the reset's (which differs from it)
        off, stale = _mismatch(canvas, last), _mismatch(first, last)
        assert off < 0.002, f"{off:.2%} of the window's pixels differ from the rgb_array frame of the same step"
        assert stale > 0.005, stale
        assert np.abs(canvas.reshape(-1, 3).mean(0) - last.reshape(-1, 3).mean(0)).max() < 1.0
        red = (canvas[..., 0] > 180) & (canvas[..., 1] < 90) & (canvas[..., 2] < 90)
        assert red.sum() > 50  # the robots' boxes are on the screen

        child.go_on()
        assert child.expect() == {"closed": True}
        assert top_level_windows(display, TITLE) == []  # close() took it off, the child still running
        assert child.process.poll() is None

        child.go_on()  # check_env with render_mode="human", its window on the same display
        said = child.expect()
        assert said["check_env"] is True
        assert not [w for w in said["warnings"] if "no display" in w], said["warnings"]
        assert len(top_level_windows(display, TITLE)) == 1
        child.go_on()
        assert child.expect() == {"closed": True}
        assert top_level_windows(display, TITLE) == []
        child.go_on()
        assert child.process.wait(30) == 0
    finally:
        child.stop()
