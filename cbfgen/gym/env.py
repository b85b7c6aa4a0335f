"""``cbfgen/Influence-v0``: one scenario as a Gymnasium environment, the CBF QP as an action filter.

The agent chooses the robots' *nominal* accelerations; each step the objective's CBF QP (docs/design.md
§4) is solved with J = ‖u − action‖² at the state the cars decide on, and its u is applied — the
least change to the action that keeps A(x) u ≥ b(x) and the robots' limits (or, when that is
infeasible, the relaxed QP's). The world then steps by the simulator's own tick (docs/design.md §2).
"""
from __future__ import annotations

from typing import Callable

import gymnasium
import numpy as np
from gymnasium import spaces

from cbfgen.gym.render import RENDER_MODES, EpisodeRenderer, check_render_mode
from cbfgen.gym.trials import StepResult, Trials, load_scenario

__all__ = ["InfluenceEnv", "default_reward", "spaces_of"]


def default_reward(state: np.ndarray, u: np.ndarray, info: dict) -> float:
    """The negative filter correction −‖u_filter − action‖₂ (0 when the action was safe).

    Parameters
    ----------
    state : (3N,) array
        The state after the step.
    u : (R,) array
        The robots' applied accelerations.
    info : dict
        The step's info (``info["correction"]``).
    """
    return -float(info["correction"])


def spaces_of(trials: Trials) -> tuple[spaces.Box, spaces.Box]:
    """The observation space (the state, unbounded) and the action space (the robots'
    accelerations within docs/design.md §4's limits) of one environment."""
    observation = spaces.Box(-np.inf, np.inf, shape=(trials.nx,), dtype=np.float64)
    action = spaces.Box(trials.limits.a_min, trials.limits.a_max, shape=(trials.nu,), dtype=np.float64)
    return observation, action


def _objects(items: list) -> np.ndarray:
    """A (B,) object array of ``items`` (strings, lists), one per trial."""
    out = np.empty(len(items), dtype=object)
    for b, item in enumerate(items):
        out[b] = item
    return out


def step_infos(trials: Trials, result: StepResult, action: np.ndarray) -> dict[str, np.ndarray]:
    """The infos of every trial's step, each key an array over the trials (a vector
    environment's infos; one environment's info is row 0 of each)."""
    return {"u": result.u, "u_filter": result.u_filter, "action": action,
            "correction": np.linalg.norm(result.u_filter - action, axis=1),
            "filtered": np.full(trials.B, trials.filter), "mode": _objects(result.mode), "psi": result.psi,
            "lane_changes": _objects(result.lane_changes), "collisions": _objects(result.collisions),
            "lanes": trials.lanes(), "t": trials.k * trials.dt}


def reset_infos(trials: Trials) -> dict[str, np.ndarray]:
    """The infos of a reset, arrays over the trials: ψ, the lanes, t = 0 and the manifest's
    names of the state, the controls and the constraints."""
    B = trials.B
    return {"psi": trials.psi(), "lanes": trials.lanes(), "t": np.zeros(B),
            "state_names": _objects([list(trials.state_names) for _ in range(B)]),
            "control_names": _objects([list(trials.control_names) for _ in range(B)]),
            "constraint_names": _objects([list(trials.constraint_names) for _ in range(B)])}


def row(infos: dict[str, np.ndarray], b: int) -> dict:
    """Trial b's info from batched infos (numpy scalars as Python numbers)."""
    return {k: v[b].item() if isinstance(v[b], np.generic) else v[b] for k, v in infos.items()}


class InfluenceEnv(gymnasium.Env):
    """A scenario of cbfgen with the robots' CBF QP as an action filter.

    Parameters
    ----------
    objective : str, path or Scenario
        An objective file with ``sc.simulate(...)`` (``"objectives/m1.py"``) or a scenario.
    scenario : str, optional
        Which scenario of a file that defines several.
    horizon_s : float, optional
        Episode length in simulated seconds (default: the scenario's horizon); the episode is
        truncated after ``round(horizon_s / dt)`` steps.
    noise : bool or NoiseConfig, optional
        docs/design.md §7's noise, as ``cbfgen simulate --noise`` (True: the defaults), drawn from the
        episode's generator.
    filter : bool
        True (default): apply the filter's u. False: apply the action as given (clipped to the
        acceleration limits) and only report the filter (its u, mode and correction).
    reward_fn : callable, optional
        ``reward_fn(state, u, info) -> float`` (default :func:`default_reward`).
    generated : {"c", "python"}
        Which generated code evaluates A, b and ψ.
    qp : {"clarabel", "c"}
        Who solves the QP: Clarabel (docs/design.md §4) or the generated C controller.
    cache_dir : path, optional
        cbfgen's compile cache.
    render_mode : {None, "rgb_array", "human"}
        ``"rgb_array"``: :meth:`render` returns the frame ``cbfgen simulate --animate`` would draw
        (the road, the cars by kind, the filter's mode, ψ so far); ``"human"``: each step shows it
        in a window (none opens without a display: a warning, nothing fails).
    render_width : int
        Width of a rendered frame in pixels (default 640).

    Notes
    -----
    Observation: the state vector x = (p, v, a) of every car in the order of the compiled
    objective's manifest (``info["state_names"]`` at reset, :attr:`state_names`). Action: the
    robots' nominal accelerations (m/s², in the order of :attr:`control_names`) in [a_min, a_max]; an action
    outside is clipped first. ``info`` of a step: ``u`` (applied), ``u_filter``, ``action``,
    ``correction`` (‖u_filter − action‖₂), ``mode`` ("hard", "relaxed" or "fallback"), ``psi``,
    ``lane_changes``, ``collisions``, ``lanes`` and ``t``. Terminated: a collision. Truncated:
    the horizon. ``reset(seed=s)`` makes the episode's draws those of ``cbfgen simulate --seed s``;
    ``reset(options={"p": {...}, "v": {...}})`` sets initial positions and speeds by car name.
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 100}

    def __init__(self, objective, scenario: str | None = None, horizon_s: float | None = None, noise=None,
                 filter: bool = True, reward_fn: Callable | None = None, generated: str = "c",
                 qp: str = "clarabel", cache_dir=None, render_mode: str | None = None, render_width: int = 640):
        check_render_mode(render_mode)
        self.trials = Trials(load_scenario(objective, scenario), 1, horizon_s, noise, filter, generated, qp,
                             cache_dir)
        # a frame per step in real time (RecordVideo's frame rate)
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self.trials.dt)}
        self.render_mode = render_mode
        self._renderer = EpisodeRenderer(self.trials, render_width) if render_mode else None
        self.reward_fn = reward_fn or default_reward
        self.observation_space, self.action_space = spaces_of(self.trials)
        self.state_names, self.control_names = self.trials.state_names, self.trials.control_names
        self.constraint_names = self.trials.constraint_names
        self._started = False

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode at the scenario's initial state (or ``options``' positions and
        speeds); returns the state and :func:`reset_infos`' row."""
        super().reset(seed=seed)
        obs = self.trials.start(np.ones(1, dtype=bool), [self.np_random], [options])
        self._started = True
        info = row(reset_infos(self.trials), 0)
        if self._renderer is not None:
            self._renderer.reset()
            self._renderer.record(0.0, obs[0], info["lanes"], info["psi"])
            if self.render_mode == "human":
                self._renderer.show(self.trials.scenario.name)
        return obs[0], info

    def step(self, action):
        """One tick: filter the action, apply u, step the world.

        Raises
        ------
        ValueError
            For an action of the wrong shape or with a NaN or infinite entry.
        """
        if not self._started:
            raise RuntimeError("no episode to step: call reset() (first, and after the horizon)")
        a = self.trials.check_action(action, batched=False)
        result = self.trials.step(a)
        info = row(step_infos(self.trials, result, a), 0)
        reward = float(self.reward_fn(result.obs[0], result.u[0], info))
        terminated = bool(result.collisions[0])
        truncated = bool(self.trials.k[0] >= self.trials.steps)
        self._started = not truncated  # after a collision the world may go on; after the horizon, not
        if self._renderer is not None:
            self._renderer.record(info["t"], result.obs[0], info["lanes"], info["psi"], info["mode"],
                                  info["lane_changes"])
            if self.render_mode == "human":
                self._renderer.show(self.trials.scenario.name)
        return result.obs[0], reward, terminated, truncated, info

    def render(self):
        """The current state drawn (``render_mode="rgb_array"``: an (H, W, 3) uint8 array), or
        shown in a window (``"human"``: None). Without a render mode: None, with Gymnasium's
        warning."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() without a render_mode: pass render_mode='rgb_array' or 'human' to "
                                  "gymnasium.make")
            return None
        if self.render_mode == "human":
            self._renderer.show(self.trials.scenario.name)
            return None
        return self._renderer.frame()

    def close(self):
        """Close the window of ``render_mode="human"``, if one opened."""
        if self._renderer is not None:
            self._renderer.close()
        super().close()
