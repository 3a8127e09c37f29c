#!/usr/bin/env bash
# The demo on a fresh machine: installs the one system library the build needs (libjpeg-turbo, with
# sudo when not root), builds the browser client and the server, bakes the bundled scene on first
# run, renders it under its environments into out/ and serves it with the client on
# http://127.0.0.1:8080. Arguments go to `relight demo`.
set -euo pipefail
cd "$(dirname "$0")/.."
RELIGHT_SKIP_VULKAN=1 RELIGHT_SKIP_CHROMIUM=1 RELIGHT_SKIP_NGINX=1 scripts/install-system-packages.sh
# The browser client (Node 20 or later), built when its build is missing or older than its sources,
# alongside the server's build (its npm packages download while cargo compiles).
client=""
if command -v npm >/dev/null 2>&1; then
    if [ ! -f web-client/dist/index.html ] || [ -n "$(find web-client/src web-client/index.html web-client/package.json web-client/vite.config.ts -newer web-client/dist/index.html -print -quit)" ]; then
        echo "== building the browser client"
        (cd web-client && { [ -d node_modules ] || npm ci --no-audit --no-fund --loglevel=error; } && npm run build --silent) &
        client=$!
    fi
else
    echo "npm not found: serving the API without the browser client (install Node 20 or later)"
fi
cargo build --release -p relight-server
if [ -n "$client" ] && ! wait "$client"; then
    echo "the browser client did not build: serving the API without it"
fi
exec cargo run --release -p relight-server -- demo "$@"
