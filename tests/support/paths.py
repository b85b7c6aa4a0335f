"""The repository's folders, as the tests read them."""
from __future__ import annotations

from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
OBJECTIVES = sorted((REPO / "objectives").glob("*.py"))
GENERATED = REPO / "generated"
DATA = REPO / "tests" / "data"
