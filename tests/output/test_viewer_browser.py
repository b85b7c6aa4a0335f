"""view.html in a real browser: headless Chromium (Debian's) driven by Playwright.

The page of a real `cbfgen simulate` run is opened from disk with the network off; it is played,
paused and scrubbed; the cars it drew at three times are compared with trajectory.csv to the
pixel (their boxes as recorded, and the canvas's own pixels there); no console error; a
screenshot is kept (in the test's tmp folder, and in $CBFGEN_TEST_ARTIFACTS when set). A second
test measures the frames drawn per second playing a ring of 300 cars over 60 s.
"""
from __future__ import annotations

import os
import shutil
import warnings

import numpy as np
import pytest

from cbfgen.cli import main

from support.paths import REPO

CHROMIUM = os.environ.get("CBFGEN_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"


def _browser_missing() -> str | None:
    """Why the browser tests cannot run here, or None."""
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "Playwright for Python is not installed (pip install -e '.[test]')"
    if not os.path.exists(CHROMIUM):
        return f"no Chromium at {CHROMIUM} (apt-get install chromium, as scripts/setup.sh does)"
    return None


MISSING = _browser_missing()
if MISSING:  # said in the test summary (its warnings), not only with -rs
    warnings.warn(f"view.html browser tests SKIPPED: {MISSING}", stacklevel=1)
pytestmark = pytest.mark.skipif(MISSING is not None, reason=f"no browser: {MISSING}")

ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]
KIND_RGB = {"robot": (0xD6, 0x27, 0x28), "human": (0x1F, 0x77, 0xB4), "background": (0x2C, 0xA0, 0x2C)}


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    from playwright.sync_api import sync_playwright

    profile = tmp_path_factory.mktemp("chromium-profile")
    with sync_playwright() as pw:
        context = pw.chromium.launch_persistent_context(str(profile), executable_path=CHROMIUM, args=ARGS,
                                                        headless=True, viewport={"width": 1000, "height": 1000},
                                                        offline=True)
        yield context
        context.close()


def _wait(page, expression, timeout_s=10.0):
    """Poll ``expression`` until true (page.wait_for_function evals a string, which the page's
    Content-Security-Policy forbids, rightly)."""
    for _ in range(int(timeout_s / 0.05)):
        if page.evaluate(expression):
            return
        page.wait_for_timeout(50)
    raise AssertionError(f"never true: {expression}")


def _open(browser, html, errors, requests):
    page = browser.new_page()
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))

    def refuse(route):  # the network is blocked: anything but the file itself is refused and counted
        if route.request.url.startswith(("file:", "data:")):
            return route.continue_()
        requests.append(route.request.url)
        return route.abort()

    page.route("**/*", refuse)
    page.goto(html.as_uri())
    _wait(page, "window.cbfgenView !== undefined")
    return page


def _expected_boxes(csv, names, kinds, k, layout, ell=5.0):
    """Where the road's boxes belong at sample k, from trajectory.csv and the documented camera."""
    p = np.array([csv[f"p_{n}"][k] for n in names])
    lane = np.array([csv[f"lane_{n}"][k] for n in names])
    left = 0.5 * (p.max() + p.min() - ell) - layout["window_m"] / 2
    h = layout["car_width_m"] / layout["lane_width_m"] * layout["lane_px"]
    return [{"name": n, "kind": kind, "x": layout["margin"] + (p[j] - ell - left) * layout["px_per_m"],
             "y": layout["top"] + (lane[j] - 0.5) * layout["lane_px"] - h / 2,
             "w": ell * layout["px_per_m"], "h": h} for j, (n, kind) in enumerate(zip(names, kinds))]


def test_view_of_a_real_run_plays_scrubs_and_draws_the_cars_where_the_csv_says(browser, tmp_path):
    out = tmp_path / "m1"
    assert main(["simulate", str(REPO / "objectives" / "m1.py"), "--horizon", "12", "--out", str(out),
                 "--no-plots"]) == 0
    assert main(["view", str(out)]) == 0
    csv = np.genfromtxt(out / "trajectory.csv", delimiter=",", names=True)
    errors, requests = [], []
    page = _open(browser, out / "view.html", errors, requests)
    names = ["R1", "H1", "R2", "H2"]
    layout = page.evaluate("cbfgenView.layout()")
    spread = max(np.ptp([csv[f"p_{n}"][k] for n in names]) for k in range(len(csv)))
    assert layout["window_m"] == pytest.approx(spread + 5.0 + 30.0, abs=1e-3)  # every car always in view

    page.click("#play")  # play, then pause: time moved on, and stays
    _wait(page, "cbfgenView.state().k > 20")
    page.click("#play")
    paused = page.evaluate("cbfgenView.state()")
    page.wait_for_timeout(150)
    assert not paused["playing"] and page.evaluate("cbfgenView.state().k") == paused["k"]

    for k in (0, 427, 1100):  # the start, H2's lane change (4.27 s), and later
        page.eval_on_selector("#slider", "(el, k) => { el.value = k; el.dispatchEvent(new Event('input')); }", k)
        assert page.evaluate("cbfgenView.state().k") == k
        assert page.inner_text("#clock") == f"t = {csv['t'][k]:.2f} s"
        drawn = page.evaluate("cbfgenView.drawn")
        expected = _expected_boxes(csv, names, ["robot", "human", "robot", "human"], k, layout)
        for got, want in zip(drawn, expected):
            assert got["name"] == want["name"]
            for key in ("x", "y", "w", "h"):
                assert abs(got[key] - want[key]) < 0.5, (k, got, want)  # to the pixel
            # and the canvas itself is the car's colour there
            cx, cy = int(want["x"] + want["w"] / 2), int(want["y"] + want["h"] / 2)
            rgb = page.evaluate(f"Array.from(document.getElementById('road').getContext('2d')"
                                f".getImageData({cx}, {cy}, 1, 1).data.slice(0, 3))")
            assert np.abs(np.array(rgb) - KIND_RGB[want["kind"]]).max() <= 2, (k, want["name"], rgb)
    shot = tmp_path / "view-m1.png"
    page.screenshot(path=str(shot), full_page=True)
    assert shot.stat().st_size > 10_000
    if os.environ.get("CBFGEN_TEST_ARTIFACTS"):
        os.makedirs(os.environ["CBFGEN_TEST_ARTIFACTS"], exist_ok=True)
        shutil.copy(shot, os.environ["CBFGEN_TEST_ARTIFACTS"])
    assert errors == [] and requests == []
    page.close()


def _wave_ring(folder, cars=300, lanes=3, horizon=60.0, every=0.1, ring=4000.0):
    """A trajectory.npz of cbfgen traffic's format and size (300 cars, 60 s every 0.1 s) with a
    stop-and-go wave travelling backwards: what the page plays, without a minute of simulation."""
    rng = np.random.default_rng(0)
    t = np.arange(0.0, horizon + 1e-9, every)
    lane = np.tile(np.arange(cars) % lanes + 1, (len(t), 1)).astype(np.int8)
    base = (np.arange(cars) // lanes) * ring / (cars // lanes)
    v = 20.0 - 12.0 * np.exp(-((np.mod(base[None, :] - 20.0 * t[:, None] + 5.0 * t[:, None], ring) - 2000.0)
                               / 150.0) ** 2)
    p = np.mod(base[None, :] + np.cumsum(v, axis=0) * every, ring)
    kind = (rng.random(cars) < 0.7).astype(np.int8)
    folder.mkdir(parents=True)
    np.savez_compressed(folder / "trajectory.npz", t=t, p=p.astype(np.float32), v=v.astype(np.float32), lane=lane,
                        controlled=np.zeros_like(lane, dtype=bool), kind=kind, ring_m=ring, lanes=lanes, dt=0.01)
    (folder / "summary.json").write_text('{"cars": 300, "lanes": 3}\n')


def test_a_300_car_ring_plays_smoothly(browser, tmp_path):
    folder = tmp_path / "ring"
    _wave_ring(folder)
    assert main(["view", str(folder)]) == 0
    errors, requests = [], []
    page = _open(browser, folder / "view.html", errors, requests)
    assert page.evaluate("cbfgenView.state().samples") == 601
    _wait(page, "document.querySelectorAll('#space-time canvas').length === 3")
    page.evaluate("cbfgenView.resetStats(); cbfgenView.play()")
    page.wait_for_timeout(2000)
    frames, seconds = page.evaluate("[cbfgenView.stats.frames, (performance.now() - cbfgenView.stats.since) / 1000]")
    fps = frames / seconds
    print(f"\n300-car ring in Chromium: {frames} frames in {seconds:.2f} s = {fps:.0f} frames per second")
    assert fps >= 20, fps  # aim 30 and more (measured 50–60 here); 20 is what a loaded 2-core machine still gives
    page.screenshot(path=str(tmp_path / "view-ring.png"), full_page=True)
    assert errors == [] and requests == []
    page.close()
