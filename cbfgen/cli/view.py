"""``cbfgen view OUT_DIR`` and the ``--animate`` options of ``cbfgen simulate`` and ``cbfgen
traffic`` (docs/watching.md).

Both read a run's outputs (or the result in memory, the same data) through
:mod:`cbfgen.output.rundata`; bad input is one line and exit status 2, with nothing written.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from cbfgen.errors import ObjectiveError

__all__ = ["add_view_parser", "add_animation_arguments", "animation_options", "animation_files", "view_command"]


def add_view_parser(sub) -> None:
    """Add the ``view`` subcommand to the subparsers ``sub``."""
    p = sub.add_parser("view", help="write view.html: a run played back in the browser, in one file",
                       description="Write OUT_DIR/view.html: one self-contained page (no server, no network) that "
                                   "plays back the run(s) in OUT_DIR — the output folder of cbfgen simulate, cbfgen "
                                   "traffic or cbfgen reproduce scenarios (a chooser picks among several runs) — with "
                                   "play, pause, a time slider, ψ(t) and speeds, and the summary.")
    p.add_argument("folder", metavar="OUT_DIR", help="a run's output folder (trajectory.csv or trajectory.npz)")
    p.add_argument("--out", metavar="FILE", help="where to write the page (default OUT_DIR/view.html)")
    p.set_defaults(handler=view_command)


def add_animation_arguments(parser: argparse.ArgumentParser, speed: float = 1.0) -> None:
    """The options of ``--animate`` (simulate and traffic; ``speed`` the default
    ``--animation-speed``: traffic's 2 keeps a 60 s ring near 5 MB of GIF)."""
    group = parser.add_argument_group("animation")
    group.add_argument("--animate", action="store_true",
                       help="also write animation.gif (and animation.mp4 where imageio-ffmpeg is installed)")
    group.add_argument("--animation-format", choices=("auto", "gif", "mp4", "both"), default="auto",
                       help="auto (default): GIF, and MP4 when an encoder is installed; gif, mp4 or both: exactly "
                            "those (an error when no writer is installed)")
    group.add_argument("--animation-fps", type=float, default=10.0, metavar="FPS",
                       help="frames per second (default 10)")
    group.add_argument("--animation-width", type=int, default=720, metavar="PX",
                       help="width of a frame in pixels (default 720)")
    group.add_argument("--animation-speed", type=float, default=speed, metavar="X",
                       help=f"simulated seconds per second of animation (default {speed:g}"
                            f"{': real time' if speed == 1 else ''})")


def animation_options(args: argparse.Namespace):
    """The :class:`~cbfgen.output.animation.AnimationOptions` of the command line, checked
    (before the run: a format with no writer is an error before anything runs), or None
    without ``--animate``."""
    if not args.animate:
        return None
    from cbfgen.output.animation import AnimationError, AnimationOptions, available_formats

    formats = {"auto": tuple(f for f in ("gif", "mp4") if f in available_formats()) or ("gif",),
               "both": ("gif", "mp4")}.get(args.animation_format, (args.animation_format,))
    options = AnimationOptions(formats, float(args.animation_fps), int(args.animation_width),
                               float(args.animation_speed))
    try:
        options.check()
    except AnimationError as exc:
        raise ObjectiveError(str(exc)) from None
    return options


def animation_files(run, options) -> dict:
    """The animation files of ``run`` (a ScenarioRun or TrafficRun), with a progress bar on a
    terminal."""
    if options is None:
        return {}
    from cbfgen.cli.common import progress_bar
    from cbfgen.output.animation import animate, frame_samples

    bar = progress_bar(len(frame_samples(run.t, options.fps, options.speed)), f"animating {run.name}", unit="frame")
    try:
        return animate(run, options, progress=bar.update)
    finally:
        bar.close()


def view_command(args: argparse.Namespace) -> int:
    from cbfgen.output.atomic import atomic_write_text
    from cbfgen.output.rundata import RunDataError, load_runs
    from cbfgen.output.viewer import view_page

    folder = Path(args.folder)
    try:
        runs = load_runs(folder)
    except RunDataError as exc:
        raise ObjectiveError(str(exc)) from None
    target = Path(args.out) if args.out else folder / "view.html"
    if target.is_dir():
        raise ObjectiveError(f"cannot write {target}: it is a folder")
    if not target.parent.is_dir():
        raise ObjectiveError(f"cannot write {target}: no folder {target.parent}")
    html = view_page(runs, folder.resolve().name)
    try:
        atomic_write_text(target, html)
    except OSError as exc:
        raise ObjectiveError(f"cannot write {target}: {exc.strerror}") from None
    kinds = "traffic run" if all(type(r).__name__ == "TrafficRun" for r in runs) else "run"
    print(f"{len(runs)} {kinds}{'' if len(runs) == 1 else 's'} -> {target} ({len(html) / 1e6:.2f} MB)",
          file=sys.stdout)
    return 0
