#!/usr/bin/env bash
# Runs every check Relight's CI runs: formatting, clippy (warnings are errors) and all tests, in release
# mode (the bake-based end-to-end tests ray-trace millions of rays and are slow unoptimized), then the
# browser client's tests (its npm packages installed from web-client/package-lock.json), and the
# deployment's checks (deploy/package-lock.json).
# Slow suites would go behind RELIGHT_SLOW=1; none is slow enough yet.
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TERM_COLOR=never
# Mesa's Vulkan loader warns on every device without a runtime directory.
if [ -z "${XDG_RUNTIME_DIR:-}" ]; then
    XDG_RUNTIME_DIR="$(mktemp -d)"
    export XDG_RUNTIME_DIR
fi
echo "== cargo fmt --check"
cargo fmt --all -- --check
echo "== cargo clippy"
cargo clippy --release --all-targets --locked -- -D warnings
echo "== cargo test"
cargo test --release --workspace --locked
# The browser client (Node 20 or later): its basis against the vectors the Rust tests just checked,
# then the built client in headless Chromium against the relight binary cargo just built.
echo "== web client: npm ci, tsc, vitest"
(cd web-client && npm ci --no-audit --no-fund && npm test)
echo "== web client: build, end-to-end in Chromium"
(cd web-client && npm run build && npm run e2e)
# The deployment (deploy/): the Kubernetes manifests rendered by kustomize for every overlay and
# validated against the API schemas and the relight binary's flags, and the Dockerfile linted.
echo "== deploy: kustomize, Kubernetes schemas, dockerlint"
(cd deploy && npm ci --no-audit --no-fund && npm test)
