// The real server for the end-to-end tests: the `relight` binary of this checkout (cargo's release
// build; RELIGHT_BIN overrides), serving a scene baked for the run and this client's dist/.

import { spawn, execFileSync, type ChildProcess } from "node:child_process";
import { mkdtempSync, existsSync, readFileSync, rmSync, writeFileSync } from "node:fs";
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
/// triple-product, the in–out and the SH modes, and as the pixels of its front camera at 128² (the scene
/// `pixels`), and serves them with the built client on an ephemeral loopback port.
export async function startServer(): Promise<RunningServer> {
  const bin = relightBinary();
  const dir = mkdtempSync(join(tmpdir(), "relight-e2e-"));
  // The wavelet transport, then its siblings: the triple-product mode (swappable glossy
  // materials), the in–out mode (the bunny as the demo bakes it, GGX α 0.6 within 20%) and the SH
  // mode.
  const bakes: [string, string[]][] = [
    ["demo.rlt", []],
    ["demo.triple.rlt", ["--mode", "triple"]],
    ["demo.inout.rlt", ["--mode", "inout", "--material", "clay=ggx:0.6", "--factor-error", "0.2"]],
    // The SH mode at order 6 (49 terms), whose lighting the browser projects.
    ["demo.sh.rlt", ["--mode", "sh", "--order", "6"]],
  ];
  for (const [file, mode] of bakes) {
    execFileSync(bin, [
      "bake",
      "--scene", join(root, "scenes/demo/scene.toml"),
      "--receivers", "vertices",
      ...mode,
      "--resolution", "16",
      "--samples", "1",
      "--out", join(dir, file),
    ], { stdio: ["ignore", "ignore", "inherit"] });
  }
  // The fixed-view scene: the demo's manifest with its assets' paths made absolute and its cameras
  // at 128² (3 s to bake), outside the served folder.
  const manifestDir = mkdtempSync(join(tmpdir(), "relight-e2e-manifest-"));
  const manifest = join(manifestDir, "pixels.toml");
  writeFileSync(
    manifest,
    readFileSync(join(root, "scenes/demo/scene.toml"), "utf8")
      .replaceAll('"../assets/', `"${join(root, "scenes/assets")}/`)
      .replace(/^width = 512$/gm, "width = 128")
      .replace(/^height = 512$/gm, "height = 128"),
  );
  execFileSync(bin, [
    "bake",
    "--scene", manifest,
    "--receivers", "pixels",
    "--camera", "front",
    "--resolution", "16",
    "--samples", "1",
    "--pixel-samples", "1",
    "--out", join(dir, "pixels.rlt"),
  ], { stdio: ["ignore", "ignore", "inherit"] });
  rmSync(manifestDir, { recursive: true, force: true });
  return serveWith(bin, ["serve", "--scenes", dir, "--web", join(root, "web-client/dist"), "--addr", "127.0.0.1:0"], 60_000, [dir]);
}

/// Runs the README's main command as a new user's first run does: `relight demo` with an empty
/// cache, which bakes the demo's wavelet transport, serves it (with this client's dist/) and bakes
/// its other modes while it serves. Resolves once it serves; `output()` is what it printed so far.
export async function startDemo(): Promise<RunningServer & { output(): string }> {
  const dir = mkdtempSync(join(tmpdir(), "relight-e2e-demo-"));
  return serveWith(
    relightBinary(),
    ["demo", "--cache", join(dir, "cache"), "--out", join(dir, "out"), "--addr", "127.0.0.1:0"],
    300_000,
    [dir],
  );
}

/// Spawns `bin args` and resolves with its URL once it prints that it serves (within `timeoutMs`);
/// stopping it removes `dirs`.
async function serveWith(
  bin: string,
  args: string[],
  timeoutMs: number,
  dirs: string[],
): Promise<RunningServer & { output(): string }> {
  const child: ChildProcess = spawn(bin, args, {
    stdio: ["ignore", "pipe", "inherit"],
    env: { ...process.env, RUST_LOG: "warn" },
  });
  let out = "";
  child.stdout!.on("data", (chunk: Buffer) => {
    out += chunk.toString();
  });
  const url = await new Promise<string>((resolveUrl, reject) => {
    const timer = setTimeout(() => reject(new Error(`the server did not start: ${out}`)), timeoutMs);
    child.stdout!.on("data", () => {
      const m = out.match(/on (http:\/\/127\.0\.0\.1:\d+)/);
      if (m) {
        clearTimeout(timer);
        resolveUrl(m[1]!);
      }
    });
    child.on("exit", (code) => {
      clearTimeout(timer);
      reject(new Error(`the server exited with ${code}: ${out}`));
    });
  });
  return {
    url,
    stop: async () => {
      child.kill("SIGTERM");
      await new Promise((r) => child.once("exit", r));
      for (const d of dirs) {
        rmSync(d, { recursive: true, force: true });
      }
    },
    output: () => out,
  };
}
