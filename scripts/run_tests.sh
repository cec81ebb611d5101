#!/usr/bin/env bash
# The test command: set up the environment if needed, lint, then run the whole pytest suite
# (core tests, the colcon build test, node-graph tests over DDS). Extra args go to pytest.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"
bash scripts/setup_env.sh
venv="${CLEANING_CELL_VENV:-$here/.venv}"
"$venv/bin/ruff" check cleaning_cell test bench
if [ $# -gt 0 ]; then exec "$venv/bin/python" -m pytest "$@"; fi
"$venv/bin/python" -m pytest
# the driver contract suite once more, against kuka_bridge on the fake LBR iiwa arms (issue 13)
CLEANING_CELL_DRIVER=kuka_bridge exec "$venv/bin/python" -m pytest test/contract
