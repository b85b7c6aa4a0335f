"""What a non-editable install ships: every Python package and every template folder."""
from __future__ import annotations

import tomllib

from support.paths import REPO


def test_every_package_and_template_folder_is_declared():
    config = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    declared = set(config["packages"])
    code = {".".join(p.parent.relative_to(REPO).parts) for p in (REPO / "cbfgen").rglob("__init__.py")}
    templates = {"cbfgen.templates." + ".".join(p.relative_to(REPO / "templates").parts)
                 for p in (REPO / "templates").rglob("*") if p.is_dir() and any(p.glob("*.j2"))}
    assert code | templates | {"cbfgen.templates", "cbfgen.objectives"} == declared
    assert config["package-dir"] == {"cbfgen.templates": "templates", "cbfgen.objectives": "objectives"}
    assert config["package-data"]["cbfgen.objectives"] == ["*.py"]
    # data only: an __init__.py would be one more file for `cbfgen compile objectives/*.py`
    assert not (REPO / "objectives" / "__init__.py").exists()


def test_the_default_objectives_are_those_of_the_working_directory_when_it_has_them(tmp_path, monkeypatch):
    from pathlib import Path

    from cbfgen.cli.common import objectives_folder

    monkeypatch.chdir(REPO)
    assert objectives_folder() == Path("objectives")  # relative, as the paths written in outputs
    assert objectives_folder(str(tmp_path / "nowhere")) == tmp_path / "nowhere"  # given: as it is
    (tmp_path / "objectives").mkdir()
    monkeypatch.chdir(tmp_path)
    assert objectives_folder() == Path("objectives")  # even without the scenario files: the caller says so


def test_a_wheel_install_runs_the_simulator_core_the_aggressive_study_and_the_packaged_scenarios(tmp_path):
    """A non-editable install (a wheel, installed into a folder away from the checkout) carries
    what the simulator and the studies read at run time: core.c, the aggressive objective and
    the scenario files of ``cbfgen reproduce``, which it finds from a folder without
    ``objectives/``."""
    import json
    import subprocess
    import sys

    wheel_dir, target, empty = tmp_path / "wheel", tmp_path / "site", tmp_path / "run"
    empty.mkdir()
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w",
                    str(wheel_dir), str(REPO)], check=True, capture_output=True)
    (wheel,) = wheel_dir.glob("cbfgen-*.whl")
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target), str(wheel)],
                   check=True, capture_output=True)
    # `cbfgen reproduce scenarios` as the console script runs it, from the empty folder and with
    # no --objectives, but on s1 alone (the CLI runs all nine; this test must stay fast)
    code = ("import cbfgen, pathlib; assert pathlib.Path(cbfgen.__file__).is_relative_to(%r)\n"
            "from cbfgen.studies.aggressive import AggressiveConfig, run_study\n"
            "trials, summary = run_study(AggressiveConfig(trials=2, horizon_s=2.0))\n"
            "print(summary['trials'], summary['solver'])\n"
            "from cbfgen.cli.common import objectives_folder\n"
            "print(objectives_folder())\n"
            "import cbfgen.studies.scenarios as scenarios\n"
            "real = scenarios.reproduce_scenarios\n"
            "scenarios.reproduce_scenarios = lambda *a, **k: real(*a, **{**k, 'names': ('s1',)})\n"
            "from cbfgen.cli import main\n"
            "main(['reproduce', 'scenarios', '--horizon', '0.5', '--no-plots', '--jobs', '1'])\n") % str(target)
    done = subprocess.run([sys.executable, "-c", code], cwd=empty, capture_output=True, text=True,
                          env={"PYTHONPATH": str(target), "CBFGEN_CACHE": str(tmp_path / "cache"),
                               "PATH": "/usr/bin:/bin"})
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[0].startswith("2 the generated C controller")
    packaged = target / "cbfgen" / "objectives"
    assert lines[1] == str(packaged)
    assert sorted(p.name for p in packaged.glob("*.py")) == sorted(p.name for p in (REPO / "objectives").glob("*.py"))
    assert all((packaged / p.name).read_bytes() == p.read_bytes() for p in (REPO / "objectives").glob("*.py"))
    (row,) = json.loads((empty / "out" / "scenarios" / "scenarios.json").read_text())
    assert row["scenario"] == "s1"
    assert row["influence"]["steps"] == row["no_influence"]["steps"] == 50  # 0.5 s at the scenarios' Δt = 0.01 s
