#!/usr/bin/env bash
# The main job: set up; compile every objective in objectives/ into generated/; run the paper's
# nine scenarios with and without influence into out/scenarios/ (figures and a summary table).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/cbfgen compile objectives/*.py -o generated
.venv/bin/cbfgen reproduce scenarios --out out
