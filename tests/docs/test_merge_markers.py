"""No file of the repository carries a merge-conflict marker (docs/reproduce.md once shipped one:
two versions of a paragraph between <<<<<<< and >>>>>>>, which every other check passed)."""
from __future__ import annotations

import re
import subprocess

from support.paths import REPO

MARKER = re.compile(r"^(<{7} |={7}$|>{7} )", re.MULTILINE)


def test_no_tracked_file_has_a_merge_conflict_marker():
    files = subprocess.run(["git", "ls-files"], cwd=REPO, capture_output=True, text=True, check=True).stdout.split()
    found = []
    for name in files:
        path = REPO / name
        if path.suffix not in {".md", ".py", ".j2", ".toml", ".sh", ".c", ".h", ".txt", ".json", ".csv"}:
            continue
        text = path.read_text(errors="replace")
        found += [f"{name}:{text.count(chr(10), 0, m.start()) + 1}" for m in MARKER.finditer(text)]
    assert not found, found
