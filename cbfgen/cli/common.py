"""Helpers shared by the commands of the command line (:mod:`cbfgen.cli` and
:mod:`cbfgen.cli.reproduce`).

This module imports neither of them, so the dependency runs one way:
``cli -> cli_reproduce -> cli_common`` and ``cli -> cli_common``. Heavy imports (the simulator,
tqdm) stay inside the functions, so that ``cbfgen compile`` does not pay for them.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from cbfgen.errors import ObjectiveError

__all__ = ["OneLineParser", "OPTION_DEFAULTS", "check_horizon", "objectives_folder", "progress_bar", "run_options",
           "remove_created_empty_folders", "writable_folder"]

#: The defaults of the ``cbfgen reproduce`` options that not every target takes (and of the run
#: options ``cbfgen simulate`` shares with it). In ``reproduce`` their parser defaults are None,
#: so that an option the user gave is told from one left out (a target refuses an option it does
#: not apply to); it fills these in once it has checked, and ``--help`` shows them.
#: (``--objectives`` is not here: :func:`objectives_folder` decides its default.)
OPTION_DEFAULTS = {"trials": 100, "seeds": 20, "cars": 90, "executor": "local", "protocol": "safe", "seed": 0,
                   "generated": "c", "engine": "builtin", "lane_change": "rule", "sumo_api": "auto",
                   "rings": "a,b,c"}


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one line on stderr and exit code 2.

    argparse prints the whole usage block before the error; a user who typed ``--qp gurobi``
    needs the one line that says what is wrong, and ``--help`` for the rest.
    """

    def error(self, message: str) -> None:  # noqa: D401 - argparse's hook
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def objectives_folder(given: str | None = None) -> Path:
    """The folder of the scenario files that ``cbfgen reproduce`` reads (``--objectives``).

    Parameters
    ----------
    given : str, optional
        The folder given with ``--objectives``; returned as it is (a folder that does not exist
        is reported by the caller, naming the first missing file).

    Returns
    -------
    pathlib.Path
        ``given``; else ``objectives`` (relative, so paths written in outputs read
        ``objectives/s1.py``) when the working directory has that folder; else the copy of the
        repository's ``objectives/`` installed with cbfgen (the package ``cbfgen.objectives``,
        data only); else ``objectives``, for the caller's error message.
    """
    if given is not None:
        return Path(given)
    here = Path("objectives")
    if here.is_dir():
        return here
    import importlib.util

    # find_spec, not importlib.resources.files: cbfgen.objectives has no __init__.py (so that
    # `cbfgen compile objectives/*.py` sees only objective files), and on Python 3.11
    # resources.files of such a namespace package has no usable path. Nothing is imported.
    spec = importlib.util.find_spec("cbfgen.objectives")
    for location in (spec.submodule_search_locations or []) if spec is not None else []:
        if Path(location).is_dir():
            return Path(location)
    return here


#: The folders :func:`writable_folder` created in this process, outermost first.
_CREATED: list[Path] = []


def remove_created_empty_folders() -> None:
    """Remove the folders :func:`writable_folder` created that are still empty, innermost first:
    a command that fails or is interrupted before it writes leaves no trace (an ``out/`` it made
    stays only if something was written into it)."""
    while _CREATED:
        folder = _CREATED.pop()
        try:
            folder.rmdir()  # only an empty folder
        except OSError:
            pass


def writable_folder(folder: Path) -> None:
    """Fail before a long run, not after it, when the output cannot be written.

    Creates the folder's parent (or the folder itself, if it exists) and writes and removes a
    probe file in it.

    Parameters
    ----------
    folder : pathlib.Path
        The output folder a command is about to write.

    Raises
    ------
    ObjectiveError
        If the folder cannot be created or written, e.g. because a file stands where a folder
        should be, or permission is denied; the message names the folder and the cause.
    """
    parent = folder.parent if not folder.exists() else folder
    try:
        _CREATED.extend(p for p in reversed([parent, *parent.parents]) if not p.exists())
        parent.mkdir(parents=True, exist_ok=True)
        probe = parent / ".cbfgen-write-test"
        probe.write_text("")
        probe.unlink()
    except (FileExistsError, NotADirectoryError):
        blocker = next((p for p in [parent, *parent.parents] if p.exists() and not p.is_dir()), parent)
        raise ObjectiveError(f"cannot write to output folder {folder}: {blocker} is a file, not a folder") from None
    except OSError as exc:
        raise ObjectiveError(f"cannot write to output folder {folder}: {exc.strerror}") from None


def run_options(args: argparse.Namespace, influence: bool = True):
    """The options of one closed-loop run, from the run arguments of the command line.

    Parameters
    ----------
    args : argparse.Namespace
        Parsed arguments with the run options of ``cbfgen simulate`` and ``cbfgen reproduce``:
        ``seed``, ``horizon``, ``noise``, ``generated``, ``qp``, ``engine``, ``lane_change``
        and ``sumo_api``.
    influence : bool, optional
        Whether the robots act on the compiled objective (default) or hold their initial speed
        (the counterfactual).

    Returns
    -------
    cbfgen.sim.RunOptions
        The options for :func:`cbfgen.sim.simulate`.

    Raises
    ------
    ObjectiveError
        If ``--horizon`` is given and not positive.
    """
    from cbfgen.sim import NoiseConfig, RunOptions

    check_horizon(args.horizon)
    if args.qp == "c" and args.generated != "c":
        raise ObjectiveError("--qp c is the generated C controller: it needs --generated c")
    return RunOptions(seed=args.seed, noise=NoiseConfig() if args.noise else None,
                      influence=influence, horizon_s=args.horizon, generated=args.generated,
                      qp=args.qp or "clarabel", engine=args.engine, lane_change=args.lane_change,
                      sumo_api=args.sumo_api, precision=getattr(args, "precision", None))


def check_horizon(horizon: float | None) -> None:
    """Raise :class:`ObjectiveError` unless ``--horizon`` is left out (None) or positive."""
    from cbfgen.studies.executor import check_positive  # the one rule, shared with the studies' API

    if horizon is not None:
        check_positive(horizon, "--horizon")


def progress_bar(total: int, label: str, unit: str = "trial"):
    """A progress bar on stderr, shown only when stderr is a terminal.

    Parameters
    ----------
    total : int
        The number of steps (trials, runs) the bar counts to.
    label : str
        The text in front of the bar.
    unit : str
        What it counts (default "trial").

    Returns
    -------
    tqdm.tqdm
        The bar; call ``update()`` once per finished step and ``close()`` at the end. When stderr
        is not a terminal it is disabled and prints nothing.
    """
    from tqdm import tqdm

    return tqdm(total=total, desc=label, unit=unit, disable=not sys.stderr.isatty(), leave=False)
