#!/usr/bin/env bash
# CPU and resident memory of the onboard agent (`twinspect fly`) during a
# flight at the autopilot's full companion telemetry rate (the simulator at
# real time: ATTITUDE 100 Hz, GLOBAL_POSITION_INT and ATTITUDE_QUATERNION
# 50 Hz, LOCAL_POSITION_NED 30 Hz, …), images included in the flight but the
# agent's memory is what is measured.
#
#   benches/fly-resources.sh [SECONDS]     default 90 s of flight
#
# 1. builds the release binaries;
# 2. plans missions/sim-tower.toml and starts twinspect-sim at its launch point;
# 3. runs `twinspect fly` and samples /proc/PID/stat (utime + stime) and
#    VmRSS once a second after takeoff;
# 4. prints mean CPU in % of one core and peak and mean RSS, and the
#    simulator's share for comparison.
set -euo pipefail

root="$(cd "$(dirname "$0")/.." && pwd)"
target="${CARGO_TARGET_DIR:-$root/target}"
seconds="${1:-90}"
work="$(mktemp -d)"
trap 'kill $sim_pid $agent_pid 2>/dev/null || true; rm -rf "$work"' EXIT
sim_pid=""
agent_pid=""

cd "$root"
cargo build --release --bin twinspect -p twinspect
cargo build --release -p twinspect-sim
"$target/release/twinspect" --quiet plan missions/sim-tower.toml --out "$work/plan" >/dev/null
home="$(python3 -c 'import json,sys; h=json.load(open(sys.argv[1]))["home"]; print("%.9f,%.9f,%.3f" % (h["lat_deg"], h["lon_deg"], h["alt_amsl_m"]))' "$work/plan/plan.json")"
port="$(python3 -c 'import socket; s=socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')"

"$target/release/twinspect-sim" --link "udpin:127.0.0.1:$port" --scene tower --home "$home" --time-scale 1 \
    --image-dir "$work/images" >"$work/sim.log" 2>&1 &
sim_pid=$!
sleep 1
"$target/release/twinspect" --quiet fly missions/sim-tower.toml --connect "udpout:127.0.0.1:$port" \
    --role companion --apply-params --out "$work/capture" >"$work/fly.log" 2>&1 &
agent_pid=$!

ticks="$(getconf CLK_TCK)"
cpu_of() { awk '{print $14 + $15}' "/proc/$1/stat"; }
rss_of() { awk '/VmRSS/ {print $2}' "/proc/$1/status"; }

# Preflight and upload first; measure the flight itself.
for _ in $(seq 1 60); do
    [ -f "$work/capture/journal.jsonl" ] && grep -q '"type":"frame"' "$work/capture/journal.jsonl" && break
    sleep 1
done
agent_start="$(cpu_of $agent_pid)"; sim_start="$(cpu_of $sim_pid)"
peak_kb=0; sum_kb=0
for i in $(seq 1 "$seconds"); do
    sleep 1
    kill -0 "$agent_pid" 2>/dev/null || { echo "the agent ended after $i s" >&2; break; }
    kb="$(rss_of $agent_pid)"
    sum_kb=$((sum_kb + kb)); [ "$kb" -gt "$peak_kb" ] && peak_kb=$kb
    n=$i
done
agent_end="$(cpu_of $agent_pid)"; sim_end="$(cpu_of $sim_pid)"
frames="$(grep -c '"type":"frame"' "$work/capture/journal.jsonl" || true)"
awk -v a0="$agent_start" -v a1="$agent_end" -v s0="$sim_start" -v s1="$sim_end" -v t="$ticks" -v n="$n" \
    -v peak="$peak_kb" -v sum="$sum_kb" -v frames="$frames" 'BEGIN {
    printf "agent over %d s of flight (%d frames stored): CPU %.1f %% of one core, RSS peak %.1f MB mean %.1f MB\n",
        n, frames, 100 * (a1 - a0) / t / n, peak / 1024, sum / n / 1024
    printf "simulator (rendering included): CPU %.1f %% of one core\n", 100 * (s1 - s0) / t / n
}'
