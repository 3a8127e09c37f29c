// The lighting a session sends: an environment (rotated, exposed) plus soft area lights painted on
// its panorama, projected onto the scene's cubemap, Haar-transformed and approximated here in the
// browser with the basis port (src/basis), so that an edit sends only the coefficients it changed.

import {
  approximateIndices,
  CubemapLayout,
  CubemapSampling,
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
    const n = this.layout.texelCount;
    const texels =
      this.padded && this.sampling
        ? this.sampling.project(this.padded, { rotationDeg: setup.rotationDeg, exposureEv: setup.exposureEv })
        : new Float32Array(3 * n);
    for (const light of setup.lights) {
      const c = uvToDirection(light.u, light.v, setup.rotationDeg);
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
    return texels;
  }

  /// The scene's transport weights (GET /v1/scenes/{id}/transport-weights), for transport weighting.
  transportWeights: Float32Array | undefined;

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
