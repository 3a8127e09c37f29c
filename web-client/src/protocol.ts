// The wire types of the Rust `protocol` crate the client uses (protocol/src/api.rs, stream.rs),
// and the binary frame header's decoder. The Rust definitions are the reference; test/ holds the
// decoder to bytes the Rust encoder writes.

import type { LightingTerm, Weighting } from "./basis";

/// protocol::PROTOCOL_VERSION.
export const PROTOCOL_VERSION = 1;

/// A pinhole camera in world space (+Y up); fov is horizontal, degrees.
export interface Camera {
  origin: [number, number, number];
  target: [number, number, number];
  up: [number, number, number];
  fov_x_deg: number;
  width: number;
  height: number;
}

/// A BRDF family the triple mode swaps materials within: the parameter its members differ in and
/// its grid (a material's parameter must be on it).
export interface MaterialFamilyInfo {
  parameter: string;
  grid: number[];
}

/// The material type (`type` of a scene-format material) of each family kind.
export const FAMILY_MATERIAL: Record<string, string> = {
  phong: "phong",
  ggx: "rough_conductor",
  rough_plastic: "rough_plastic",
};

/// An axis-aligned box in world space (protocol/src/api.rs, `Bounds`).
export interface Bounds {
  min: [number, number, number];
  max: [number, number, number];
}

/// GET /v1/scenes/{id}.
export interface SceneInfo {
  id: string;
  name: string;
  receiver_kind: "vertices" | "pixels";
  receivers: number;
  basis_resolution: number;
  modes: string[];
  /// The SH mode's order, when the scene has that mode (SH lighting is truncated or padded to it).
  sh_order?: number;
  /// Modes being baked while the scene is served (the demo's first run); they join `modes` when done.
  pending_modes?: string[];
  material_families: Record<string, MaterialFamilyInfo>;
  materials: Record<string, unknown>;
  cameras: Record<string, Camera>;
  default_camera: string | null;
  /// World-space box around the receivers' mesh (vertex scenes only).
  bounds?: Bounds;
  environments: string[];
  default_environment: string | null;
  backend: string;
  backend_note: string | null;
}

export type ImageFormat = "png" | "jpeg" | "exr";
export type Background = "environment" | "approximation" | "black" | "transparent";

export interface OutputSpec {
  format: ImageFormat;
  quality?: number;
  exposure_ev?: number;
  tonemap?: "filmic" | "clamp";
  background?: Background;
  antialias?: boolean;
}

export type ViewSpec =
  | { kind: "preset"; name: string; width?: number; height?: number }
  | { kind: "camera"; camera: Camera };

export type LightingSpec =
  | { kind: "coefficients"; lighting: { resolution: number; terms: LightingTerm[] }; backdrop?: BackdropSpec }
  | { kind: "environment"; name: string; rotation_deg?: number; exposure_ev?: number; terms?: number; weighting?: Weighting }
  | { kind: "sh"; lighting: { order: number; coefficients: [number, number, number][] }; backdrop?: BackdropSpec };

/// The environment a session shows behind the scene while the lighting is coefficients (protocol
/// `BackdropSpec`): the map the client computed them from.
export interface BackdropSpec {
  name: string;
  rotation_deg: number;
  exposure_ev: number;
}

/// Client → server (JSON text).
export type ControlMessage =
  | { type: "hello"; protocol_version: number; token?: string }
  | { type: "set_lighting"; seq: number; lighting: LightingSpec }
  | { type: "update_lighting"; seq: number; resolution: number; changes: LightingTerm[]; backdrop?: BackdropSpec }
  | { type: "set_view"; seq: number; view: ViewSpec }
  | { type: "set_output"; seq: number; output: OutputSpec }
  | { type: "set_backdrop"; seq: number; backdrop: BackdropSpec | null }
  | { type: "set_material"; seq: number; material: unknown }
  | { type: "set_mode"; seq: number; mode: string }
  | { type: "ack"; frame: number };

/// Server → client (JSON text).
export type ServerMessage =
  | { type: "welcome"; scene: SceneInfo; max_in_flight: number }
  | { type: "error"; code: string; message: string; seq: number | null };

/// The fixed header of a binary frame message.
export interface FrameHeader {
  frame: number;
  controlSeq: number;
  width: number;
  height: number;
  format: ImageFormat;
  evaluateUs: number;
  rasterizeUs: number;
  encodeUs: number;
  lightingUs: number;
}

const FORMATS: ImageFormat[] = ["png", "jpeg", "exr"];

/// Decodes a binary frame message: its header and the encoded image after it (protocol/src/stream.rs
/// gives the layout). Throws on a message that is not a frame.
export function decodeFrame(message: ArrayBuffer): { header: FrameHeader; image: Uint8Array } {
  const view = new DataView(message);
  if (message.byteLength < 8) {
    throw new Error(`frame message of ${message.byteLength} bytes is shorter than its header`);
  }
  const magic = String.fromCharCode(view.getUint8(0), view.getUint8(1), view.getUint8(2), view.getUint8(3));
  if (magic !== "RLFR") {
    throw new Error("bad frame magic");
  }
  const version = view.getUint16(4, true);
  const least = version === 1 ? 40 : version === 2 ? 44 : 0;
  if (least === 0) {
    throw new Error(`frame header version ${version} is not supported`);
  }
  const len = view.getUint16(6, true);
  if (len < least || message.byteLength < len) {
    throw new Error(`frame message of ${message.byteLength} bytes is shorter than its header`);
  }
  const format = FORMATS[view.getUint8(24)];
  if (!format) {
    throw new Error(`unknown image format code ${view.getUint8(24)}`);
  }
  const word = (o: number) => view.getUint32(o, true);
  return {
    header: {
      frame: word(8),
      controlSeq: word(12),
      width: word(16),
      height: word(20),
      format,
      evaluateUs: word(28),
      rasterizeUs: word(32),
      encodeUs: word(36),
      lightingUs: version >= 2 ? word(40) : 0,
    },
    image: new Uint8Array(message, len),
  };
}

/// The shortest decimal that reads back as the same f32 (JSON numbers are parsed to the nearest
/// f64, then rounded to f32, by the server as by `Math.fround(Number(…))`): at most 9 significant
/// digits, where the f64 form of an f32 takes up to 17.
export function f32Json(x: number): string {
  if (!Number.isFinite(x)) {
    throw new RangeError(`${x} is not a JSON number`);
  }
  if (x === 0) {
    return "0";
  }
  for (let p = 1; p < 9; p++) {
    const s = x.toPrecision(p);
    if (Math.fround(Number(s)) === x) {
      return s;
    }
  }
  return x.toPrecision(9);
}

function termsJson(terms: LightingTerm[]): string {
  return `[${terms.map((t) => `{"index":${t.index},"rgb":[${f32Json(t.rgb[0])},${f32Json(t.rgb[1])},${f32Json(t.rgb[2])}]}`).join(",")}]`;
}

/// A control message as JSON text, lighting values in their shortest f32 form.
export function encodeControl(message: ControlMessage): string {
  if (message.type === "update_lighting") {
    const backdrop = message.backdrop ? `,"backdrop":${JSON.stringify(message.backdrop)}` : "";
    return `{"type":"update_lighting","seq":${message.seq},"resolution":${message.resolution},"changes":${termsJson(message.changes)}${backdrop}}`;
  }
  if (message.type === "set_lighting" && message.lighting.kind === "sh") {
    const l = message.lighting.lighting;
    const coefficients = l.coefficients.map((c) => `[${f32Json(c[0])},${f32Json(c[1])},${f32Json(c[2])}]`).join(",");
    const backdrop = message.lighting.backdrop ? `,"backdrop":${JSON.stringify(message.lighting.backdrop)}` : "";
    return `{"type":"set_lighting","seq":${message.seq},"lighting":{"kind":"sh","lighting":{"order":${l.order},"coefficients":[${coefficients}]}${backdrop}}}`;
  }
  if (message.type === "set_lighting" && message.lighting.kind === "coefficients") {
    const l = message.lighting.lighting;
    const backdrop = message.lighting.backdrop ? `,"backdrop":${JSON.stringify(message.lighting.backdrop)}` : "";
    return `{"type":"set_lighting","seq":${message.seq},"lighting":{"kind":"coefficients","lighting":{"resolution":${l.resolution},"terms":${termsJson(l.terms)}}${backdrop}}}`;
  }
  return JSON.stringify(message);
}
