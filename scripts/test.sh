#!/usr/bin/env bash
# Set up, then run the test suite on every core (pytest-xdist; extra arguments go to pytest,
# e.g. `bash scripts/test.sh tests/docs -x`, or `-n 0` for one process).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/python -m pytest -n auto --dist loadgroup "$@"
