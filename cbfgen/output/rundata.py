"""A run's outputs as data to draw: what the animation, the viewer page and the Gymnasium render
modes read.

Everything here is built from a run's *outputs*, never from the run loop: a scenario run from its
``trajectory.csv`` and ``summary.json`` (or the equivalent :class:`cbfgen.sim.SimulationResult`),
a traffic run from its ``trajectory.npz`` and ``summary.json`` (or a ``TrafficResult``). This
module sits in the bottom layer, so the results are read by their attributes (duck typing)
rather than imported.

A folder that is not a run's output, or whose trajectory is missing or cannot be read, raises
:class:`RunDataError` (a ``ValueError``) with one line that names the file.
"""
from __future__ import annotations

import csv
import io
import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cbfgen.output.fields import LANE_WIDTH_M, MODE_NAMES

__all__ = ["MODE_NAMES", "KINDS", "LANE_WIDTH_M", "RunDataError", "ScenarioRun", "TrafficRun", "load_runs",
           "scenario_run", "traffic_run"]

#: The kinds of car, in the order of their codes in the page's data.
KINDS = ("robot", "human", "background")


class RunDataError(ValueError):
    """A folder that is not a run's output, or a trajectory that cannot be read (one line)."""


@dataclass
class ScenarioRun:
    """One scenario run (a trial), as ``trajectory.csv`` holds it.

    Attributes
    ----------
    name : str
        What the chooser of the page calls it (the folder's name, or ``trial <i>``).
    t : (S,) array
    names, kinds : list of str
        The cars in the trajectory's order; each kind one of :data:`KINDS`.
    p, v, a : (S, N) arrays
    lane : (S, N) int array
        Lane 1 is the leftmost.
    psi : (S, C) array
    constraint_names : list of str
    mode : (S,) int array
        :data:`MODE_NAMES` codes of the step starting at each sample (-1 on the last).
    lane_changes : list of dict
        ``{"car", "t", "from", "to"}``.
    ell : float
        The cars' length (m).
    lanes : int
        Lanes of the road (at least the highest lane a car is in).
    summary : dict
        ``summary.json``.
    """

    name: str
    t: np.ndarray
    names: list
    kinds: list
    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    lane: np.ndarray
    psi: np.ndarray
    constraint_names: list
    mode: np.ndarray
    lane_changes: list = field(default_factory=list)
    ell: float = 5.0
    lanes: int = 1
    summary: dict = field(default_factory=dict)


@dataclass
class TrafficRun:
    """One ``cbfgen traffic`` run, as ``trajectory.npz`` holds it.

    Attributes
    ----------
    name : str
    t : (S,) array
    p, v : (S, N) float32 arrays
        Position on the ring, in [0, ring_m), and speed.
    lane : (S, N) int array
    controlled : (S, N) bool array
    kind : (N,) int array
        0 robot, 1 human (the core's codes).
    ring_m : float
    lanes : int
    dt : float
    summary : dict
    """

    name: str
    t: np.ndarray
    p: np.ndarray
    v: np.ndarray
    lane: np.ndarray
    controlled: np.ndarray
    kind: np.ndarray
    ring_m: float
    lanes: int
    dt: float
    summary: dict = field(default_factory=dict)
    ell: float = 5.0


def _kinds_of(names: list, summary: dict) -> list:
    """Each car's kind: from ``summary["cars"]`` (written since the viewer), else inferred for
    older outputs — humans are the cars with ``human_parameters``, a name starting with R a
    robot, any other a background car."""
    cars = summary.get("cars")
    if isinstance(cars, dict) and all(cars.get(n) in KINDS for n in names):
        return [cars[n] for n in names]
    humans = set(summary.get("human_parameters") or {})
    return ["human" if n in humans else "robot" if n.upper().startswith("R") else "background" for n in names]


def _read_json(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RunDataError(f"{path}: cannot be read as JSON: {exc}") from None
    if not isinstance(data, dict):
        raise RunDataError(f"{path}: not a run's summary (a JSON object)")
    return data


def _columns(path: Path) -> tuple[list[str], np.ndarray]:
    """The header and the numbers of a CSV trajectory (every row as wide as the header)."""
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise RunDataError(f"{path}: cannot be read: {exc}") from None
    rows = list(csv.reader(io.StringIO(text)))
    if len(rows) < 2:
        raise RunDataError(f"{path}: no rows (a header and at least one step are needed)")
    header, body = rows[0], rows[1:]
    for i, row in enumerate(body, start=2):
        if len(row) != len(header):
            raise RunDataError(f"{path}:{i}: {len(row)} fields where the header has {len(header)}")
    try:
        values = np.array(body, dtype=float)
    except ValueError as exc:
        raise RunDataError(f"{path}: not a number in the trajectory: {exc}") from None
    return header, values


def _scenario_from_csv(folder: Path, name: str) -> list[ScenarioRun]:
    path, summary_path = folder / "trajectory.csv", folder / "summary.json"
    summary = _read_json(summary_path) if summary_path.exists() else {}
    header, values = _columns(path)
    index = {h: i for i, h in enumerate(header)}
    names = [h[2:] for h in header if h.startswith("p_")]
    missing = [c for n in names for c in (f"v_{n}", f"lane_{n}") if c not in index]
    if "t" not in index or not names or missing:
        need = ", ".join(missing) if missing else "t and p_<car>"
        raise RunDataError(f"{path}: not a cbfgen trajectory (no column {need})")
    constraints = [h[4:] for h in header if h.startswith("psi_")]
    trials = values[:, index["trial"]].astype(int) if "trial" in index else np.zeros(len(values), dtype=int)
    runs = []
    for trial in np.unique(trials):  # a trajectory of several trials: one run each, in the chooser
        rows = values[trials == trial]
        col = lambda c: rows[:, index[c]]  # noqa: E731 - a column of this trial
        stack = lambda q: np.stack([col(f"{q}_{n}") for n in names], axis=1)  # noqa: E731
        lane = stack("lane").astype(int)
        a = stack("a") if all(f"a_{n}" in index for n in names) else np.zeros_like(lane, dtype=float)
        psi = np.stack([col(f"psi_{c}") for c in constraints], axis=1) if constraints else np.zeros((len(rows), 0))
        mode = col("mode").astype(int) if "mode" in index else np.full(len(rows), -1)
        if not np.isfinite(col("t")).all() or not np.isfinite(stack("p")).all():
            raise RunDataError(f"{path}: a time or position that is not a finite number")
        label = name if len(np.unique(trials)) == 1 else f"{name} trial {trial}"
        runs.append(ScenarioRun(label, col("t"), names, _kinds_of(names, summary), stack("p"), stack("v"), a, lane,
                                psi, constraints, mode, _lane_changes(summary, lane, col("t"), names),
                                float(summary.get("car_length_m", 5.0)), int(max(lane.max(), 1)), summary))
    return runs


def _lane_changes(summary: dict, lane: np.ndarray, t: np.ndarray, names: list) -> list:
    """The lane changes of the summary, or (without one) read off the lane columns."""
    listed = summary.get("lane_changes")
    if isinstance(listed, list) and all(isinstance(e, dict) and {"car", "t", "from", "to"} <= e.keys() for e in listed):
        return [{k: e[k] for k in ("car", "t", "from", "to")} for e in listed]
    changes = []
    for k, j in zip(*np.nonzero(np.diff(lane, axis=0))):
        changes.append({"car": names[j], "t": float(t[k + 1]), "from": int(lane[k, j]), "to": int(lane[k + 1, j])})
    return sorted(changes, key=lambda e: e["t"])


_NPZ_KEYS = ("t", "p", "v", "lane", "kind", "ring_m", "lanes", "dt")


def _traffic_from_npz(folder: Path, name: str) -> TrafficRun:
    path, summary_path = folder / "trajectory.npz", folder / "summary.json"
    summary = _read_json(summary_path) if summary_path.exists() else {}
    try:
        with np.load(path, allow_pickle=False) as npz:
            missing = [k for k in _NPZ_KEYS if k not in npz.files]
            if missing:
                raise RunDataError(f"{path}: not a cbfgen traffic trajectory (no array {', '.join(missing)})")
            d = {k: npz[k] for k in npz.files}
    except RunDataError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise RunDataError(f"{path}: cannot be read as a NumPy .npz: {exc}") from None
    t, p = np.asarray(d["t"], dtype=float), np.asarray(d["p"], dtype=np.float32)
    S, N = len(t), (p.shape[1] if p.ndim == 2 else -1)
    for key in ("p", "v", "lane"):
        if np.shape(d[key]) != (S, N):
            raise RunDataError(f"{path}: array {key} has shape {np.shape(d[key])}, expected ({S}, cars)")
    controlled = d.get("controlled", np.zeros((S, N), dtype=bool))
    return TrafficRun(name, t, p, np.asarray(d["v"], dtype=np.float32), np.asarray(d["lane"]).astype(int),
                      np.asarray(controlled, dtype=bool), np.asarray(d["kind"]).astype(int), float(d["ring_m"]),
                      int(d["lanes"]), float(d["dt"]), summary)


def _runs_in(folder: Path, name: str) -> list:
    if (folder / "trajectory.csv").is_file():
        return _scenario_from_csv(folder, name)
    if (folder / "trajectory.npz").is_file():
        return [_traffic_from_npz(folder, name)]
    return []


def load_runs(folder) -> list:
    """Every run of an output folder: the folder's own run (``trajectory.csv`` or
    ``trajectory.npz``, several trials of a CSV with a ``trial`` column), then the runs in its
    sub-folders (``out/scenarios/<name>/``, a traffic run's ``without_robots/``), one level down.

    Raises
    ------
    RunDataError
        For a folder that holds no run, a run's summary without its trajectory, or a
        trajectory that cannot be read.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise RunDataError(f"{folder}: no such folder (give the output folder of a cbfgen run)")
    for path in [folder, *sorted(p for p in folder.iterdir() if p.is_dir())]:
        if (path / "summary.json").is_file() and not any((path / f).is_file()
                                                         for f in ("trajectory.csv", "trajectory.npz")):
            raise RunDataError(f"{path}: trajectory.csv (or trajectory.npz) is missing beside summary.json")
    runs = own = _runs_in(folder, folder.name)
    for sub in sorted(p for p in folder.iterdir() if p.is_dir()):  # beside the folder's own run: folder/sub
        runs = runs + _runs_in(sub, f"{folder.name}/{sub.name}" if own else sub.name)
    if not runs:
        raise RunDataError(f"{folder}: not a run's output (no trajectory.csv or trajectory.npz in it or its "
                           "sub-folders)")
    return runs


def scenario_run(result, name: str | None = None) -> ScenarioRun:
    """A :class:`ScenarioRun` from a ``cbfgen.sim.SimulationResult`` (its attributes)."""
    mode = np.r_[np.asarray(result.mode, dtype=int), -1]
    changes = [{"car": e.car, "t": float(e.t), "from": int(e.from_lane), "to": int(e.to_lane)}
               for e in result.lane_changes]
    lane = np.asarray(result.lane).astype(int)
    return ScenarioRun(name or result.name, np.asarray(result.t, dtype=float), list(result.names), list(result.kinds),
                       np.asarray(result.p, dtype=float), np.asarray(result.v, dtype=float),
                       np.asarray(result.a, dtype=float), lane, np.asarray(result.psi, dtype=float),
                       list(result.constraint_names), mode, changes, float(result.ell), int(max(lane.max(), 1)),
                       dict(result.summary))


def traffic_run(result, name: str = "traffic") -> TrafficRun:
    """A :class:`TrafficRun` from a ``cbfgen.traffic.TrafficResult`` (its attributes)."""
    spec = result.spec
    return TrafficRun(name, np.asarray(result.t, dtype=float), np.asarray(result.p, dtype=np.float32),
                      np.asarray(result.v, dtype=np.float32), np.asarray(result.lane).astype(int),
                      np.asarray(result.controlled, dtype=bool), np.asarray(result.kind).astype(int),
                      float(spec.ring_m), int(spec.lanes), float(spec.dt), dict(result.summary))
