"""The command line, thin over the API: ``cbfgen compile``, ``simulate``, ``reproduce``, ``traffic``.

User errors print one line ``FILE:LINE: problem`` on stderr and exit with status 2; nothing is
written unless every file compiles. A bug in cbfgen met while generating code prints one
"internal error ... please report" line and exits with status 70.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from cbfgen.cli.checks import check_options
from cbfgen.cli.common import (
    OPTION_DEFAULTS,
    OneLineParser,
    remove_created_empty_folders,
    run_options,
    writable_folder,
)
from cbfgen.cli.view import add_animation_arguments, add_view_parser
from cbfgen.errors import InternalError, ObjectiveError
from cbfgen.version import __version__

__all__ = ["main", "command_parsers"]

EXIT_USAGE = 2
EXIT_DIFFERENT = 1
EXIT_INTERNAL = 70  # EX_SOFTWARE of sysexits.h
EXIT_INTERRUPTED = 130  # 128 + SIGINT, as a shell reports a command Ctrl-C stopped


def _compile_command(args: argparse.Namespace) -> int:
    from cbfgen.authoring.loader import load_objective_file
    from cbfgen.build import generate_code
    from cbfgen.derive import derive
    from cbfgen.output.atomic import write_folder

    results: dict[str, tuple[str, dict[str, str], object]] = {}
    for path in args.files:
        loaded = load_objective_file(path)
        for objective in loaded.objectives:
            if objective.name in results:
                raise ObjectiveError(
                    f"objective {objective.name!r} is also defined in {results[objective.name][0]}",
                    objective.where,
                )
            if args.precision is not None:
                objective = objective.with_precision(args.precision)
            derivation = derive(objective)
            files = generate_code(derivation, source=Path(path).name, source_sha256=loaded.sha256)
            results[objective.name] = (path, files, derivation)
    out = Path(args.output)
    if args.check:
        return _check(out, results)
    writable_folder(out / "x")
    for name, (path, files, derivation) in results.items():  # each folder as it was, or complete
        write_folder(out / name, _with_measurements(out / name, name, files))
    for name, (path, files, derivation) in results.items():  # only once everything is written
        print(_summary(name, derivation, out / name))
    return 0


def _with_measurements(folder: Path, name: str, files: dict[str, str]) -> dict[str, str]:
    """``files`` and the folder's measured side file (targets.json: what the C costs on the
    targets, written by bench/bench_targets.py --write), kept while it describes the same C;
    a stale one is dropped, with a note on stderr."""
    from cbfgen.build.targets import MEASURED_FILE, measured_code_digest

    path = folder / MEASURED_FILE
    if not path.is_file():
        return files
    text = path.read_text()
    try:
        same = json.loads(text).get("measured_code") == measured_code_digest(files, name)
    except (ValueError, AttributeError):
        same = False
    if same:
        return {**files, MEASURED_FILE: text}
    print(f"{path}: measured another {name}.c, removed (measure again: python bench/bench_targets.py "
          f"--objectives {name} --write {folder.parent})", file=sys.stderr)
    return files


def _plural(n: int, word: str) -> str:
    return f"{n} {word}{'' if n == 1 else 's'}"


def _summary(name: str, derivation, folder: Path) -> str:
    obj = derivation.objective
    kinds = {}
    for car in obj.cars:
        kinds[car.kind.value] = kinds.get(car.kind.value, 0) + 1
    cars = ", ".join(_plural(n, k) for k, n in kinds.items())
    rows = ", ".join(f"{dc.name} (b={dc.b})" for dc in derivation.constraints)
    manifest = json.loads((folder / "manifest.json").read_text())
    ops = manifest["ops"]["qp_setup"]
    single = " (single precision)" if manifest.get("precision") == "single" else ""
    costs = "".join(f"; cost term {k.name} (w={k.weight:g}, b={dc.b})"
                    for k, dc in zip(obj.costs, derivation.costs))  # nothing without sc.minimize
    return (f"{name}: {cars}; {_plural(len(obj.control_symbols()), 'control')}; constraints {rows}{costs}; "
            f"qp_setup {ops} ops{single} -> {folder}/")


def _check(out: Path, results) -> int:
    different = []
    for name, (_, files, _) in results.items():
        folder = out / name
        on_disk = {p.name for p in folder.iterdir() if p.is_file() and not p.name.endswith(".so")
                   and p.name != "targets.json"} if folder.is_dir() else set()  # measured, not generated
        for filename in sorted(on_disk | files.keys()):
            path = folder / filename
            if filename not in files or not path.exists() or path.read_text() != files[filename]:
                different.append(str(path))
    for path in different:
        print(f"{path}: differs from what cbfgen generates now", file=sys.stderr)
    if different:
        print("regenerate with: cbfgen compile objectives/*.py -o generated", file=sys.stderr)
        return EXIT_DIFFERENT
    print(f"{len(results)} objectives match {out}/")
    return 0


def _simulate_command(args: argparse.Namespace) -> int:
    from cbfgen.authoring.loader import load_objective_file
    from cbfgen.cli.view import animation_files, animation_options
    from cbfgen.output.rundata import scenario_run
    from cbfgen.sim import simulate
    from cbfgen.sim.output import write_run
    from cbfgen.studies.scenarios import lane_change_text

    options = run_options(args, influence=not args.no_influence)
    animation = animation_options(args)  # a format with no writer: an error before anything runs
    loaded = load_objective_file(args.file)
    several = len(loaded.scenarios) > 1
    for scenario in loaded.scenarios:
        if args.out is None:
            folder = Path("out") / scenario.name
        else:
            folder = Path(args.out) / scenario.name if several else Path(args.out)
        writable_folder(folder)
        result = simulate(scenario, options)
        extra = {} if animation is None else animation_files(scenario_run(result), animation)
        write_run(result, folder, plots=not args.no_plots, extra=extra)
        s = result.summary
        met = f"objective met at {s['objective_met_at_s']:.2f} s" if s["objective_met"] else "objective NOT met"
        if s["met_at_s"] is not None and s["met_at_s"] != s["objective_met_at_s"]:
            met += f" (constraints hold from {s['met_at_s']:.2f} s)"
        changes = lane_change_text(s["lane_changes"])
        engine = f" [SUMO {s['sumo_version']}]" if s["engine"] == "sumo" else ""
        print(f"{scenario.name}{engine}: {met}; lane changes: {changes}; {s['collisions']} collisions; relaxed QP "
              f"in {s['infeasible_steps']}/{s['steps']} steps; {s['wall_s']:.2f} s -> {folder}/")
    return 0


def _reproduce_command(args: argparse.Namespace) -> int:
    from cbfgen.cli.reproduce import reproduce_command  # the studies' imports only when they run

    return reproduce_command(args)


def _reproduce_options_apply(args: argparse.Namespace) -> None:
    from cbfgen.cli.reproduce import check_options_apply

    check_options_apply(args)


def _add_run_arguments(parser: argparse.ArgumentParser, studies: bool = False) -> None:
    # reproduce (studies=True): None, so that it can tell which options were given
    # (OPTION_DEFAULTS has the values it fills in)
    default = (lambda name: None) if studies else OPTION_DEFAULTS.get
    parser.add_argument("--seed", type=int, default=default("seed"),
                        help=f"seed of the run's random generator (default {OPTION_DEFAULTS['seed']})")
    parser.add_argument("--horizon", type=float, metavar="S",
                        help="simulated seconds (default: the scenario's; 60 s in the aggressive study)")
    parser.add_argument("--noise", action="store_true",
                        help="noise of docs/design.md §7 on the humans' IDM parameters and accelerations")
    parser.add_argument("--no-plots", action="store_true", help="write no figures")
    parser.add_argument("--generated", choices=("c", "python"), default=default("generated"),
                        help=f"which generated code evaluates A, b and psi (default {OPTION_DEFAULTS['generated']})")
    if studies:
        parser.add_argument("--qp", "--backend", dest="qp", choices=("clarabel", "c"), default=None,
                            help="who solves the robots' QP everywhere: Clarabel (docs/design.md §4's reference) or "
                                 "the generated C controller (default: Clarabel for the scenarios, the C "
                                 "controller for the case studies' batched trials)")
    else:
        parser.add_argument("--qp", "--backend", dest="qp", choices=("clarabel", "c"), default="clarabel",
                            help="who solves the robots' QP: Clarabel (default, docs/design.md §4), or the generated "
                                 "C controller (the same QP, an exact active-set solver)")
    if not studies:
        parser.add_argument("--precision", choices=("double", "single"), default=None,
                            help="of the robots' generated controller (A, b and, with --qp c, the QP solver): "
                                 "double, or single (C float, the code of cbfgen compile --precision single); "
                                 "default: the scenario's own. The world, psi and the objective check stay double")
    parser.add_argument("--engine", choices=("builtin", "sumo", "highway-env"), default=default("engine"),
                        help="who steps the world: the built-in simulator (default), SUMO, its "
                             "humans driven by SUMO's own IDM (needs eclipse-sumo and libsumo), or "
                             "highway-env, its humans its IDMVehicles with IDM and MOBIL (needs highway-env)")
    parser.add_argument("--lane-change", choices=("rule", "sumo"), default=default("lane_change"),
                        help="with --engine sumo: humans change lanes by the design's rule through TraCI "
                             "(default, comparable with the built-in engine) or by SUMO's own model")
    parser.add_argument("--sumo-api", choices=("auto", "libsumo", "traci"), default=default("sumo_api"),
                        help="with --engine sumo: in-process libsumo, or TraCI over a socket "
                             "(default auto: libsumo when installed)")


def _parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="cbfgen",
        description="Compile influence objectives for robot cars into CBF QP set-up code.",
    )
    parser.add_argument("--version", action="version", version=f"cbfgen {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND",
                                parser_class=OneLineParser)
    compile_ = sub.add_parser(
        "compile",
        help="derive and generate C99 and Python code for objective files",
        description=(
            "Derive the CBF constraints A(x) u >= b(x) of every objective in FILE(s) and write "
            "OUT/<name>/ with <name>.h, <name>.c, <name>.py, manifest.json and derivation.md. "
            "Nothing is written unless every file compiles."
        ),
    )
    compile_.add_argument("files", nargs="+", metavar="FILE", help="objective files (Python)")
    compile_.add_argument("-o", "--output", default="generated", metavar="OUT",
                          help="output folder (default: generated)")
    compile_.add_argument("--check", action="store_true",
                          help="write nothing; exit 1 if OUT differs from what would be generated")
    compile_.add_argument("--precision", choices=("double", "single"), default=None,
                          help="of every real in the generated C and Python: double (C double, the default) or "
                               "single (C float: f-suffixed literals, sqrtf and the like, for a single-precision "
                               "FPU such as a Cortex-M4F); default: each objective's own (Scenario(precision=))")
    compile_.set_defaults(handler=_compile_command)

    simulate = sub.add_parser(
        "simulate",
        help="run a scenario in closed loop (robots driven by the compiled objective)",
        description=(
            "Run the scenario of FILE on the built-in highway simulator (or in SUMO with "
            "--engine sumo, in highway-env with --engine highway-env), the robots solving the CBF QP "
            "with Clarabel every step, and write "
            "trajectory.csv, summary.json and figures to DIR (default out/<name>/); with SUMO also "
            "the road, cars and configuration SUMO ran (DIR/sumo/)."
        ),
    )
    simulate.add_argument("file", metavar="FILE", help="objective file with sc.simulate(...)")
    simulate.add_argument("--out", metavar="DIR", help="output folder (default out/<name>)")
    simulate.add_argument("--no-influence", action="store_true",
                          help="the robots hold their initial speed (the counterfactual)")
    _add_run_arguments(simulate)
    add_animation_arguments(simulate)
    simulate.set_defaults(handler=_simulate_command)

    reproduce = sub.add_parser(
        "reproduce",
        help="reproduce the paper: the nine scenarios, the aggressive-behaviour study",
        description=(
            "Reproduce the paper: its nine scenarios (objectives/s1.py … m3.py) with and without "
            "influence into DIR/scenarios/ (exit 1 if one does not behave as docs/design.md §6 requires), "
            "the traffic-flow study into DIR/flow/ and the aggressive-behaviour study (docs/design.md §7) "
            "into DIR/aggressive_<protocol>/, with DIR/report.md next to the paper's numbers. "
            "`reproduce sumo` runs the scenarios in SUMO too, into DIR/sumo/; `reproduce engines` on the "
            "built-in engine, SUMO and highway-env side by side, into DIR/engines/. `reproduce sweep` maps "
            "the aggressive study over noise and model mismatch and tries designs that might survive "
            "noise, into DIR/sweep/ (issue 12). None of these three is part of all."
        ),
    )
    reproduce.add_argument("what", nargs="?",
                           choices=("scenarios", "flow", "aggressive", "all", "sumo", "engines", "sweep",
                                    "traffic", "waves"),
                           default="all",
                           help="the nine scenarios, the traffic-flow study, the aggressive-behaviour "
                                "study, or all of them (default); sumo: the nine scenarios on both "
                                "engines and the model-mismatch study in SUMO; engines: the nine "
                                "scenarios on the built-in engine, SUMO and highway-env; sweep: the "
                                "aggressive study over noise and model mismatch; traffic: "
                                "harmonize.py at robot shares 0/10/30/50 %% at two densities and both IDM "
                                "forms over --seeds seeds, paired by seed; waves: the stop-and-go wave rings "
                                "(issue 20: all human, FollowerStopper, PI with saturation, the wave objectives; "
                                "a 3-lane ring at robot shares 0/5/10/20 %%; the ring on SUMO) over --seeds seeds "
                                "into DIR/waves/ (none of these five is part of all)")
    # None where not every target takes the option: see OPTION_DEFAULTS
    defaults = OPTION_DEFAULTS
    reproduce.add_argument("--seeds", type=int,
                           help="seeds per scenario of the SUMO model-mismatch study, per robot share of "
                                f"the traffic study and per controller of the waves study, from --seed on (default "
                                f"{defaults['seeds']})")
    reproduce.add_argument("--cars", type=int, help=f"cars of the traffic study (default {defaults['cars']})")
    reproduce.add_argument("--rings", metavar="LIST",
                           help="the rings of the waves study, comma-separated: a (22 cars on one lane), b (300 "
                                "cars on 3 lanes), c (ring a on SUMO) (default " + defaults["rings"] + ")")
    reproduce.add_argument("--trials", type=int, help=f"trials of a case study (default {defaults['trials']})")
    reproduce.add_argument("--batch", type=int, metavar="N",
                           help="trials run in lockstep per process (default: the trials split evenly over "
                                "the jobs, at most 50 each); the results do not depend on it")
    reproduce.add_argument("--jobs", type=int, default=0,
                           help="processes for the trials, and for the scenarios of `scenarios` and `all` "
                                "(default: all cores)")
    reproduce.add_argument("--executor", choices=("local", "dask"),
                           help=f"run the trials on local processes or a Dask cluster (default {defaults['executor']})")
    reproduce.add_argument("--scheduler", metavar="ADDRESS",
                           help="the Dask scheduler's address, with --executor dask")
    reproduce.add_argument("--designs", action="store_true",
                           help="also compare controller designs in the aggressive study (cost, poles, "
                                "jerk bounds; at most 30 pairs each) -> DIR/aggressive_designs/")
    sweep = reproduce.add_argument_group("the sweep (reproduce sweep; comma-separated lists, default the whole grid)")
    sweep.add_argument("--sigmas", metavar="LIST",
                       help="acceleration noise SDs σ_a, m/s² (default 0,0.02,0.05,0.1,0.2,0.3)")
    sweep.add_argument("--scales", metavar="LIST", help="factors k on the parameter-noise SDs (default 0,0.5,1,2)")
    sweep.add_argument("--models", metavar="LIST", help="the controller's model of H1: nominal, oracle (default both)")
    sweep.add_argument("--noise-designs", metavar="LIST",
                       help="designs of cbfgen/studies/aggressive/designs.py NOISE_DESIGNS to try at σ_a = 0.1 and 0.2 "
                            "(default all; 'measured' alone: no design cells)")
    reproduce.add_argument("--protocol", choices=("safe", "paper"),
                           help=f"initial-state draws of the aggressive study (default {defaults['protocol']}; all "
                                "runs both)")
    reproduce.add_argument("--out", metavar="DIR", default="out", help="output folder (default out)")
    reproduce.add_argument("--objectives", metavar="DIR",
                           help="folder of the nine scenario files and harmonize.py (default: objectives of "
                                "the working directory if there is one, else the copy installed with cbfgen)")
    _add_run_arguments(reproduce, studies=True)
    reproduce.set_defaults(handler=_reproduce_command, check_first=_reproduce_options_apply)

    from cbfgen.cli.compare import add_compare_parser
    from cbfgen.cli.traffic import add_traffic_parser

    add_traffic_parser(sub)
    add_compare_parser(sub)
    add_view_parser(sub)
    for name, command in sub.choices.items():  # what cbfgen.cli.checks reads: the command and its options
        command.set_defaults(command_name=name, command_parser=command)
    return parser


def command_parsers() -> dict[str, argparse.ArgumentParser]:
    """Every command's parser, by the command's name (what :mod:`cbfgen.cli.checks` and its tests
    read: the options of every command)."""
    sub = next(a for a in _parser()._subparsers._group_actions)  # noqa: SLF001 - argparse's only handle on them
    return dict(sub.choices)


def _exit_now(code: int) -> None:
    """Flush the streams and end the process with ``code`` at once: the interpreter's own
    teardown of a run of millions of cars takes seconds (issue 23: Ctrl-C within one second).
    Only after everything has unwound (every ``finally`` and ``with`` ran: temporary folders,
    engines, worker processes), so all that is skipped is freeing memory and atexit hooks."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(code)


def _exit_on_sigterm(signum, frame) -> None:
    raise SystemExit(128 + signum)  # unwinds, so SUMO is closed and temporary folders removed


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``cbfgen`` console script."""
    import signal

    args = _parser().parse_args(argv)
    if argv is None:  # the console script, not a library call
        signal.signal(signal.SIGTERM, _exit_on_sigterm)
    try:
        check_options(args.command_name, args.command_parser, args)  # every numeric option, before anything runs
        return args.handler(args)
    except ObjectiveError as exc:
        remove_created_empty_folders()
        print(str(exc), file=sys.stderr)
        return EXIT_USAGE
    except InternalError as exc:
        remove_created_empty_folders()
        print(str(exc), file=sys.stderr)
        return EXIT_INTERNAL
    except KeyboardInterrupt:  # Ctrl-C: unwound (temporary folders removed, workers and SUMO stopped)
        remove_created_empty_folders()
        print("interrupted", file=sys.stderr)
        if argv is None:  # the console script: exit now, not after seconds of tearing down a large run
            _exit_now(EXIT_INTERRUPTED)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # output piped into `head` and the like
        sys.stdout = open(os.devnull, "w")
        return 0


if __name__ == "__main__":
    sys.exit(main())
