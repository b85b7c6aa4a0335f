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
into DIR/compare.json. Every draw comes from --seed.

The wave ring (Sugiyama et al. 2008; Stern et al. 2018): --humans flow for the open benchmark's IDM
set, --start uniform, --accel-noise 0.2, --warmup; the robots' nominal controller is
--robot-controller idm, followerstopper or pi-saturation, and OBJECTIVE, when given, is the CBF
filter over it. summary.json has the ring's string stability and the wave metrics (waves)."""

EPILOG = """\
examples:
  cbfgen traffic objectives/harmonize.py --cars 300 --robot-share 0.3 --horizon 60 --noise
  cbfgen traffic objectives/harmonize.py --cars 90 --lanes 3 --horizon 20 --compare --out out/t
  cbfgen traffic objectives/harmonize.py --cars 90 --robot-share 0   (the counterfactual)
  cbfgen traffic --cars 22 --lanes 1 --length 230 --humans flow --start uniform --accel-noise 0.2 \
      --dt 0.1 --horizon 600 --warmup 300 --robot-share 0                     (the all-human wave ring)
  cbfgen traffic --cars 22 --lanes 1 --length 230 --humans flow --start uniform --accel-noise 0.2 \
      --dt 0.1 --horizon 600 --warmup 300 --robot-share 0.0455 --robot-controller pi-saturation"""


def add_traffic_parser(sub) -> None:
    """Add the ``traffic`` subcommand to the subparsers ``sub``."""
    p = sub.add_parser("traffic", help="role objectives at traffic scale: N cars on a ring road, a share robots",
                       description=DESCRIPTION, epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("objective", metavar="OBJECTIVE", nargs="?",
                   help="objective file with one or more RoleScenario (their order in the file is their "
                        "priority), the CBF filter over the robots' nominal controller; none: the robots drive "
                        "the nominal controller alone")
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
    p.add_argument("--humans", metavar="SET[,k=v,...]",
                   help="every human's IDM: a named set (normal, aggressive, flow) with overrides of v0, T, s0, "
                        "a_max, b_max, delta, e.g. flow,T=1.2 (default: the normal set at desired speeds "
                        "U(25, 40) m/s); the robots' IDM is the same set")
    p.add_argument("--start", default="equilibrium", metavar="equilibrium|uniform",
                   help="equilibrium (default: equilibrium gaps at each lane's slowest desired speed) or uniform "
                        "(evenly spaced at --start-speed)")
    p.add_argument("--start-speed", type=float, metavar="V", help="the uniform start's speed (default 0 m/s)")
    p.add_argument("--accel-noise", type=float, metavar="SIGMA",
                   help="N(0, SIGMA^2) m/s^2 on every human's acceleration every step (default: 0.2 with --noise, "
                        "else none); without --noise the humans' parameters are not perturbed")
    p.add_argument("--perturb", metavar="CAR,T,DECEL,DURATION",
                   help="car CAR (index) brakes at DECEL m/s^2 from T s for DURATION s")
    p.add_argument("--warmup", type=float, default=0.0, metavar="S",
                   help="seconds excluded from every statistic; the robots drive IDM until then, and their "
                        "controller (nominal and OBJECTIVE) engages at its end (default 0)")
    p.add_argument("--robot-controller", default="idm", metavar="idm|followerstopper|pi-saturation",
                   help="the robots' nominal controller (default idm; docs/traffic.md)")
    p.add_argument("--fs-speed", type=float, metavar="U",
                   help="FollowerStopper's desired speed (default: the ring's uniform equilibrium speed)")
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


def _waves_line(s: dict) -> str:
    w, ss = s["waves"], s["string_stability"]
    stability = ("string-stable" if ss["stable"] else "string-unstable") if "stable" in ss else "no equilibrium"
    dissipated = "never" if w["dissipation_s"] is None else f"{w['dissipation_s']:g} s"
    return (f"waves after {s['warmup_s']:g} s: speed sd {w['speed_std']:.3f} m/s, min speed {w['min_speed']:.2f}, "
            f"stopped {100 * w['stopped_share']:.1f} %, hard brakes {w['hard_brakes_per_vkm']}/veh-km, energy "
            f"{w['energy_per_vkm']} kJ/veh-km, dissipated {dissipated}; ring {stability}")


def traffic_command(args: argparse.Namespace) -> int:
    from cbfgen.output.rundata import traffic_run
    from cbfgen.traffic import TrafficSpec, check_engine, run_traffic
    from cbfgen.traffic.output import compare_summaries, write_traffic

    spec = TrafficSpec(cars=args.cars, lanes=args.lanes, robot_share=args.robot_share, length_m=args.length,
                       horizon_s=args.horizon, dt=args.dt, seed=args.seed, noise=args.noise, idm_form=args.idm,
                       record_every_s=args.record_every, humans=args.humans, start=args.start,
                       start_speed=args.start_speed, accel_noise=args.accel_noise, perturb=args.perturb,
                       warmup_s=args.warmup, robot_controller=args.robot_controller, fs_speed=args.fs_speed)
    spec.validate()
    animation = animation_options(args)  # a format with no writer: an error before anything runs
    check_engine(spec, args.engine)  # its options, and that it is installed, before anything is compiled or written
    run = functools.partial(run_traffic, engine=args.engine)
    objectives = _role_objectives(args.objective) if args.objective is not None else []
    folder = Path(args.out or "out/traffic")
    writable_folder(folder)
    result = run(spec, objectives)
    without = run(TrafficSpec(**{**spec.__dict__, "robot_share": 0.0})) if args.compare else None
    extra = {} if animation is None else animation_files(traffic_run(result), animation)
    write_traffic(folder, result, plots=not args.no_plots, without=without, extra=extra)
    for warning in result.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    print(_line("traffic", result.summary))
    print(_waves_line(result.summary))
    if without is not None:
        print(_line("without robots", without.summary))
        diff = compare_summaries(result.summary, without.summary)["difference"]
        print("difference (with - without): " + ", ".join(f"{k} {v:+.4g}" for k, v in diff.items()))
    if result.summary["collisions"]:
        print(f"{result.summary['collisions']} collisions: see collision_events in {folder}/summary.json",
              file=sys.stderr)
    print(f"-> {folder}/")
    return 0
