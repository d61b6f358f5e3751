#!/usr/bin/env bash
# The long soak: 200 connect/disconnect cycles, then 4 Cardboard sessions streaming for 10 minutes, on this
# machine's CPU. Figures go to bench/out/soak.json (and are printed). CI runs the same tests shorter.
set -euo pipefail
cd "$(dirname "$0")/.."
export STEREOTAX_CYCLES=${STEREOTAX_CYCLES:-200} STEREOTAX_SOAK_SECONDS=${STEREOTAX_SOAK_SECONDS:-600}
exec .venv/bin/pytest -q -s -p no:cacheprovider tests/test_soak.py "$@"
