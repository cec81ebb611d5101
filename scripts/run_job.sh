#!/usr/bin/env bash
# The main job on the graph: every node its own process over DDS, exactly as a user starts them
# (`ros2 run cleaning_cell <node>` when the ROS CLI is on PATH, the same entry points with the
# venv's python otherwise), on an isolated domain; then job_client starts the job, shows its
# progress from cell/status and writes the report (default report/report.md).
#   bash scripts/run_job.sh [--part NAME] [--rounds N] [--out DIR] [--stop-area CM2]
#                           [--timeout S]
#                           [--mesh FILE [--scale S] [--stain-faces N] [--seed N] | --part-folder DIR]
#                           [--views N] [--process-file FILE] [--driver sim_driver|kuka_bridge]
#                           [--driver-param NAME:=VALUE]...
# --mesh: a user's STL/OBJ/PLY (metres, or --scale metres per file unit) is prepared with
# prepare_part into OUT/part/<stem> (validated, subdivided, stained) and the job runs on it;
# --part-folder: a folder prepare_part wrote, checked the same way. Both refuse a mesh the cell
# cannot hold before any node starts, with the reason. --views: observation views (default
# parts.yaml's for --part, part.json's for a folder, 1 for a mesh). --process-file: the process
# parameters YAML the job runs with (process.yaml's keys; e.g. learn_parameters'
# learned_process.yaml; default config/process.yaml). --driver kuka_bridge: the KUKA bridge on
# the fake LBR iiwa arms (fake_lbr) and the fake camera instead of sim_driver (no abrasion: the
# stain stays, the job runs its rounds; no ground truth). --driver-param: a ROS parameter of the
# driver node (repeatable), e.g. --driver-param state_timeout:=1.0 for the bridge on a loaded
# machine, where the fake robot's 100 Hz joint states can pause for longer than the default 0.2 s.
# Exit 0: the part came clean; 1: the job stopped before (reason on the last line); 2: a node
# did not start or the graph broke.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"
part="" rounds=3 out=report stop_area=0.0 timeout=900
mesh="" scale=1.0 part_folder="" views="" stain_args=() process_file="" driver=sim_driver
driver_params=()
while [ $# -gt 0 ]; do
  case "$1" in
    --part) part="$2"; shift 2 ;;
    --rounds) rounds="$2"; shift 2 ;;
    --out) out="$2"; shift 2 ;;
    --stop-area) stop_area="$2"; shift 2 ;;
    --timeout) timeout="$2"; shift 2 ;;
    --mesh) mesh="$2"; shift 2 ;;
    --scale) scale="$2"; shift 2 ;;
    --stain-faces|--seed) stain_args+=("$1" "$2"); shift 2 ;;
    --part-folder) part_folder="$2"; shift 2 ;;
    --views) views="$2"; shift 2 ;;
    --process-file) process_file="$2"; shift 2 ;;
    --driver) driver="$2"; shift 2 ;;
    --driver-param)
      case "$2" in *:=*) ;; *) echo "run_job.sh: --driver-param $2: expected NAME:=VALUE" >&2; exit 2 ;; esac
      driver_params+=(-p "$2"); shift 2 ;;
    -h|--help) sed -n 2,24p "$0"; exit 0 ;;
    *) echo "run_job.sh: unknown option $1 (see --help)" >&2; exit 2 ;;
  esac
done
bash scripts/setup_env.sh
venv="${CLEANING_CELL_VENV:-$here/.venv}"
py="$venv/bin/python"

export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
# a domain no other graph on this machine uses (two jobs on one domain talk to each other's nodes)
if [ -z "${ROS_DOMAIN_ID:-}" ]; then
  ROS_DOMAIN_ID="$("$py" -m cleaning_cell.tools.free_domain 2>/dev/null || true)"
  ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( (RANDOM % 100) + 1 ))}"
fi
export ROS_DOMAIN_ID
mkdir -p "$out/logs"
rm -rf "$out/job"
mkdir -p "$out/job"
export ROS_LOG_DIR="$(cd "$out/logs" && pwd)"
export PYTHONUNBUFFERED=1
echo "run_job: ROS_DOMAIN_ID=$ROS_DOMAIN_ID, logs in $out/logs"
if [ "$(( (${#part} > 0) + (${#mesh} > 0) + (${#part_folder} > 0) ))" -gt 1 ]; then
  echo "run_job.sh: give one of --part, --mesh, --part-folder" >&2; exit 2
fi
if [ -n "$mesh" ]; then      # a user's mesh: validated, subdivided and stained by prepare_part
  name="$(basename "${mesh%.*}")"
  "$py" -m cleaning_cell.tools.prepare_part --mesh "$mesh" --scale "$scale" \
    "${stain_args[@]}" --out "$out/part" --name "$name" --force --check-cell \
    --views "${views:-1}" || exit 2
  part_folder="$out/part/$name"
elif [ -n "$part_folder" ]; then
  [ -n "$views" ] || [ ! -f "$part_folder/part.json" ] || views="$("$py" -c 'import json, sys
print(json.load(open(sys.argv[1])).get("observation_views", 1))' "$part_folder/part.json" \
    2>/dev/null || echo 1)"
  "$py" -m cleaning_cell.tools.prepare_part --check "$part_folder" --check-cell \
    --views "${views:-1}" || exit 2
fi

run_node() {  # run_node NAME ARGS... : one node in the background, its output to its log
  local name="$1"; shift
  if command -v ros2 >/dev/null 2>&1; then
    ros2 run cleaning_cell "$name" --ros-args "$@" >"$out/logs/$name.log" 2>&1 &
  else
    local module="cleaning_cell.nodes.$name"
    case "$name" in fake_lbr|fake_camera) module="cleaning_cell.tools.$name" ;; esac
    "$py" -m "$module" --ros-args "$@" >"$out/logs/$name.log" 2>&1 &
  fi
  pids+=("$!"); names+=("$name")
}
pids=() names=()
rec_pid=""
stop_recorder() {  # SIGINT the recorder and let it finish the MCAP file (15 s at most)
  [ -n "$rec_pid" ] || return 0
  kill -INT "$rec_pid" 2>/dev/null || true
  local t=0
  while kill -0 "$rec_pid" 2>/dev/null && [ "$t" -lt 150 ]; do sleep 0.1; t=$((t + 1)); done
  if kill -0 "$rec_pid" 2>/dev/null; then
    echo "run_job: the recorder did not stop within 15 s of SIGINT: killed" >&2
    kill -KILL "$rec_pid" 2>/dev/null || true
  fi
  wait "$rec_pid" 2>/dev/null || echo "run_job: the recorder exited $? (log: $out/logs/recorder.log)" >&2
  rec_pid=""
}
stop_all() {
  local code=$?
  trap - EXIT INT TERM
  stop_recorder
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

# the recorder first, so it sees every topic from its start: one MCAP beside the report
"$py" -m cleaning_cell.tools.recorder --out "$out/job.mcap" >"$out/logs/recorder.log" 2>&1 &
rec_pid=$!
part_args=() manager_args=()
[ -n "$part" ] && part_args=(-p "part:=$part") && manager_args=(-p "part:=$part")
if [ -n "$part_folder" ]; then
  part_folder="$(cd "$part_folder" && pwd)"
  part_args=(-p "part_folder:=$part_folder")
  manager_args=(-p "part:=$(basename "$part_folder")" -p "views:=${views:-1}")
elif [ -n "$views" ]; then
  manager_args+=(-p "views:=$views")
fi
driver_args=()
case "$driver" in
  sim_driver) run_node sim_driver "${part_args[@]}" -p "state_file:=$out/job/cell_state.npz" \
    ${driver_params[@]+"${driver_params[@]}"} ;;
  kuka_bridge)
    run_node fake_lbr "${part_args[@]}"
    run_node fake_camera "${part_args[@]}"
    run_node kuka_bridge "${part_args[@]}" ${driver_params[@]+"${driver_params[@]}"}
    driver_args=(-p "driver_node:=kuka_bridge") ;;
  *) echo "run_job.sh: --driver $driver: expected sim_driver or kuka_bridge" >&2; exit 2 ;;
esac
run_node perception "${part_args[@]}" -p "state_file:=$out/job/perception_state.npz"
run_node setup_planner "${part_args[@]}"
proc_args=()
[ -n "$process_file" ] && proc_args=(-p "process_file:=$(cd "$(dirname "$process_file")" && pwd)/$(basename "$process_file")")
run_node trajectory_generator "${part_args[@]}" "${proc_args[@]}" "${driver_args[@]}"
run_node cell_manager "${manager_args[@]}" "${proc_args[@]}" -p "rounds:=$rounds" -p "job_folder:=$out/job" \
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
[ -n "$part_folder" ] && client_args+=(--part-folder "$part_folder")
set +e
"$py" -m cleaning_cell.tools.job_client "${client_args[@]}"
code=$?
set -e
stop_recorder
grep '^record_job:' "$out/logs/recorder.log" || echo "run_job: no recording (log: $out/logs/recorder.log)" >&2
"$py" -m cleaning_cell.report_html --out "$out" ${part_folder:+--part-folder "$part_folder"} \
  || echo "run_job: the web report failed" >&2
for i in "${!pids[@]}"; do
  kill -0 "${pids[$i]}" 2>/dev/null || echo "run_job: ${names[$i]} is not running (log: $out/logs/${names[$i]}.log)" >&2
done
exit "$code"
