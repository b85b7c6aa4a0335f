"""The noise of docs/design.md §7 in a run: each human's true parameters drawn once, and N(0, σ) on every
applied acceleration, every draw from the trial's own ``numpy.random.Generator``.

A trial's draws come in this order: the IDM parameters of every human (:func:`draw_human_params`,
each human's by :func:`draw_idm_params`, the one draw of a human's true IDM parameters),
then the parameters a :class:`cbfgen.UserModel` declares ``noise=`` for
(:func:`draw_model_params`), then the acceleration noise (:class:`NoiseStream`);
:func:`draw_run_noise` makes them for a scenario's trials. A user model without ``noise=`` draws
nothing, so it leaves every other draw where it was.

Every run's acceleration noise is a :class:`NoiseStream` per trial, gathered into the (trials,
cars) rows the core adds by :class:`NoiseBlocks`: scenarios, batches, the gym environments,
``cbfgen traffic`` and the flow study. An engine that drives some humans by its own model adds
their noise to what it did with :func:`cbfgen.engines.external.add_speed_noise`.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

import numpy as np

from cbfgen.model import IDM_PARAMS
from cbfgen.sim.config import NoiseConfig
from cbfgen.sim.core import BACKGROUND

if TYPE_CHECKING:  # annotations only
    from cbfgen.sim.world import World

__all__ = ["draw_human_params", "draw_idm_params", "draw_model_params", "NoiseStream", "NoiseBlocks",
           "PARAM_FLOORS", "SIMULATOR_DRAW_ORDER",
           "draw_run_noise"]

#: The lowest true value of each IDM parameter (a draw below it is raised to it): positive
#: T, a_max, b_max, s0 ≥ 0; v0 is not clipped.
PARAM_FLOORS = {"v0": -np.inf, "T": 0.1, "s0": 0.0, "a_max": 0.1, "b_max": 0.1}
#: The order in which :func:`draw_human_params` draws a human's parameters (part of every seeded
#: run's numbers, so it stays as it is).
SIMULATOR_DRAW_ORDER = ("s0", "v0", "a_max", "b_max", "T")


def draw_idm_params(nominal: Mapping[str, float], noise: NoiseConfig, rng: np.random.Generator,
                    order: Sequence[str] = SIMULATOR_DRAW_ORDER) -> dict[str, float]:
    """One human's true IDM parameters: docs/design.md §7's ``nominal + N(0, σ)`` per parameter.

    Parameters
    ----------
    nominal : mapping of str to float
        The nominal value of each of :data:`~cbfgen.model.IDM_PARAMS`.
    noise : NoiseConfig
        σ of each parameter (its attribute of that name).
    rng : numpy.random.Generator
        One normal draw per parameter, in ``order``.
    order : sequence of str
        The order of the draws, a permutation of IDM_PARAMS: each caller keeps its own, which
        its seeded numbers depend on (the simulator's :data:`SIMULATOR_DRAW_ORDER`; the flow
        study draws in IDM_PARAMS order).

    Returns
    -------
    dict of str to float
        Every parameter's ``max(nominal + draw, floor)`` (:data:`PARAM_FLOORS`), in IDM_PARAMS order.
    """
    if sorted(order) != sorted(IDM_PARAMS):
        raise ValueError(f"the draw order must be a permutation of {IDM_PARAMS}, got {tuple(order)}")
    drawn = {name: nominal[name] + rng.normal(0.0, getattr(noise, name)) for name in order}
    return {name: max(drawn[name], PARAM_FLOORS[name]) for name in IDM_PARAMS}


def draw_human_params(params: dict, humans: np.ndarray, noise: NoiseConfig, rng: np.random.Generator) -> None:
    """Perturb each human's true IDM parameters once, in place (the controller keeps the
    nominal ones): :func:`draw_idm_params` per human in car order (s0, v0, a_max, b_max, T)."""
    for i in humans:
        for name, value in draw_idm_params({k: params[k][i] for k in IDM_PARAMS}, noise, rng).items():
            params[name][i] = value


def draw_model_params(noisy, rng: np.random.Generator) -> dict[str, float]:
    """The true values of the user-model parameters with declared noise (the controller keeps
    the defaults).

    Parameters
    ----------
    noisy : sequence of (str, float, float, float)
        ``(θ name, default, σ, floor)`` per noisy parameter, in car order and, within a car, in
        the order its model declares its parameters (:attr:`cbfgen.sim.world.World.model_noise`).
    rng : numpy.random.Generator
        The trial's generator, after :func:`draw_human_params`.

    Returns
    -------
    dict of str to float
        θ name → ``max(default + N(0, σ), floor)``, one draw each, in the order given.
    """
    return {name: float(max(default + rng.normal(0.0, sd), floor)) for name, default, sd, floor in noisy}


class NoiseStream:
    """One trial's acceleration noise, N(0, σ) per car per step, drawn from ``rng`` in blocks of
    steps: the same numbers, in the same order, as drawing step by step.

    Parameters
    ----------
    rng : numpy.random.Generator
        The trial's generator (after its parameter draws).
    sd : float
        σ (m/s²).
    width : int
        Draws per step: one per human (then per background car, with ``background``) of a
        scenario, one per human of a flow trial, one per *car* of a ``cbfgen traffic`` run.
    steps : int
    keep : int array, optional
        The columns of each step's ``width`` draws that the run uses (:attr:`width` is then
        ``keep.size``): ``cbfgen traffic`` draws for every car whatever its kind and keeps the
        humans', so that runs at different robot shares share the draws.
    """

    BLOCK_STEPS = 1024

    def __init__(self, rng: np.random.Generator, sd: float, width: int, steps: int, keep: np.ndarray | None = None):
        self.rng, self.sd, self.steps, self.drawn = rng, sd, steps, int(width)
        self.keep = None if keep is None else np.asarray(keep, dtype=np.intp)
        self.width = self.drawn if self.keep is None else self.keep.size
        self._block, self._first = np.empty((0, self.width)), 0
        # Each block is drawn into the same buffers: a fresh array of megabytes per block was
        # fresh pages (faults) every 1,024 steps, a tenth of a cbfgen traffic step.
        self._drawn_buffer: np.ndarray | None = None
        self._kept_buffer: np.ndarray | None = None

    def row(self, k: int) -> np.ndarray:
        """The draws of step k (steps are read in order; the row is valid until the next block)."""
        if k - self._first >= len(self._block):
            self._first = k
            self._block = self._draw(min(self.BLOCK_STEPS, self.steps - k))
        return self._block[k - self._first]

    def _draw(self, size: int) -> np.ndarray:
        """The next ``size`` steps' draws, (size, width): ``rng.normal(0, sd, (size, drawn))``'s
        numbers (σ·z of the same standard normals), the kept columns."""
        if self._drawn_buffer is None:
            self._drawn_buffer = np.empty((self.BLOCK_STEPS, self.drawn))
            self._kept_buffer = self._drawn_buffer if self.keep is None else np.empty((self.BLOCK_STEPS, self.width))
        drawn, kept = self._drawn_buffer[:size], self._kept_buffer[:size]
        self.rng.standard_normal(out=drawn)
        if self.keep is not None:
            np.take(drawn, self.keep, axis=1, out=kept)
        kept *= self.sd
        return kept

    def rows(self, k: int, size: int) -> np.ndarray:
        """(size, width): the draws of steps k … k + size − 1 (read in order, as :meth:`row`)."""
        out = np.empty((size, self.width))
        j = 0
        while j < size:
            self.row(k + j)  # the block that holds step k + j
            start = k + j - self._first
            n = min(size - j, len(self._block) - start)
            out[j:j + n] = self._block[start:start + n]
            j += n
        return out


class NoiseBlocks:
    """The acceleration noise of B trials as (B, width) rows, one per step, what the core adds to
    the composed accelerations (:meth:`cbfgen.sim.core.Traffic.compose`): each trial's own
    :class:`NoiseStream`, gathered in blocks of steps.

    Parameters
    ----------
    streams : list of NoiseStream (or objects with its ``row``, ``rows``, ``width``)
        One per trial.
    steps : int
    columns : list of int arrays, optional
        Where each trial's draws go in its row, when the trials' noisy cars differ (the flow
        study: its humans' slots); the other entries are 0. Default: the stream's draws are the
        row.
    width : int, optional
        The row's width with ``columns`` (default: the streams' width).
    """

    def __init__(self, streams: list, steps: int, columns: list[np.ndarray] | None = None,
                 width: int | None = None):
        self.streams, self.steps, self.columns = streams, steps, columns
        self.width = streams[0].width if width is None else int(width)
        self._block, self._first = np.empty((0, len(streams), self.width)), 0

    def row(self, k: int) -> np.ndarray:
        """(B, width): the draws of step k (steps are read in order)."""
        if k - self._first >= len(self._block):
            size = min(NoiseStream.BLOCK_STEPS, self.steps - k)
            B = len(self.streams)
            if self.columns is None:
                # the last block's buffer again when the size is the same (fresh pages cost, above)
                block = self._block if self._block.shape == (size, B, self.width) else np.empty((size, B, self.width))
                for b, stream in enumerate(self.streams):
                    block[:, b] = stream.rows(k, size)
            else:
                block = np.zeros((size, B, self.width))
                for b, (stream, columns) in enumerate(zip(self.streams, self.columns)):
                    block[:, b, columns] = stream.rows(k, size)  # the draws of row(k), row(k + 1), …
            self._block, self._first = block, k
            self._address, self._stride = block.ctypes.data, block.strides[0]
        return self._block[k - self._first]

    def address(self, k: int) -> int:
        """The memory address of :meth:`row` ``(k)`` (for the core, without an array object)."""
        self.row(k)
        return self._address + (k - self._first) * self._stride


def draw_run_noise(worlds: list[World], rngs: list[np.random.Generator], noise: NoiseConfig | None,
                   steps: int) -> list[NoiseStream] | None:
    """Each scenario trial's noise draws, in docs/design.md §7's order: its humans' IDM parameters and its
    user models' declared ones (made now, in place, into the worlds; the core re-reads them), then
    its acceleration noise stream of ``steps`` steps (humans, then background cars with
    ``noise.background``). None without noise (nothing is drawn)."""
    if noise is None:
        return None
    streams = []
    for world, rng in zip(worlds, rngs):
        draw_human_params(world.params, world.human_idx, noise, rng)
        world.model_theta = draw_model_params(world.model_noise, rng)  # after IDM's: theirs unchanged
        width = world.human_idx.size + (int(np.sum(world.kind == BACKGROUND)) if noise.background else 0)
        streams.append(NoiseStream(rng, noise.accel, width, steps))
    worlds[0].prepare()
    return streams
