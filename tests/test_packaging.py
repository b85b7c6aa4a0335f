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
