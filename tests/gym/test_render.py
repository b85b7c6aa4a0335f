"""The render modes of cbfgen/Influence-v0: rgb_array frames of the animation's drawing, human
without a display (a warning, nothing breaks), RecordVideo, the vector env's tuple, check_env."""
from __future__ import annotations

import warnings

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")
from gymnasium.utils.env_checker import check_env  # noqa: E402

import cbfgen.gym  # noqa: E402,F401 - registers the environment

from support.paths import REPO  # noqa: E402

M1 = str(REPO / "objectives" / "m1.py")


def _make(**kwargs):
    return gymnasium.make("cbfgen/Influence-v0", objective=M1, horizon_s=0.3, **kwargs)


def test_rgb_array_frames_show_the_episode():
    env = _make(render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    assert first.dtype == np.uint8 and first.ndim == 3 and first.shape[2] == 3 and first.shape[1] == 640
    for _ in range(10):
        env.step(np.zeros(2))
    later = env.render()
    assert later.shape == first.shape and np.abs(later.astype(int) - first).sum() > 0
    red = (later[..., 0] > 180) & (later[..., 1] < 90) & (later[..., 2] < 90)
    assert red.sum() > 50  # the robots' boxes
    assert env.metadata["render_fps"] == 100  # one frame per step of dt = 0.01 s, real time
    env.close()


def test_without_a_render_mode_nothing_is_drawn():
    env = _make()
    env.reset(seed=0)
    assert env.unwrapped._renderer is None
    with pytest.raises(ValueError, match="render_mode"):
        _make(render_mode="ansi")


def test_human_without_a_display_warns_and_runs(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    env = _make(render_mode="human")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env.reset(seed=0)
        env.step(np.zeros(2))
        assert env.render() is None
    assert sum("no display" in str(w.message) for w in caught) == 1
    env.close()


@pytest.mark.parametrize("mode", [None, "rgb_array", "human"])
def test_check_env_passes_with_each_mode(mode, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    env = cbfgen.gym.InfluenceEnv(M1, horizon_s=0.3, render_mode=mode)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env, skip_render_check=False)


def test_record_video_records_an_episode(tmp_path):
    pytest.importorskip("moviepy")
    from gymnasium.wrappers import RecordVideo

    env = RecordVideo(_make(render_mode="rgb_array"), str(tmp_path), episode_trigger=lambda e: True,
                      disable_logger=True)
    env.reset(seed=0)
    done = False
    while not done:
        _, _, terminated, truncated, _ = env.step(np.zeros(2))
        done = terminated or truncated
    env.close()
    (video,) = tmp_path.glob("*.mp4")
    import imageio.v3 as iio

    assert iio.improps(video, plugin="FFMPEG").shape[0] >= 25  # 31 frames at 100 fps: reset + 30 steps


def test_the_vector_env_renders_a_tuple_of_its_sub_environments():
    envs = gymnasium.make_vec("cbfgen/Influence-v0", num_envs=3, vectorization_mode="vector_entry_point",
                              objective=M1, horizon_s=0.3, qp="c", filter=False, render_mode="rgb_array")
    envs.reset(seed=0)
    actions = np.zeros((3, 2))
    actions[1] = -4.0  # a different episode in sub-environment 1 (the action applied: filter off)
    for _ in range(20):
        envs.step(actions)
    frames = envs.render()
    assert isinstance(frames, tuple) and len(frames) == 3
    assert all(f.shape == frames[0].shape and f.dtype == np.uint8 for f in frames)
    assert np.array_equal(frames[0], frames[2]) and not np.array_equal(frames[0], frames[1])
    envs.close()


def test_the_vector_env_renders_as_a_sync_vector_env_of_the_single_env():
    """Gymnasium's convention (SyncVectorEnv.render): the tuple of each sub-environment's render();
    sub-environment i is the single env reset with seed + i, so its frame is that env's frame."""
    kwargs = dict(objective=M1, horizon_s=0.3, qp="c", filter=False, render_mode="rgb_array", render_width=320)
    batched = gymnasium.make_vec("cbfgen/Influence-v0", num_envs=2, vectorization_mode="vector_entry_point", **kwargs)
    synced = gymnasium.make_vec("cbfgen/Influence-v0", num_envs=2, vectorization_mode="sync", **kwargs)
    assert batched.metadata["render_fps"] == synced.metadata["render_fps"] == 100
    batched.reset(seed=3)
    synced.reset(seed=3)
    actions = np.array([[0.0, 0.0], [-4.0, 1.0]])
    for _ in range(15):
        batched.step(actions)
        synced.step(actions)
    ours, theirs = batched.render(), synced.render()
    assert len(ours) == len(theirs) == 2
    for mine, single in zip(ours, theirs):
        assert mine.shape == single.shape and np.array_equal(mine, single)
    assert not np.array_equal(ours[0], ours[1])
    batched.close()
    synced.close()
    with pytest.raises(ValueError, match="rgb_array"):  # a window of tiled frames: Gymnasium's HumanRendering
        gymnasium.make_vec("cbfgen/Influence-v0", num_envs=2, vectorization_mode="vector_entry_point",
                           **{**kwargs, "render_mode": "human"})
