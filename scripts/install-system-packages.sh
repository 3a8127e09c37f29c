#!/usr/bin/env bash
# Installs the Debian packages Relight builds and tests with, where they are missing:
#   - libturbojpeg0-dev and pkg-config: libjpeg-turbo, the server's JPEG encoder (build time);
#   - mesa-vulkan-drivers: lavapipe, the software Vulkan adapter the GPU tests run on;
#   - chromium: the headless browser the web client's end-to-end tests drive (playwright-core);
#   - nginx-light: the router of the scale-out test (server/tests/router.rs), the same nginx the
#     cluster routes with (deploy/router); installed without starting Debian's nginx service.
# The demo skips the last three (RELIGHT_SKIP_VULKAN=1, RELIGHT_SKIP_CHROMIUM=1,
# RELIGHT_SKIP_NGINX=1). Uses sudo when not run as root. Both the demo (scripts/demo.sh) and CI
# (.ci/run) call it.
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
nginx=0
if [ "${RELIGHT_SKIP_NGINX:-}" != 1 ] && [ ! -x /usr/sbin/nginx ]; then
    missing+=(nginx-light)
    nginx=1
fi
if [ ${#missing[@]} -eq 0 ]; then
    exit 0
fi
echo "== installing ${missing[*]}"
SUDO=""
if [ "$(id -u)" != 0 ]; then SUDO="sudo"; fi
export DEBIAN_FRONTEND=noninteractive
# Debian starts an installed nginx as a service on port 80; the tests run their own. A policy-rc.d
# that answers 101 ("action forbidden") keeps the package from starting it, for this install only.
policy=""
if [ "$nginx" = 1 ] && [ ! -e /usr/sbin/policy-rc.d ]; then
    policy=/usr/sbin/policy-rc.d
    printf '#!/bin/sh\nexit 101\n' | $SUDO tee "$policy" >/dev/null
    $SUDO chmod +x "$policy"
    trap '$SUDO rm -f "$policy"' EXIT
fi
$SUDO apt-get install -y --no-install-recommends "${missing[@]}" \
    || { $SUDO apt-get update && $SUDO apt-get install -y --no-install-recommends "${missing[@]}"; }
