// The lighting-design client: pick a scene, light it with an environment and painted lights, orbit
// the camera, and watch the frames the server streams back. The lighting is computed here (see
// app/lighting.ts); the server relights with the coefficients it is sent.

import "./style.css";
import { OrbitCamera } from "./app/camera";
import { LightingEngine, lightingChanges, termsOf, type AreaLight, type LightingResult, type LightingSetup, type ShResult } from "./app/lighting";
import { colourRole, familyMaterial, linearFromHex, type MaterialChoice } from "./app/materials";
import { Session } from "./app/session";
import { basisFunction, shTerms, SH_IRRADIANCE_ORDER, type ShLighting, type Weighting } from "./basis";
import { type BackdropSpec, type FrameHeader, type OutputSpec, type SceneInfo } from "./protocol";

const $ = <T extends HTMLElement>(id: string) => document.getElementById(id) as T;

const ui = {
  scene: $<HTMLSelectElement>("scene"),
  mode: $<HTMLSelectElement>("mode"),
  status: $<HTMLSpanElement>("status"),
  frame: $<HTMLCanvasElement>("frame"),
  viewport: $<HTMLElement>("viewport"),
  stats: $<HTMLDivElement>("stats"),
  viewNote: $<HTMLDivElement>("view-note"),
  environment: $<HTMLSelectElement>("environment"),
  upload: $<HTMLInputElement>("upload"),
  uploadProgress: $<HTMLProgressElement>("upload-progress"),
  uploadStatus: $<HTMLOutputElement>("upload-status"),
  panorama: $<HTMLCanvasElement>("panorama"),
  rotation: $<HTMLInputElement>("rotation"),
  exposure: $<HTMLInputElement>("exposure"),
  terms: $<HTMLInputElement>("terms"),
  weighting: $<HTMLSelectElement>("weighting"),
  haarControls: $<HTMLDivElement>("haar-controls"),
  shControls: $<HTMLDivElement>("sh-controls"),
  shOrder: $<HTMLInputElement>("sh-order"),
  shNine: $<HTMLButtonElement>("sh-nine"),
  lights: $<HTMLDivElement>("lights"),
  approximation: $<HTMLParagraphElement>("approximation"),
  coefficients: $<HTMLCanvasElement>("coefficients"),
  preset: $<HTMLSelectElement>("preset"),
  materials: $<HTMLDivElement>("materials"),
  scale: $<HTMLSelectElement>("scale"),
  savePng: $<HTMLButtonElement>("save-png"),
  saveExr: $<HTMLButtonElement>("save-exr"),
  error: $<HTMLParagraphElement>("error"),
  help: $<HTMLDialogElement>("help"),
  helpButton: $<HTMLButtonElement>("help-button"),
};

/// What the URL's hash restores.
interface Shared {
  scene?: string;
  mode?: string;
  preset?: string;
  orbit?: [number, number, number, number, number, number, number];
  setup?: LightingSetup;
  /// The material panel's swaps, by scene material.
  materials?: Record<string, MaterialChoice>;
}

const state = {
  scene: null as SceneInfo | null,
  session: null as Session | null,
  engine: null as LightingEngine | null,
  setup: {
    environment: null,
    rotationDeg: 0,
    exposureEv: 0,
    terms: 200,
    weighting: "area",
    lights: [],
  } as LightingSetup,
  result: null as LightingResult | null,
  /// The SH mode's last lighting, when the session is lit in SH.
  shResult: null as ShResult | null,
  /// The material panel's swaps, by scene material, and the overrides they make (sent with
  /// `set_material`).
  materials: {} as Record<string, MaterialChoice>,
  overrides: {} as Record<string, Record<string, unknown>>,
  undo: [] as string[],
  redo: [] as string[],
  orbit: new OrbitCamera(),
  selectedLight: -1,
  lightingDirty: false,
  viewDirty: false,
  frameTimes: [] as number[],
  /// When the oldest lighting edit not yet sent was made.
  editAt: undefined as number | undefined,
  /// Sent lighting updates waiting for their frame: (sequence number, time of the edit).
  pendingEdits: [] as [number, number][],
  /// Milliseconds from each lighting edit to the frame that shows it, and the bytes each update sent.
  latencies: [] as number[],
  updateBytes: [] as number[],
};

/// Where an error shows: next to what caused it.
type ErrorPlace = "general" | "lighting" | "view" | "material" | "upload";

const errorPlaces: Record<ErrorPlace, string> = {
  general: "error",
  lighting: "error-lighting",
  view: "error-view",
  material: "error-material",
  upload: "error-upload",
};

function showError(text: string, place: ErrorPlace = "general"): void {
  document.getElementById(errorPlaces[place])!.textContent = text;
}

/// Clears every error (a new scene, a successful retry).
function clearErrors(): void {
  for (const id of Object.values(errorPlaces)) {
    document.getElementById(id)!.textContent = "";
  }
}

/// The panel a control message's error belongs next to.
function placeOf(kind: string | null): ErrorPlace {
  switch (kind) {
    case "update_lighting":
    case "set_lighting":
    case "set_backdrop":
      return "lighting";
    case "set_view":
      return "view";
    case "set_material":
    case "set_mode":
      return "material";
    default:
      return "general";
  }
}

/// A failed response's error as `code: message` (the server's JSON error body, or the HTTP status).
async function errorText(r: Response): Promise<string> {
  const body = await r.json().catch(() => ({ code: String(r.status), message: r.statusText }));
  return `${body.code}: ${body.message}`;
}

async function fetchJson<T>(url: string): Promise<T> {
  const r = await fetch(url);
  if (!r.ok) {
    throw new Error(await errorText(r));
  }
  return (await r.json()) as T;
}

/// The environment's lat-long radiance from the server (f32 RGB), at most 512 wide: projecting it
/// onto a 6×32² cubemap then takes 8×8 samples a texel, about 15 ms a rotation in the browser (a
/// 1024-wide image takes four times as long, for lighting no one could tell apart at 200 terms).
async function fetchEnvironment(name: string) {
  // `scene` routes the request to the scene's replica behind a sharded deployment's router.
  const r = await fetch(`/v1/environments/${encodeURIComponent(name)}/image?max_width=512${sceneQuery()}`);
  if (!r.ok) {
    throw new Error(await errorText(r));
  }
  const width = Number(r.headers.get("x-relight-width"));
  const height = Number(r.headers.get("x-relight-height"));
  return { width, height, texels: new Float32Array(await r.arrayBuffer()) };
}

// ---- the URL -------------------------------------------------------------------------------

function readHash(): Shared {
  try {
    return JSON.parse(decodeURIComponent(location.hash.slice(1))) as Shared;
  } catch {
    return {};
  }
}

function writeHash(): void {
  const o = state.orbit;
  const shared: Shared = {
    scene: state.scene?.id,
    mode: ui.mode.value,
    preset: ui.preset.value,
    orbit: [o.target[0], o.target[1], o.target[2], o.distance, o.yaw, o.pitch, o.fovDeg],
    setup: state.setup,
    materials: Object.keys(state.materials).length > 0 ? state.materials : undefined,
  };
  history.replaceState(null, "", `#${encodeURIComponent(JSON.stringify(shared))}`);
}

// ---- lighting ------------------------------------------------------------------------------

/// Records the set-up for undo before an edit.
function remember(): void {
  state.undo.push(JSON.stringify(state.setup));
  if (state.undo.length > 200) {
    state.undo.shift();
  }
  state.redo = [];
}

function lightingEdited(): void {
  state.lightingDirty = true;
  state.editAt ??= performance.now();
  syncLightingControls();
  drawPanorama();
  writeHash();
}

function syncLightingControls(): void {
  const s = state.setup;
  ui.rotation.value = String(s.rotationDeg);
  ui.exposure.value = String(s.exposureEv);
  ui.terms.value = String(s.terms);
  ui.weighting.value = s.weighting;
  (document.getElementById("rotation-value") as HTMLOutputElement).value = `${s.rotationDeg.toFixed(1)}°`;
  (document.getElementById("exposure-value") as HTMLOutputElement).value = `${s.exposureEv.toFixed(1)} EV`;
  (document.getElementById("terms-value") as HTMLOutputElement).value = String(s.terms);
  const order = shOrder();
  ui.shOrder.value = String(order);
  (document.getElementById("sh-order-value") as HTMLOutputElement).value = `${order} (${shTerms(order)} terms)`;
  ui.environment.value = s.environment ?? "";
  renderLightList();
}

function renderLightList(): void {
  ui.lights.replaceChildren(
    ...state.setup.lights.map((light, i) => {
      const row = document.createElement("div");
      row.className = i === state.selectedLight ? "light selected" : "light";
      const hex = (c: number) => Math.round(Math.min(1, c) * 255).toString(16).padStart(2, "0");
      const color = document.createElement("input");
      color.type = "color";
      color.value = `#${hex(light.color[0])}${hex(light.color[1])}${hex(light.color[2])}`;
      color.oninput = () => {
        remember();
        const v = color.value;
        light.color = [1, 3, 5].map((k) => parseInt(v.slice(k, k + 2), 16) / 255) as [number, number, number];
        lightingEdited();
      };
      const intensity = document.createElement("input");
      intensity.type = "range";
      intensity.min = "-2";
      intensity.max = "4";
      intensity.step = "0.05";
      intensity.value = String(Math.log10(light.intensity));
      intensity.title = "intensity (log10)";
      intensity.oninput = () => {
        light.intensity = 10 ** Number(intensity.value);
        lightingEdited();
      };
      intensity.onpointerdown = remember;
      const remove = document.createElement("button");
      remove.textContent = "×";
      remove.title = "remove the light";
      remove.onclick = () => {
        remember();
        state.setup.lights.splice(i, 1);
        state.selectedLight = -1;
        lightingEdited();
      };
      row.append(`light ${i + 1} `, color, intensity, remove);
      row.onclick = () => {
        state.selectedLight = i;
        renderLightList();
        drawPanorama();
      };
      return row;
    }),
  );
}

/// The environment the lighting is computed from, at its rotation and exposure: what shows behind
/// the scene (null with painted lights alone, whose backdrop is what the coefficients rebuild).
function backdrop(): BackdropSpec | null {
  const s = state.setup;
  return s.environment ? { name: s.environment, rotation_deg: s.rotationDeg, exposure_ev: s.exposureEv } : null;
}

/// Whether the session's lighting is SH coefficients the browser projects: the SH mode of a scene
/// that lists its order.
function shMode(): boolean {
  return ui.mode.value === "sh" && state.scene?.sh_order !== undefined;
}

/// The SH order the lighting is sent at: the set-up's, within the scene's.
function shOrder(): number {
  const most = state.scene?.sh_order ?? 0;
  return Math.min(Math.max(Math.round(state.setup.shOrder ?? most), 0), most);
}

/// Shows the controls of the basis the mode is lit in: Haar terms and weighting, or the SH order.
function syncModeControls(): void {
  const sh = shMode();
  ui.haarControls.hidden = sh;
  ui.shControls.hidden = !sh;
  ui.shOrder.max = String(state.scene?.sh_order ?? 0);
  ui.coefficients.title = sh ? "The SH lighting's mean radiance per texel, on the unfolded cubemap" : "Kept coefficients on the unfolded cubemap";
  syncLightingControls();
}

/// Evaluates the lighting when it changed and sends the delta, at most one update ahead of the
/// frames that reflect it (a drag never builds a queue).
function pump(): void {
  try {
    pumpOnce();
  } catch (e) {
    // An edit the client cannot evaluate (say, transport weighting without the scene's weights)
    // is reported where it was made; the loop goes on.
    showError(String(e instanceof Error ? e.message : e), "lighting");
  }
  requestAnimationFrame(pump);
}

function pumpOnce(): void {
  const session = state.session;
  const engine = state.engine;
  if (session && engine && session.isOpen && state.lightingDirty && session.lastSent - session.lastReflected <= 1 && shMode()) {
    state.lightingDirty = false;
    const result = engine.evaluateSh({ ...state.setup, shOrder: shOrder() }, state.scene!.sh_order!);
    state.shResult = result;
    const before = session.bytesSent;
    session.setShLighting(result.lighting, backdrop());
    state.pendingEdits.push([session.lastSent, state.editAt ?? performance.now()]);
    state.updateBytes.push(session.bytesSent - before);
    state.editAt = undefined;
    const order = result.lighting.order;
    ui.approximation.textContent = `SH order ${order}: ${shTerms(order)} coefficients, relative L2 error ${(100 * result.error).toFixed(2)}% against the full lighting (${result.ms.toFixed(1)} ms in the browser)`;
    drawShLighting(result.lighting);
  } else if (session && engine && session.isOpen && state.lightingDirty && session.lastSent - session.lastReflected <= 1) {
    state.lightingDirty = false;
    state.shResult = null;
    const result = engine.evaluate(state.setup);
    state.result = result;
    const changes = lightingChanges(session.lighting, termsOf(result));
    const before = session.bytesSent;
    // Behind the scene, the environment itself rather than what the kept coefficients rebuild,
    // carried by the update that changes the lighting.
    session.updateLighting(engine.layout.resolution, changes, backdrop());
    if (changes.length > 0) {
      state.pendingEdits.push([session.lastSent, state.editAt ?? performance.now()]);
      state.updateBytes.push(session.bytesSent - before);
    }
    state.editAt = undefined;
    ui.approximation.textContent = `${result.kept.length} of ${engine.layout.texelCount} coefficients, relative L2 error ${(100 * result.error).toFixed(2)}% against the full lighting (${result.ms.toFixed(1)} ms in the browser)`;
    drawCoefficients(result);
  }
  if (state.viewDirty && state.scene?.receiver_kind === "pixels") {
    // A fixed view: the preset the session was given is the only one; nothing to send.
    state.viewDirty = false;
  }
  if (session && session.isOpen && state.viewDirty && state.scene?.receiver_kind === "vertices") {
    state.viewDirty = false;
    const [w, h] = frameSize();
    session.setView({ kind: "camera", camera: state.orbit.camera(w, h) });
    writeHash();
  }
}

// ---- drawing -------------------------------------------------------------------------------

/// A frame size the URL forces (`?frame=WxH`, for benchmarks), if any.
const forcedSize = (() => {
  const m = new URLSearchParams(location.search).get("frame")?.match(/^(\d+)x(\d+)$/);
  return m ? ([Number(m[1]), Number(m[2])] as [number, number]) : null;
})();

/// The frame size for the viewport: its device pixels (times the resolution choice), capped.
function frameSize(): [number, number] {
  if (forcedSize) {
    return forcedSize;
  }
  const r = ui.viewport.getBoundingClientRect();
  const scale = Number(ui.scale.value) * (window.devicePixelRatio || 1);
  let w = Math.max(16, Math.round(r.width * scale));
  let h = Math.max(16, Math.round(r.height * scale));
  const cap = 2048 / Math.max(w, h);
  if (cap < 1) {
    w = Math.round(w * cap);
    h = Math.round(h * cap);
  }
  return [w, h];
}

async function showFrame(header: FrameHeader, image: Blob, receivedAt: number): Promise<void> {
  const bitmap = await createImageBitmap(image);
  const canvas = ui.frame;
  if (canvas.width !== header.width || canvas.height !== header.height) {
    canvas.width = header.width;
    canvas.height = header.height;
  }
  canvas.getContext("2d")!.drawImage(bitmap, 0, 0);
  bitmap.close();
  canvas.dataset.frame = String(header.frame);
  canvas.dataset.shown = String(Number(canvas.dataset.shown ?? 0) + 1);
  while (state.pendingEdits.length > 0 && state.pendingEdits[0]![0] <= header.controlSeq) {
    state.latencies.push(performance.now() - state.pendingEdits.shift()![1]);
  }
  const now = performance.now();
  state.frameTimes.push(now);
  while (state.frameTimes.length > 0 && now - state.frameTimes[0]! > 1000) {
    state.frameTimes.shift();
  }
  const sent = state.session?.sentAt.get(header.controlSeq);
  const server = (header.lightingUs + header.evaluateUs + header.rasterizeUs + header.encodeUs) / 1000;
  const total = sent !== undefined ? receivedAt - sent : NaN;
  const ms = (us: number) => (us / 1000).toFixed(1);
  ui.stats.textContent =
    `${state.frameTimes.length} fps · ${header.width}×${header.height} · ` +
    `evaluate ${ms(header.evaluateUs)} · rasterize ${ms(header.rasterizeUs)} · encode ${ms(header.encodeUs)} ms` +
    (Number.isFinite(total) ? ` · network ${Math.max(0, total - server).toFixed(1)} · edit to frame ${total.toFixed(1)} ms` : "");
}

/// Filmic-ish display of linear radiance for the panorama strip.
function displayValue(x: number): number {
  const y = x / (1 + x);
  return Math.round(255 * Math.pow(Math.max(0, y), 1 / 2.2));
}

function drawPanorama(): void {
  const canvas = ui.panorama;
  const image = state.engine?.environmentImage;
  const w = 512;
  const h = 256;
  canvas.width = w;
  canvas.height = h;
  const ctx = canvas.getContext("2d")!;
  const pixels = ctx.createImageData(w, h);
  const scale = 2 ** state.setup.exposureEv;
  // The strip shows the environment as it lies in the world: column u shows the image at u + rot/360.
  const shift = state.setup.rotationDeg / 360;
  for (let j = 0; j < h; j++) {
    for (let i = 0; i < w; i++) {
      let rgb = [0.02, 0.02, 0.025];
      if (image) {
        const u = (((i + 0.5) / w + shift) % 1 + 1) % 1;
        const x = Math.min(image.width - 1, Math.floor(u * image.width));
        const y = Math.min(image.height - 1, Math.floor(((j + 0.5) / h) * image.height));
        const k = 3 * (y * image.width + x);
        rgb = [image.texels[k]! * scale, image.texels[k + 1]! * scale, image.texels[k + 2]! * scale];
      }
      const o = 4 * (j * w + i);
      pixels.data[o] = displayValue(rgb[0]!);
      pixels.data[o + 1] = displayValue(rgb[1]!);
      pixels.data[o + 2] = displayValue(rgb[2]!);
      pixels.data[o + 3] = 255;
    }
  }
  ctx.putImageData(pixels, 0, 0);
  state.setup.lights.forEach((light, index) => {
    const x = ((((light.u - shift) % 1) + 1) % 1) * w;
    const y = light.v * h;
    const r = (light.radiusDeg / 360) * w;
    ctx.strokeStyle = index === state.selectedLight ? "#ffd34d" : "#ffffff";
    ctx.lineWidth = 2;
    ctx.beginPath();
    ctx.arc(x, y, Math.max(3, r), 0, 2 * Math.PI);
    ctx.stroke();
  });
}

/// Where each face (+X, −X, +Y, −Y, +Z, −Z) lies on the unfolded cube, in face widths: a cross with
/// +Y above, −Y below, then −X +Z +X −Z.
const CROSS: [number, number][] = [
  [2, 1],
  [0, 1],
  [1, 0],
  [1, 2],
  [1, 1],
  [3, 1],
];

/// The coefficient canvas sized for the unfolded cube of faces n texels wide, and a blank image
/// for it.
function crossImage(n: number): { ctx: CanvasRenderingContext2D; pixels: ImageData } {
  const canvas = ui.coefficients;
  canvas.width = 4 * n;
  canvas.height = 3 * n;
  const ctx = canvas.getContext("2d")!;
  return { ctx, pixels: ctx.createImageData(4 * n, 3 * n) };
}

/// Where texel (x, y) of `face` lies in crossImage's pixels: its RGBA offset.
function crossOffset(n: number, face: number, x: number, y: number): number {
  const [fx, fy] = CROSS[face]!;
  return 4 * ((fy * n + y) * 4 * n + fx * n + x);
}

/// The kept coefficients on the unfolded cube (a cross: +Y above, −Y below, then −X +Z +X −Z), each
/// face in the standard quadrant layout of the non-standard Haar transform.
function drawCoefficients(result: LightingResult): void {
  const layout = state.engine!.layout;
  const n = layout.resolution;
  const { ctx, pixels } = crossImage(n);
  const kept = new Set(result.kept);
  const c = result.coefficients;
  let peak = 0;
  for (let i = 0; i < c.length; i++) {
    peak = Math.max(peak, Math.abs(c[i]!));
  }
  for (let i = 0; i < c.length / 3; i++) {
    // The quadrant layout: level l's wavelets of kind k fill the 2^l-square to the right (horizontal),
    // below (vertical) or diagonally beside (diagonal) the coarser levels.
    const f = basisFunction(layout, i);
    const side = 1 << f.level;
    const x = f.kind === "scaling" ? 0 : f.x + (f.kind === "vertical" ? 0 : side);
    const y = f.kind === "scaling" ? 0 : f.y + (f.kind === "horizontal" ? 0 : side);
    const magnitude = Math.hypot(c[3 * i]!, c[3 * i + 1]!, c[3 * i + 2]!);
    const v = magnitude > 0 ? Math.max(0, 1 + Math.log10(magnitude / peak) / 4) : 0;
    const o = crossOffset(n, f.face, x, y);
    const on = kept.has(i);
    pixels.data[o] = on ? 255 * v : 40 * v;
    pixels.data[o + 1] = on ? 200 * v : 40 * v;
    pixels.data[o + 2] = on ? 80 * v : 60 * v;
    pixels.data[o + 3] = 255;
  }
  ctx.putImageData(pixels, 0, 0);
}

/// The SH lighting's texel means on the unfolded cube (the cross of drawCoefficients), tone-mapped
/// against its brightest texel: what the kept bands rebuild.
function drawShLighting(lighting: ShLighting): void {
  const engine = state.engine!;
  const n = engine.layout.resolution;
  const texels = engine.shTexels(lighting);
  const { ctx, pixels } = crossImage(n);
  let peak = 0;
  for (const v of texels) {
    peak = Math.max(peak, v);
  }
  const scale = peak > 0 ? 4 / peak : 0;
  for (let t = 0; t < texels.length / 3; t++) {
    const face = Math.floor(t / (n * n));
    const x = t % n;
    const y = Math.floor((t % (n * n)) / n);
    const o = crossOffset(n, face, x, y);
    for (let k = 0; k < 3; k++) {
      pixels.data[o + k] = displayValue(Math.max(0, texels[3 * t + k]! * scale));
    }
    pixels.data[o + 3] = 255;
  }
  ctx.putImageData(pixels, 0, 0);
}

// ---- scenes and the session ----------------------------------------------------------------

async function openScene(id: string, shared: Shared): Promise<void> {
  state.session?.close();
  clearErrors();
  const scene = await fetchJson<SceneInfo>(`/v1/scenes/${encodeURIComponent(id)}`);
  state.scene = scene;
  state.engine = new LightingEngine(scene.basis_resolution);
  const weights = await fetchJson<{ resolution: number; weights: number[] }>(`/v1/scenes/${encodeURIComponent(id)}/transport-weights`);
  state.engine.transportWeights = Float32Array.from(weights.weights);
  renderMaterials(scene, shared.materials ?? {});
  ui.mode.replaceChildren(...scene.modes.map((m) => new Option(m, m)));
  ui.mode.value = shared.mode && scene.modes.includes(shared.mode) ? shared.mode : scene.modes[0]!;
  syncModeControls();
  ui.preset.replaceChildren(...Object.keys(scene.cameras).map((c) => new Option(c, c)));
  const preset = shared.preset && scene.cameras[shared.preset] ? shared.preset : scene.default_camera ?? Object.keys(scene.cameras)[0];
  if (preset) {
    ui.preset.value = preset;
    state.orbit.setPreset(scene.cameras[preset]!);
  }
  if (shared.orbit) {
    const [tx, ty, tz, distance, yaw, pitch, fov] = shared.orbit;
    Object.assign(state.orbit, { target: [tx, ty, tz], distance, yaw, pitch, fovDeg: fov });
  }
  ui.viewNote.hidden = scene.receiver_kind === "vertices";
  ui.viewNote.textContent = "This scene was baked for pixels of one fixed camera: its view cannot change.";
  const environments = scene.environments;
  ui.environment.replaceChildren(new Option("(lights only)", ""), ...environments.map((e) => new Option(e, e)));
  const setup = shared.setup ?? { ...state.setup, environment: scene.default_environment ?? environments[0] ?? null };
  state.setup = setup;
  await loadEnvironment(setup.environment);
  syncLightingControls();
  const protocol = location.protocol === "https:" ? "wss:" : "ws:";
  const session = new Session(`${protocol}//${location.host}/v1/scenes/${encodeURIComponent(id)}/stream`, {
    welcome: () => {
      const output: OutputSpec = { format: "jpeg", quality: 90, background: "environment", antialias: true };
      session.setOutput(output);
      if (ui.mode.value !== "wavelet") {
        session.setMode(ui.mode.value);
      }
      if (Object.keys(state.overrides).length > 0) {
        session.setMaterial(state.overrides);
      }
      state.viewDirty = true;
      if (scene.receiver_kind === "pixels") {
        session.setView({ kind: "preset", name: ui.preset.value });
      }
      state.lightingDirty = true;
    },
    frame: showFrame,
    error: (code, message, seq, about) => showError(`${code}: ${message}${about ? ` (${about} #${seq})` : ""}`, placeOf(about)),
    status: (s, detail) => {
      ui.status.textContent = detail;
      ui.status.dataset.state = s;
    },
  });
  // The session's lighting map starts empty: the first update sends every kept term.
  state.session = session;
  (window as unknown as { relight: unknown }).relight = { state, session };
  writeHash();
  watchPendingModes(scene);
}

/// While some of the scene's modes are still baking (the demo's first run), polls the scene; when
/// one joins, reopens the scene where the view and lighting are (a session keeps the scene it
/// opened, so the new modes need a new one).
let pendingPoll: number | undefined;
function watchPendingModes(scene: SceneInfo): void {
  window.clearTimeout(pendingPoll);
  if ((scene.pending_modes ?? []).length === 0) {
    return;
  }
  pendingPoll = window.setTimeout(async () => {
    if (state.scene?.id !== scene.id) {
      return;
    }
    try {
      const now = await fetchJson<SceneInfo>(`/v1/scenes/${encodeURIComponent(scene.id)}`);
      if (state.scene?.id !== scene.id) {
        return;
      }
      if (now.modes.join() !== scene.modes.join()) {
        writeHash();
        await openScene(scene.id, readHash());
      } else {
        if ((now.pending_modes ?? []).join() !== (scene.pending_modes ?? []).join()) {
          state.scene = now;
          renderMaterials(now, state.materials);
        }
        watchPendingModes(now);
      }
    } catch {
      watchPendingModes(scene);
    }
  }, PENDING_POLL_MS);
}

/// How often a scene whose modes are baking is polled.
const PENDING_POLL_MS = 3000;

/// The modes that take material overrides at run time, in the order the panel prefers them.
const MATERIAL_MODES = ["triple", "inout"];

/// The material panel: per scene material, its family, parameter (on the family's grid) and colour
/// for the modes that swap materials, starting from `initial` (a shared URL's); otherwise which
/// modes the scene has.
function renderMaterials(scene: SceneInfo, initial: Record<string, MaterialChoice>): void {
  const families = Object.entries(scene.material_families);
  const note = document.createElement("p");
  const swapping = scene.modes.filter((m) => MATERIAL_MODES.includes(m));
  const pending = scene.pending_modes ?? [];
  note.textContent =
    `Modes: ${scene.modes.join(", ")}. ` +
    (pending.length > 0 ? `Baking ${pending.join(", ")}: they join when done. ` : "") +
    (families.length > 0
      ? (swapping.includes("triple") ? "The triple mode swaps any material without a rebake" : "") +
        (swapping.includes("inout") ? `${swapping.includes("triple") ? "; the" : "The"} in–out mode, those its baked factors represent` : "") +
        ":"
      : "Materials are baked into this scene's transport.");
  ui.materials.replaceChildren(note);
  state.materials = {};
  state.overrides = {};
  if (families.length === 0) {
    return;
  }
  for (const name of Object.keys(scene.materials)) {
    const row = document.createElement("label");
    const family = document.createElement("select");
    family.append(new Option("as baked", ""), ...families.map(([kind]) => new Option(kind, kind)));
    const parameter = document.createElement("input");
    parameter.type = "range";
    parameter.disabled = true;
    const value = document.createElement("output");
    const colour = document.createElement("input");
    colour.type = "color";
    colour.value = "#ffffff";
    colour.disabled = true;
    colour.setAttribute("aria-label", `${name} colour`);
    const start = initial[name];
    if (start && scene.material_families[start.family] && /^#[0-9a-f]{6}$/i.test(start.colour)) {
      family.value = start.family;
      parameter.value = String(start.index);
      colour.value = start.colour;
    }
    /// Reads the row into the panel's state; `send`: and sends the overrides.
    const apply = (send: boolean) => {
      const kind = family.value;
      const info = scene.material_families[kind];
      const role = colourRole(kind);
      colour.disabled = !info || role === null;
      colour.title = info ? (role ?? `${kind}: no colour (its base is grey)`) : "";
      if (!info) {
        delete state.overrides[name];
        delete state.materials[name];
        parameter.disabled = true;
        value.value = "";
      } else {
        parameter.disabled = false;
        parameter.min = "0";
        parameter.max = String(info.grid.length - 1);
        parameter.step = "1";
        const index = Math.min(Math.max(Math.round(Number(parameter.value)), 0), info.grid.length - 1);
        const p = info.grid[index]!;
        value.value = `${info.parameter} ${p}`;
        state.overrides[name] = familyMaterial(kind, info, p, linearFromHex(colour.value));
        state.materials[name] = { family: kind, index, colour: colour.value };
      }
      if (!send) {
        return;
      }
      // A mode that bakes its materials in cannot show the swap: change to one that can.
      if (kind && !MATERIAL_MODES.includes(ui.mode.value) && swapping.length > 0) {
        ui.mode.value = swapping[0]!;
        state.session?.setMode(swapping[0]!);
      }
      state.session?.setMaterial(state.overrides);
      writeHash();
    };
    family.onchange = () => {
      parameter.value = "0";
      apply(true);
    };
    parameter.oninput = () => apply(true);
    colour.oninput = () => apply(true);
    apply(false);
    row.append(name, family, parameter, value, colour);
    ui.materials.append(row);
  }
}

async function loadEnvironment(name: string | null): Promise<void> {
  const engine = state.engine!;
  if (!name) {
    engine.setImage(null);
  } else {
    try {
      engine.setImage(await fetchEnvironment(name));
    } catch (e) {
      showError(`environment ${name}: ${e instanceof Error ? e.message : e}`, "lighting");
      engine.setImage(null);
    }
  }
  drawPanorama();
  state.lightingDirty = true;
}

// ---- input ---------------------------------------------------------------------------------

function bindInputs(): void {
  ui.scene.onchange = () => openScene(ui.scene.value, {}).catch((e) => showError(String(e)));
  ui.mode.onchange = () => {
    state.session?.setMode(ui.mode.value);
    // The SH mode is lit in its own basis, the others in Haar's: send the lighting again.
    syncModeControls();
    state.lightingDirty = true;
    writeHash();
  };
  ui.preset.onchange = () => {
    const c = state.scene?.cameras[ui.preset.value];
    if (c) {
      state.orbit.setPreset(c);
      state.viewDirty = true;
      if (state.scene?.receiver_kind === "pixels") {
        state.session?.setView({ kind: "preset", name: ui.preset.value });
      }
    }
  };
  ui.scale.onchange = () => (state.viewDirty = true);
  window.addEventListener("resize", () => (state.viewDirty = true));

  ui.environment.onchange = async () => {
    remember();
    state.setup.environment = ui.environment.value || null;
    await loadEnvironment(state.setup.environment);
    lightingEdited();
  };
  const slider = (input: HTMLInputElement, apply: (v: number) => void) => {
    input.onpointerdown = remember;
    input.onkeydown = remember;
    input.oninput = () => {
      apply(Number(input.value));
      lightingEdited();
    };
  };
  slider(ui.rotation, (v) => (state.setup.rotationDeg = v));
  slider(ui.exposure, (v) => (state.setup.exposureEv = v));
  slider(ui.terms, (v) => (state.setup.terms = v));
  slider(ui.shOrder, (v) => (state.setup.shOrder = v));
  ui.shNine.onclick = () => {
    remember();
    state.setup.shOrder = SH_IRRADIANCE_ORDER;
    lightingEdited();
  };
  ui.weighting.onchange = () => {
    remember();
    state.setup.weighting = ui.weighting.value as Weighting;
    lightingEdited();
  };

  ui.upload.onchange = async () => {
    const file = ui.upload.files?.[0];
    if (file) {
      await upload(file);
    }
  };
  // An environment file dropped on the viewport or the panorama is uploaded.
  for (const target of [ui.viewport, ui.panorama]) {
    target.ondragover = (e) => {
      e.preventDefault();
      target.classList.add("dropping");
    };
    target.ondragleave = () => target.classList.remove("dropping");
    target.ondrop = async (e) => {
      e.preventDefault();
      target.classList.remove("dropping");
      const file = e.dataTransfer?.files[0];
      if (file) {
        await upload(file);
      }
    };
  }

  // The camera.
  let drag: { x: number; y: number } | null = null;
  ui.frame.onpointerdown = (e) => {
    drag = { x: e.clientX, y: e.clientY };
    ui.frame.setPointerCapture(e.pointerId);
  };
  ui.frame.onpointermove = (e) => {
    if (drag && state.scene?.receiver_kind === "vertices") {
      state.orbit.orbit(e.clientX - drag.x, e.clientY - drag.y);
      drag = { x: e.clientX, y: e.clientY };
      state.viewDirty = true;
    }
  };
  ui.frame.onpointerup = () => (drag = null);
  ui.frame.onwheel = (e) => {
    e.preventDefault();
    state.orbit.zoom(e.deltaY);
    state.viewDirty = true;
  };
  ui.frame.ondblclick = () => {
    const bounds = state.scene?.bounds;
    if (bounds && state.scene?.receiver_kind === "vertices") {
      const [width, height] = frameSize();
      state.orbit.frame(bounds, width, height);
      state.viewDirty = true;
    }
  };

  // The panorama: drag to rotate, shift-click to paint, drag a light to move it, wheel to resize.
  let panoramaDrag: { x: number; light: number } | null = null;
  const uvAt = (e: PointerEvent | WheelEvent): [number, number] => {
    const r = ui.panorama.getBoundingClientRect();
    const u = (e.clientX - r.left) / r.width + state.setup.rotationDeg / 360;
    return [((u % 1) + 1) % 1, Math.min(1, Math.max(0, (e.clientY - r.top) / r.height))];
  };
  const lightAt = (u: number, v: number) =>
    state.setup.lights.findIndex((l) => {
      const du = Math.min(Math.abs(l.u - u), 1 - Math.abs(l.u - u)) * 360;
      const dv = (l.v - v) * 180;
      return Math.hypot(du, dv) <= Math.max(l.radiusDeg, 2);
    });
  ui.panorama.onpointerdown = (e) => {
    const [u, v] = uvAt(e);
    remember();
    if (e.shiftKey) {
      const light: AreaLight = { u, v, radiusDeg: 8, color: [1, 0.9, 0.75], intensity: 20 };
      state.setup.lights.push(light);
      state.selectedLight = state.setup.lights.length - 1;
      lightingEdited();
    } else {
      state.selectedLight = lightAt(u, v);
      renderLightList();
      drawPanorama();
    }
    panoramaDrag = { x: e.clientX, light: state.selectedLight };
    ui.panorama.setPointerCapture(e.pointerId);
  };
  ui.panorama.onpointermove = (e) => {
    if (!panoramaDrag) {
      return;
    }
    if (panoramaDrag.light >= 0) {
      const [u, v] = uvAt(e);
      const light = state.setup.lights[panoramaDrag.light]!;
      light.u = u;
      light.v = v;
    } else {
      const r = ui.panorama.getBoundingClientRect();
      const deg = ((e.clientX - panoramaDrag.x) / r.width) * -360;
      panoramaDrag.x = e.clientX;
      state.setup.rotationDeg = ((((state.setup.rotationDeg + deg + 180) % 360) + 360) % 360) - 180;
    }
    lightingEdited();
  };
  ui.panorama.onpointerup = () => (panoramaDrag = null);
  ui.panorama.onwheel = (e) => {
    const light = state.setup.lights[state.selectedLight];
    if (light) {
      e.preventDefault();
      light.radiusDeg = Math.min(90, Math.max(0.5, light.radiusDeg * Math.exp(e.deltaY * 0.002)));
      lightingEdited();
    }
  };

  ui.savePng.onclick = () => save("png");
  ui.saveExr.onclick = () => save("exr");
  ui.helpButton.onclick = () => ui.help.showModal();

  window.addEventListener("keydown", (e) => {
    if (e.target instanceof HTMLInputElement && e.target.type !== "range") {
      return;
    }
    if (e.key === "?") {
      ui.help.showModal();
    } else if ((e.ctrlKey || e.metaKey) && e.key.toLowerCase() === "z") {
      e.preventDefault();
      const [from, to] = e.shiftKey ? [state.redo, state.undo] : [state.undo, state.redo];
      const previous = from.pop();
      if (previous) {
        to.push(JSON.stringify(state.setup));
        const environment = state.setup.environment;
        state.setup = JSON.parse(previous) as LightingSetup;
        if (state.setup.environment !== environment) {
          void loadEnvironment(state.setup.environment);
        }
        lightingEdited();
      }
    } else if (e.key === "Home") {
      state.orbit.reset();
      state.viewDirty = true;
    } else if (e.key === "Delete" || e.key === "Backspace") {
      if (state.selectedLight >= 0) {
        remember();
        state.setup.lights.splice(state.selectedLight, 1);
        state.selectedLight = -1;
        lightingEdited();
      }
    } else if (e.key === "ArrowLeft" || e.key === "ArrowRight") {
      if (e.target instanceof HTMLInputElement) {
        return;
      }
      remember();
      state.setup.rotationDeg += e.key === "ArrowLeft" ? -5 : 5;
      lightingEdited();
    } else if (e.key === "[" || e.key === "]") {
      remember();
      if (shMode()) {
        state.setup.shOrder = Math.min(state.scene!.sh_order!, Math.max(0, shOrder() + (e.key === "[" ? -1 : 1)));
      } else {
        state.setup.terms = Math.min(2000, Math.max(10, state.setup.terms + (e.key === "[" ? -10 : 10)));
      }
      lightingEdited();
    }
  });
}

/// `&scene=ID` for the current scene (empty before one is chosen): the routing key a sharded
/// deployment's router reads for requests that name no scene in their path.
function sceneQuery(): string {
  return state.scene ? `&scene=${encodeURIComponent(state.scene.id)}` : "";
}

/// POSTs `file` to `url`, reporting the bytes sent as they go (fetch cannot report an upload's
/// progress); resolves with the response's status and body.
function post(url: string, file: File, progress: (sent: number, total: number) => void): Promise<{ status: number; body: string }> {
  return new Promise((resolve, reject) => {
    const xhr = new XMLHttpRequest();
    xhr.open("POST", url);
    xhr.setRequestHeader("content-type", "application/octet-stream");
    xhr.upload.onprogress = (e) => progress(e.loaded, e.lengthComputable ? e.total : file.size);
    xhr.upload.onload = () => progress(file.size, file.size);
    xhr.onload = () => resolve({ status: xhr.status, body: xhr.responseText });
    xhr.onerror = () => reject(new Error("the connection failed"));
    xhr.send(file);
  });
}

/// Megabytes, for the upload's status.
const mb = (bytes: number) => `${(bytes / 1e6).toFixed(1)} MB`;

/// Uploads a dropped or picked environment, with its progress, and switches to it.
async function upload(file: File): Promise<void> {
  showError("", "upload");
  const bar = ui.uploadProgress;
  const status = ui.uploadStatus;
  bar.hidden = false;
  bar.value = 0;
  bar.dataset.reported = "0";
  const progress = (sent: number, total: number) => {
    const fraction = total > 0 ? Math.min(sent / total, 1) : 1;
    bar.value = fraction;
    bar.dataset.reported = String(Math.max(Number(bar.dataset.reported), fraction));
    status.value =
      fraction < 1 ? `Uploading ${file.name}: ${Math.round(fraction * 100)}% of ${mb(total)}` : `Decoding ${file.name} (${mb(file.size)}) on the server…`;
  };
  progress(0, file.size);
  let response: { status: number; body: string };
  try {
    // Uploads are held by the replica that receives them: send it to the current scene's.
    response = await post(`/v1/environments?${sceneQuery().slice(1)}`, file, progress);
  } catch (e) {
    response = { status: 0, body: JSON.stringify({ code: "network", message: e instanceof Error ? e.message : String(e) }) };
  } finally {
    bar.hidden = true;
    status.value = "";
  }
  let body: { id?: string; code?: string; message?: string };
  try {
    body = JSON.parse(response.body);
  } catch {
    body = { code: String(response.status), message: response.body.slice(0, 200) };
  }
  if (response.status < 200 || response.status >= 300 || !body.id) {
    showError(`upload of ${file.name} refused: ${body.code}: ${body.message}`, "upload");
    return;
  }
  const id = body.id;
  if (![...ui.environment.options].some((o) => o.value === id)) {
    ui.environment.append(new Option(`${file.name} (${id})`, id));
  }
  ui.environment.value = id;
  remember();
  state.setup.environment = id;
  await loadEnvironment(id);
  lightingEdited();
}

/// Renders the current frame through the HTTP API and downloads it.
async function save(format: "png" | "exr"): Promise<void> {
  const scene = state.scene;
  const result = state.result;
  const sh = state.shResult && shMode() ? state.shResult.lighting : null;
  if (!scene || (!result && !sh)) {
    return;
  }
  const [w, h] = frameSize();
  const lighting = sh
    ? { kind: "sh", lighting: { order: sh.order, coefficients: Array.from({ length: sh.coefficients.length / 3 }, (_, i) => Array.from(sh.coefficients.subarray(3 * i, 3 * i + 3))) }, backdrop: backdrop() ?? undefined }
    : { kind: "coefficients", lighting: { resolution: scene.basis_resolution, terms: termsOf(result!) }, backdrop: backdrop() ?? undefined };
  const body = {
    mode: ui.mode.value,
    lighting,
    view: scene.receiver_kind === "vertices" ? { kind: "camera", camera: state.orbit.camera(w, h) } : { kind: "preset", name: ui.preset.value },
    output: { format, background: "environment", antialias: true },
  };
  const r = await fetch(`/v1/scenes/${encodeURIComponent(scene.id)}/render`, {
    method: "POST",
    headers: { "content-type": "application/json" },
    body: JSON.stringify(body),
  });
  if (!r.ok) {
    showError(`save ${format}: ${await errorText(r)}`);
    return;
  }
  const a = document.createElement("a");
  a.href = URL.createObjectURL(await r.blob());
  a.download = `${scene.id}.${format}`;
  a.click();
  URL.revokeObjectURL(a.href);
}

async function start(): Promise<void> {
  bindInputs();
  try {
    const scenes = await fetchJson<SceneInfo[]>("/v1/scenes");
    if (scenes.length === 0) {
      showError("the server has no scenes loaded");
      return;
    }
    ui.scene.replaceChildren(...scenes.map((s) => new Option(`${s.name} (${s.id})`, s.id)));
    const shared = readHash();
    const id = shared.scene && scenes.some((s) => s.id === shared.scene) ? shared.scene : scenes[0]!.id;
    ui.scene.value = id;
    await openScene(id, shared);
    requestAnimationFrame(pump);
  } catch (e) {
    showError(String(e));
  }
}

void start();
