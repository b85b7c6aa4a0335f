"""Compiling objectives: derivation, code generation and the on-disk cache.

``compile_objective`` derives, generates and caches by the objective's digest (which includes
cbfgen's version and its templates), so a second call, in this process or a later one, only
loads the cached files. ``compile_human_models`` does the same for an objective's models alone
(``<name>_models``), which needs no derivation, so that the humans of any topology can be moved.

The concepts it uses live in their own modules and are re-exported here, where callers have
always imported them: :class:`CompiledObjective` and :class:`StateError` (loading and calling
generated code, :mod:`cbfgen.build.compiled`), :func:`build_shared_library`, :func:`bind_abi`,
:func:`info_structure`, :class:`BuildError` and :data:`C_FLAGS` (the C build and its ctypes
binding, :mod:`cbfgen.build.shared_library`).
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import os
from pathlib import Path

from cbfgen.build.compiled import Backend, CompiledObjective, StateError
from cbfgen.build.shared_library import (
    C_FLAGS,
    BuildError,
    bind_abi,
    build_shared_library,
    forget_library,
    info_structure,
)
from cbfgen.codegen import generate, generator_salt
from cbfgen.derive import derive
from cbfgen.errors import InternalError, ObjectiveError
from cbfgen.model.objective import Objective
from cbfgen.output.atomic import atomic_write_text, clean_leftovers, write_folder

__all__ = [
    "compile_objective", "compile_human_models", "CompiledObjective", "StateError", "BuildError",
    "generate_code", "internal_errors", "write_atomically", "build_shared_library", "cache_root", "C_FLAGS",
    "info_structure", "bind_abi",
]

@contextlib.contextmanager
def internal_errors(doing: str):
    """Turn any exception but an :class:`ObjectiveError` raised inside into an :class:`InternalError`.

    Parameters
    ----------
    doing : str
        What cbfgen was doing, for the message ("generating the code of m1").

    Raises
    ------
    InternalError
        One line: what was being done, the failure's type and first words, and a request for a
        bug report; the original exception is its ``__cause__``.
    """
    try:
        yield
    except ObjectiveError:
        raise
    except Exception as exc:  # a bug in cbfgen, whatever its type
        detail = " ".join(str(exc).split())
        detail = detail if len(detail) <= 160 else detail[:157] + "..."
        raise InternalError(
            f"internal error while {doing}: {type(exc).__name__}: {detail} -- this is a bug in "
            "cbfgen, not in the objective: please report it with the objective file"
        ) from exc


def generate_code(derivation, source: str | None = None,
                  source_sha256: str | None = None, precision: str | None = None) -> dict[str, str]:
    """:func:`cbfgen.codegen.generate` for ``cbfgen.compile`` and ``cbfgen compile``: the one
    place where generated code is printed, so that a printer's failure is a bug-report line.

    Raises
    ------
    InternalError
        If the printers or templates fail on this (validated) derivation.
    """
    with internal_errors(f"generating the code of {derivation.objective.name}"):
        return generate(derivation, source=source, source_sha256=source_sha256, precision=precision)


def cache_root(cache_dir: str | os.PathLike | None = None) -> Path:
    """``cache_dir``, else ``$CBFGEN_CACHE``, else ``~/.cache/cbfgen``."""
    if cache_dir is not None:
        return Path(cache_dir)
    if os.environ.get("CBFGEN_CACHE"):
        return Path(os.environ["CBFGEN_CACHE"])
    return Path.home() / ".cache" / "cbfgen"


def write_atomically(target: Path, files: dict[str, str | bytes], replace: bool = True) -> None:
    """Write ``files`` as the whole content of the folder ``target``, never seen half-written
    (:func:`cbfgen.output.atomic.write_folder`: a complete temporary folder swapped in)."""
    write_folder(target, files, replace=replace)


def write_file_atomically(path: Path, content: str) -> None:
    """Write one file so that it is never seen half-written (:func:`cbfgen.output.atomic.atomic_write_text`)."""
    atomic_write_text(path, content)


#: What this process has loaded, by (entry folder, backend): a second call loads nothing.
_loaded: dict[tuple[str, str], CompiledObjective] = {}


def _objective(objective) -> Objective:
    """An :class:`Objective` from an Objective or a Scenario (built)."""
    if isinstance(objective, Objective):
        return objective
    build = getattr(objective, "build", None)
    if build is None:
        raise ObjectiveError(f"cannot compile {objective!r}: expected a cbfgen.Scenario")
    return build()


def compile_objective(objective, backend: Backend = "python",
                      cache_dir: str | os.PathLike | None = None, precision: str | None = None) -> CompiledObjective:
    """Derive, generate and load an objective, through the on-disk cache.

    Parameters
    ----------
    objective : Scenario or Objective
        What to compile; a :class:`~cbfgen.authoring.dsl.Scenario` is built first.
    backend : {"python", "c"}
        Call the generated Python module, or the generated C built as a shared library.
    cache_dir : path, optional
        Where compiled objectives are kept (see :func:`cache_root`).
    precision : {"double", "single"}, optional
        Of the generated code's reals (C double or float, numpy float64 or float32); default
        the objective's own (``Scenario(..., precision=)``, "double"). A single build is its
        own cache entry.

    Raises
    ------
    ObjectiveError
        For anything wrong with the objective (with its source line), or an unknown precision.

    Notes
    -----
    An entry is a folder written whole (:mod:`cbfgen.output.atomic`), with ``checksums.json`` holding
    the SHA-256 of each generated file; its shared library is renamed into it only once built.
    An entry whose files do not match their checksums, or that fails to load, is generated
    again and replaces the damaged one, so a process killed at any moment never leaves an
    entry that loads wrong.
    """
    if backend not in ("python", "c"):
        raise ValueError(f"backend must be 'python' or 'c', got {backend!r}")
    objective = _objective(objective)
    if precision is not None:
        objective = objective.with_precision(precision)
    key = objective.digest(generator_salt())
    folder = cache_root(cache_dir) / f"{objective.name}-{key[:20]}"
    memo = (str(folder), backend)
    if memo in _loaded:
        return _loaded[memo]
    clean_leftovers(folder)  # what writers of this entry that were killed left beside it
    for attempt in range(2):
        if attempt or not _entry_intact(folder):
            # A missing entry is installed only if no other process installed it meanwhile (the
            # first complete one wins); a damaged one, or one that failed to load, is replaced.
            write_atomically(folder, _with_checksums(generate_code(derive(objective))),
                             replace=bool(attempt) or os.path.lexists(folder))
        try:
            compiled = CompiledObjective(folder, backend)
        except (BuildError, ObjectiveError, InternalError):
            raise
        except Exception:  # the entry does not load (a damaged library or module): rebuild once
            if attempt:
                raise
            forget_library(folder / f"lib{objective.name}.so")
            continue
        break
    _loaded[memo] = compiled
    return compiled


#: The last file of a cache entry: the SHA-256 of every generated file, checked on every load.
_CHECKSUMS = "checksums.json"


def _with_checksums(files: dict[str, str | bytes]) -> dict[str, str | bytes]:
    sums = {name: hashlib.sha256(content if isinstance(content, bytes) else content.encode()).hexdigest()
            for name, content in files.items()}
    return {**files, _CHECKSUMS: json.dumps(sums, indent=2, sort_keys=True) + "\n"}


def _entry_intact(folder: Path) -> bool:
    """Whether a cache entry has every generated file with the content it was written with."""
    try:
        sums = json.loads((folder / _CHECKSUMS).read_text())
        return "manifest.json" in sums and all(
            hashlib.sha256((folder / name).read_bytes()).hexdigest() == digest for name, digest in sums.items())
    except (OSError, ValueError, AttributeError, TypeError):
        return False


def compile_human_models(objective, backend: Backend = "c",
                         cache_dir: str | os.PathLike | None = None, precision: str | None = None) -> CompiledObjective:
    """Generate, cache and load only the human models of an objective, whatever its constraints.

    The objective's models-only variant (:meth:`~cbfgen.model.objective.Objective.models_only`:
    named ``<name>_models``, no constraints, the same x and θ) is compiled through the same cache
    as :func:`compile_objective`. It has ``human_accel``, ``human_accel_batch`` and
    ``bind_human_accel`` and no QP set-up or controller, and it exists for every topology,
    also one in which the constraints do not derive (a :class:`~cbfgen.errors.DerivationError`
    such as "no robot can influence"), so that the humans can still be moved.

    Parameters
    ----------
    objective : Scenario or Objective
        Typically ``objective.for_topology(lanes, positions)`` for the topology a run reached.
    backend : {"c", "python"}
    cache_dir : path, optional
        Where compiled objectives are kept (see :func:`cache_root`).

    Raises
    ------
    ObjectiveError
        For a Scenario that does not build.
    """
    return compile_objective(_objective(objective).models_only(), backend=backend, cache_dir=cache_dir,
                             precision=precision)
