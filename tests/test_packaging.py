"""What a non-editable install ships: every Python package and every template folder."""
from __future__ import annotations

import tomllib

from conftest import REPO


def test_every_package_and_template_folder_is_declared():
    config = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    declared = set(config["packages"])
    code = {".".join(p.parent.relative_to(REPO).parts) for p in (REPO / "cbfgen").rglob("__init__.py")}
    templates = {"cbfgen.templates." + ".".join(p.relative_to(REPO / "templates").parts)
                 for p in (REPO / "templates").rglob("*") if p.is_dir() and any(p.glob("*.j2"))}
    assert code | templates | {"cbfgen.templates"} == declared
    assert config["package-dir"]["cbfgen.templates"] == "templates"


def test_a_wheel_install_runs_the_simulator_core_and_the_aggressive_study(tmp_path):
    """A non-editable install (a wheel, installed into a folder away from the checkout) carries
    what the simulator and the studies read at run time: core.c and the aggressive objective."""
    import subprocess
    import sys

    wheel_dir, target = tmp_path / "wheel", tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w",
                    str(wheel_dir), str(REPO)], check=True, capture_output=True)
    (wheel,) = wheel_dir.glob("cbfgen-*.whl")
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target), str(wheel)],
                   check=True, capture_output=True)
    code = ("import cbfgen, pathlib; assert pathlib.Path(cbfgen.__file__).is_relative_to(%r)\n"
            "from cbfgen.studies.aggressive import AggressiveConfig, run_study\n"
            "trials, summary = run_study(AggressiveConfig(trials=2, horizon_s=2.0))\n"
            "print(summary['trials'], summary['solver'])\n") % str(target)
    done = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True,
                          env={"PYTHONPATH": str(target), "CBFGEN_CACHE": str(tmp_path / "cache"), "PATH": "/usr/bin:/bin"})
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("2 the generated C controller")
