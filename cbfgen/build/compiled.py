"""A compiled objective, callable from Python: :class:`CompiledObjective` and :class:`StateError`.

It loads a folder of generated code (``manifest.json``, ``<name>.py`` and, for the C backend,
``<name>.c`` built into ``lib<name>.so`` by :func:`cbfgen.build.shared_library.build_shared_library`)
and calls the generated functions. Where the folder comes from (the derivation and the cache)
is :mod:`cbfgen.build`'s business, which imports this module, never the other way round.
"""
from __future__ import annotations

import ctypes
import importlib.util
import json
from pathlib import Path
from typing import Literal

import numpy as np

from cbfgen.build.shared_library import bind_abi, build_shared_library, real_ctype
from cbfgen.codegen.spec import CAbi, c_abi

__all__ = ["CompiledObjective", "StateError"]

#: The two ways generated code is called: its Python module, or its C built as a shared library.
Backend = Literal["python", "c"]

class StateError(ValueError):
    """The generated code cannot be evaluated at this state; ``code`` is its negative status."""

    def __init__(self, code: int, message: str):
        super().__init__(message)
        self.code = code


_MESSAGES = {-1: "x or theta has a NaN or infinite entry", -2: "a human's bumper gap is <= 0",
             -3: "the outputs overflowed at this state", -4: "a required pointer is NULL"}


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
    precision : {"double", "single"}
        Of the generated code (manifest.json's ``precision``). A single build takes and returns
        float32 arrays (its C computes in float, its Python module in numpy float32); the
        ``bind*`` callables take the caller's float64 arrays and convert at every call.
    dtype : numpy dtype
        float64, or float32 for a single build.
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
        self.precision = self.manifest.get("precision", "double")
        self.dtype = np.dtype(np.float32 if self.precision == "single" else np.float64)
        self.theta_default = np.array([p["default"] for p in self.manifest["params"]], dtype=self.dtype)
        digest = self.manifest["hash"]["objective"][:16]
        self._py = _import_module(self.folder / f"{self.name}.py", f"cbfgen_gen_{self.name}_{digest}")
        self._real = real_ctype(self.abi)
        if backend == "c":
            self._lib = ctypes.CDLL(str(build_shared_library(self.folder, self.name)))
            self._Info = bind_abi(self._lib, self.abi)
        elif backend != "python":
            raise ValueError(f"backend must be 'python' or 'c', got {backend!r}")

    @property
    def abi(self) -> CAbi:
        """The C interface of the generated code (:func:`cbfgen.codegen.spec.c_abi`)."""
        return c_abi(self.name, self.nc, self.nu, "qp_setup" in self.functions, self.nk, self.precision)

    # -- helpers ---------------------------------------------------------------------------
    def _theta(self, theta) -> np.ndarray:
        if theta is None:
            return self.theta_default
        theta = np.ascontiguousarray(theta, dtype=self.dtype)
        if theta.shape != (self.np,):
            raise ValueError(f"theta must have shape ({self.np},), got {theta.shape}")
        return theta

    def _ptr(self, array: np.ndarray):
        """A pointer to the reals of ``array`` (which must have the build's dtype)."""
        assert array.dtype == self.dtype, (array.dtype, self.dtype)
        return array.ctypes.data_as(ctypes.POINTER(self._real))

    def _stage(self, *arrays: np.ndarray) -> tuple[tuple[np.ndarray, ...], list[tuple[np.ndarray, np.ndarray]]]:
        """The arrays as the build's dtype: themselves (double build), or float32 copies and the
        (original, copy) pairs to convert at every call (single build, float64 arrays)."""
        staged, pairs = [], []
        for array in arrays:
            if array.dtype == self.dtype:
                staged.append(array)
            else:
                copy = np.zeros(array.shape, self.dtype)
                staged.append(copy)
                pairs.append((array, copy))
        return tuple(staged), pairs

    def _state(self, x) -> np.ndarray:
        x = np.ascontiguousarray(x, dtype=self.dtype)
        if x.shape != (self.nx,):
            raise ValueError(f"x must have shape ({self.nx},), got {x.shape}")
        return x

    # -- the generated functions -----------------------------------------------------------
    def _call(self, function: str, x, theta, *shapes):
        """``function`` at state x: the Python module's, or the C one into new arrays of
        ``shapes``; a status other than 0 is a :class:`StateError`."""
        if self.backend == "python":
            try:
                return getattr(self._py, function)(x, theta)
            except self._py.StateError as exc:
                raise StateError(exc.code, str(exc)) from None
        x, theta = self._state(x), self._theta(theta)
        outs = [np.empty(shape, self.dtype) for shape in shapes]
        code = getattr(self._lib, f"{self.name}_{function}")(self._ptr(x), self._ptr(theta),
                                                             *(self._ptr(out) for out in outs))
        if code:
            raise StateError(code, _MESSAGES.get(code, f"status {code}"))
        return outs[0] if len(outs) == 1 else tuple(outs)

    def _call_batch(self, function: str, X, theta, return_status: bool, *shapes):
        """``function`` for states X (N, NX): the Python module's, or the C batch one; rows of
        states that cannot be evaluated are NaN (their codes with ``return_status``)."""
        if self.backend == "python":
            return getattr(self._py, function)(X, theta, return_status=return_status)
        X = np.ascontiguousarray(X, dtype=self.dtype)
        if X.ndim != 2 or X.shape[1] != self.nx:
            raise ValueError(f"X must have shape (N, {self.nx}), got {X.shape}")
        n = X.shape[0]
        theta = self._theta(theta)
        outs = [np.empty((n, *shape), self.dtype) for shape in shapes]
        status = np.zeros(n, dtype=np.intc)
        getattr(self._lib, f"{self.name}_{function}")(
            n, self._ptr(X), self._ptr(theta), *(self._ptr(out) for out in outs),
            status.ctypes.data_as(ctypes.POINTER(ctypes.c_int)))
        for out in outs:
            out[status != 0] = np.nan
        outs = outs[0] if len(outs) == 1 else tuple(outs)
        return (*(outs if isinstance(outs, tuple) else (outs,)), status.astype(int)) if return_status else outs

    def _bound(self, function: str, x: np.ndarray, theta: np.ndarray, *outs: np.ndarray):
        """A zero-argument callable that evaluates ``function`` at the current contents of x
        and θ into ``outs`` (views shaped as the Python module returns them) and returns the
        status code: the C function on the arrays' memory, or the Python module's."""
        if self.backend == "c":
            fn = getattr(self._lib, f"{self.name}_{function}")
            (x_, theta_), inputs = self._stage(x, theta)
            staged, outputs = self._stage(*outs)
            pointers = tuple(self._ptr(a) for a in (x_, theta_, *staged))
            if not inputs and not outputs:
                return lambda: fn(*pointers)

            def converted() -> int:  # a single build called with float64 arrays
                for original, copy in inputs:
                    copy[...] = original
                code = fn(*pointers)
                for original, copy in outputs:
                    original[...] = copy
                return code

            return converted
        module = self._py
        evaluate = getattr(module, function)

        def call() -> int:
            try:
                values = evaluate(x, theta)
            except module.StateError as exc:
                return exc.code
            for out, value in zip(outs, values if len(outs) > 1 else (values,)):
                out[:] = value
            return 0

        return call

    def qp_setup(self, x, theta=None) -> tuple[np.ndarray, np.ndarray]:
        """A (NC, NU) and b (NC) at state x; raises :class:`StateError` where it cannot."""
        self._need("qp_setup")
        return self._call("qp_setup", x, theta, (self.nc, self.nu), (self.nc,))

    def psi(self, x, theta=None) -> np.ndarray:
        """The value of every ψ_i at state x."""
        self._need("psi")
        return self._call("psi", x, theta, (self.nc,))

    def cost_terms(self, x, theta=None) -> tuple[np.ndarray, np.ndarray]:
        """c (NK, NU) and d (NK) of the cost terms at state x, e_k = c_k·u + d_k; raises
        :class:`StateError` where it cannot. Empty arrays for an objective without cost terms."""
        self._need("qp_setup")
        if not self.nk:
            return np.zeros((0, self.nu)), np.zeros(0)
        return self._call("cost_terms", x, theta, (self.nk, self.nu), (self.nk,))

    def bind_cost(self, x: np.ndarray, theta: np.ndarray, c: np.ndarray, d: np.ndarray):
        """A zero-argument callable that evaluates the cost terms' c (NK·NU, row-major) and d
        (NK) at the current contents of ``x`` and ``theta`` into the given arrays and returns the
        status code; like :meth:`bind`, for a control loop (only for objectives with cost terms)."""
        self._need("qp_setup")
        if not self.nk:
            raise ValueError(f"{self.name} has no cost terms (sc.minimize)")
        self._check_arrays(("x", x, self.nx), ("theta", theta, self.np), ("c", c, self.nk * self.nu),
                           ("d", d, self.nk))
        return self._bound("cost_terms", x, theta, c.reshape(self.nk, self.nu), d)

    def qp_setup_batch(self, X, theta=None, return_status: bool = False):
        """A (N, NC, NU) and b (N, NC) for states X (N, NX); failed rows are NaN."""
        self._need("qp_setup")
        return self._call_batch("qp_setup_batch", X, theta, return_status, (self.nc, self.nu), (self.nc,))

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
        u = np.empty(self.nu, self.dtype)
        keep = None if u_nom is None else np.ascontiguousarray(u_nom, dtype=self.dtype)  # alive for the call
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
        X = np.ascontiguousarray(X, dtype=self.dtype)
        if X.ndim != 2 or X.shape[1] != self.nx:
            raise ValueError(f"X must have shape (N, {self.nx}), got {X.shape}")
        n = X.shape[0]
        U = np.empty((n, self.nu), self.dtype)
        status = np.zeros(n, dtype=np.intc)
        keep = None if U_nom is None else np.ascontiguousarray(U_nom, dtype=self.dtype).reshape(n, self.nu)
        nominal = None if keep is None else self._ptr(keep)  # keep: alive for the call
        function = "control_batch"
        if theta is not None and np.ndim(theta) == 2:
            theta = np.ascontiguousarray(theta, dtype=self.dtype)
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
        for name, array, shape, dtype in (("X", X, (n, self.nx), np.float64),
                                          ("theta", theta, (n, self.np), np.float64),
                                          ("U", U, (n, self.nu), np.float64), ("status", status, (n,), np.intc)):
            if array.shape != shape or array.dtype != dtype or not array.flags.c_contiguous:
                raise ValueError(f"{name} must be a C-contiguous {np.dtype(dtype).name} array of shape {shape}")
        if U_nom is not None and (U_nom.shape != (n, self.nu) or not U_nom.flags.c_contiguous):
            raise ValueError(f"U_nom must be a C-contiguous array of shape {(n, self.nu)}")
        fn = getattr(self._lib, f"{self.name}_control_batch_theta")
        (X_, theta_, *U_nom_), inputs = self._stage(X, theta, *(() if U_nom is None else (U_nom,)))
        (U_,), outputs = self._stage(U)
        args = (n, self._ptr(X_), self._ptr(theta_), self._ptr(U_nom_[0]) if U_nom_ else None, self._ptr(U_),
                status.ctypes.data_as(ctypes.POINTER(ctypes.c_int)))

        def control() -> None:
            for original, copy in inputs:  # a single build: float64 in, float32 to C, and back
                copy[...] = original
            fn(*args)
            for original, copy in outputs:
                original[...] = copy

        return control

    def bind_control(self, x: np.ndarray, theta: np.ndarray, u: np.ndarray):
        """A zero-argument callable running ``<name>_control`` at the current contents of x and
        theta (J = ‖u‖²) into ``u``; it returns (status, max_slack). The allocation-free path."""
        self._need_c("bind_control")
        self._need("qp_setup")
        fn = getattr(self._lib, f"{self.name}_control")
        info = self._Info()
        (x_, theta_), inputs = self._stage(x, theta)
        (u_,), outputs = self._stage(u)
        px, pt, pu, pinfo = self._ptr(x_), self._ptr(theta_), self._ptr(u_), ctypes.byref(info)
        if not inputs and not outputs:
            def control() -> tuple[int, float]:
                return fn(px, pt, None, pu, pinfo), info.max_slack

            return control

        def converted() -> tuple[int, float]:  # a single build: float64 in, float32 to C, and back
            for original, copy in inputs:
                copy[...] = original
            code = fn(px, pt, None, pu, pinfo)
            for original, copy in outputs:
                original[...] = copy
            return code, info.max_slack

        return converted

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
        if self.precision != "double":
            raise ValueError(f"{self.name} is a single-precision build: the simulator core calls a double <name>_psi")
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
        return (self._bound("qp_setup", x, theta, A.reshape(self.nc, self.nu), b),
                self._bound("psi", x, theta, psi))

    # -- the human models ------------------------------------------------------------------
    def human_accel(self, x, theta=None) -> np.ndarray:
        """f (NH): every human's model acceleration at state x, in the order of ``humans``.

        Raises :class:`StateError` where it cannot (non-finite x or θ, a human's bumper gap
        to its leader ≤ 0, non-finite f)."""
        return self._call("human_accel", x, theta, (self.nh,))

    def human_accel_batch(self, X, theta=None, return_status: bool = False):
        """f (N, NH) for states X (N, NX); rows of states that cannot be evaluated are NaN, and
        with ``return_status`` the code of every state (0 or an ERR_* code) is returned too."""
        return self._call_batch("human_accel_batch", X, theta, return_status, (self.nh,))

    def bind_human_accel(self, x: np.ndarray, theta: np.ndarray, f: np.ndarray):
        """A zero-argument callable that evaluates f at the current contents of ``x`` and
        ``theta`` into ``f`` and returns the status code (0 or an ERR_* code): the
        allocation-free path for a simulator loop.

        The arrays must be C-contiguous float64 of NX, NP and NH entries and stay alive (and in
        place) as long as the callable is used.
        """
        self._check_arrays(("x", x, self.nx), ("theta", theta, self.np), ("f", f, self.nh))
        return self._bound("human_accel", x, theta, f)

    def __repr__(self) -> str:
        return (f"<CompiledObjective {self.name} ({self.backend}) nx={self.nx} nu={self.nu} "
                f"nc={self.nc} nh={self.nh}>")

