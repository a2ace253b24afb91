#!/usr/bin/env bash
# The closed visual loop in simulation, without a launch system: starts `simulator`,
# `line_detector`, `outer_loop` and `inner_loop` as separate processes (each with the scenario's
# params file and use_sim_time), waits for the run to end, stops every process it started and
# writes OUT/summary.json, OUT/run.csv (the simulator's record with the outer loop's own,
# OUT/outer_loop.csv, merged in by stamp), OUT/plots/*.png and OUT/logs/*.log.
# Exit status: 0 when the run met its criteria, 1 when it did not, 2 on a usage or start error.
set -uo pipefail

usage() {
  cat <<'EOF'
Usage: ./sim_loop.sh [options]

  --scenario NAME|FILE   pool (default), current, offset: config/scenario_NAME.yaml, or a
                         params file of the same layout
  --duration S           simulated seconds (default: the scenario's simulator duration_s,
                         90 when the file has none)
  --controller NAME      proposed (default) | rives_borrelly
  --mode MODE            lockstep (default) | realtime
  --timing T             scenario (default): the scenario file's loop timing (50 ms camera
                         latency, the inner loop on the IMU grid with the previous tick's
                         references); synchronous: no camera latency, the inner loop on the
                         references of the same tick (camera_latency_s, feature_latency_s 0,
                         trigger reference)
  --seed N               random seed of sensors and rendering (default 1)
  --out DIR              output directory (default runs/<scenario>-<date>)
  --domain N             ROS_DOMAIN_ID (default: derived from this script's pid)
  --timeout S            wall-clock limit of the run (default 4 x duration + 60)
  -h, --help             this text

Writes OUT/summary.json (criteria over the last 20 s, real-time factor, lockstep timeouts,
detection rate, steady heave force), OUT/run.csv (with OUT/outer_loop.csv, the outer loop's
record, merged in), OUT/plots/fig10_U_q.png, fig11_delta1.png,
fig12_wrench.png, errors.png and the processes' logs in OUT/logs/.
EOF
}

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
scenario=pool
duration=""
controller=proposed
mode=lockstep
timing=scenario
seed=1
out=""
domain=""
timeout=""

need_arg() { [ "$#" -ge 2 ] || { echo "sim_loop.sh: $1 needs a value" >&2; exit 2; }; }
while [ "$#" -gt 0 ]; do
  case "$1" in
    --scenario) need_arg "$@"; scenario="$2"; shift 2 ;;
    --duration) need_arg "$@"; duration="$2"; shift 2 ;;
    --controller) need_arg "$@"; controller="$2"; shift 2 ;;
    --mode) need_arg "$@"; mode="$2"; shift 2 ;;
    --timing) need_arg "$@"; timing="$2"; shift 2 ;;
    --seed) need_arg "$@"; seed="$2"; shift 2 ;;
    --out) need_arg "$@"; out="$2"; shift 2 ;;
    --domain) need_arg "$@"; domain="$2"; shift 2 ;;
    --timeout) need_arg "$@"; timeout="$2"; shift 2 ;;
    -h|--help) usage; exit 0 ;;
    *) echo "sim_loop.sh: unknown option $1 (see --help)" >&2; exit 2 ;;
  esac
done

case "$controller" in proposed|rives_borrelly) ;; *)
  echo "sim_loop.sh: --controller must be proposed or rives_borrelly" >&2; exit 2 ;; esac
case "$mode" in lockstep|realtime) ;; *)
  echo "sim_loop.sh: --mode must be lockstep or realtime" >&2; exit 2 ;; esac
case "$timing" in scenario|synchronous) ;; *)
  echo "sim_loop.sh: --timing must be scenario or synchronous" >&2; exit 2 ;; esac
# --timing synchronous: command-line values after the params file override it
sync_sim=() sync_outer=() sync_inner=()
if [ "$timing" = synchronous ]; then
  sync_sim=(-p camera_latency_s:=0.0)
  sync_outer=(-p feature_latency_s:=0.0)
  sync_inner=(-p trigger:=reference)
fi
[[ "$seed" =~ ^[0-9]+$ ]] || { echo "sim_loop.sh: --seed must be a non-negative integer" >&2; exit 2; }
[ -z "$duration" ] || [[ "$duration" =~ ^[0-9]+([.][0-9]+)?$ ]] || {
  echo "sim_loop.sh: --duration must be a positive number of seconds" >&2; exit 2; }

if [ -f "$scenario" ]; then
  params="$(cd "$(dirname "$scenario")" && pwd)/$(basename "$scenario")"
  scenario_name="$(basename "$scenario" .yaml)"
else
  params="$repo/config/scenario_${scenario}.yaml"
  scenario_name="$scenario"
  [ -f "$params" ] || { echo "sim_loop.sh: no scenario '$scenario' ($params)" >&2; exit 2; }
fi

# shellcheck disable=SC1091
. "$repo/scripts/ensure_venv.sh" || exit 2

# Default duration: the scenario's own (simulator.ros__parameters.duration_s), 90 s otherwise.
if [ -z "$duration" ]; then
  duration="$(python - "$params" <<'PYEOF'
import sys
import yaml
with open(sys.argv[1]) as f:
    doc = yaml.safe_load(f) or {}
d = ((doc.get("simulator") or {}).get("ros__parameters") or {}).get("duration_s", 90.0)
print(f"{float(d):g}")
PYEOF
)" || { echo "sim_loop.sh: cannot read duration_s from $params" >&2; exit 2; }
  [[ "$duration" =~ ^[0-9]+([.][0-9]+)?$ ]] || {
    echo "sim_loop.sh: bad duration_s '$duration' in $params" >&2; exit 2; }
fi

[ -n "$out" ] || out="$repo/runs/${scenario_name}-$(date -u +%Y%m%dT%H%M%SZ)"
mkdir -p "$out/logs" "$out/plots" || exit 2
out="$(cd "$out" && pwd)"
duration_f="$(awk -v d="$duration" 'BEGIN { printf "%.6f", d }')"  # a DOUBLE parameter
[ -n "$timeout" ] || timeout="$(awk -v d="$duration" 'BEGIN { printf "%d", 4 * d + 60 }')"

# ROS traffic stays on this machine, on a domain of this run only (10..99 by default, apart
# from the 100..199 of the test runner).
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_DOMAIN_ID="${domain:-$(( 10 + $$ % 90 ))}"
export PYTHONUNBUFFERED=1

# Every child gets a process group of its own (job control), so that stopping it also stops
# whatever it started.
set -m
declare -A pids=()
order=(simulator line_detector outer_loop inner_loop)

stop_all() {
  local name pid t
  for name in inner_loop outer_loop line_detector simulator; do
    pid="${pids[$name]:-}"
    [ -n "$pid" ] && kill -0 "$pid" 2>/dev/null && kill -INT -- "-$pid" 2>/dev/null
  done
  for t in $(seq 50); do  # up to 5 s for a clean exit
    local alive=0
    for pid in "${pids[@]}"; do kill -0 "$pid" 2>/dev/null && alive=1; done
    [ "$alive" = 0 ] && break
    sleep 0.1
  done
  for pid in "${pids[@]}"; do
    kill -0 "$pid" 2>/dev/null && kill -KILL -- "-$pid" 2>/dev/null
  done
  for pid in "${pids[@]}"; do wait "$pid" 2>/dev/null; done
  return 0
}
on_exit() { stop_all; }
trap on_exit EXIT
trap 'echo "sim_loop.sh: interrupted" >&2; stop_all; exit 130' INT TERM

echo "sim_loop.sh: scenario=$scenario_name controller=$controller mode=$mode timing=$timing seed=$seed" \
     "duration=${duration}s domain=$ROS_DOMAIN_ID out=$out"
start_wall=$(date +%s.%N)
common=(--ros-args --params-file "$params" -p use_sim_time:=true)
simulator --ros-args --params-file "$params" -p use_sim_time:=true \
  -p "mode:=$mode" -p "seed:=$seed" -p "duration_s:=$duration_f" \
  -p "record_csv:=$out/run.csv" -p "summary_json:=$out/simulator.json" \
  -p record_servo_topics:=false "${sync_sim[@]}" \
  >"$out/logs/simulator.log" 2>&1 &
pids[simulator]=$!
line_detector "${common[@]}" >"$out/logs/line_detector.log" 2>&1 &
pids[line_detector]=$!
outer_loop "${common[@]}" -p "controller:=$controller" -p "record_csv:=$out/outer_loop.csv" \
  "${sync_outer[@]}" >"$out/logs/outer_loop.log" 2>&1 &
pids[outer_loop]=$!
inner_loop "${common[@]}" "${sync_inner[@]}" >"$out/logs/inner_loop.log" 2>&1 &
pids[inner_loop]=$!

# Wait for the simulator to end by itself; a controller that dies, or the wall-clock limit,
# ends the run early.
declare -A rc=()
reason=""
deadline=$(awk -v s="$start_wall" -v t="$timeout" 'BEGIN { printf "%d", s + t }')
while kill -0 "${pids[simulator]}" 2>/dev/null; do
  for name in line_detector outer_loop inner_loop; do
    if [ -z "${rc[$name]:-}" ] && ! kill -0 "${pids[$name]}" 2>/dev/null; then
      wait "${pids[$name]}"; rc[$name]=$?
      reason="$name exited early (status ${rc[$name]})"
    fi
  done
  [ -n "$reason" ] && break
  if [ "$(date +%s)" -ge "$deadline" ]; then reason="wall-clock limit ${timeout}s reached"; break; fi
  sleep 0.2
done
if [ -n "$reason" ]; then
  echo "sim_loop.sh: $reason; stopping the run" >&2
  kill -INT -- "-${pids[simulator]}" 2>/dev/null
fi
wait "${pids[simulator]}"; rc[simulator]=$?
# CPU seconds (user + system) the controllers used, read before they are stopped.
declare -A cpu=()
tck="$(getconf CLK_TCK 2>/dev/null || echo 100)"
for name in line_detector outer_loop inner_loop; do
  cpu[$name]="$(awk -v t="$tck" '{ printf "%.2f", ($14 + $15) / t }'     "/proc/${pids[$name]}/stat" 2>/dev/null || echo null)"
  [ -n "${cpu[$name]}" ] || cpu[$name]=null
done
# The controllers: SIGINT, then up to 5 s each for a clean exit.
for name in line_detector outer_loop inner_loop; do
  if [ -z "${rc[$name]:-}" ]; then
    kill -INT -- "-${pids[$name]}" 2>/dev/null
  fi
done
for name in line_detector outer_loop inner_loop; do
  if [ -z "${rc[$name]:-}" ]; then
    for _ in $(seq 50); do kill -0 "${pids[$name]}" 2>/dev/null || break; sleep 0.1; done
    kill -0 "${pids[$name]}" 2>/dev/null && kill -KILL -- "-${pids[$name]}" 2>/dev/null
    wait "${pids[$name]}"; rc[$name]=$?
  fi
done
stop_all
trap - EXIT
end_wall=$(date +%s.%N)

# Each process's outcome (tools.run_summary.process_outcome): ok (0, or 130 after SIGINT), a
# teardown crash or hang (SIGSEGV/SIGABRT, or SIGKILL after the 5 s grace, once it had logged
# that its outputs were complete: reported in teardown_crashes, the run stands) or failed.
python - "$out/processes.json" "$reason" "$start_wall" "$end_wall" "$out/logs" \
  "${rc[simulator]}" "${rc[line_detector]}" "${rc[outer_loop]}" "${rc[inner_loop]}" \
  "${cpu[line_detector]}" "${cpu[outer_loop]}" "${cpu[inner_loop]}" <<'EOF'
import json, sys
from pathlib import Path
from pipeline_servo.tools.run_summary import process_outcome
path, reason, t0, t1, logs, *rest = sys.argv[1:]
names = ["simulator", "line_detector", "outer_loop", "inner_loop"]
codes, cpus = [int(c) for c in rest[:4]], rest[4:]
outcome = {}
for n, c in zip(names, codes):
    log = Path(logs) / f"{n}.log"
    outcome[n] = process_outcome(c, log.read_text(errors="replace") if log.exists() else "")
crashes = [n for n in names if outcome[n] in ("teardown_crash", "teardown_hang")]
for n in crashes:
    print(f"sim_loop.sh: {n} {outcome[n].split('_')[1]} (exit {codes[names.index(n)]}) in the "
          "middleware's teardown, after its outputs were complete: reported, the run stands",
          file=sys.stderr)
json.dump({"ok": not reason and "failed" not in outcome.values(), "reason": reason or None,
           "wall_time_s": float(t1) - float(t0),
           "exit_status": dict(zip(names, codes)), "outcome": outcome,
           "teardown_crashes": crashes,
           "cpu_time_s": {n: (None if c == "null" else float(c))
                          for n, c in zip(names[1:], cpus)}}, open(path, "w"), indent=2)
EOF

# The outer loop wrote its own record (U, q, δ1, V_r, Ω_r of every tick) when it stopped: it is
# merged into the simulator's run record by stamp (the simulator does not subscribe to /servo/*).
python -m pipeline_servo.tools.run_summary "$out/run.csv" --params-file "$params" \
  --servo-record "$out/outer_loop.csv" \
  --extra "$out/simulator.json" --extra "$out/processes.json" \
  --set "scenario=$scenario_name" --set "controller=$controller" --set "mode=$mode" --set "timing=$timing" \
  --set "seed=$seed" --out "$out/summary.json" >/dev/null
status=$?
python -m pipeline_servo.tools.plot_run "$out/run.csv" --out "$out/plots" \
  --title "$scenario_name, $controller" >/dev/null || echo "sim_loop.sh: plotting failed" >&2

python - "$out/summary.json" <<'EOF'
import json, sys
s = json.load(open(sys.argv[1]))
sim = s.get("simulator", {})
print("sim_loop.sh: criteria over the last %s s:" % s.get("thresholds", {}).get("window_s"))
for k, c in s.get("criteria", {}).items():
    print(f"  {'ok  ' if c['pass'] else 'FAIL'} {k}: {c['value']} (limit {c['limit']})")
st = s.get("steady", {})
print(f"  steady heave force {st.get('heave_force_N')} N "
      f"(expected {st.get('heave_force_expected_N')} N)")
print(f"  real-time factor {sim.get('real_time_factor')}, lockstep timeouts "
      f"{sim.get('lockstep_timeouts')}, detection rate {sim.get('detection_rate')}")
if s.get("error"):
    print("  error:", s["error"])
if s.get("failures"):
    print("  failures:", ", ".join(s["failures"]))
print("sim_loop.sh: PASSED" if s.get("passed") else "sim_loop.sh: FAILED")
EOF
echo "sim_loop.sh: summary $out/summary.json, record $out/run.csv, plots $out/plots/, logs $out/logs/"
[ "$status" = 0 ] && exit 0
exit 1
