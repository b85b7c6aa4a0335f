"""What watching a run costs (issue 22): ``--animate`` of a 30 s scenario and of a 300-car ring,
``cbfgen view``'s page, and a Gymnasium ``rgb_array`` frame.

Runs ``cbfgen simulate objectives/m1.py`` (30 s) and ``cbfgen traffic objectives/harmonize.py
--cars 300 --horizon 60`` once into a temporary folder (not timed), then times, in this process,
the animation (GIF and MP4 separately, wall and CPU time), the page and its size, and 100
rendered gym steps. The machine is shared: CPU time is the steadier figure.

Usage: ``python bench/bench_watch.py [--skip-traffic]``.
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def _timed(fn):
    wall, cpu = time.perf_counter(), time.process_time()
    value = fn()
    return value, time.perf_counter() - wall, time.process_time() - cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--skip-traffic", action="store_true")
    args = parser.parse_args()
    from cbfgen.cli import main as cli
    from cbfgen.output.animation import AnimationOptions, animate
    from cbfgen.output.rundata import load_runs
    from cbfgen.output.viewer import view_page

    with tempfile.TemporaryDirectory() as tmp:
        runs = [("m1, 30 s", Path(tmp) / "m1", ["simulate", str(REPO / "objectives/m1.py")], 1.0)]
        if not args.skip_traffic:
            runs.append(("ring, 300 cars, 60 s", Path(tmp) / "ring",
                         ["traffic", str(REPO / "objectives/harmonize.py"), "--cars", "300", "--horizon", "60"], 2.0))
        print("| run | what | wall (s) | CPU (s) | size (MB) |\n|---|---|---|---|---|")
        for label, out, command, speed in runs:
            assert cli([*command, "--no-plots", "--out", str(out)]) == 0
            (run,) = load_runs(out)
            for fmt in ("gif", "mp4"):
                files, wall, cpu = _timed(lambda: animate(run, AnimationOptions(formats=(fmt,), speed=speed)))
                size = len(files[f"animation.{fmt}"]) / 1e6
                print(f"| {label} | animation.{fmt} (10 fps, 720 px, {speed:g}x) | {wall:.1f} | {cpu:.1f} | "
                      f"{size:.2f} |")
            html, wall, cpu = _timed(lambda: view_page(load_runs(out), out.name))
            print(f"| {label} | view.html (load + page) | {wall:.2f} | {cpu:.2f} | {len(html.encode()) / 1e6:.2f} |")
    import gymnasium

    import cbfgen.gym  # noqa: F401

    env = gymnasium.make("cbfgen/Influence-v0", objective=str(REPO / "objectives/m1.py"), render_mode="rgb_array")
    env.reset(seed=0)
    env.render()

    def steps(render: bool):
        for _ in range(100):
            env.step(np.zeros(2))
            if render:
                env.render()

    _, wall, cpu = _timed(lambda: steps(True))
    _, wall0, cpu0 = _timed(lambda: steps(False))
    print(f"| gym M1 | 100 steps with render() (640 px) | {wall:.2f} | {cpu:.2f} | |")
    print(f"| gym M1 | 100 steps, rgb_array env, no render() call | {wall0:.2f} | {cpu0:.2f} | |")


if __name__ == "__main__":
    main()
