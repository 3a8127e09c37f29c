#!/usr/bin/env bash
# Installs the Debian packages Relight builds and tests with, where they are missing:
#   - libturbojpeg0-dev and pkg-config: libjpeg-turbo, the server's JPEG encoder (build time);
#   - mesa-vulkan-drivers: lavapipe, the software Vulkan adapter the GPU tests run on;
#   - chromium: the headless browser the web client's end-to-end tests drive (playwright-core).
# The demo skips the last two (RELIGHT_SKIP_VULKAN=1, RELIGHT_SKIP_CHROMIUM=1). Uses sudo when not
# run as root. Both the demo (scripts/demo.sh) and CI (.ci/run) call it.
set -euo pipefail
missing=()
pkg-config --exists libturbojpeg 2>/dev/null || missing+=(libturbojpeg0-dev)
command -v pkg-config >/dev/null 2>&1 || missing+=(pkg-config)
if [ "${RELIGHT_SKIP_VULKAN:-}" != 1 ] && ! ls /usr/share/vulkan/icd.d/lvp_icd*.json >/dev/null 2>&1; then
    missing+=(mesa-vulkan-drivers)
fi
if [ "${RELIGHT_SKIP_CHROMIUM:-}" != 1 ] && ! command -v chromium >/dev/null 2>&1; then
    missing+=(chromium)
fi
if [ ${#missing[@]} -eq 0 ]; then
    exit 0
fi
echo "== installing ${missing[*]}"
SUDO=""
if [ "$(id -u)" != 0 ]; then SUDO="sudo"; fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get install -y --no-install-recommends "${missing[@]}" \
    || { $SUDO apt-get update && $SUDO apt-get install -y --no-install-recommends "${missing[@]}"; }
