"""Loading objective files: run the Python module, collect its scenarios, map errors to lines."""
from __future__ import annotations

import hashlib
import sys
import traceback
import types
from dataclasses import dataclass
from pathlib import Path

from cbfgen.authoring.dsl import Scenario
from cbfgen.errors import ObjectiveError, SourceLocation
from cbfgen.model.objective import Objective

__all__ = ["LoadedFile", "load_objective_file"]


@dataclass(frozen=True)
class LoadedFile:
    """The objectives one file defines, with the file's name and hash for the manifest."""

    path: str
    sha256: str
    objectives: tuple[Objective, ...]
    scenarios: tuple[Scenario, ...] = ()


def _line_in(path: str, exc: BaseException) -> int:
    """The last line of ``path`` in the traceback of ``exc`` (1 when it has none)."""
    line = 1
    for frame in traceback.extract_tb(exc.__traceback__):
        if frame.filename == path:
            line = frame.lineno or line
    return line


def load_objective_file(path: str) -> LoadedFile:
    """Run the objective file ``path`` and build every :class:`Scenario` it defines.

    Raises
    ------
    ObjectiveError
        With ``path:line`` for a missing file, a syntax error, an exception while the file
        runs, a file without a scenario, or any problem in the objectives themselves.
    """
    file = Path(path)
    if file.is_dir():
        raise ObjectiveError("is a folder, not an objective file", SourceLocation(path, None))
    if not file.is_file():
        raise ObjectiveError("no such objective file", SourceLocation(path, None))
    source = file.read_bytes()
    try:
        code = compile(source, path, "exec")
    except SyntaxError as exc:
        raise ObjectiveError(f"syntax error: {exc.msg}", SourceLocation(path, exc.lineno or 1)) from None
    module = types.ModuleType(f"cbfgen_objective_{file.stem}")
    module.__file__ = str(file)
    sys.path.insert(0, str(file.resolve().parent))  # so a file can import its own helpers
    try:
        exec(code, module.__dict__)
    except ObjectiveError:
        raise
    except SystemExit as exc:
        raise ObjectiveError(f"the file exits (sys.exit({exc.code!r})) instead of defining an objective",
                             SourceLocation(path, _line_in(path, exc))) from None
    except Exception as exc:  # any error in user code is reported at its line, without traceback
        message = f"{type(exc).__name__}: {exc}"
        raise ObjectiveError(message, SourceLocation(path, _line_in(path, exc))) from None
    finally:
        sys.path.remove(str(file.resolve().parent))
    scenarios: list[Scenario] = []
    for value in vars(module).values():
        if isinstance(value, Scenario) and all(value is not s for s in scenarios):
            scenarios.append(value)
    if not scenarios:
        raise ObjectiveError(
            "defines no objective: create one with sc = cbfgen.Scenario(name, ...) at module level",
            SourceLocation(path, 1),
        )
    names = [s.name for s in scenarios]
    duplicate = next((n for n in names if names.count(n) > 1), None)
    if duplicate:
        raise ObjectiveError(f"two scenarios are named {duplicate!r}", SourceLocation(path, 1))
    objectives = tuple(s.build() for s in scenarios)
    return LoadedFile(path, hashlib.sha256(source).hexdigest(), objectives, tuple(scenarios))
