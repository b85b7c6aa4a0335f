#!/usr/bin/env bash
# The main job: set up; compile every objective in objectives/ into generated/; reproduce the
# paper — the nine scenarios with and without influence, the traffic-flow study and the
# aggressive-behaviour study (both protocols) at 100 trials — into out/, with out/report.md.
# (`cbfgen reproduce sumo` runs the scenarios in SUMO as well; it is not part of the paper.)
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/cbfgen compile objectives/*.py -o generated
.venv/bin/cbfgen reproduce --out out
