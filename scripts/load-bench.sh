#!/usr/bin/env bash
# The load harness's full scenarios against a running server (default: the demo's, started with
# `scripts/demo.sh`), for docs/BENCHMARKS.md ("Load"). Writes each report as JSON under
# target/load/ and the sweeps' plots to docs/load-steady.svg (every fifth edit an orbit),
# docs/load-steady-lighting.svg (lighting edits only) and docs/load-steady-orbits.svg (every edit
# an orbit), and the capacity search's result (target/load/capacity.json). About nine minutes.
#   scripts/load-bench.sh [SERVER_URL]
set -euo pipefail
cd "$(dirname "$0")/.."
server="${1:-http://127.0.0.1:8080}"
out=target/load
mkdir -p "$out"
cargo build --release -p relight-server --quiet
relight=target/release/relight
# A server warms its BRDF families and their members in the background at start (about 15 s for
# the demo): wait for it, so that the first runs do not share the cores with that work.
if command -v curl >/dev/null; then
    for _ in $(seq 1 240); do
        if curl -fs "$server/metrics" | grep -q '^relight_brdf_families_warming 0$'; then
            break
        fi
        sleep 0.5
    done
fi
run() {
    local name="$1"
    shift
    echo "== $name"
    # With NICE=1 the harness runs at the lowest priority (word splitting intended).
    ${NICE:+nice -n 19} "$relight" load --server "$server" --json "$@" >"$out/$name.json" 2>"$out/$name.txt"
    grep -v '^\[' "$out/$name.txt" | tr '\r' '\n' | grep -v '^\[' || true
}
run sweep-steady --sweep 1,8,32,128 --duration 15 --ramp-up 2 --plot docs/load-steady.svg
# The capacity: the most steady sessions that each get their 30 edits a second within p99 50 ms.
run capacity --capacity --duration 15 --ramp-up 2
# Throughput beyond capacity, lighting edits only, the harness at the lowest priority: on one
# machine its own work (tens of thousands of edits to write, frames to read) would otherwise take
# the cores from the server it measures.
NICE=1 run sweep-steady-lighting --sweep 1,8,32,128 --orbit-every 0 --duration 15 --ramp-up 2 --plot docs/load-steady-lighting.svg
# Every edit an orbit, the harness at the lowest priority: each frame finds a new view whatever the
# load, so the frames' mix does not change with the sessions (with every fifth edit an orbit, the
# sessions beyond capacity get fewer frames, each of which carries an orbit).
NICE=1 run sweep-steady-orbits --sweep 1,2,4,8,32,128 --orbit-every 1 --duration 15 --ramp-up 2 --plot docs/load-steady-orbits.svg
run burst-8 --scenario burst --sessions 8 --duration 15 --ramp-up 2
run slow-reader-8 --scenario slow-reader --sessions 8 --duration 15 --ramp-up 2
run churn-8 --scenario churn --sessions 8 --duration 15 --ramp-up 2
run interactive-1 --scenario interactive --sessions 1 --duration 15 --ramp-up 0
run interactive-2 --scenario interactive --sessions 2 --duration 15 --ramp-up 1
run mixed-8 --scenario mixed --sessions 8 --duration 15 --ramp-up 2
run steady-32-60s --sessions 32 --duration 60 --ramp-up 2
