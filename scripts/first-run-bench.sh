#!/usr/bin/env bash
# The demo's first run as a new user meets it, for docs/BENCHMARKS.md ("First run"): `relight demo`
# with an empty cache, and one steady session of the load harness (30 edits a second, every fifth
# an orbit, 512² JPEG) from the moment it serves, for 40 s, while the demo bakes its other modes.
# Each binary given runs in turn, `RUNS` times (default 2), alternating, so that builds compare
# side by side on one machine. Prints one table row per run; reports go under target/first-run/.
#   scripts/first-run-bench.sh BINARY [BINARY ...]
set -euo pipefail
cd "$(dirname "$0")/.."
[ $# -ge 1 ] || { echo "usage: $0 BINARY [BINARY ...]" >&2; exit 2; }
runs="${RUNS:-2}"
port="${PORT:-8092}"
out=target/first-run
mkdir -p "$out"
export RELIGHT_REQUIRE_GPU="${RELIGHT_REQUIRE_GPU:-0}"
# Waits up to $2 seconds for $1 to appear in the log $3.
wait_for() {
    local deadline=$((SECONDS + $2))
    until grep -q "$1" "$3"; do
        [ $SECONDS -lt $deadline ] || { echo "timed out waiting for '$1' in $3" >&2; return 1; }
        sleep 0.2
    done
}
echo "| binary | run | served at s | all modes at s | frames/s | p50 ms | p95 ms | p99 ms | max ms | errors |"
echo "|---|---|---|---|---|---|---|---|---|---|"
for run in $(seq 1 "$runs"); do
    for bin in "$@"; do
        tag="$(basename "$bin")-$run"
        work="$(mktemp -d)"
        start=$(date +%s.%N)
        "$bin" demo --cache "$work/cache" --out "$work/out" --addr "127.0.0.1:$port" >"$out/$tag.log" 2>&1 &
        demo=$!
        wait_for "relight serving" 600 "$out/$tag.log"
        served=$(date +%s.%N)
        "$bin" load --server "http://127.0.0.1:$port" --scenario steady --sessions 1 --duration 40 \
            --ramp-up 0 --json >"$out/$tag.json" 2>/dev/null
        wait_for "all its modes now" 600 "$out/$tag.log"
        finished=$(date +%s.%N)
        kill "$demo"
        wait "$demo" 2>/dev/null || true
        rm -rf "$work"
        python3 - "$bin" "$run" "$start" "$served" "$finished" "$out/$tag.json" <<'PY'
import json, sys
binary, run, start, served, finished, report = sys.argv[1:]
start, served, finished = float(start), float(served), float(finished)
r = json.load(open(report))
l = r["latency_ms"]
print(f"| {binary} | {run} | {served - start:.1f} | {finished - start:.1f} | "
      f"{r['frames']['per_second']:.1f} | {l['p50']:.1f} | {l['p95']:.1f} | {l['p99']:.1f} | "
      f"{l['max']:.1f} | {r['errors']['total']} |")
PY
    done
done
