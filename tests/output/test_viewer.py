"""`cbfgen view OUT_DIR`: the page's content (self-contained, the run's data, a chooser for several
runs) and bad input (one line on stderr, exit 2, nothing written)."""
from __future__ import annotations

import base64
import json
import re
import shutil

import numpy as np
import pytest

from cbfgen.cli import main
from cbfgen.output.rundata import load_runs

from support.paths import REPO


@pytest.fixture(scope="module")
def s1_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("s1") / "s1"
    assert main(["simulate", str(REPO / "objectives" / "s1.py"), "--horizon", "2", "--out", str(out),
                 "--no-plots"]) == 0
    return out


def _data(html: str) -> dict:
    block = re.search(r'<script type="application/json" id="cbfgen-data">(.*?)</script>', html, re.S).group(1)
    return json.loads(block)


def test_the_page_is_self_contained_and_holds_the_run(s1_run, capsys):
    assert main(["view", str(s1_run)]) == 0
    html = (s1_run / "view.html").read_text()
    assert "view.html" in capsys.readouterr().out
    assert not re.search(r'(src|href)="(?!data:)', html)  # nothing loaded from anywhere
    assert "http://" not in html and "https://" not in html
    assert "default-src 'none'" in html  # and the page forbids it itself
    (run,) = _data(html)["runs"]
    p = np.frombuffer(base64.b64decode(run["p"]), dtype="<f4").reshape(run["samples"], run["cars"])
    csv = np.genfromtxt(s1_run / "trajectory.csv", delimiter=",", names=True)
    assert np.allclose(p[:, run["names"].index("H1")], csv["p_H1"], atol=1e-4)
    assert run["kinds"] == ["robot", "human"]
    assert "<th>objective_met</th>" in html


def test_a_folder_of_runs_gets_a_chooser(tmp_path, s1_run):
    for name in ("a", "b"):
        shutil.copytree(s1_run, tmp_path / "runs" / name)
    assert main(["view", str(tmp_path / "runs")]) == 0
    html = (tmp_path / "runs" / "view.html").read_text()
    assert [r["name"] for r in _data(html)["runs"]] == ["a", "b"]
    assert '<option value="1">b</option>' in html and "chooser-label\" hidden" not in html


def test_a_trajectory_with_several_trials_is_one_run_each(tmp_path, s1_run):
    lines = (s1_run / "trajectory.csv").read_text().splitlines()
    folder = tmp_path / "trials"
    folder.mkdir()
    body = [f"{trial},{line}" for trial in (0, 1) for line in lines[1:]]
    (folder / "trajectory.csv").write_text("\n".join([f"trial,{lines[0]}", *body]) + "\n")
    assert [r.name for r in load_runs(folder)] == ["trials trial 0", "trials trial 1"]


def test_the_page_leaves_out_what_a_run_cost():
    from cbfgen.output.viewer import summary_rows

    rows = dict(summary_rows({"wall_s": 0.156, "controller_s": 0.1459, "objective_met_at_s": 4.59,
                              "speed": {"mean": 20.0, "real_time_factor": 3.0}}))
    assert rows == {"objective_met_at_s": "4.59", "speed.mean": "20"}


def test_view_templates_are_not_in_the_generator_salt(tmp_path, monkeypatch):
    from cbfgen.codegen import render

    salt = render.generator_salt()
    fake = tmp_path / "templates"
    shutil.copytree(render.templates_root(), fake)
    (fake / "view" / "page.css.j2").write_text("body { color: red; }\n")
    monkeypatch.setattr(render, "templates_root", lambda: fake)
    render.generator_salt.cache_clear()
    try:
        assert render.generator_salt() == salt
        shutil.rmtree(fake / "view")
        assert render.generator_salt() == salt  # and main's salt, which had no view/ folder
    finally:
        render.generator_salt.cache_clear()


def _bad(capsys, *args) -> str:
    assert main(["view", *map(str, args)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def test_bad_input(tmp_path, s1_run, capsys):
    assert "not a run's output" in _bad(capsys, tmp_path)
    assert "no such folder" in _bad(capsys, tmp_path / "nothing")
    missing = tmp_path / "missing"
    missing.mkdir()
    shutil.copy(s1_run / "summary.json", missing)
    assert "trajectory.csv (or trajectory.npz) is missing" in _bad(capsys, missing)
    corrupt = tmp_path / "corrupt"
    shutil.copytree(s1_run, corrupt, ignore=shutil.ignore_patterns("view.html"))
    text = (corrupt / "trajectory.csv").read_text().splitlines()
    (corrupt / "trajectory.csv").write_text("\n".join([*text[:5], text[5][: len(text[5]) // 2], *text[6:]]) + "\n")
    assert "fields where the header has" in _bad(capsys, corrupt)
    (corrupt / "trajectory.csv").write_text("hello,world\n1,2\n")
    assert "not a cbfgen trajectory" in _bad(capsys, corrupt)
    (corrupt / "trajectory.csv").write_text(text[0] + "\n" + text[1].replace(",", ",x", 1) + "\n")
    assert "not a number" in _bad(capsys, corrupt)
    npz = tmp_path / "npz"
    npz.mkdir()
    (npz / "trajectory.npz").write_bytes(b"PK\x03\x04 not really a zip")
    assert "cannot be read as a NumPy .npz" in _bad(capsys, npz)
    np.savez(npz / "trajectory.npz", t=np.zeros(3))
    assert "no array p" in _bad(capsys, npz)
    for folder in (tmp_path, missing, corrupt, npz):
        assert not (folder / "view.html").exists()
