"""``cbfgen/Influence-v0`` as a vector environment: N episodes in lockstep on the batched core.

One :class:`cbfgen.sim.batch.BatchRun` moves every sub-environment: the humans' IDM, lane
changes, motion and collisions of a step are a few C calls for all of them, and with the C QP
(``qp="c"``) the sub-environments on the same topology are filtered in one
``<name>_control_batch`` call. Sub-environment i is the same episode as
:class:`cbfgen.gym.InfluenceEnv` reset with seed ``seed + i`` and given the same actions.
"""
from __future__ import annotations

from typing import Callable

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from cbfgen.gym.env import default_reward, reset_infos, row, spaces_of, step_infos
from cbfgen.gym.render import EpisodeRenderer
from cbfgen.gym.trials import Trials, load_scenario

__all__ = ["InfluenceVectorEnv"]


class InfluenceVectorEnv(VectorEnv):
    """``num_envs`` episodes of a scenario with the CBF QP as an action filter, batched.

    Parameters
    ----------
    num_envs : int
    objective, scenario, horizon_s, noise, filter, reward_fn, generated, qp, cache_dir
        As :class:`cbfgen.gym.InfluenceEnv`.
    autoreset_mode : AutoresetMode or str
        ``NEXT_STEP`` (default, Gymnasium's): the step after an episode ends resets that
        sub-environment (its action ignored, reward 0). ``SAME_STEP``: the step that ends it
        returns the new episode's first state, the last one in ``info["final_obs"]`` (and its
        info in ``info["final_info"]``). ``DISABLED``: reset ended sub-environments yourself with
        ``reset(options={"reset_mask": mask})``.
    render_mode : {None, "rgb_array"}
        ``"rgb_array"``: :meth:`render` returns a tuple of every sub-environment's frame, as
        Gymnasium's vector environments do (``gymnasium.wrappers.vector.HumanRendering`` tiles them
        in a window).
    render_width : int
        Width of each sub-environment's frame in pixels (default 640).

    Notes
    -----
    ``reset(seed=s)`` seeds sub-environment i with ``s + i`` (a list gives one seed each);
    ``options`` may hold ``reset_mask`` ((num_envs,) bool) and the initial ``p``, ``v`` (by car
    name) of the sub-environments it resets. Infos are Gymnasium's vector infos: every key of
    the single environment's info as an array over the sub-environments, with its ``_key``
    mask.
    """

    def __init__(self, num_envs: int, objective, scenario: str | None = None, horizon_s: float | None = None,
                 noise=None, filter: bool = True, reward_fn: Callable | None = None, generated: str = "c",
                 qp: str = "clarabel", cache_dir=None, autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
                 render_mode: str | None = None, render_width: int = 640):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array' (a tuple of the sub-environments' frames), "
                             f"got {render_mode!r}")
        if not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        self.autoreset_mode = AutoresetMode(autoreset_mode)
        self.metadata = {"autoreset_mode": self.autoreset_mode, "render_modes": ["rgb_array"]}
        self.num_envs = int(num_envs)
        self.trials = Trials(load_scenario(objective, scenario), self.num_envs, horizon_s, noise, filter, generated,
                             qp, cache_dir)
        self.reward_fn = reward_fn or default_reward
        self.metadata["render_fps"] = round(1.0 / self.trials.dt)
        self.render_mode = render_mode
        # one history and picture per sub-environment, only when rendering
        self._renderers = [EpisodeRenderer(self.trials, render_width) for _ in range(self.num_envs)] \
            if render_mode else None
        self.single_observation_space, self.single_action_space = spaces_of(self.trials)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.state_names, self.control_names = self.trials.state_names, self.trials.control_names
        self.constraint_names = self.trials.constraint_names
        self._rngs: list[np.random.Generator | None] = [None] * self.num_envs
        self._done = np.zeros(self.num_envs, dtype=bool)  # episodes that ended (NEXT_STEP: reset next)
        self._started = False

    # -- episodes ------------------------------------------------------------------------------
    def _start(self, mask: np.ndarray, options: dict | None) -> np.ndarray:
        """Start new episodes in the sub-environments of ``mask``; the state of all."""
        for b in np.flatnonzero(mask):
            if self._rngs[b] is None:  # never seeded: a seed from the vector environment's generator
                self._rngs[b] = seeding.np_random(int(self.np_random.integers(2**31)))[0]
        obs = self.trials.start(mask, self._rngs, [options if m else None for m in mask])
        self._done[mask] = False
        if self._renderers is not None:
            lanes, psi = self.trials.lanes(), self.trials.psi()
            for b in np.flatnonzero(mask):
                self._renderers[b].reset()
                self._renderers[b].record(0.0, obs[b], lanes[b], psi[b])
        return obs

    def reset(self, *, seed: int | list | None = None, options: dict | None = None):
        """Reset every sub-environment (or those of ``options["reset_mask"]``)."""
        options = dict(options or {})
        mask = np.asarray(options.pop("reset_mask", np.ones(self.num_envs, dtype=bool)), dtype=bool)
        if mask.shape != (self.num_envs,) or not mask.any():
            raise ValueError(f"reset_mask must be a ({self.num_envs},) bool array with at least one True")
        if not self._started and not mask.all():
            raise ValueError("the first reset must reset every sub-environment")
        if seed is not None:
            seeds = [seed + i for i in range(self.num_envs)] if isinstance(seed, (int, np.integer)) else list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"seed must be an int or {self.num_envs} seeds, got {len(seeds)}")
            super().reset(seed=int(seeds[0]))
            for b in np.flatnonzero(mask):
                self._rngs[b] = seeding.np_random(int(seeds[b]))[0]
        obs = self._start(mask, options)
        self._started = True
        return obs, _merge({}, reset_infos(self.trials), mask)

    # -- a step --------------------------------------------------------------------------------
    def step(self, actions):
        """One tick of every sub-environment (see ``autoreset_mode`` for ended episodes).

        Raises
        ------
        ValueError
            For actions of the wrong shape (``(num_envs, robots)``) or a NaN or infinite entry.
        """
        if not self._started:
            raise RuntimeError("call reset() before step()")
        trials, B = self.trials, self.num_envs
        a = trials.check_action(actions, batched=True)
        next_step = self.autoreset_mode is AutoresetMode.NEXT_STEP
        if self.autoreset_mode is AutoresetMode.DISABLED and self._done.any():
            raise RuntimeError(f"sub-environments {np.flatnonzero(self._done).tolist()} have ended: reset them with "
                               "reset(options={'reset_mask': mask}) first (autoreset_mode DISABLED)")
        rewards = np.zeros(B)
        terminated, truncated = np.zeros(B, dtype=bool), np.zeros(B, dtype=bool)
        infos: dict = {}
        stepping = ~self._done if next_step else np.ones(B, dtype=bool)
        if stepping.any():  # the ended sub-environments step too (the batch moves together); dropped
            result = trials.step(a)
            obs, step = result.obs, step_infos(trials, result, a)
            terminated[stepping] = [bool(c) for c, s in zip(result.collisions, stepping) if s]
            truncated[stepping] = trials.k[stepping] >= trials.steps
            if self.reward_fn is default_reward:
                rewards[stepping] = -step["correction"][stepping]
            else:
                for b in np.flatnonzero(stepping):
                    rewards[b] = float(self.reward_fn(obs[b], result.u[b], row(step, b)))
            ended = terminated | truncated
            if self._renderers is not None:
                for b in np.flatnonzero(stepping):
                    self._renderers[b].record(step["t"][b], obs[b], step["lanes"][b], step["psi"][b],
                                              step["mode"][b], step["lane_changes"][b])
            if self.autoreset_mode is AutoresetMode.SAME_STEP and ended.any():
                final = np.empty(B, dtype=object)
                for b in np.flatnonzero(ended):
                    final[b] = obs[b].copy()
                infos = {"final_obs": final, "_final_obs": ended.copy(), "final_info": _merge({}, step, ended),
                         "_final_info": ended.copy()}
                infos = _merge(infos, step, stepping & ~ended)
            else:
                infos = _merge(infos, step, stepping)
        ended = terminated | truncated
        fresh = self._done.copy() if next_step else ended if self.autoreset_mode is AutoresetMode.SAME_STEP else None
        if fresh is not None and fresh.any():
            obs = self._start(fresh, None)
            infos = _merge(infos, reset_infos(trials), fresh)
        self._done = ended
        return obs, rewards, terminated, truncated, infos


    def render(self):
        """Every sub-environment's current frame, a tuple of (H, W, 3) uint8 arrays
        (``render_mode="rgb_array"``); None without a render mode."""
        if self._renderers is None:
            return None
        return tuple(r.frame() for r in self._renderers)


def _merge(infos: dict, new: dict[str, np.ndarray], mask: np.ndarray) -> dict:
    """``infos`` with the rows ``mask`` of every key of ``new`` (arrays over the
    sub-environments) and their ``_key`` masks, as Gymnasium's vector infos."""
    for key, value in new.items():
        if key in infos:
            infos[key] = infos[key].copy()
            infos[key][mask] = value[mask]
            infos[f"_{key}"] = infos[f"_{key}"] | mask
        else:
            infos[key], infos[f"_{key}"] = value.copy(), mask.copy()
    return infos
