#!/usr/bin/env bash
# The main job on the graph: every node its own process over DDS, exactly as a user starts them
# (`ros2 run cleaning_cell <node>` when the ROS CLI is on PATH, the same entry points with the
# venv's python otherwise), on an isolated domain; then job_client starts the job, shows its
# progress from cell/status and writes the report (default report/report.md).
#   bash scripts/run_job.sh [--part NAME] [--rounds N] [--out DIR] [--stop-area CM2]
#                           [--timeout S]
# Exit 0: the part came clean; 1: the job stopped before (reason on the last line); 2: a node
# did not start or the graph broke.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"
part="" rounds=3 out=report stop_area=0.0 timeout=900
while [ $# -gt 0 ]; do
  case "$1" in
    --part) part="$2"; shift 2 ;;
    --rounds) rounds="$2"; shift 2 ;;
    --out) out="$2"; shift 2 ;;
    --stop-area) stop_area="$2"; shift 2 ;;
    --timeout) timeout="$2"; shift 2 ;;
    -h|--help) sed -n 2,9p "$0"; exit 0 ;;
    *) echo "run_job.sh: unknown option $1 (see --help)" >&2; exit 2 ;;
  esac
done
bash scripts/setup_env.sh
venv="${CLEANING_CELL_VENV:-$here/.venv}"
py="$venv/bin/python"

export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( (RANDOM % 100) + 1 ))}"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
mkdir -p "$out/logs"
rm -rf "$out/job"
mkdir -p "$out/job"
export ROS_LOG_DIR="$(cd "$out/logs" && pwd)"
export PYTHONUNBUFFERED=1
echo "run_job: ROS_DOMAIN_ID=$ROS_DOMAIN_ID, logs in $out/logs"

run_node() {  # run_node NAME ARGS... : one node in the background, its output to its log
  local name="$1"; shift
  if command -v ros2 >/dev/null 2>&1; then
    ros2 run cleaning_cell "$name" --ros-args "$@" >"$out/logs/$name.log" 2>&1 &
  else
    "$py" -m "cleaning_cell.nodes.$name" --ros-args "$@" >"$out/logs/$name.log" 2>&1 &
  fi
  pids+=("$!"); names+=("$name")
}
pids=() names=()
stop_all() {
  local code=$?
  trap - EXIT INT TERM
  for pid in "${pids[@]}"; do kill -INT "$pid" 2>/dev/null || true; done
  # each node gets 15 s to stop on SIGINT; one that does not is named and killed
  local t=0 alive
  while [ "$t" -lt 150 ]; do
    alive=0
    for pid in "${pids[@]}"; do kill -0 "$pid" 2>/dev/null && alive=1; done
    [ "$alive" = 0 ] && break
    sleep 0.1; t=$((t + 1))
  done
  for i in "${!pids[@]}"; do
    if kill -0 "${pids[$i]}" 2>/dev/null; then
      echo "run_job: ${names[$i]} did not stop within 15 s of SIGINT: killed (log: $out/logs/${names[$i]}.log)" >&2
      kill -KILL "${pids[$i]}" 2>/dev/null || true
    fi
  done
  for i in "${!pids[@]}"; do
    if ! wait "${pids[$i]}" 2>/dev/null; then
      local rc=$?
      [ "$rc" = 130 ] || [ "$rc" = 0 ] || echo "run_job: ${names[$i]} exited $rc (log: $out/logs/${names[$i]}.log)" >&2
    fi
  done
  exit "$code"
}
trap stop_all EXIT
trap 'exit 130' INT TERM

part_args=()
[ -n "$part" ] && part_args=(-p "part:=$part")
run_node sim_driver "${part_args[@]}" -p "state_file:=$out/job/cell_state.npz"
run_node perception "${part_args[@]}" -p "state_file:=$out/job/perception_state.npz"
run_node setup_planner "${part_args[@]}"
run_node trajectory_generator "${part_args[@]}"
run_node cell_manager "${part_args[@]}" -p "rounds:=$rounds" -p "job_folder:=$out/job" \
  -p "stop_area_cm2:=$stop_area"

# a node that dies at start-up: say which, with its log
sleep 1
for i in "${!pids[@]}"; do
  if ! kill -0 "${pids[$i]}" 2>/dev/null; then
    echo "run_job: ${names[$i]} failed to start: see $out/logs/${names[$i]}.log" >&2
    tail -n 5 "$out/logs/${names[$i]}.log" >&2 || true
    exit 2
  fi
done
client_args=(--out "$out" --timeout "$timeout")
[ -n "$part" ] && client_args+=(--part "$part")
set +e
"$py" -m cleaning_cell.tools.job_client "${client_args[@]}"
code=$?
set -e
for i in "${!pids[@]}"; do
  kill -0 "${pids[$i]}" 2>/dev/null || echo "run_job: ${names[$i]} is not running (log: $out/logs/${names[$i]}.log)" >&2
done
exit "$code"
