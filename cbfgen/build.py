"""Compiling objectives: atomic output folders, the on-disk cache, the C build and loading.

``compile_objective`` derives, generates and caches by the objective's digest (which includes
cbfgen's version and its templates), so a second call, in this process or a later one, only
loads the cached files. The C backend builds a shared library with the system compiler
(``$CC``, default ``cc``) and calls it through :mod:`ctypes`. ``compile_human_models`` does the
same for an objective's models alone (``<name>_models``), which needs no derivation, so that the
humans of any topology can be moved.
"""
from __future__ import annotations

import contextlib
import ctypes
import hashlib
import importlib.util
import json
import os
import subprocess
from pathlib import Path
from typing import Literal

import numpy as np

from .atomic import (atomic_write_text, clean_leftovers, fsync_file, fsync_folder, temporary_sibling,
                     write_folder)
from .codegen import generate, generator_salt
from .codegen.spec import CAbi, c_abi
from .derive import derive
from .errors import InternalError, ObjectiveError
from .objective import Objective

__all__ = [
    "compile_objective", "compile_human_models", "CompiledObjective", "StateError", "BuildError",
    "generate_code", "internal_errors", "write_atomically", "build_shared_library", "cache_root", "C_FLAGS",
    "info_structure", "bind_abi",
]

Backend = Literal["python", "c"]

#: Flags every generated C file must build cleanly with (DESIGN §5).
C_FLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic")


class StateError(ValueError):
    """The generated code cannot be evaluated at this state; ``code`` is its negative status."""

    def __init__(self, code: int, message: str):
        super().__init__(message)
        self.code = code


class BuildError(RuntimeError):
    """The system C compiler failed on generated code (a bug in cbfgen, never the user's)."""


_MESSAGES = {-1: "x or theta has a NaN or infinite entry", -2: "a human's bumper gap is <= 0",
             -3: "the outputs overflowed at this state", -4: "a required pointer is NULL"}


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
                  source_sha256: str | None = None) -> dict[str, str]:
    """:func:`cbfgen.codegen.generate` for ``cbfgen.compile`` and ``cbfgen compile``: the one
    place where generated code is printed, so that a printer's failure is a bug-report line.

    Raises
    ------
    InternalError
        If the printers or templates fail on this (validated) derivation.
    """
    with internal_errors(f"generating the code of {derivation.objective.name}"):
        return generate(derivation, source=source, source_sha256=source_sha256)


def cache_root(cache_dir: str | os.PathLike | None = None) -> Path:
    """``cache_dir``, else ``$CBFGEN_CACHE``, else ``~/.cache/cbfgen``."""
    if cache_dir is not None:
        return Path(cache_dir)
    if os.environ.get("CBFGEN_CACHE"):
        return Path(os.environ["CBFGEN_CACHE"])
    return Path.home() / ".cache" / "cbfgen"


def write_atomically(target: Path, files: dict[str, str | bytes], replace: bool = True) -> None:
    """Write ``files`` as the whole content of the folder ``target``, never seen half-written
    (:func:`cbfgen.atomic.write_folder`: a complete temporary folder swapped in)."""
    write_folder(target, files, replace=replace)


def write_file_atomically(path: Path, content: str) -> None:
    """Write one file so that it is never seen half-written (:func:`cbfgen.atomic.atomic_write_text`)."""
    atomic_write_text(path, content)


def build_shared_library(folder: Path, name: str, opt: str = "-O2") -> Path:
    """Compile ``folder/<name>.c`` into ``folder/lib<name>.so`` (atomically) and return its path.

    The compiler writes a temporary sibling, which is fsynced and renamed into place only once
    it is complete, so a killed build never leaves a ``lib<name>.so`` that is partly written;
    temporaries of killed builds are removed by the next build.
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


_SCALARS = {"int": ctypes.c_int, "double": ctypes.c_double}


def info_structure(abi: CAbi) -> type[ctypes.Structure]:
    """The :class:`ctypes.Structure` of ``<name>_info``, field by field from the ABI."""
    fields = [(f.name, _SCALARS[f.ctype] * f.length if f.length_c else _SCALARS[f.ctype]) for f in abi.info]
    return type(f"{abi.name}_info", (ctypes.Structure,), {"_fields_": fields})


def bind_abi(lib: ctypes.CDLL, abi: CAbi) -> type[ctypes.Structure] | None:
    """Set ``argtypes`` and ``restype`` of every exported function of ``lib`` from the ABI;
    returns the ``<name>_info`` Structure (None without a controller)."""
    info = info_structure(abi) if abi.info else None
    types = {"int": ctypes.c_int, "double": ctypes.c_double,
             "const double *": ctypes.POINTER(ctypes.c_double), "double *": ctypes.POINTER(ctypes.c_double),
             "const int *": ctypes.POINTER(ctypes.c_int), "int *": ctypes.POINTER(ctypes.c_int)}
    if info is not None:
        types[f"{abi.name}_info *"] = ctypes.POINTER(info)
    for fn in abi.functions:
        function = getattr(lib, f"{abi.name}_{fn.short}")
        function.argtypes = [types[a.ctype] for a in fn.args]
        function.restype = types[fn.returns]
    return info


def _import_module(path: Path, unique: str):
    spec = importlib.util.spec_from_file_location(unique, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class CompiledObjective:
    """Generated code for one objective, callable from Python.

    Attributes
    ----------
    manifest : dict
        The contents of ``manifest.json``.
    folder : Path
        The folder holding the generated files.
    backend : {"python", "c"}
    nx, np, nu, nc, nh, nk : int
        Sizes of x, θ, u, the constraints, f (the humans) and the cost terms.
    humans : list of str
        The humans, in the order of f.
    functions : list of str
        The generated functions: ``qp_setup``, ``psi`` and ``human_accel``, or only
        ``human_accel`` for a models-only objective (no constraints, no controller).
    theta_default : ndarray
        θ with the objective's defaults.
    cost_weights : ndarray
        The weight w of each cost term (``sc.minimize``), NK entries (none without them).
    """

    def __init__(self, folder: Path, backend: Backend):
        self.folder = Path(folder)
        self.backend = backend
        self.manifest = json.loads((self.folder / "manifest.json").read_text())
        self.name = self.manifest["name"]
        self.nx = len(self.manifest["state"])
        self.np = len(self.manifest["params"])
        self.nu = len(self.manifest["controls"])
        self.nc = len(self.manifest["constraints"])
        self.humans = list(self.manifest["humans"])
        self.nh = len(self.humans)
        costs = self.manifest.get("costs", [])  # absent without cost terms
        self.nk = len(costs)
        self.cost_weights = np.array([k["weight"] for k in costs], dtype=float)
        self.functions = list(self.manifest["functions"])
        self.theta_default = np.array([p["default"] for p in self.manifest["params"]], dtype=float)
        digest = self.manifest["hash"]["objective"][:16]
        self._py = _import_module(self.folder / f"{self.name}.py", f"cbfgen_gen_{self.name}_{digest}")
        if backend == "c":
            self._lib = ctypes.CDLL(str(build_shared_library(self.folder, self.name)))
            self._Info = bind_abi(self._lib, self.abi)
        elif backend != "python":
            raise ValueError(f"backend must be 'python' or 'c', got {backend!r}")

    @property
    def abi(self) -> CAbi:
        """The C interface of the generated code (:func:`cbfgen.codegen.spec.c_abi`)."""
        return c_abi(self.name, self.nc, self.nu, "qp_setup" in self.functions, self.nk)

    # -- helpers ---------------------------------------------------------------------------
    def _theta(self, theta) -> np.ndarray:
        if theta is None:
            return self.theta_default
        theta = np.ascontiguousarray(theta, dtype=float)
        if theta.shape != (self.np,):
            raise ValueError(f"theta must have shape ({self.np},), got {theta.shape}")
        return theta

    @staticmethod
    def _ptr(array: np.ndarray):
        return array.ctypes.data_as(ctypes.POINTER(ctypes.c_double))

    def _state(self, x) -> np.ndarray:
        x = np.ascontiguousarray(x, dtype=float)
        if x.shape != (self.nx,):
            raise ValueError(f"x must have shape ({self.nx},), got {x.shape}")
        return x

    # -- the generated functions -----------------------------------------------------------
    def qp_setup(self, x, theta=None) -> tuple[np.ndarray, np.ndarray]:
        """A (NC, NU) and b (NC) at state x; raises :class:`StateError` where it cannot."""
        self._need("qp_setup")
        if self.backend == "python":
            try:
                return self._py.qp_setup(x, theta)
            except self._py.StateError as exc:
                raise StateError(exc.code, str(exc)) from None
        x, theta = self._state(x), self._theta(theta)
        A, b = np.empty((self.nc, self.nu)), np.empty(self.nc)
        code = getattr(self._lib, f"{self.name}_qp_setup")(self._ptr(x), self._ptr(theta), self._ptr(A), self._ptr(b))
        if code:
            raise StateError(code, _MESSAGES.get(code, f"status {code}"))
        return A, b

    def psi(self, x, theta=None) -> np.ndarray:
        """The value of every ψ_i at state x."""
        self._need("psi")
        if self.backend == "python":
            try:
                return self._py.psi(x, theta)
            except self._py.StateError as exc:
                raise StateError(exc.code, str(exc)) from None
        x, theta = self._state(x), self._theta(theta)
        out = np.empty(self.nc)
        code = getattr(self._lib, f"{self.name}_psi")(self._ptr(x), self._ptr(theta), self._ptr(out))
        if code:
            raise StateError(code, _MESSAGES.get(code, f"status {code}"))
        return out

    def cost_terms(self, x, theta=None) -> tuple[np.ndarray, np.ndarray]:
        """c (NK, NU) and d (NK) of the cost terms at state x, e_k = c_k·u + d_k; raises
        :class:`StateError` where it cannot. Empty arrays for an objective without cost terms."""
        self._need("qp_setup")
        if not self.nk:
            return np.zeros((0, self.nu)), np.zeros(0)
        if self.backend == "python":
            try:
                return self._py.cost_terms(x, theta)
            except self._py.StateError as exc:
                raise StateError(exc.code, str(exc)) from None
        x, theta = self._state(x), self._theta(theta)
        c, d = np.empty((self.nk, self.nu)), np.empty(self.nk)
        code = getattr(self._lib, f"{self.name}_cost_terms")(self._ptr(x), self._ptr(theta), self._ptr(c),
                                                             self._ptr(d))
        if code:
            raise StateError(code, _MESSAGES.get(code, f"status {code}"))
        return c, d

    def bind_cost(self, x: np.ndarray, theta: np.ndarray, c: np.ndarray, d: np.ndarray):
        """A zero-argument callable that evaluates the cost terms' c (NK·NU, row-major) and d
        (NK) at the current contents of ``x`` and ``theta`` into the given arrays and returns the
        status code; like :meth:`bind`, for a control loop (only for objectives with cost terms)."""
        self._need("qp_setup")
        if not self.nk:
            raise ValueError(f"{self.name} has no cost terms (sc.minimize)")
        self._check_arrays(("x", x, self.nx), ("theta", theta, self.np), ("c", c, self.nk * self.nu),
                           ("d", d, self.nk))
        if self.backend == "c":
            fn = getattr(self._lib, f"{self.name}_cost_terms")
            px, pt, pc, pd = (self._ptr(a) for a in (x, theta, c, d))
            return lambda: fn(px, pt, pc, pd)
        module, c2 = self._py, c.reshape(self.nk, self.nu)

        def cost() -> int:
            try:
                c2[:], d[:] = module.cost_terms(x, theta)
            except module.StateError as exc:
                return exc.code
            return 0

        return cost

    def qp_setup_batch(self, X, theta=None, return_status: bool = False):
        """A (N, NC, NU) and b (N, NC) for states X (N, NX); failed rows are NaN."""
        self._need("qp_setup")
        if self.backend == "python":
            return self._py.qp_setup_batch(X, theta, return_status=return_status)
        X = np.ascontiguousarray(X, dtype=float)
        if X.ndim != 2 or X.shape[1] != self.nx:
            raise ValueError(f"X must have shape (N, {self.nx}), got {X.shape}")
        n = X.shape[0]
        theta = self._theta(theta)
        A, b = np.empty((n, self.nc, self.nu)), np.empty((n, self.nc))
        status = np.zeros(n, dtype=np.intc)
        getattr(self._lib, f"{self.name}_qp_setup_batch")(
            n, self._ptr(X), self._ptr(theta), self._ptr(A), self._ptr(b),
            status.ctypes.data_as(ctypes.POINTER(ctypes.c_int)))
        bad = status != 0
        A[bad], b[bad] = np.nan, np.nan
        return (A, b, status.astype(int)) if return_status else (A, b)

    def psi_batch(self, X, theta=None, return_status: bool = False):
        """ψ (N, NC) for states X (N, NX) (computed by the Python module for both backends)."""
        self._need("psi")
        return self._py.psi_batch(X, theta, return_status=return_status)

    def control(self, x, theta=None, u_nom=None) -> tuple[np.ndarray, int, dict]:
        """The generated C controller (C backend only): set-up and QP solve in one call.

        Returns u, the status (0 solved, 1 relaxed, 2 fallback) and the solver's info
        (``iterations``, ``active``, ``max_slack``); raises :class:`StateError` for a state the
        set-up cannot evaluate.
        """
        self._need_c("control")
        self._need("qp_setup")
        x, theta = self._state(x), self._theta(theta)
        u = np.empty(self.nu)
        keep = None if u_nom is None else np.ascontiguousarray(u_nom, dtype=float)  # alive for the call
        if keep is not None and keep.shape != (self.nu,):
            raise ValueError(f"u_nom must have shape ({self.nu},), got {keep.shape}")
        nominal = None if keep is None else self._ptr(keep)
        info = self._Info()
        code = getattr(self._lib, f"{self.name}_control")(self._ptr(x), self._ptr(theta), nominal,
                                                          self._ptr(u), ctypes.byref(info))
        if code < 0:
            raise StateError(code, _MESSAGES.get(code, f"status {code}"))
        return u, code, {"iterations": info.iterations, "active": list(info.active[:info.n_active]),
                         "max_slack": info.max_slack}

    def control_batch(self, X, theta=None, U_nom=None) -> tuple[np.ndarray, np.ndarray]:
        """u (N, NU) and the status of each state (negative: not evaluated, u undefined).

        ``theta`` is one θ (NP,) for every state (``<name>_control_batch``) or one per state
        (N, NP) (``<name>_control_batch_theta``); None: the defaults."""
        self._need_c("control_batch")
        self._need("qp_setup")
        X = np.ascontiguousarray(X, dtype=float)
        if X.ndim != 2 or X.shape[1] != self.nx:
            raise ValueError(f"X must have shape (N, {self.nx}), got {X.shape}")
        n = X.shape[0]
        U = np.empty((n, self.nu))
        status = np.zeros(n, dtype=np.intc)
        keep = None if U_nom is None else np.ascontiguousarray(U_nom, dtype=float).reshape(n, self.nu)
        nominal = None if keep is None else self._ptr(keep)  # keep: alive for the call
        function = "control_batch"
        if theta is not None and np.ndim(theta) == 2:
            theta = np.ascontiguousarray(theta, dtype=float)
            if theta.shape != (n, self.np):
                raise ValueError(f"theta rows must have shape ({n}, {self.np}), got {theta.shape}")
            function = "control_batch_theta"
        else:
            theta = self._theta(theta)
        getattr(self._lib, f"{self.name}_{function}")(
            n, self._ptr(X), self._ptr(theta), nominal, self._ptr(U),
            status.ctypes.data_as(ctypes.POINTER(ctypes.c_int)))
        return U, status.astype(int)

    def bind_control_batch(self, X: np.ndarray, theta: np.ndarray, U_nom: np.ndarray | None, U: np.ndarray,
                           status: np.ndarray):
        """A zero-argument callable running ``<name>_control_batch_theta`` at the current contents
        of X (n, NX), theta (n, NP) and U_nom (n, NU; None: J = ‖u‖²) into U (n, NU) and status
        (n,) intc: :meth:`control_batch` with the pointers converted once (the allocation-free
        batched path; the arrays must stay alive and C-contiguous)."""
        self._need_c("bind_control_batch")
        self._need("qp_setup")
        n = X.shape[0]
        for name, array, shape, dtype in (("X", X, (n, self.nx), np.float64), ("theta", theta, (n, self.np), np.float64),
                                          ("U", U, (n, self.nu), np.float64), ("status", status, (n,), np.intc)):
            if array.shape != shape or array.dtype != dtype or not array.flags.c_contiguous:
                raise ValueError(f"{name} must be a C-contiguous {np.dtype(dtype).name} array of shape {shape}")
        if U_nom is not None and (U_nom.shape != (n, self.nu) or not U_nom.flags.c_contiguous):
            raise ValueError(f"U_nom must be a C-contiguous array of shape {(n, self.nu)}")
        fn = getattr(self._lib, f"{self.name}_control_batch_theta")
        args = (n, self._ptr(X), self._ptr(theta), None if U_nom is None else self._ptr(U_nom), self._ptr(U),
                status.ctypes.data_as(ctypes.POINTER(ctypes.c_int)))

        def control() -> None:
            fn(*args)

        return control

    def bind_control(self, x: np.ndarray, theta: np.ndarray, u: np.ndarray):
        """A zero-argument callable running ``<name>_control`` at the current contents of x and
        theta (J = ‖u‖²) into ``u``; it returns (status, max_slack). The allocation-free path."""
        self._need_c("bind_control")
        self._need("qp_setup")
        fn = getattr(self._lib, f"{self.name}_control")
        info = self._Info()
        px, pt, pu, pinfo = self._ptr(x), self._ptr(theta), self._ptr(u), ctypes.byref(info)

        def control() -> tuple[int, float]:
            return fn(px, pt, None, pu, pinfo), info.max_slack

        return control

    def _need_c(self, what: str) -> None:
        if self.backend != "c":
            raise ValueError(f"{what} is the generated C controller: compile with backend='c'")

    def _need(self, function: str) -> None:
        if function not in self.functions:
            raise ValueError(f"{self.name} has only the human models (no constraints), so no "
                             f"{function}: use human_accel, or compile the full objective")

    @staticmethod
    def _check_arrays(*arrays: tuple[str, np.ndarray, int]) -> None:
        for name, array, size in arrays:
            if array.dtype != np.float64 or not array.flags.c_contiguous or array.size != size:
                raise ValueError(f"{name} must be a C-contiguous float64 array of {size} entries")

    def psi_address(self) -> int | None:
        """The address of the generated C ``<name>_psi`` (for a caller in C, such as the
        simulator core), or None with the Python backend."""
        if self.backend != "c":
            return None
        self._need("qp_setup")
        return ctypes.cast(getattr(self._lib, f"{self.name}_psi"), ctypes.c_void_p).value

    def bind(self, x: np.ndarray, theta: np.ndarray, A: np.ndarray, b: np.ndarray, psi: np.ndarray):
        """Two zero-argument callables, ``setup()`` and ``values()``, that evaluate A, b and ψ
        at the current contents of ``x`` and ``theta`` into the given arrays and return the
        status code (0 or an ERR_* code) — the allocation-free path for a control loop.

        The arrays must be C-contiguous float64 of the right sizes and stay alive (and in
        place) as long as the callables are used.
        """
        self._need("qp_setup")
        self._check_arrays(("x", x, self.nx), ("theta", theta, self.np), ("A", A, self.nc * self.nu),
                           ("b", b, self.nc), ("psi", psi, self.nc))
        if self.backend == "c":
            setup_fn = getattr(self._lib, f"{self.name}_qp_setup")
            psi_fn = getattr(self._lib, f"{self.name}_psi")
            px, pt, pA, pb, pp = (self._ptr(a) for a in (x, theta, A, b, psi))
            return (lambda: setup_fn(px, pt, pA, pb)), (lambda: psi_fn(px, pt, pp))
        module, A2 = self._py, A.reshape(self.nc, self.nu)

        def setup() -> int:
            try:
                A2[:], b[:] = module.qp_setup(x, theta)
            except module.StateError as exc:
                return exc.code
            return 0

        def values() -> int:
            try:
                psi[:] = module.psi(x, theta)
            except module.StateError as exc:
                return exc.code
            return 0

        return setup, values

    # -- the human models ------------------------------------------------------------------
    def human_accel(self, x, theta=None) -> np.ndarray:
        """f (NH): every human's model acceleration at state x, in the order of ``humans``.

        Raises :class:`StateError` where it cannot (non-finite x or θ, a human's bumper gap
        to its leader ≤ 0, non-finite f)."""
        if self.backend == "python":
            try:
                return self._py.human_accel(x, theta)
            except self._py.StateError as exc:
                raise StateError(exc.code, str(exc)) from None
        x, theta = self._state(x), self._theta(theta)
        f = np.empty(self.nh)
        code = getattr(self._lib, f"{self.name}_human_accel")(self._ptr(x), self._ptr(theta), self._ptr(f))
        if code:
            raise StateError(code, _MESSAGES.get(code, f"status {code}"))
        return f

    def human_accel_batch(self, X, theta=None, return_status: bool = False):
        """f (N, NH) for states X (N, NX); rows of states that cannot be evaluated are NaN, and
        with ``return_status`` the code of every state (0 or an ERR_* code) is returned too."""
        if self.backend == "python":
            return self._py.human_accel_batch(X, theta, return_status=return_status)
        X = np.ascontiguousarray(X, dtype=float)
        if X.ndim != 2 or X.shape[1] != self.nx:
            raise ValueError(f"X must have shape (N, {self.nx}), got {X.shape}")
        n = X.shape[0]
        theta = self._theta(theta)
        f = np.empty((n, self.nh))
        status = np.zeros(n, dtype=np.intc)
        getattr(self._lib, f"{self.name}_human_accel_batch")(
            n, self._ptr(X), self._ptr(theta), self._ptr(f),
            status.ctypes.data_as(ctypes.POINTER(ctypes.c_int)))
        f[status != 0] = np.nan
        return (f, status.astype(int)) if return_status else f

    def bind_human_accel(self, x: np.ndarray, theta: np.ndarray, f: np.ndarray):
        """A zero-argument callable that evaluates f at the current contents of ``x`` and
        ``theta`` into ``f`` and returns the status code (0 or an ERR_* code): the
        allocation-free path for a simulator loop.

        The arrays must be C-contiguous float64 of NX, NP and NH entries and stay alive (and in
        place) as long as the callable is used.
        """
        self._check_arrays(("x", x, self.nx), ("theta", theta, self.np), ("f", f, self.nh))
        if self.backend == "c":
            fn = getattr(self._lib, f"{self.name}_human_accel")
            px, pt, pf = self._ptr(x), self._ptr(theta), self._ptr(f)
            return lambda: fn(px, pt, pf)
        module = self._py

        def accel() -> int:
            try:
                f[:] = module.human_accel(x, theta)
            except module.StateError as exc:
                return exc.code
            return 0

        return accel

    def __repr__(self) -> str:
        return (f"<CompiledObjective {self.name} ({self.backend}) nx={self.nx} nu={self.nu} "
                f"nc={self.nc} nh={self.nh}>")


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
                      cache_dir: str | os.PathLike | None = None) -> CompiledObjective:
    """Derive, generate and load an objective, through the on-disk cache.

    Parameters
    ----------
    objective : Scenario or Objective
        What to compile; a :class:`~cbfgen.dsl.Scenario` is built first.
    backend : {"python", "c"}
        Call the generated Python module, or the generated C built as a shared library.
    cache_dir : path, optional
        Where compiled objectives are kept (see :func:`cache_root`).

    Raises
    ------
    ObjectiveError
        For anything wrong with the objective (with its source line).

    Notes
    -----
    An entry is a folder written whole (:mod:`cbfgen.atomic`), with ``checksums.json`` holding
    the SHA-256 of each generated file; its shared library is renamed into it only once built.
    An entry whose files do not match their checksums, or that fails to load, is generated
    again and replaces the damaged one, so a process killed at any moment never leaves an
    entry that loads wrong.
    """
    if backend not in ("python", "c"):
        raise ValueError(f"backend must be 'python' or 'c', got {backend!r}")
    objective = _objective(objective)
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
            _forget_library(folder / f"lib{objective.name}.so")
            continue
        break
    _loaded[memo] = compiled
    return compiled


def _forget_library(path: Path) -> None:
    """Unload what this process loaded from ``path`` (a damaged entry's library that loaded but
    lacked its functions): the dynamic loader would otherwise hand back that stale library, by
    its path, instead of loading the rebuilt one."""
    import _ctypes

    for _ in range(100):
        try:
            handle = ctypes.CDLL(str(path), mode=getattr(os, "RTLD_NOLOAD", 4))._handle
        except OSError:
            return  # not loaded (any more)
        _ctypes.dlclose(handle)  # the reference just taken
        _ctypes.dlclose(handle)  # and one the failed load took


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
                         cache_dir: str | os.PathLike | None = None) -> CompiledObjective:
    """Generate, cache and load only the human models of an objective, whatever its constraints.

    The objective's models-only variant (:meth:`~cbfgen.objective.Objective.models_only`:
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
    return compile_objective(_objective(objective).models_only(), backend=backend, cache_dir=cache_dir)
