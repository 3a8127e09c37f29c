// Real spherical harmonics: the SH mode's lighting basis. A port of protocol/src/sh (mod.rs,
// projection.rs, rotation.rs), which defines the conventions; this file follows it operation by
// operation in double precision (f32 where the Rust code stores f32), and
// web-client/test/basis.test.ts holds the two together on vectors the Rust code writes.
//
// Conventions (written once in protocol/src/sh/mod.rs):
// * Functions of a unit world direction d = (x, y, z) with the polar axis world +Z and the azimuth
//   from +X towards +Y; orthonormal, real, without the Condon–Shortley phase. Band 1 is
//   √(3/4π) (y, z, x).
// * Order L keeps bands 0..=L: (L + 1)² coefficients, (l, m) at index l² + l + m. Order 2 is the
//   classic 9-term irradiance map; order 30 (961 terms) the most the protocol takes.
// * Lighting coefficients are L_lm = ∫ L(ω) Y_lm(ω) dω of radiance, RGB.

import { CubemapLayout, faceDirection } from "./cubemap";

/// Highest supported order (961 coefficients).
export const SH_MAX_ORDER = 30;

/// The order of the classic irradiance environment map (Ramamoorthi and Hanrahan 2001): 9 terms.
export const SH_IRRADIANCE_ORDER = 2;

/// Coefficients of order `order`: (order + 1)².
export function shTerms(order: number): number {
  return (order + 1) * (order + 1);
}

/// Index of the coefficient of band l, −l ≤ m ≤ l.
export function shIndex(l: number, m: number): number {
  return l * l + l + m;
}

/// The band of coefficient i.
export function shBand(i: number): number {
  return Math.floor(Math.sqrt(i));
}

/// Every function of order `order` at direction `d` (any non-zero vector; normalized here), into
/// `out[0..shTerms(order)]`: the normalized associated Legendre recurrence, the azimuthal factors
/// from (x + i y)^m.
export function shEvaluate(order: number, d: readonly number[], out: Float64Array | number[]): void {
  if (!(order >= 0 && order <= SH_MAX_ORDER)) {
    throw new RangeError(`order ${order} above ${SH_MAX_ORDER}`);
  }
  const lmax = order;
  const len = Math.sqrt(d[0]! * d[0]! + d[1]! * d[1]! + d[2]! * d[2]!);
  const x = d[0]! / len;
  const y = d[1]! / len;
  const z = d[2]! / len;
  const cm = new Float64Array(SH_MAX_ORDER + 1);
  const sm = new Float64Array(SH_MAX_ORDER + 1);
  cm[0] = 1;
  for (let m = 1; m <= lmax; m++) {
    cm[m] = x * cm[m - 1]! - y * sm[m - 1]!;
    sm[m] = x * sm[m - 1]! + y * cm[m - 1]!;
  }
  const put = (l: number, m: number, q: number) => {
    const at = l * l + l;
    if (m === 0) {
      out[at] = q;
    } else {
      out[at + m] = Math.SQRT2 * q * cm[m]!;
      out[at - m] = Math.SQRT2 * q * sm[m]!;
    }
  };
  let qmm = Math.sqrt(0.25 / Math.PI);
  for (let m = 0; m <= lmax; m++) {
    if (m > 0) {
      qmm *= Math.sqrt((2 * m + 1) / (2 * m));
    }
    put(m, m, qmm);
    if (m === lmax) {
      break;
    }
    let prev = qmm;
    let cur = z * Math.sqrt(2 * m + 3) * qmm;
    put(m + 1, m, cur);
    for (let l = m + 2; l <= lmax; l++) {
      const a = Math.sqrt((4 * l * l - 1) / (l * l - m * m));
      const b = Math.sqrt(((l - 1) * (l - 1) - m * m) / (4 * (l - 1) * (l - 1) - 1));
      const next = a * (z * cur - b * prev);
      put(l, m, next);
      prev = cur;
      cur = next;
    }
  }
}

/// The zonal coefficients Â_l of the clamped cosine max(cos θ, 0): irradiance is
/// E(n) = Σ Â_l L_lm Y_lm(n).
export function shCosineLobe(l: number): number {
  if (l === 0) {
    return Math.PI;
  }
  if (l === 1) {
    return (2 * Math.PI) / 3;
  }
  if (l % 2 === 1) {
    return 0;
  }
  const half = l / 2;
  let binomOver = 1;
  for (let k = 1; k <= half; k++) {
    binomOver *= (half + k) / k / 4;
  }
  const sign = (half - 1) % 2 === 0 ? 1 : -1;
  return ((2 * Math.PI * sign) / ((l + 2) * (l - 1))) * binomOver;
}

/// Gauss–Legendre nodes and weights on [−1, 1] (`count` points), by Newton's iteration.
export function gaussLegendre(count: number): [number, number][] {
  const rule: [number, number][] = [];
  for (let i = 0; i < count; i++) {
    const n = count;
    let x = Math.cos((Math.PI * (i + 0.75)) / (n + 0.5));
    let derivative = 1;
    for (let iteration = 0; iteration < 100; iteration++) {
      let p0 = 1;
      let p1 = x;
      for (let k = 2; k <= count; k++) {
        const p2 = ((2 * k - 1) * x * p1 - (k - 1) * p0) / k;
        p0 = p1;
        p1 = p2;
      }
      const [pn, pn1] = count === 1 ? [x, 1] : [p1, p0];
      derivative = (n * (x * pn - pn1)) / (x * x - 1);
      const step = pn / derivative;
      x -= step;
      if (Math.abs(step) < 1e-15) {
        break;
      }
    }
    rule.push([x, 2 / ((1 - x * x) * derivative * derivative)]);
  }
  return rule;
}

/// RGB SH coefficients of radiance, interleaved: `coefficients[3 i + k]`, i = l² + l + m.
export interface ShLighting {
  order: number;
  coefficients: Float32Array;
}

/// The SH functions of an order averaged over each texel of a cubemap: the matrix that takes the
/// cubemap's radiance texels to SH coefficients. Texel t's mean Ȳᵢ(t) is a k×k Gauss–Legendre rule
/// in face coordinates (k = 128/N within 2..=16) weighted by the solid-angle density, stored f32.
export class CubemapSh {
  readonly layout: CubemapLayout;
  readonly order: number;
  /// means[t · terms + i]: Ȳᵢ(t).
  readonly means: Float32Array;
  /// Exact texel solid angles (sr).
  readonly solidAngles: Float64Array;

  constructor(layout: CubemapLayout, order: number) {
    const n = shTerms(order);
    const k = Math.min(Math.max(Math.floor(128 / layout.resolution), 2), 16);
    const rule = gaussLegendre(k).map(([x, w]) => [0.5 * (x + 1), 0.5 * w] as const);
    this.layout = layout;
    this.order = order;
    this.means = new Float32Array(layout.texelCount * n);
    this.solidAngles = new Float64Array(layout.texelCount);
    const y = new Float64Array(n);
    const sum = new Float64Array(n);
    for (let t = 0; t < layout.texelCount; t++) {
      const [face, s, tt] = layout.texelCoords(t);
      sum.fill(0);
      let weight = 0;
      for (const [v, wv] of rule) {
        for (const [u, wu] of rule) {
          const [a, b] = layout.faceCoords(s, tt, u, v);
          const w = wu * wv * CubemapLayout.solidAngleDensity(a, b);
          shEvaluate(order, faceDirection(face, a, b), y);
          for (let i = 0; i < n; i++) {
            sum[i]! += w * y[i]!;
          }
          weight += w;
        }
      }
      for (let i = 0; i < n; i++) {
        this.means[t * n + i] = sum[i]! / weight;
      }
      this.solidAngles[t] = layout.texelSolidAngle(t);
    }
  }

  /// SH coefficients of a radiance cubemap (RGB interleaved, texel order; each texel the mean
  /// radiance over its solid angle): L_lm = Σ_t Ω_t c_t Ȳ_lm(t), summed in double precision.
  project(texels: Float32Array): ShLighting {
    const n = shTerms(this.order);
    if (texels.length !== 3 * this.layout.texelCount) {
      throw new RangeError(`${texels.length / 3} texels for a cubemap of ${this.layout.texelCount}`);
    }
    const sum = new Float64Array(3 * n);
    for (let t = 0; t < this.layout.texelCount; t++) {
      const w = this.solidAngles[t]!;
      const r = texels[3 * t]! * w;
      const g = texels[3 * t + 1]! * w;
      const b = texels[3 * t + 2]! * w;
      if (r === 0 && g === 0 && b === 0) {
        continue;
      }
      const base = t * n;
      for (let i = 0; i < n; i++) {
        const y = this.means[base + i]!;
        sum[3 * i]! += r * y;
        sum[3 * i + 1]! += g * y;
        sum[3 * i + 2]! += b * y;
      }
    }
    return { order: this.order, coefficients: Float32Array.from(sum) };
  }
}

/// The SH rotation of one 3×3 rotation, every band to an order (Ivanic and Ruedenberg 1996, with
/// their 1998 errata): coefficients c of f become M c, those of f ∘ Rᵀ.
export class ShRotation {
  readonly order: number;
  /// Band l's (2l+1)² matrix, row-major, row m + l, column n + l.
  readonly bands: Float64Array[];

  /// `r`: a proper rotation, row-major, acting on world column vectors.
  constructor(order: number, r: number[][]) {
    const axis = [1, 2, 0];
    this.order = order;
    this.bands = [Float64Array.of(1)];
    if (order >= 1) {
      const b1 = new Float64Array(9);
      for (let i = 0; i < 3; i++) {
        for (let j = 0; j < 3; j++) {
          b1[i * 3 + j] = r[axis[i]!]![axis[j]!]!;
        }
      }
      this.bands.push(b1);
    }
    for (let l = 2; l <= order; l++) {
      const r1 = this.bands[1]!;
      const prev = this.bands[l - 1]!;
      const get1 = (i: number, j: number) => r1[(i + 1) * 3 + j + 1]!;
      const widthPrev = 2 * l - 1;
      const getp = (a: number, b: number) => prev[(a + l - 1) * widthPrev + b + l - 1]!;
      const p = (i: number, a: number, b: number): number => {
        if (b === l) {
          return get1(i, 1) * getp(a, l - 1) - get1(i, -1) * getp(a, -l + 1);
        }
        if (b === -l) {
          return get1(i, 1) * getp(a, -l + 1) + get1(i, -1) * getp(a, l - 1);
        }
        return get1(i, 0) * getp(a, b);
      };
      const width = 2 * l + 1;
      const band = new Float64Array(width * width);
      for (let m = -l; m <= l; m++) {
        for (let n = -l; n <= l; n++) {
          const d = m === 0 ? 1 : 0;
          const denom = Math.abs(n) < l ? (l + n) * (l - n) : 2 * l * (2 * l - 1);
          const am = Math.abs(m);
          const u = Math.sqrt(((l + m) * (l - m)) / denom);
          const v = 0.5 * Math.sqrt(((1 + d) * ((l + am - 1) * (l + am))) / denom) * (1 - 2 * d);
          const w = -0.5 * Math.sqrt(((l - am - 1) * (l - am)) / denom) * (1 - d);
          let value = 0;
          if (u !== 0) {
            value += u * p(0, m, n);
          }
          if (v !== 0) {
            let bigV: number;
            if (m === 0) {
              bigV = p(1, 1, n) + p(-1, -1, n);
            } else if (m > 0) {
              const d1 = m === 1 ? 1 : 0;
              bigV = p(1, m - 1, n) * Math.sqrt(1 + d1) - p(-1, -m + 1, n) * (1 - d1);
            } else {
              const d1 = m === -1 ? 1 : 0;
              bigV = p(1, m + 1, n) * (1 - d1) + p(-1, -m - 1, n) * Math.sqrt(1 + d1);
            }
            value += v * bigV;
          }
          if (w !== 0) {
            const bigW = m > 0 ? p(1, m + 1, n) + p(-1, -m - 1, n) : p(1, m - 1, n) - p(-1, -m + 1, n);
            value += w * bigW;
          }
          band[(m + l) * width + n + l] = value;
        }
      }
      this.bands.push(band);
    }
  }

  /// The rotation of an environment turned by `degrees` about world +Y, as the lat-long mapping's
  /// rotation turns it (positive turns +Z towards +X).
  static aboutY(order: number, degrees: number): ShRotation {
    const radians = Math.fround(degrees) * (Math.PI / 180);
    const s = Math.sin(radians);
    const c = Math.cos(radians);
    return new ShRotation(order, [
      [c, 0, s],
      [0, 1, 0],
      [-s, 0, c],
    ]);
  }

  /// Rotates RGB coefficients of at most this rotation's order (summed in double precision).
  apply(lighting: ShLighting): ShLighting {
    if (lighting.order > this.order) {
      throw new RangeError(`lighting of order ${lighting.order} above the rotation's ${this.order}`);
    }
    const out = new Float32Array(3 * shTerms(lighting.order));
    const c = lighting.coefficients;
    for (let l = 0; l <= lighting.order; l++) {
      const width = 2 * l + 1;
      const base = l * l;
      const band = this.bands[l]!;
      for (let row = 0; row < width; row++) {
        let r = 0;
        let g = 0;
        let b = 0;
        for (let col = 0; col < width; col++) {
          const m = band[row * width + col]!;
          const k = 3 * (base + col);
          r += m * c[k]!;
          g += m * c[k + 1]!;
          b += m * c[k + 2]!;
        }
        const k = 3 * (base + row);
        out[k] = r;
        out[k + 1] = g;
        out[k + 2] = b;
      }
    }
    return { order: lighting.order, coefficients: out };
  }
}

/// The first shTerms(order) coefficients of `lighting` (a lower order), or these padded with zeros.
export function shToOrder(lighting: ShLighting, order: number): ShLighting {
  const coefficients = new Float32Array(3 * shTerms(order));
  coefficients.set(lighting.coefficients.subarray(0, Math.min(coefficients.length, lighting.coefficients.length)));
  return { order, coefficients };
}
