"""``cbfgen traffic``: the command's arguments and handler (docs/traffic.md).

Kept out of :mod:`cbfgen.cli` so that the command line stays thin; it imports
:mod:`cbfgen.cli.common` only (the dependency runs one way), and the simulator only when it runs.
"""
from __future__ import annotations

import argparse
import functools
import sys
from pathlib import Path

from cbfgen.cli.common import writable_folder
from cbfgen.cli.view import add_animation_arguments, animation_files, animation_options

__all__ = ["add_traffic_parser", "traffic_command"]

DESCRIPTION = """\
Run N cars on a ring road of K lanes and M metres on the built-in simulator (or, with --engine
sumo, on a SUMO ring network through libsumo): a share F of them
robots that run the role objective(s) of OBJECTIVE (a file with cbfgen.RoleScenario, e.g.
objectives/harmonize.py) wherever they match and IDM elsewhere; the humans drive IDM with
docs/design.md §7's draws (desired speeds U(25, 40) m/s, with --noise the noise on their parameters and
accelerations) and change lanes by docs/design.md §2's rule with the incentive. Cars start at their
equilibrium gaps at each lane's slowest desired speed. Writes DIR/summary.json,
DIR/trajectory.npz and the figures (a space-time diagram per lane, the speed distribution);
with --compare also the same draws without robots into DIR/without_robots/ and the difference
into DIR/compare.json. Every draw comes from --seed."""

EPILOG = """\
examples:
  cbfgen traffic objectives/harmonize.py --cars 300 --robot-share 0.3 --horizon 60 --noise
  cbfgen traffic objectives/harmonize.py --cars 90 --lanes 3 --horizon 20 --compare --out out/t
  cbfgen traffic objectives/harmonize.py --cars 90 --robot-share 0   (the counterfactual)"""


def add_traffic_parser(sub) -> None:
    """Add the ``traffic`` subcommand to the subparsers ``sub``."""
    p = sub.add_parser("traffic", help="role objectives at traffic scale: N cars on a ring road, a share robots",
                       description=DESCRIPTION, epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("objective", metavar="OBJECTIVE", help="objective file with one or more RoleScenario "
                                                        "(their order in the file is their priority)")
    p.add_argument("--cars", type=int, default=90, metavar="N", help="cars on the road (default 90)")
    p.add_argument("--lanes", type=int, default=3, metavar="K", help="lanes (default 3)")
    p.add_argument("--robot-share", type=float, default=1 / 3, metavar="F",
                   help="share of the cars that are robots, in [0, 1] (default 1/3; 0: the counterfactual)")
    p.add_argument("--length", type=float, metavar="M",
                   help="ring length in metres (default: 25 cars per km per lane, N / (25 K) km)")
    p.add_argument("--horizon", type=float, default=60.0, metavar="S", help="simulated seconds (default 60)")
    p.add_argument("--dt", type=float, default=0.01, metavar="S", help="time step (default 0.01 s)")
    p.add_argument("--seed", type=int, default=0, help="seed of every draw (default 0)")
    p.add_argument("--noise", action="store_true",
                   help="docs/design.md §7's noise on the humans' IDM parameters and accelerations")
    p.add_argument("--idm", choices=("standard", "paper"), default="standard",
                   help="IDM's form for every car: standard (default; s* = s0 + max(0, ...), as SUMO) or "
                        "paper (docs/design.md §2's, s* not clipped)")
    p.add_argument("--engine", choices=("builtin", "sumo"), default="builtin",
                   help="who steps the world: builtin (default) or sumo (the same draws on a SUMO ring "
                        "through libsumo: SUMO's IDM and LC2013 humans; docs/traffic.md)")
    p.add_argument("--record-every", type=float, default=0.1, metavar="S",
                   help="interval of the recorded trajectory (default 0.1 s)")
    p.add_argument("--compare", action="store_true",
                   help="also run the same draws without robots and print the difference")
    p.add_argument("--no-plots", action="store_true", help="write no figures")
    p.add_argument("--out", metavar="DIR", help="output folder (default out/traffic)")
    add_animation_arguments(p, speed=2.0)
    p.set_defaults(handler=traffic_command)


def _role_objectives(path: str) -> list:
    """The file's role objectives, every shape compiled (errors, one line, before anything runs)."""
    from cbfgen.traffic.objectives import compile_role_objectives, load_role_objectives

    roles = load_role_objectives(path)
    compile_role_objectives(roles)  # through the cache: the run loads what this compiled
    return roles


def _line(label: str, s: dict) -> str:
    inst = s["instances"]
    lanes = f"{s['lanes']} lane{'' if s['lanes'] == 1 else 's'}"
    engine = " in SUMO" if s.get("engine") == "sumo" else ""
    counted = f" (SUMO counted {s['sumo_collisions']})" if "sumo_collisions" in s else ""
    return (f"{label}{engine}: {s['cars']} cars ({s['robots']} robots) on {lanes} of a {s['ring_m']:g} m ring, "
            f"{s['horizon_s']:g} s; instances {inst['mean']:.1f} on average; {s['collisions']} collisions{counted}; "
            f"relaxed QP {s['relaxed_robot_steps']}/{s['robot_qp_steps']} robot-steps, fallback "
            f"{s['fallback_robot_steps']}; mean speed {s['speed']['all']['mean']:.2f} m/s (sd "
            f"{s['speed']['all']['std']:.2f}); {s['wall_s']:.2f} s wall, {s['real_time_factor']:.1f}x real time")


def traffic_command(args: argparse.Namespace) -> int:
    from cbfgen.output.rundata import traffic_run
    from cbfgen.traffic import TrafficSpec, check_engine, run_traffic
    from cbfgen.traffic.output import compare_summaries, write_traffic

    spec = TrafficSpec(cars=args.cars, lanes=args.lanes, robot_share=args.robot_share, length_m=args.length,
                       horizon_s=args.horizon, dt=args.dt, seed=args.seed, noise=args.noise, idm_form=args.idm,
                       record_every_s=args.record_every)
    spec.validate()
    animation = animation_options(args)  # a format with no writer: an error before anything runs
    check_engine(spec, args.engine)  # its options, and that it is installed, before anything is compiled or written
    run = functools.partial(run_traffic, engine=args.engine)
    objectives = _role_objectives(args.objective)
    folder = Path(args.out or "out/traffic")
    writable_folder(folder)
    result = run(spec, objectives)
    without = run(TrafficSpec(**{**spec.__dict__, "robot_share": 0.0})) if args.compare else None
    write_traffic(folder, result, plots=not args.no_plots, without=without,
                  extra=animation_files(traffic_run(result), animation))
    for warning in result.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    print(_line("traffic", result.summary))
    if without is not None:
        print(_line("without robots", without.summary))
        diff = compare_summaries(result.summary, without.summary)["difference"]
        print("difference (with - without): " + ", ".join(f"{k} {v:+.4g}" for k, v in diff.items()))
    if result.summary["collisions"]:
        print(f"{result.summary['collisions']} collisions: see collision_events in {folder}/summary.json",
              file=sys.stderr)
    print(f"-> {folder}/")
    return 0
