// The orthonormal 2D non-standard Haar basis on each cubemap face and its coefficient index: a port
// of protocol/src/haar/mod.rs (the definition), bit for bit in f32.
//
// One level maps each 2×2 block p00 p10 / p01 p11 (x column, y row, rows top to bottom) to
//   scaling    = (p00 + p10 + p01 + p11) / 2
//   horizontal = (p00 − p10 + p01 − p11) / 2
//   vertical   = (p00 + p10 − p01 − p11) / 2
//   diagonal   = (p00 − p10 − p01 + p11) / 2
// and recurses on the scaling image. Coefficient index = face·N² + local: local 0 is the face's
// scaling function; local 4^l + 3·(y·2^l + x) + k is the wavelet of level l at block (x, y) of kind
// k (0 horizontal, 1 vertical, 2 diagonal).
//
// RGB data is interleaved: element 3·i + c is channel c of texel or coefficient i.

import { CubemapLayout } from "./cubemap";

/// The kinds of basis function.
export type HaarKind = "scaling" | "horizontal" | "vertical" | "diagonal";

/// A decoded coefficient index.
export interface BasisFunction {
  face: number;
  kind: HaarKind;
  /// Level, 0 coarsest (0 for the scaling function too).
  level: number;
  /// Column of the support block at this level.
  x: number;
  /// Row of the support block at this level.
  y: number;
}

const WAVELETS: HaarKind[] = ["horizontal", "vertical", "diagonal"];

/// Decodes coefficient `index` of `layout`; throws when out of range.
export function basisFunction(layout: CubemapLayout, index: number): BasisFunction {
  if (!Number.isInteger(index) || index < 0 || index >= layout.texelCount) {
    throw new RangeError(`coefficient index ${index} outside 0..${layout.texelCount}`);
  }
  const perFace = layout.faceTexels;
  const face = Math.floor(index / perFace);
  const local = index % perFace;
  if (local === 0) {
    return { face, kind: "scaling", level: 0, x: 0, y: 0 };
  }
  const level = (31 - Math.clz32(local)) >> 1; // floor(log4(local))
  const rem = local - (1 << (2 * level));
  const pos = Math.floor(rem / 3);
  const side = 1 << level;
  return { face, kind: WAVELETS[rem % 3]!, level, x: pos % side, y: Math.floor(pos / side) };
}

/// The coefficient index of `f` in `layout`.
export function basisIndex(layout: CubemapLayout, f: BasisFunction): number {
  const base = f.face * layout.faceTexels;
  if (f.kind === "scaling") {
    return base;
  }
  return base + (1 << (2 * f.level)) + 3 * ((f.y << f.level) + f.x) + WAVELETS.indexOf(f.kind);
}

/// Fraction of its face a function's support covers (1 for the scaling function, 4^−l for a
/// wavelet of level l): the weight of area-weighted selection. One f32 per index.
export function supportFractions(layout: CubemapLayout): Float32Array {
  const out = new Float32Array(layout.texelCount);
  for (let i = 0; i < out.length; i++) {
    const f = basisFunction(layout, i);
    out[i] = f.kind === "scaling" ? 1 : 1 / 4 ** f.level;
  }
  return out;
}

/// Signs (b, c, d) of the four outputs of one 2×2 step: scaling, horizontal, vertical, diagonal.
const STEP_SIGNS: [number, number, number][] = [
  [1, 1, 1],
  [-1, 1, -1],
  [1, -1, -1],
  [-1, -1, 1],
];

/// 0.5·(a + sb·b + sc·c + sd·d) in f32, summed left to right as the Rust code does.
function combine(a: number, b: number, c: number, d: number, sb: number, sc: number, sd: number): number {
  const f = Math.fround;
  return f(0.5 * f(f(f(a + sb * b) + sc * c) + sd * d));
}

/// Forward transform of one RGB face: `texels` (N×N, row-major) from element offset `src` to
/// `coeffs` in local index order from `dst`. `scratch` holds at least 3N² floats.
function forwardFace(n: number, texels: Float32Array, src: number, coeffs: Float32Array, dst: number, scratch: Float32Array): void {
  scratch.set(texels.subarray(src, src + 3 * n * n));
  let size = n;
  while (size > 1) {
    const half = size / 2;
    const levelBase = half * half;
    for (let y = 0; y < half; y++) {
      for (let x = 0; x < half; x++) {
        const i00 = 3 * (2 * y * size + 2 * x);
        const i10 = i00 + 3;
        const i01 = 3 * ((2 * y + 1) * size + 2 * x);
        const i11 = i01 + 3;
        const out = dst + 3 * (levelBase + 3 * (y * half + x));
        for (let ch = 0; ch < 3; ch++) {
          const p00 = scratch[i00 + ch]!;
          const p10 = scratch[i10 + ch]!;
          const p01 = scratch[i01 + ch]!;
          const p11 = scratch[i11 + ch]!;
          for (let k = 1; k < 4; k++) {
            const [sb, sc, sd] = STEP_SIGNS[k]!;
            coeffs[out + 3 * (k - 1) + ch] = combine(p00, p10, p01, p11, sb, sc, sd);
          }
          // In place, at stride `half`: block (x, y)'s value never overwrites one a later block
          // still reads (see the Rust code).
          scratch[3 * (y * half + x) + ch] = combine(p00, p10, p01, p11, 1, 1, 1);
        }
      }
    }
    size = half;
  }
  for (let ch = 0; ch < 3; ch++) {
    coeffs[dst + ch] = scratch[ch]!;
  }
}

/// Inverse transform of one RGB face: `coeffs` (local index order) from `src` to `texels` from `dst`.
function inverseFace(n: number, coeffs: Float32Array, src: number, texels: Float32Array, dst: number, scratch: Float32Array, image: Float32Array): void {
  // `image` holds the current scaling image (size × size, packed); grow it level by level.
  for (let ch = 0; ch < 3; ch++) {
    image[ch] = coeffs[src + ch]!;
  }
  let size = 1;
  while (size < n) {
    const levelBase = size * size;
    const next = 2 * size;
    for (let y = 0; y < size; y++) {
      for (let x = 0; x < size; x++) {
        const c = src + 3 * (levelBase + 3 * (y * size + x));
        for (let ch = 0; ch < 3; ch++) {
          const s = image[3 * (y * size + x) + ch]!;
          const h = coeffs[c + ch]!;
          const v = coeffs[c + 3 + ch]!;
          const d = coeffs[c + 6 + ch]!;
          // The step matrix is symmetric and orthogonal: its own inverse. Output k is texel
          // (k & 1, k >> 1) of the block.
          for (let k = 0; k < 4; k++) {
            const [sb, sc, sd] = STEP_SIGNS[k]!;
            scratch[3 * ((2 * y + (k >> 1)) * next + 2 * x + (k & 1)) + ch] = combine(s, h, v, d, sb, sc, sd);
          }
        }
      }
    }
    image.set(scratch.subarray(0, 3 * next * next));
    size = next;
  }
  texels.set(image.subarray(0, 3 * n * n), dst);
}

/// Forward transform of a whole RGB cubemap: texels in texel order to coefficients in index order.
export function forwardCubemap(layout: CubemapLayout, texels: Float32Array): Float32Array {
  checkLength(layout, texels);
  const n = layout.resolution;
  const coeffs = new Float32Array(texels.length);
  const scratch = new Float32Array(3 * n * n);
  for (let face = 0; face < 6; face++) {
    const offset = 3 * face * n * n;
    forwardFace(n, texels, offset, coeffs, offset, scratch);
  }
  return coeffs;
}

/// Inverse transform of a whole RGB cubemap: coefficients in index order to texels in texel order.
export function inverseCubemap(layout: CubemapLayout, coeffs: Float32Array): Float32Array {
  checkLength(layout, coeffs);
  const n = layout.resolution;
  const texels = new Float32Array(coeffs.length);
  const scratch = new Float32Array(3 * n * n);
  const image = new Float32Array(3 * n * n);
  for (let face = 0; face < 6; face++) {
    const offset = 3 * face * n * n;
    inverseFace(n, coeffs, offset, texels, offset, scratch, image);
  }
  return texels;
}

function checkLength(layout: CubemapLayout, data: Float32Array): void {
  if (data.length !== 3 * layout.texelCount) {
    throw new RangeError(`${data.length} floats for a 6×${layout.resolution}² RGB cubemap (${3 * layout.texelCount})`);
  }
}
