#!/usr/bin/env bash
# GPU benchmarks, unattended, on a machine with an NVIDIA GPU (or any Vulkan GPU):
#
#     scripts/gpu-bench.sh            # hardware GPU only (fails if there is none)
#     scripts/gpu-bench.sh --any      # also a software adapter (lavapipe), as on the dev machine
#
# Prints the adapter, the device's copy bandwidth and the host's read bandwidth, then the table of
# docs/BENCHMARKS.md "GPU relighting": CPU and GPU time per frame at 100K and 300K vertices and
# 512×512 pixel receivers, 200 and 1000 terms, bytes read per frame over the device bandwidth.
# Needs: the Vulkan loader (libvulkan1) and the GPU's Vulkan driver (NVIDIA's ships nvidia_icd.json);
# a Rust toolchain unless RELIGHT_BIN names a prebuilt `relight` binary. The first run bakes two
# small transports into target/bench-cache (about half a minute on 16 cores).
set -euo pipefail
cd "$(dirname "$0")/.."
backend=auto
if [ "${1:-}" = "--any" ]; then backend=gpu; shift; fi
if command -v nvidia-smi >/dev/null 2>&1; then
    nvidia-smi --query-gpu=name,memory.total,driver_version,clocks.max.memory --format=csv || true
fi
if ! ldconfig -p 2>/dev/null | grep -q 'libvulkan\.so\.1'; then
    echo "error: the Vulkan loader (libvulkan.so.1) is missing: install libvulkan1" >&2
    exit 1
fi
bin="${RELIGHT_BIN:-target/release/relight}"
if [ -z "${RELIGHT_BIN:-}" ]; then
    cargo build --release --locked -p relight-server
fi
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-$(mktemp -d)}"
exec "$bin" bench gpu --backend "$backend" "$@"
