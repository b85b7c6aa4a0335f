"""Random states and parameter vectors that respect a compiled objective's manifest."""
from __future__ import annotations

import numpy as np


def random_states(manifest: dict, n: int, rng: np.random.Generator) -> np.ndarray:
    """n states in which every car's bumper gap to its leader is positive.

    Cars without a leader are placed anywhere in [-50, 50] m; followers between 0.5 m and 60 m
    (bumper gap) behind their leader. Speeds U(0, 40) m/s, measured accelerations U(-4, 3).
    """
    ell = manifest["ell"]
    cars = {c["name"]: c for c in manifest["cars"]}
    index = {name: i for i, name in enumerate(manifest["state"])}
    X = np.empty((n, len(index)))
    placed: set[str] = set()
    while len(placed) < len(cars):
        for name, car in cars.items():
            leader = car["leader"]
            if name in placed or (leader is not None and leader not in placed):
                continue
            if leader is None:
                p = rng.uniform(-50.0, 50.0, n)
            else:
                p = X[:, index[f"p_{leader}"]] - ell - rng.uniform(0.5, 60.0, n)
            X[:, index[f"p_{name}"]] = p
            X[:, index[f"v_{name}"]] = rng.uniform(0.0, 40.0, n)
            X[:, index[f"a_{name}"]] = rng.uniform(-4.0, 3.0, n)
            placed.add(name)
    return X


def random_theta(manifest: dict, rng: np.random.Generator) -> np.ndarray:
    """The defaults, each scaled by U(0.8, 1.2)."""
    defaults = np.array([p["default"] for p in manifest["params"]], dtype=float)
    return defaults * rng.uniform(0.8, 1.2, defaults.shape)


def bound_states(manifest: dict, n: int, rng) -> np.ndarray:
    """Random states whose robots are at, or just past, a speed limit (the box's bounds active
    or crossed: v_min = 0 and v_max = 35, ±0.5 m/s and ±1 mm/s)."""
    X = random_states(manifest, n, rng)
    speeds = [manifest["state"].index(f"v_{u[2:]}") for u in manifest["controls"]]
    limits = manifest["limits"]
    choices = np.array([limits["v_min"], limits["v_max"], limits["v_min"] - 0.5, limits["v_max"] + 0.5,
                        limits["v_min"] + 1e-3, limits["v_max"] - 1e-3])
    X[:, speeds] = rng.choice(choices, (n, len(speeds)))
    return X
