// Cubemap layout: faces, texels, directions and solid angles. A port of protocol/src/cubemap.rs,
// which defines the conventions; this file follows it operation by operation (f32 results rounded
// with Math.fround where the Rust code computes in f32), and web-client/test/basis.test.ts holds the
// two together on vectors the Rust code writes.
//
// A cubemap of resolution N has 6N² texels. Texel (face, s, t) has column s (left to right) and row
// t (top to bottom) within its face, and linear index face·N² + t·N + s. With face coordinates
// a = 2(s + ½)/N − 1 and b = 2(t + ½)/N − 1, the (unnormalized) direction is
//
//   +X (0): ( 1, −b, −a)    −X (1): (−1, −b,  a)
//   +Y (2): ( a,  1,  b)    −Y (3): ( a, −1, −b)
//   +Z (4): ( a, −b,  1)    −Z (5): (−a, −b, −1)
//
// World +Y is up, so face +Y is the sky and its row t = 0 lies towards −Z.

/// A direction or point, world space.
export type Vec3 = [number, number, number];

/// Face names in storage order.
export const FACE_NAMES = ["+X", "-X", "+Y", "-Y", "+Z", "-Z"] as const;

/// Unnormalized direction through face coordinates (a, b) ∈ [−1, 1]² of face `face` (0..6).
export function faceDirection(face: number, a: number, b: number): Vec3 {
  switch (face) {
    case 0:
      return [1, -b, -a];
    case 1:
      return [-1, -b, a];
    case 2:
      return [a, 1, b];
    case 3:
      return [a, -1, -b];
    case 4:
      return [a, -b, 1];
    case 5:
      return [-a, -b, -1];
    default:
      throw new RangeError(`no cube face ${face}`);
  }
}

/// The face of a non-zero direction and its face coordinates (a, b) ∈ [−1, 1]² (the inverse of
/// faceDirection).
export function faceCoordsOfDirection(d: Vec3): [number, number, number] {
  const [x, y, z] = d;
  const ax = Math.abs(x);
  const ay = Math.abs(y);
  const az = Math.abs(z);
  if (ax >= ay && ax >= az) {
    return x > 0 ? [0, -z / ax, -y / ax] : [1, z / ax, -y / ax];
  }
  if (ay >= az) {
    return y > 0 ? [2, x / ay, z / ay] : [3, x / ay, -z / ay];
  }
  return z > 0 ? [4, x / az, -y / az] : [5, -x / az, -y / az];
}

/// The geometry of a cubemap of one resolution.
export class CubemapLayout {
  static readonly MIN_RESOLUTION = 8;
  static readonly MAX_RESOLUTION = 128;

  /// Texels along one face edge (N).
  readonly resolution: number;

  constructor(resolution: number) {
    const power = Number.isInteger(resolution) && resolution > 0 && (resolution & (resolution - 1)) === 0;
    if (!power || resolution < CubemapLayout.MIN_RESOLUTION || resolution > CubemapLayout.MAX_RESOLUTION) {
      throw new RangeError(`cubemap resolution ${resolution} is not a power of two in 8..=128`);
    }
    this.resolution = resolution;
  }

  /// Texels per face (N²).
  get faceTexels(): number {
    return this.resolution * this.resolution;
  }

  /// Texels (and Haar basis functions) over the whole cube (6N²).
  get texelCount(): number {
    return 6 * this.faceTexels;
  }

  /// Linear index of texel (face, s, t).
  texelIndex(face: number, s: number, t: number): number {
    return face * this.faceTexels + t * this.resolution + s;
  }

  /// [face, s, t] of a linear texel index.
  texelCoords(index: number): [number, number, number] {
    const n = this.resolution;
    const within = index % (n * n);
    return [Math.floor(index / (n * n)), within % n, Math.floor(within / n)];
  }

  /// Face coordinates (a, b) of the point (s + u, t + v) of a face, u, v ∈ [0, 1].
  faceCoords(s: number, t: number, u: number, v: number): [number, number] {
    const n = this.resolution;
    return [(2 * (s + u)) / n - 1, (2 * (t + v)) / n - 1];
  }

  /// Unit world direction (f32 components) through the point (u, v) ∈ [0, 1]² of texel `index`.
  texelDirectionAt(index: number, u: number, v: number): Vec3 {
    const [face, s, t] = this.texelCoords(index);
    const [a, b] = this.faceCoords(s, t, u, v);
    const d = faceDirection(face, a, b);
    const len = Math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
    return [Math.fround(d[0] / len), Math.fround(d[1] / len), Math.fround(d[2] / len)];
  }

  /// Unit world direction through the centre of texel `index`.
  texelDirection(index: number): Vec3 {
    return this.texelDirectionAt(index, 0.5, 0.5);
  }

  /// Exact solid angle (sr) of texel `index`; they sum to 4π.
  texelSolidAngle(index: number): number {
    const [, s, t] = this.texelCoords(index);
    const [a0, b0] = this.faceCoords(s, t, 0, 0);
    const [a1, b1] = this.faceCoords(s, t, 1, 1);
    const f = (x: number, y: number) => Math.atan2(x * y, Math.sqrt(x * x + y * y + 1));
    return f(a1, b1) - f(a0, b1) - f(a1, b0) + f(a0, b0);
  }

  /// dω per unit of face-coordinate area at (a, b): (1 + a² + b²)^(−3/2).
  static solidAngleDensity(a: number, b: number): number {
    return Math.pow(1 + a * a + b * b, -1.5);
  }

  /// The texel whose solid angle contains direction `d` (any non-zero vector).
  texelOfDirection(d: Vec3): number {
    const [face, a, b] = faceCoordsOfDirection(d);
    const n = this.resolution;
    const toTexel = (c: number) => Math.min(Math.max(Math.floor((c + 1) * 0.5 * n), 0), n - 1);
    return this.texelIndex(face, toTexel(a), toTexel(b));
  }
}

/// `v` normalized in f32 arithmetic, as glam's Vec3::normalize does: v · (1 / √(x² + y² + z²)).
export function normalizeF32(v: Vec3): Vec3 {
  const f = Math.fround;
  const dot = f(f(f(v[0] * v[0]) + f(v[1] * v[1])) + f(v[2] * v[2]));
  const recip = f(1 / f(Math.sqrt(dot)));
  return [f(v[0] * recip), f(v[1] * recip), f(v[2] * recip)];
}
