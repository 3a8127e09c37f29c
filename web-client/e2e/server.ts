// The real server for the end-to-end tests: the `relight` binary of this checkout (cargo's release
// build; RELIGHT_BIN overrides), serving a scene baked for the run and this client's dist/.

import { spawn, execFileSync, type ChildProcess } from "node:child_process";
import { mkdtempSync, existsSync, rmSync } from "node:fs";
import { tmpdir } from "node:os";
import { join, resolve } from "node:path";

const root = resolve(import.meta.dirname, "../..");

export interface RunningServer {
  url: string;
  stop(): Promise<void>;
}

function relightBinary(): string {
  const bin = process.env.RELIGHT_BIN ?? join(root, "target/release/relight");
  if (!existsSync(bin)) {
    throw new Error(`${bin} is missing: cargo build --release -p relight-server first (the test command does)`);
  }
  return bin;
}

/// Bakes the demo scene at 6×16² (vertices, one ray a texel: a few seconds), for the wavelet, the
/// triple-product and the in–out modes, and serves it with the built client on an ephemeral
/// loopback port.
export async function startServer(): Promise<RunningServer> {
  const bin = relightBinary();
  const dir = mkdtempSync(join(tmpdir(), "relight-e2e-"));
  execFileSync(bin, [
    "bake",
    "--scene", join(root, "scenes/demo/scene.toml"),
    "--receivers", "vertices",
    "--resolution", "16",
    "--samples", "1",
    "--out", join(dir, "demo.rlt"),
  ], { stdio: ["ignore", "ignore", "inherit"] });
  // Its triple-product sibling: the same scene with swappable glossy materials.
  execFileSync(bin, [
    "bake",
    "--scene", join(root, "scenes/demo/scene.toml"),
    "--receivers", "vertices",
    "--mode", "triple",
    "--resolution", "16",
    "--samples", "1",
    "--out", join(dir, "demo.triple.rlt"),
  ], { stdio: ["ignore", "ignore", "inherit"] });
  // Its in–out sibling: the bunny as the demo bakes it (GGX α 0.6 within 20%).
  execFileSync(bin, [
    "bake",
    "--scene", join(root, "scenes/demo/scene.toml"),
    "--receivers", "vertices",
    "--mode", "inout",
    "--material", "clay=ggx:0.6",
    "--factor-error", "0.2",
    "--resolution", "16",
    "--samples", "1",
    "--out", join(dir, "demo.inout.rlt"),
  ], { stdio: ["ignore", "ignore", "inherit"] });
  const child: ChildProcess = spawn(bin, ["serve", "--scenes", dir, "--web", join(root, "web-client/dist"), "--addr", "127.0.0.1:0"], {
    stdio: ["ignore", "pipe", "inherit"],
    env: { ...process.env, RUST_LOG: "warn" },
  });
  const url = await new Promise<string>((resolveUrl, reject) => {
    let out = "";
    const timer = setTimeout(() => reject(new Error(`the server did not start: ${out}`)), 60_000);
    child.stdout!.on("data", (chunk: Buffer) => {
      out += chunk.toString();
      const m = out.match(/on (http:\/\/127\.0\.0\.1:\d+)/);
      if (m) {
        clearTimeout(timer);
        resolveUrl(m[1]!);
      }
    });
    child.on("exit", (code) => reject(new Error(`the server exited with ${code}: ${out}`)));
  });
  return {
    url,
    stop: async () => {
      child.kill("SIGTERM");
      await new Promise((r) => child.once("exit", r));
      rmSync(dir, { recursive: true, force: true });
    },
  };
}
