#!/usr/bin/env bash
# The main job: set up, then compile every objective in objectives/ into generated/.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/cbfgen compile objectives/*.py -o generated
