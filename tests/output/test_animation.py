"""`cbfgen simulate --animate` and `cbfgen traffic --animate`: the files, their frames, and the
bad input (one line, exit 2, nothing written)."""
from __future__ import annotations

import numpy as np
import pytest

from cbfgen.cli import main
from cbfgen.output import animation
from cbfgen.output.animation import AnimationOptions, animate, frame_samples
from cbfgen.output.frames import road_picture, scenario_frame
from cbfgen.output.rundata import load_runs

from support.paths import REPO


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


@pytest.fixture(scope="module")
def m1_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("m1") / "m1"
    assert main(["simulate", str(REPO / "objectives" / "m1.py"), "--horizon", "3", "--out", str(out), "--no-plots",
                 "--animate", "--animation-format", "both", "--animation-fps", "5"]) == 0
    return out


def test_simulate_animate_writes_a_gif_and_an_mp4_of_the_run(m1_run):
    import imageio.v3 as iio

    gif = iio.imread(m1_run / "animation.gif", index=None)
    assert gif.shape[0] == len(frame_samples(np.arange(301) * 0.01, 5, 1.0)) == 16  # 0, 0.2, … 3 s
    assert gif.shape[2] == 720 and gif.shape[-1] in (3, 4)
    first, last = gif[0][..., :3].astype(int), gif[-1][..., :3].astype(int)
    assert np.abs(first - last).sum() > 0  # the cars moved
    red = (first[..., 0] > 180) & (first[..., 1] < 90) & (first[..., 2] < 90)
    blue = (first[..., 2] > 150) & (first[..., 0] < 80)
    assert red.sum() > 50 and blue.sum() > 50  # robots red, humans blue
    assert (m1_run / "animation.mp4").stat().st_size > 1000
    assert iio.improps(m1_run / "animation.mp4", plugin="FFMPEG").shape[1:3] == gif.shape[1:3]


def test_a_frame_is_the_picture_of_that_sample(m1_run):
    (run,) = load_runs(m1_run)
    picture = road_picture(run, 720)
    a = scenario_frame(picture, run, 100)
    scenario_frame(picture, run, 250)
    assert np.array_equal(scenario_frame(picture, run, 100), a)  # blitting leaves nothing behind
    files = animate(run, AnimationOptions(formats=("gif",), fps=2))
    assert set(files) == {"animation.gif"} and files["animation.gif"][:6] == b"GIF89a"


def test_traffic_animate(tmp_path):
    out = tmp_path / "t"
    assert main(["traffic", str(REPO / "objectives" / "harmonize.py"), "--cars", "30", "--horizon", "4",
                 "--out", str(out), "--no-plots", "--animate", "--animation-format", "gif"]) == 0
    import imageio.v3 as iio

    frames = iio.imread(out / "animation.gif", index=None)
    assert frames.shape[0] == 21  # 4 s at 2x and 10 frames per second, both ends
    assert not (out / "animation.mp4").exists()


def test_no_writer_for_the_format_is_one_line_and_nothing_written(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(animation, "available_formats", lambda: ("gif",))
    out = tmp_path / "m1"
    code = main(["simulate", str(REPO / "objectives" / "m1.py"), "--horizon", "1", "--out", str(out),
                 "--animate", "--animation-format", "mp4"])
    assert code == 2
    assert "no writer for MP4" in _one_line(capsys)
    assert not out.exists()
    out = tmp_path / "t"
    assert main(["traffic", str(REPO / "objectives" / "harmonize.py"), "--cars", "30", "--horizon", "1",
                 "--out", str(out), "--animate", "--animation-format", "both"]) == 2
    assert "no writer for MP4" in _one_line(capsys)
    assert not out.exists()


@pytest.mark.parametrize("option, value, words", [("--animation-fps", "0", "--animation-fps must be in [1, 60]"),
                                                  ("--animation-width", "20", "from 160 to 3840"),
                                                  ("--animation-speed", "-1", "positive")])
def test_bad_animation_options(tmp_path, capsys, option, value, words):
    out = tmp_path / "m1"
    assert main(["simulate", str(REPO / "objectives" / "m1.py"), "--horizon", "1", "--out", str(out),
                 "--animate", option, value]) == 2
    assert words in _one_line(capsys)
    assert not out.exists()
