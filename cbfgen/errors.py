"""Errors a user can cause, each pointing at the line of the objective file responsible.

Everything the user can get wrong raises :class:`ObjectiveError`. The command line prints it as
one line ``FILE:LINE: message`` and exits with status 2; the Python API lets it propagate.
A failure of cbfgen itself on an objective that passed validation is an :class:`InternalError`:
one line asking for a bug report (exit status 70 on the command line).
"""
from __future__ import annotations

import functools
import inspect
from dataclasses import dataclass
from pathlib import Path

__all__ = ["ObjectiveError", "ModelError", "DerivationError", "UninfluencedError", "InternalError", "SourceLocation",
           "caller_location"]


@dataclass(frozen=True)
class SourceLocation:
    """Where in an objective file a declaration was made."""

    file: str
    line: int | None  # None: the problem is with the file itself

    def __str__(self) -> str:
        return self.file if self.line is None else f"{self.file}:{self.line}"


class ObjectiveError(ValueError):
    """A problem with an objective, attributed to a file and line when known.

    Parameters
    ----------
    message : str
        What is wrong and what to do about it, in one sentence.
    where : SourceLocation, optional
        The declaration responsible.
    """

    def __init__(self, message: str, where: SourceLocation | None = None):
        super().__init__(message)
        self.message = message
        self.where = where

    def __reduce__(self):
        # keep the location when the error crosses a process boundary (a study's worker)
        return (self.__class__, (self.message, self.where))

    def __str__(self) -> str:
        message = " ".join(self.message.split())  # always one line
        return f"{self.where}: {message}" if self.where else message


class ModelError(ObjectiveError):
    """A human's declared model that cannot be resolved for a topology: names the car and the
    model's type, so a run can say which of several modelled humans failed.

    Parameters
    ----------
    message : str
    where : SourceLocation, optional
    car : str
        The human whose model failed.
    model : str
        Its model's type name (``UserModel(name=...)``, or ``idm``).
    """

    def __init__(self, message: str, where: SourceLocation | None = None, car: str = "", model: str = ""):
        super().__init__(message, where)
        self.car, self.model = car, model

    def __reduce__(self):
        return (self.__class__, (self.message, self.where, self.car, self.model))


class DerivationError(ObjectiveError):
    """The rules of docs/design.md §3 cannot turn a constraint into an affine constraint on u."""


class UninfluencedError(DerivationError):
    """No robot can influence a constraint (its row does not depend on any robot control, docs/design.md
    §3.5): in a role objective's shape a warning, not an error (:mod:`cbfgen.roles.control`); in
    ``cbfgen compile`` an error like every other."""


class InternalError(RuntimeError):
    """A bug in cbfgen met on a valid objective (e.g. a printer that cannot print a term).

    Its message is one line that says what cbfgen was doing and asks for a report; the failure
    itself is chained as ``__cause__`` for whoever debugs it.
    """

    def __str__(self) -> str:
        return " ".join(super().__str__().split())


_PACKAGE_DIR = Path(__file__).resolve().parent


def caller_location() -> SourceLocation | None:
    """The first stack frame outside the cbfgen package: the user's declaration.

    Objective files are plain Python, so the line a user wrote is found by walking up the stack
    past our own frames, instead of asking every user to pass a line number.
    """
    frame = inspect.currentframe()
    try:
        while frame is not None:
            if not _is_ours(frame):
                return SourceLocation(frame.f_code.co_filename, frame.f_lineno)
            frame = frame.f_back
        return None
    finally:
        del frame


def _is_ours(frame) -> bool:
    """A frame of the cbfgen package, of the import machinery, or of code generated at run time
    for one of our classes (a dataclass's ``__init__``, whose file is ``<string>``)."""
    filename = frame.f_code.co_filename
    if filename.startswith("<frozen"):
        return True
    if filename.startswith("<"):
        owner = frame.f_locals.get("self")
        return owner is not None and any(cls.__module__.partition(".")[0] == __package__
                                         for cls in type(owner).__mro__)
    return _file_is_ours(filename)


@functools.lru_cache(maxsize=None)
def _file_is_ours(filename: str) -> bool:
    # Cached: resolving a path costs tens of µs, and the flow study builds objectives in code
    # thousands of times, each walking a deep stack.
    try:
        return Path(filename).resolve().is_relative_to(_PACKAGE_DIR)
    except (OSError, ValueError):
        return False
