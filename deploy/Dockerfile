# The Relight server with its browser client, for the GPU (Vulkan) or CPU backend.
#
#   docker build -f deploy/Dockerfile --build-arg RELIGHT_COMMIT="$(git rev-parse --short=12 HEAD)" -t relight .
#   docker run -p 8080:8080 -v "$PWD/cache/demo:/scenes:ro" -e RELIGHT_API_KEYS="$(cat keys.toml)" relight
#
# Stages: `server` builds the relight binary (Rust, the workspace's lock file), `web` builds the
# browser client (Node 20, its lock file), and the runtime stage is Debian slim with the Vulkan
# loader, libjpeg-turbo, the bundled environments and the two builds, run as an unprivileged user.
# On NVIDIA nodes the container toolkit mounts the driver; NVIDIA_DRIVER_CAPABILITIES must include
# `graphics`, which brings the Vulkan driver and its ICD manifest (compute alone does not:
# scripts/gpu-bench.sh found that out). Without a GPU the server falls back to its CPU backend.

FROM rust:1.95-slim-bookworm AS server
RUN apt-get update \
    && apt-get install -y --no-install-recommends libturbojpeg0-dev pkg-config \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /src
# Every workspace member's sources: cargo reads them all to resolve the workspace.
COPY Cargo.toml Cargo.lock ./
COPY protocol protocol
COPY scenes scenes
COPY server server
COPY tests tests
COPY fuzz fuzz
# The commit `/metrics` names (`relight_build_info`): the build context leaves out .git.
ARG RELIGHT_COMMIT=unknown
RUN cargo build --release --locked -p relight-server --bin relight

FROM node:20-bookworm-slim AS web
WORKDIR /src/web-client
COPY web-client/package.json web-client/package-lock.json ./
RUN npm ci --no-audit --no-fund
COPY web-client ./
RUN npm run build

FROM debian:bookworm-slim
RUN apt-get update \
    && apt-get install -y --no-install-recommends libturbojpeg0 libvulkan1 ca-certificates \
    && rm -rf /var/lib/apt/lists/* \
    && useradd --system --uid 10001 --user-group --home-dir /var/lib/relight --create-home relight \
    && mkdir -p /scenes /var/cache/relight \
    && chown relight:relight /var/cache/relight
COPY --from=server /src/target/release/relight /usr/local/bin/relight
COPY --from=web /src/web-client/dist /usr/share/relight/web
COPY scenes/assets/envs /usr/share/relight/envs
COPY scenes/assets/LICENSE-CC0 /usr/share/relight/LICENSE-CC0
# NVIDIA's Vulkan ICD manifest, for hosts whose container toolkit mounts the driver library
# (NVIDIA_DRIVER_CAPABILITIES with graphics) but not the manifest; where the library is absent (CPU
# nodes) the loader skips it and the server runs on the CPU.
COPY deploy/nvidia_icd.json /etc/vulkan/icd.d/nvidia_icd.json
ENV NVIDIA_VISIBLE_DEVICES=all \
    NVIDIA_DRIVER_CAPABILITIES=compute,graphics,utility \
    XDG_RUNTIME_DIR=/tmp
USER 10001:10001
WORKDIR /var/lib/relight
EXPOSE 8080
# SIGTERM: the server stops accepting, closes WebSocket sessions with 1001 and finishes requests.
STOPSIGNAL SIGTERM
ENTRYPOINT ["/usr/local/bin/relight"]
CMD ["serve", "--scenes", "/scenes", "--addr", "0.0.0.0:8080", "--web", "/usr/share/relight/web", "--environments", "/usr/share/relight/envs", "--families", "/var/cache/relight/brdf-families"]
