#!/usr/bin/env bash
# The demo on a fresh machine: installs the one system library the build needs (libjpeg-turbo, with
# sudo when not root), builds the server, bakes the bundled scene on first run, renders it under
# its environments into out/ and serves it on http://127.0.0.1:8080. Arguments go to `relight demo`.
set -euo pipefail
cd "$(dirname "$0")/.."
RELIGHT_SKIP_VULKAN=1 scripts/install-system-packages.sh
exec cargo run --release -p relight-server -- demo "$@"
