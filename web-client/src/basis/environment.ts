// Latitude-longitude environments and their area-correct projection onto the cubemap: a port of
// protocol/src/environment (the definition).
//
// Mapping (Mitsuba's envmap): for a world direction d and a rotation rot about +Y,
// dl = R_y(rot)ᵀ d, u = atan2(dl.x, −dl.z) / 2π (mod 1), v = acos(dl.y) / π. u = 0 is the left image
// edge, v = 0 the top row (+Y); the image centre is world +Z at rot = 0 and u = ¼ is +X. Texel
// (column i, row j) sits at u = (i + ½)/W, v = j/(H − 1); lookups are bilinear, wrapping in u and
// clamped in v. A rotation shifts the image horizontally: u(d, rot) = u(d, 0) + rot/360 (mod 1).

import { CubemapLayout, faceDirection, normalizeF32, type Vec3 } from "./cubemap";

const f = Math.fround;

/// A lat-long RGB radiance image, rows top (+Y) to bottom; element 3·(row·W + column) + channel.
export interface LatLongImage {
  width: number;
  height: number;
  texels: Float32Array;
}

/// How an environment is placed and scaled: rotation about +Y in degrees (positive turns +Z
/// towards +X), exposure in stops.
export interface EnvironmentTransform {
  rotationDeg: number;
  exposureEv: number;
}

/// Rust's f64::rem_euclid.
function remEuclid(x: number, m: number): number {
  const r = x % m;
  return r < 0 ? r + Math.abs(m) : r;
}

/// Bilinear radiance of `image` at (u, v) ∈ [0, 1]², RGB (f32).
export function sampleUv(image: LatLongImage, u: number, v: number): Vec3 {
  const w = image.width;
  const h = image.height;
  const x = u * w - 0.5;
  const y = Math.min(Math.max(v * (h - 1), 0), h - 1);
  const x0 = Math.floor(x);
  const fx = f(x - x0);
  const y0 = Math.min(Math.floor(y), h - 2);
  const fy = f(y - y0);
  const xi0 = remEuclid(x0, w);
  const xi1 = (xi0 + 1) % w;
  const t = image.texels;
  const at = (xi: number, yi: number, c: number) => t[3 * (yi * w + xi) + c]!;
  const out: Vec3 = [0, 0, 0];
  for (let c = 0; c < 3; c++) {
    const a = at(xi0, y0, c);
    const b = at(xi1, y0, c);
    const cc = at(xi0, y0 + 1, c);
    const d = at(xi1, y0 + 1, c);
    const top = f(a + f(f(b - a) * fx));
    const bottom = f(cc + f(f(d - cc) * fx));
    out[c] = f(top + f(f(bottom - top) * fy));
  }
  return out;
}

/// (u, v) of world direction `d` (unit, f32 components) under a rotation of `rotationDeg` (an f32)
/// about +Y.
export function directionToUv(d: Vec3, rotationDeg: number): [number, number] {
  const angle = rotationDeg * (Math.PI / 180);
  const s = Math.sin(angle);
  const c = Math.cos(angle);
  const [x, y, z] = d;
  const dl = [c * x - s * z, y, s * x + c * z] as const;
  const u = remEuclid(Math.atan2(dl[0], -dl[2]) / (2 * Math.PI), 1);
  const v = Math.acos(Math.min(Math.max(dl[1], -1), 1)) / Math.PI;
  return [u, v];
}

/// World direction (f32 components) of (u, v) under a rotation of `rotationDeg` about +Y.
export function uvToDirection(u: number, v: number, rotationDeg: number): Vec3 {
  const phi = 2 * Math.PI * u;
  const theta = Math.PI * v;
  const dl = [Math.sin(theta) * Math.sin(phi), Math.cos(theta), -Math.sin(theta) * Math.cos(phi)] as const;
  const angle = rotationDeg * (Math.PI / 180);
  const s = Math.sin(angle);
  const c = Math.cos(angle);
  return [f(c * dl[0] + s * dl[2]), f(dl[1]), f(-s * dl[0] + c * dl[2])];
}

/// Samples per texel side for an image `width` wide: every image texel sampled about twice along
/// each axis, 2 to 64.
export function samplesPerSide(layout: CubemapLayout, width: number): number {
  return Math.min(Math.max(Math.ceil((2 * width) / (4 * layout.resolution)), 2), 64);
}

/// Every texel's sample positions and weights for images of one size, made once: projecting under
/// any rotation is then one bilinear lookup per sample, without trigonometry (CubemapSampling in
/// Rust).
export class CubemapSampling {
  readonly layout: CubemapLayout;
  readonly width: number;
  readonly height: number;
  /// Samples per texel side.
  readonly k: number;
  /// Per sample: image column coordinate at rotation 0 (x = u·W − ½), f32.
  private readonly x: Float32Array;
  /// Per sample: where its upper row starts in the padded image.
  private readonly rowStart: Uint32Array;
  /// Per sample: weight towards the lower row, f32.
  private readonly fy: Float32Array;
  /// Per sample: solid-angle weight, f32.
  private readonly weight: Float32Array;
  /// Per texel: 1 / Σ weights.
  private readonly inverseWeight: Float64Array;

  constructor(layout: CubemapLayout, width: number, height: number, k = 0) {
    if (width < 1 || height < 2) {
      throw new RangeError("a lat-long image is at least 1×2");
    }
    this.layout = layout;
    this.width = width;
    this.height = height;
    this.k = k === 0 ? samplesPerSide(layout, width) : k;
    const perTexel = this.k * this.k;
    const count = layout.texelCount * perTexel;
    this.x = new Float32Array(count);
    this.rowStart = new Uint32Array(count);
    this.fy = new Float32Array(count);
    this.weight = new Float32Array(count);
    this.inverseWeight = new Float64Array(layout.texelCount);
    let i = 0;
    for (let t = 0; t < layout.texelCount; t++) {
      const [face, s, tt] = layout.texelCoords(t);
      let total = 0;
      for (let sy = 0; sy < this.k; sy++) {
        for (let sx = 0; sx < this.k; sx++) {
          const [a, b] = layout.faceCoords(s, tt, (sx + 0.5) / this.k, (sy + 0.5) / this.k);
          const w = f(CubemapLayout.solidAngleDensity(a, b));
          const raw = faceDirection(face, a, b);
          const d = normalizeF32([f(raw[0]), f(raw[1]), f(raw[2])]);
          const [u, v] = directionToUv(d, 0);
          const y = Math.min(Math.max(v * (height - 1), 0), height - 1);
          const row = Math.min(Math.floor(y), height - 2);
          this.x[i] = u * width - 0.5;
          this.rowStart[i] = row * (2 * width + 2);
          this.fy[i] = y - row;
          this.weight[i] = w;
          total += w;
          i++;
        }
      }
      this.inverseWeight[t] = 1 / total;
    }
  }

  /// Projects `image` (padded by padImage, of this sampling's size) under `transform`: each texel's
  /// weighted mean of its samples of the rotated image, times 2^exposureEv. Texels in texel order,
  /// RGB interleaved.
  project(padded: Float32Array, transform: EnvironmentTransform): Float32Array {
    const w = this.width;
    if (padded.length !== 4 * (2 * w + 2) * this.height) {
      throw new RangeError("padded image of another size");
    }
    const shift = f(remEuclid(f(transform.rotationDeg) / 360, 1) * w);
    const scale = Math.pow(2, f(transform.exposureEv));
    const perTexel = this.k * this.k;
    const out = new Float32Array(3 * this.layout.texelCount);
    const rowLength = 2 * w + 2;
    for (let t = 0; t < this.layout.texelCount; t++) {
      let r = 0;
      let g = 0;
      let bl = 0;
      for (let i = t * perTexel; i < (t + 1) * perTexel; i++) {
        const x = f(f(this.x[i]! + shift) + 1);
        const xi = Math.trunc(x);
        const fx = f(x - xi);
        const top = 4 * (this.rowStart[i]! + Math.min(xi, 2 * w));
        const bottom = top + 4 * rowLength;
        const fy = this.fy[i]!;
        const weight = this.weight[i]!;
        const channel = (ch: number) => {
          const a = padded[top + ch]!;
          const b = padded[top + 4 + ch]!;
          const c = padded[bottom + ch]!;
          const d = padded[bottom + 4 + ch]!;
          const upper = f(a + f(f(b - a) * fx));
          const lower = f(c + f(f(d - c) * fx));
          return f(weight * f(upper + f(f(lower - upper) * fy)));
        };
        r = f(r + channel(0));
        g = f(g + channel(1));
        bl = f(bl + channel(2));
      }
      const k = this.inverseWeight[t]! * scale;
      out[3 * t] = r * k;
      out[3 * t + 1] = g * k;
      out[3 * t + 2] = bl * k;
    }
    return out;
  }
}

/// `image` laid out for CubemapSampling.project: each row as RGBA texels W − 1, 0, 1, …, W − 1,
/// 0, 1, …, W − 1, 0 (2W + 2 entries), so that a lookup at any x ∈ [−1, 2W) reads entries ⌊x⌋ + 1
/// and ⌊x⌋ + 2 without wrapping.
export function padImage(image: LatLongImage): Float32Array {
  const w = image.width;
  const out = new Float32Array(4 * (2 * w + 2) * image.height);
  let o = 0;
  for (let row = 0; row < image.height; row++) {
    const columns = [w - 1];
    for (let turn = 0; turn < 2; turn++) {
      for (let i = 0; i < w; i++) {
        columns.push(i);
      }
    }
    columns.push(0);
    for (const i of columns) {
      const src = 3 * (row * w + i);
      out[o] = image.texels[src]!;
      out[o + 1] = image.texels[src + 1]!;
      out[o + 2] = image.texels[src + 2]!;
      o += 4;
    }
  }
  return out;
}

/// Area-correct projection of `image` onto `layout` under `transform` (one-off: keep a
/// CubemapSampling and the padded image to project one image under many rotations).
export function toCubemap(image: LatLongImage, layout: CubemapLayout, transform: EnvironmentTransform): Float32Array {
  return new CubemapSampling(layout, image.width, image.height).project(padImage(image), transform);
}
