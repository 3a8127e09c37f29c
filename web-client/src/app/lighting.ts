// The lighting a session sends: an environment (rotated, exposed) plus soft area lights painted on
// its panorama, projected onto the scene's cubemap, Haar-transformed and approximated here in the
// browser with the basis port (src/basis), so that an edit sends only the coefficients it changed.
// In the SH mode the same cubemap is projected onto spherical harmonics instead, unturned, and
// turned by the SH rotation: a rotation or exposure drag costs no projection.

import {
  approximateIndices,
  CubemapLayout,
  CubemapSampling,
  CubemapSh,
  ShRotation,
  shTerms,
  shToOrder,
  type ShLighting,
  forwardCubemap,
  padImage,
  relativeError,
  uvToDirection,
  type LatLongImage,
  type LightingTerm,
  type Weighting,
} from "../basis";

/// A soft disc of light painted on the panorama: centre (u, v) in the environment's own
/// coordinates (it turns with the environment), angular radius, linear RGB colour and intensity
/// (radiance at its centre = colour × intensity).
export interface AreaLight {
  u: number;
  v: number;
  radiusDeg: number;
  color: [number, number, number];
  intensity: number;
}

/// What the lighting is made of.
export interface LightingSetup {
  environment: string | null;
  rotationDeg: number;
  exposureEv: number;
  terms: number;
  weighting: Weighting;
  lights: AreaLight[];
  /// The SH mode's order (bands 0..=shOrder); absent: the scene's.
  shOrder?: number;
}

/// One evaluation of a set-up.
export interface LightingResult {
  /// All 6N² RGB coefficients (interleaved).
  coefficients: Float32Array;
  /// The indices kept, ascending.
  kept: Uint32Array;
  /// Relative L2 error of the kept terms against all of them (the full lighting).
  error: number;
  /// Milliseconds the projection, transform and approximation took.
  ms: number;
}

/// One SH evaluation of a set-up.
export interface ShResult {
  /// The coefficients sent: the set-up's projection, turned, at the chosen order.
  lighting: ShLighting;
  /// Relative L2 error of those coefficients against the full lighting (the cubemap's radiance).
  error: number;
  /// Milliseconds the browser took (projections reused when only the rotation, the exposure or
  /// the order changed).
  ms: number;
}

/// Turns set-ups into coefficients for one basis.
export class LightingEngine {
  readonly layout: CubemapLayout;
  private image: LatLongImage | null = null;
  private padded: Float32Array | null = null;
  private sampling: CubemapSampling | null = null;
  private readonly directions: Float32Array;

  constructor(resolution: number) {
    this.layout = new CubemapLayout(resolution);
    this.directions = new Float32Array(3 * this.layout.texelCount);
    for (let t = 0; t < this.layout.texelCount; t++) {
      this.directions.set(this.layout.texelDirection(t), 3 * t);
    }
  }

  /// Sets the environment image (null: lights only). The sampling is made once per image size.
  setImage(image: LatLongImage | null): void {
    this.image = image;
    this.padded = image ? padImage(image) : null;
    if (image && (!this.sampling || this.sampling.width !== image.width || this.sampling.height !== image.height)) {
      this.sampling = new CubemapSampling(this.layout, image.width, image.height);
    }
  }

  get environmentImage(): LatLongImage | null {
    return this.image;
  }

  /// The set-up's cubemap texels (RGB interleaved, texel order).
  texels(setup: LightingSetup): Float32Array {
    const texels = this.environmentTexels(setup);
    this.addLights(texels, setup.lights, setup.rotationDeg);
    return texels;
  }

  /// The environment's texels alone, turned and exposed (zero without an image).
  private environmentTexels(setup: LightingSetup): Float32Array {
    return this.padded && this.sampling
      ? this.sampling.project(this.padded, { rotationDeg: setup.rotationDeg, exposureEv: setup.exposureEv })
      : new Float32Array(3 * this.layout.texelCount);
  }

  /// Adds the painted lights, turned with the environment by `rotationDeg`, to `texels`.
  private addLights(texels: Float32Array, lights: AreaLight[], rotationDeg: number): void {
    const n = this.layout.texelCount;
    for (const light of lights) {
      const c = uvToDirection(light.u, light.v, rotationDeg);
      const radius = (Math.max(light.radiusDeg, 0.1) * Math.PI) / 180;
      const edge = Math.cos(radius);
      const inner = Math.cos(radius * 0.5);
      for (let t = 0; t < n; t++) {
        const d = this.directions;
        const cos = d[3 * t]! * c[0] + d[3 * t + 1]! * c[1] + d[3 * t + 2]! * c[2];
        if (cos <= edge) {
          continue;
        }
        // Full inside half the radius, a smooth fall to zero at the edge.
        const x = Math.min((cos - edge) / (inner - edge), 1);
        const w = x * x * (3 - 2 * x) * light.intensity;
        texels[3 * t] = texels[3 * t]! + w * light.color[0];
        texels[3 * t + 1] = texels[3 * t + 1]! + w * light.color[1];
        texels[3 * t + 2] = texels[3 * t + 2]! + w * light.color[2];
      }
    }
  }

  /// The scene's transport weights (GET /v1/scenes/{id}/transport-weights), for transport weighting.
  transportWeights: Float32Array | undefined;

  /// The SH projection of the scene's order (built on first use: texel means of every function).
  private shProjection: CubemapSh | null = null;
  /// The environment's and the lights' SH coefficients, unturned and unexposed, and their
  /// cubemaps' inner products (Ω-weighted, summed over RGB: ⟨E,E⟩, ⟨E,P⟩, ⟨P,P⟩), by what they
  /// were made from.
  private shEnvironment: { image: LatLongImage | null; lighting: ShLighting; texels: Float32Array } | null = null;
  private shLights: { key: string; lighting: ShLighting; texels: Float32Array } | null = null;

  /// The SH lighting of `setup` at `order` (at most `sceneOrder`, the order the projection is made
  /// at): the environment and the lights projected at rotation 0 (each once, until it changes),
  /// added with the environment's exposure, turned by the SH rotation about +Y.
  evaluateSh(setup: LightingSetup, sceneOrder: number): ShResult {
    const start = performance.now();
    const order = Math.min(Math.max(Math.round(setup.shOrder ?? sceneOrder), 0), sceneOrder);
    if (!this.shProjection || this.shProjection.order !== sceneOrder) {
      this.shProjection = new CubemapSh(this.layout, sceneOrder);
      this.shEnvironment = null;
      this.shLights = null;
    }
    const projection = this.shProjection;
    if (!this.shEnvironment || this.shEnvironment.image !== this.image) {
      const texels = this.environmentTexels({ ...setup, rotationDeg: 0, exposureEv: 0 });
      this.shEnvironment = { image: this.image, lighting: projection.project(texels), texels };
    }
    const key = JSON.stringify(setup.lights);
    if (!this.shLights || this.shLights.key !== key) {
      const texels = new Float32Array(3 * this.layout.texelCount);
      this.addLights(texels, setup.lights, 0);
      this.shLights = { key, lighting: projection.project(texels), texels };
    }
    const scale = 2 ** setup.exposureEv;
    const e = this.shEnvironment.lighting.coefficients;
    const p = this.shLights.lighting.coefficients;
    const sum = new Float32Array(e.length);
    for (let i = 0; i < sum.length; i++) {
      sum[i] = e[i]! * scale + p[i]!;
    }
    const kept = shToOrder({ order: sceneOrder, coefficients: sum }, order);
    const lighting = setup.rotationDeg === 0 ? kept : ShRotation.aboutY(order, setup.rotationDeg).apply(kept);
    // The error from the energies: the SH functions are orthonormal and the projection is of the
    // cubemap's piecewise-constant radiance, so what the kept terms miss is ‖L‖² − Σ c².
    const [ee, ep, pp] = this.innerProducts();
    const total = scale * scale * ee + 2 * scale * ep + pp;
    let keptEnergy = 0;
    for (const c of lighting.coefficients) {
      keptEnergy += c * c;
    }
    const error = total > 0 ? Math.sqrt(Math.max(0, 1 - keptEnergy / total)) : 0;
    return { lighting, error, ms: performance.now() - start };
  }

  /// The SH reconstruction's mean radiance over each texel, Σᵢ cᵢ Ȳᵢ(t) (RGB interleaved).
  shTexels(lighting: ShLighting): Float32Array {
    const projection = this.shProjection;
    if (!projection || lighting.order > projection.order) {
      throw new RangeError("no SH projection of that order yet");
    }
    const n = shTerms(projection.order);
    const used = shTerms(lighting.order);
    const out = new Float32Array(3 * this.layout.texelCount);
    const c = lighting.coefficients;
    for (let t = 0; t < this.layout.texelCount; t++) {
      let r = 0;
      let g = 0;
      let b = 0;
      for (let i = 0; i < used; i++) {
        const y = projection.means[t * n + i]!;
        r += c[3 * i]! * y;
        g += c[3 * i + 1]! * y;
        b += c[3 * i + 2]! * y;
      }
      out[3 * t] = r;
      out[3 * t + 1] = g;
      out[3 * t + 2] = b;
    }
    return out;
  }

  /// ⟨E,E⟩, ⟨E,P⟩, ⟨P,P⟩ of the unturned environment E and lights P (solid-angle weighted).
  private innerProducts(): [number, number, number] {
    const e = this.shEnvironment!.texels;
    const p = this.shLights!.texels;
    const solid = this.shProjection!.solidAngles;
    let ee = 0;
    let ep = 0;
    let pp = 0;
    for (let t = 0; t < solid.length; t++) {
      const w = solid[t]!;
      for (let k = 3 * t; k < 3 * t + 3; k++) {
        ee += w * e[k]! * e[k]!;
        ep += w * e[k]! * p[k]!;
        pp += w * p[k]! * p[k]!;
      }
    }
    return [ee, ep, pp];
  }

  /// Projects, transforms and approximates `setup`.
  evaluate(setup: LightingSetup): LightingResult {
    const start = performance.now();
    const coefficients = forwardCubemap(this.layout, this.texels(setup));
    const kept = approximateIndices(this.layout, coefficients, setup.terms, setup.weighting, this.transportWeights);
    return { coefficients, kept, error: relativeError(coefficients, kept), ms: performance.now() - start };
  }
}

/// The terms of `result`.
export function termsOf(result: LightingResult): LightingTerm[] {
  const c = result.coefficients;
  return Array.from(result.kept, (i) => ({ index: i, rgb: [c[3 * i]!, c[3 * i + 1]!, c[3 * i + 2]!] }));
}

/// The changes that turn the lighting `sent` (index → RGB) into `next`: new or changed terms, and
/// removed ones with RGB zero (which `update_lighting` reads as a removal). Updates `sent`.
export function lightingChanges(sent: Map<number, [number, number, number]>, next: LightingTerm[]): LightingTerm[] {
  const changes: LightingTerm[] = [];
  const keep = new Set<number>();
  for (const t of next) {
    keep.add(t.index);
    const old = sent.get(t.index);
    if (!old || old[0] !== t.rgb[0] || old[1] !== t.rgb[1] || old[2] !== t.rgb[2]) {
      changes.push(t);
      sent.set(t.index, t.rgb);
    }
  }
  for (const index of [...sent.keys()]) {
    if (!keep.has(index)) {
      changes.push({ index, rgb: [0, 0, 0] });
      sent.delete(index);
    }
  }
  return changes;
}
