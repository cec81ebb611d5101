#!/usr/bin/env bash
# The main job on the built-in demo part, ending in a report under report/.
# Extra args go to `python -m cleaning_cell.job` (see --help).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"
bash scripts/setup_env.sh
venv="${CLEANING_CELL_VENV:-$here/.venv}"
exec "$venv/bin/python" -m cleaning_cell.job "$@"
