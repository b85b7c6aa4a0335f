"""Generated C as a shared library: building it with the system compiler, binding its ABI
through :mod:`ctypes`, and unloading a damaged one.

The compiler is ``$CC`` (default ``cc``) with :data:`C_FLAGS`. This module needs neither the
derivation nor the cache, so :mod:`cbfgen.build.compiled` (which loads a library) and
:mod:`cbfgen.build` (which repairs a cache entry) both import it, and neither imports the other's
module back: that is what keeps the two free of a circular import.
"""
from __future__ import annotations

import ctypes
import os
import subprocess
from pathlib import Path

from cbfgen.codegen.spec import CAbi
from cbfgen.output.atomic import clean_leftovers, fsync_file, fsync_folder, temporary_sibling

__all__ = ["C_FLAGS", "BuildError", "build_shared_library", "forget_library", "info_structure", "bind_abi",
           "real_ctype"]

#: Flags every generated C file must build cleanly with (docs/design.md §5).
C_FLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic")


class BuildError(RuntimeError):
    """The system C compiler failed on generated code (a bug in cbfgen, never the user's)."""


def build_shared_library(folder: Path, name: str, opt: str = "-O2") -> Path:
    """Compile ``folder/<name>.c`` into ``folder/lib<name>.so`` (atomically) and return its path.

    The compiler writes a temporary sibling, which is fsynced and renamed into place only once
    it is complete, so a killed build never leaves a ``lib<name>.so`` that is partly written;
    temporaries of killed builds are removed by the next build.

    Parameters
    ----------
    folder : path
        The folder of generated code holding ``<name>.c``.
    name : str
        The objective's (or the simulator core's) name.
    opt : str
        The optimisation flag, after :data:`C_FLAGS`.

    Returns
    -------
    Path
        ``folder/lib<name>.so``; an existing one is returned as it is, without building.

    Raises
    ------
    BuildError
        If there is no compiler, or it fails on the file.
    """
    folder = Path(folder)
    lib = folder / f"lib{name}.so"
    if lib.exists():
        return lib
    cc = os.environ.get("CC", "cc")
    clean_leftovers(lib)
    tmp = temporary_sibling(lib)
    cmd = [cc, *C_FLAGS, opt, "-fPIC", "-shared", str(folder / f"{name}.c"), "-o", str(tmp), "-lm"]
    try:
        try:
            result = subprocess.run(cmd, capture_output=True, text=True)
        except FileNotFoundError:
            raise BuildError(f"no C compiler: {cc!r} not found (install gcc or set $CC)") from None
        if result.returncode != 0:
            raise BuildError(f"{' '.join(cmd)} failed:\n{result.stderr}")
        fsync_file(tmp)
        os.replace(tmp, lib)
    finally:
        tmp.unlink(missing_ok=True)
    fsync_folder(folder)
    return lib


def real_ctype(abi: CAbi) -> type:
    """The ctypes type of the ABI's ``<NAME>_REAL``: c_double, or c_float in single precision."""
    return ctypes.c_float if abi.precision == "single" else ctypes.c_double


def info_structure(abi: CAbi) -> type[ctypes.Structure]:
    """The :class:`ctypes.Structure` of ``<name>_info``, field by field from the ABI."""
    scalars = {"int": ctypes.c_int, "real": real_ctype(abi), "double": ctypes.c_double}
    fields = [(f.name, scalars[f.ctype] * f.length if f.length_c else scalars[f.ctype]) for f in abi.info]
    return type(f"{abi.name}_info", (ctypes.Structure,), {"_fields_": fields})


def bind_abi(lib: ctypes.CDLL, abi: CAbi) -> type[ctypes.Structure] | None:
    """Set ``argtypes`` and ``restype`` of every exported function of ``lib`` from the ABI;
    returns the ``<name>_info`` Structure (None without a controller)."""
    info = info_structure(abi) if abi.info else None
    real = real_ctype(abi)
    types = {"int": ctypes.c_int, f"{abi.real}": real,
             f"const {abi.real} *": ctypes.POINTER(real), f"{abi.real} *": ctypes.POINTER(real),
             "const int *": ctypes.POINTER(ctypes.c_int), "int *": ctypes.POINTER(ctypes.c_int)}
    if info is not None:
        types[f"{abi.name}_info *"] = ctypes.POINTER(info)
    for fn in abi.functions:
        function = getattr(lib, f"{abi.name}_{fn.short}")
        function.argtypes = [types[a.ctype] for a in fn.args]
        function.restype = types[fn.returns]
    return info


def forget_library(path: Path) -> None:
    """Unload what this process loaded from ``path`` (a damaged entry's library that loaded but
    lacked its functions): the dynamic loader would otherwise hand back that stale library, by
    its path, instead of loading the rebuilt one."""
    import _ctypes  # noqa: PLC2701 - dlclose is only in the private _ctypes, ctypes has no unload

    for _ in range(100):
        try:
            handle = ctypes.CDLL(str(path), mode=getattr(os, "RTLD_NOLOAD", 4))._handle
        except OSError:
            return  # not loaded (any more)
        _ctypes.dlclose(handle)  # the reference just taken
        _ctypes.dlclose(handle)  # and one the failed load took

