"""The render modes of :mod:`cbfgen.gym`: an episode drawn as ``cbfgen simulate --animate``
draws a run (:class:`cbfgen.output.frames.RoadPicture`), from what the environment already
reports — the state, the lanes, ψ, the filter's mode and the lane changes of each step.

Nothing is recorded or drawn unless a render mode is set: an environment without one pays
nothing for rendering.
"""
from __future__ import annotations

import numpy as np

from cbfgen.output.frames import RoadPicture, lane_change_notes
from cbfgen.output.window import FrameWindow

__all__ = ["EpisodeRenderer", "RENDER_MODES", "check_render_mode"]

#: What ``render_mode`` may be.
RENDER_MODES = ("rgb_array", "human")


def check_render_mode(render_mode) -> None:
    """Raise ``ValueError`` unless ``render_mode`` is None or one of :data:`RENDER_MODES`."""
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise ValueError(f"render_mode must be None, 'rgb_array' or 'human', got {render_mode!r}")


class EpisodeRenderer:
    """One episode's history (t, ψ, the cars' state, the mode, the lane changes) and its picture.

    Parameters
    ----------
    trials : cbfgen.gym.trials.Trials
        What the environment runs on (names, kinds, lanes, ℓ, the horizon).
    width : int
        Width of a frame in pixels.
    """

    def __init__(self, trials, width: int = 640):
        objective = trials.objective
        self.names = list(trials.names)
        kinds = [car.kind.value for car in objective.cars]
        p0 = np.array([car.p for car in objective.cars], dtype=float)
        # the camera's window: the initial spread and room for the cars to drift apart
        window = max(float(p0.max() - p0.min()) + objective.ell + 80.0, 100.0)
        self.picture = RoadPicture(self.names, kinds, objective.lanes, objective.ell, trials.constraint_names,
                                   window, trials.horizon_s, width)
        self.window: FrameWindow | None = None
        self.reset()

    def reset(self) -> None:
        """Forget the episode (a new one starts)."""
        self.t, self.psi, self.changes = [], [], []
        self.state = None

    def record(self, t: float, obs: np.ndarray, lanes: np.ndarray, psi: np.ndarray, mode: str = "",
               lane_changes=()) -> None:
        """The state after a reset or a step (the observation is p, v, a of every car)."""
        obs = np.asarray(obs, dtype=float)
        self.state = (float(t), obs[0::3].copy(), obs[1::3].copy(), np.asarray(lanes).copy(), mode)
        self.t.append(float(t))
        self.psi.append(np.asarray(psi, dtype=float).copy())
        for e in lane_changes:
            self.changes.append({"car": e["car"], "t": float(t), "from": e["from"], "to": e["to"]})

    def frame(self) -> np.ndarray:
        """The current state drawn: (H, W, 3) uint8."""
        if self.state is None:
            raise RuntimeError("nothing to render: call reset() first")
        t, p, v, lane, mode = self.state
        picture = self.picture
        picture.set_psi(np.array(self.t), np.array(self.psi).reshape(len(self.t), -1), self.changes, live=True)
        return picture.draw(t, p, v, lane, mode, lane_change_notes(self.changes, t))

    def show(self, title: str) -> None:
        """The current frame in a window (none opens without a display)."""
        if self.window is None:
            self.window = FrameWindow(title)
        self.window.show(self.frame())

    def close(self) -> None:
        if self.window is not None:
            self.window.close()
            self.window = None
