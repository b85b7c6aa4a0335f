"""The command line, thin over the API: ``cbfgen compile``.

User errors print one line ``FILE:LINE: problem`` on stderr and exit with status 2; nothing is
written unless every file compiles.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from . import __version__
from .errors import ObjectiveError

__all__ = ["main"]

EXIT_USAGE = 2
EXIT_DIFFERENT = 1


def _compile_command(args: argparse.Namespace) -> int:
    from .build import write_atomically
    from .codegen import generate
    from .derive import derive
    from .loader import load_objective_file

    results: dict[str, tuple[str, dict[str, str], object]] = {}
    for path in args.files:
        loaded = load_objective_file(path)
        for objective in loaded.objectives:
            if objective.name in results:
                raise ObjectiveError(
                    f"objective {objective.name!r} is also defined in {results[objective.name][0]}",
                    objective.where,
                )
            derivation = derive(objective)
            files = generate(derivation, source=Path(path).name, source_sha256=loaded.sha256)
            results[objective.name] = (path, files, derivation)
    out = Path(args.output)
    if args.check:
        return _check(out, results)
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".cbfgen-write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise ObjectiveError(f"cannot write to output folder {out}: {exc.strerror}") from None
    for name, (path, files, derivation) in results.items():
        write_atomically(out / name, files)
    for name, (path, files, derivation) in results.items():  # only once everything is written
        print(_summary(name, derivation, out / name))
    return 0


def _plural(n: int, word: str) -> str:
    return f"{n} {word}{'' if n == 1 else 's'}"


def _summary(name: str, derivation, folder: Path) -> str:
    obj = derivation.objective
    kinds = {}
    for car in obj.cars:
        kinds[car.kind.value] = kinds.get(car.kind.value, 0) + 1
    cars = ", ".join(_plural(n, k) for k, n in kinds.items())
    rows = ", ".join(f"{dc.name} (b={dc.b})" for dc in derivation.constraints)
    ops = json.loads((folder / "manifest.json").read_text())["ops"]["qp_setup"]
    return (f"{name}: {cars}; {_plural(len(obj.control_symbols()), 'control')}; constraints {rows}; "
            f"qp_setup {ops} ops -> {folder}/")


def _check(out: Path, results) -> int:
    different = []
    for name, (_, files, _) in results.items():
        folder = out / name
        on_disk = {p.name for p in folder.iterdir() if p.is_file() and not p.name.endswith(".so")} \
            if folder.is_dir() else set()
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


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="cbfgen",
        description="Compile influence objectives for robot cars into CBF QP set-up code.",
    )
    parser.add_argument("--version", action="version", version=f"cbfgen {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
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
    compile_.set_defaults(handler=_compile_command)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``cbfgen`` console script."""
    args = _parser().parse_args(argv)
    try:
        return args.handler(args)
    except ObjectiveError as exc:
        print(str(exc), file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into `head` and the like
        sys.stdout = open(os.devnull, "w")
        return 0


if __name__ == "__main__":
    sys.exit(main())
