#!/usr/bin/env bash
# GPU benchmarks, unattended, on a machine with an NVIDIA GPU (or any Vulkan GPU):
#
#     scripts/gpu-bench.sh            # hardware GPU only (fails if there is none)
#     scripts/gpu-bench.sh --any      # also a software adapter (lavapipe), as on the dev machine
#
# Prints the adapter, the device's copy bandwidth and the host's read bandwidth, then the table of
# docs/BENCHMARKS.md "GPU relighting": CPU and GPU time per frame at 100K and 300K vertices and
# 512×512 pixel receivers, 200 and 1000 terms, bytes read per frame over the device bandwidth.
# Needs: the Vulkan loader (libvulkan1) and the GPU's Vulkan driver; a Rust toolchain unless
# RELIGHT_BIN names a prebuilt `relight` binary. The first run bakes two small transports into
# target/bench-cache (about half a minute on 16 cores).
#
# Containers made for CUDA often lack both Vulkan pieces. Without a system loader, set
# RELIGHT_VULKAN_LOADER to a copied libvulkan.so.1. Without NVIDIA's ICD manifest (nvidia_icd.json),
# the script writes one for the driver library the container does have (libGLX_nvidia.so.0, which
# holds NVIDIA's Vulkan driver) and points the loader at it.
set -euo pipefail
cd "$(dirname "$0")/.."
backend=auto
if [ "${1:-}" = "--any" ]; then backend=gpu; shift; fi
if command -v nvidia-smi >/dev/null 2>&1; then
    nvidia-smi --query-gpu=name,memory.total,driver_version,clocks.max.memory --format=csv || true
fi
if [ -n "${RELIGHT_VULKAN_LOADER:-}" ]; then
    [ -f "$RELIGHT_VULKAN_LOADER" ] || { echo "error: RELIGHT_VULKAN_LOADER=$RELIGHT_VULKAN_LOADER is not a file" >&2; exit 1; }
    loader_dir="$(mktemp -d)"
    ln -s "$(realpath "$RELIGHT_VULKAN_LOADER")" "$loader_dir/libvulkan.so.1"
    export LD_LIBRARY_PATH="$loader_dir${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
elif ! ldconfig -p 2>/dev/null | grep -q 'libvulkan\.so\.1'; then
    echo "error: the Vulkan loader (libvulkan.so.1) is missing: install libvulkan1, or set RELIGHT_VULKAN_LOADER to a copy of it" >&2
    exit 1
fi
if [ -z "${VK_ICD_FILENAMES:-}${VK_DRIVER_FILES:-}" ] \
    && ! ls /usr/share/vulkan/icd.d/nvidia*.json /etc/vulkan/icd.d/nvidia*.json >/dev/null 2>&1; then
    nvidia_vk="$(ldconfig -p 2>/dev/null | awk '/libGLX_nvidia\.so\.0 .*x86-64/ {print $NF; exit}')"
    if [ -n "$nvidia_vk" ]; then
        icd="$(mktemp -d)/nvidia_icd.json"
        printf '{"file_format_version": "1.0.0", "ICD": {"library_path": "%s", "api_version": "1.3.0"}}\n' "$nvidia_vk" >"$icd"
        echo "no NVIDIA Vulkan ICD manifest installed; using $icd for $nvidia_vk"
        export VK_ICD_FILENAMES="$icd" VK_DRIVER_FILES="$icd"
    elif command -v nvidia-smi >/dev/null 2>&1; then
        echo "warning: an NVIDIA GPU but no Vulkan driver for it (no nvidia_icd.json, no libGLX_nvidia.so.0);" \
            "a container needs NVIDIA_DRIVER_CAPABILITIES to include graphics" >&2
    fi
fi
bin="${RELIGHT_BIN:-target/release/relight}"
if [ -z "${RELIGHT_BIN:-}" ]; then
    cargo build --release --locked -p relight-server
fi
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-$(mktemp -d)}"
exec "$bin" bench gpu --backend "$backend" "$@"
