// The non-linear approximation of lighting and its error: a port of protocol/src/lighting.rs (the
// definition), which the server applies to named environments and the client to its own.

import { CubemapLayout } from "./cubemap";
import { supportFractions } from "./haar";

/// How coefficients are ranked: by the Euclidean norm of the RGB triple times a weight of 1
/// (magnitude: L2-optimal for the environment), of the support's share of its face (area: favours
/// broad light), or of the scene's mean absolute transport coefficient at that index (transport).
export type Weighting = "magnitude" | "area" | "transport";

export const WEIGHTINGS: Weighting[] = ["magnitude", "area", "transport"];

/// One kept coefficient, as `update_lighting` and the render API carry it.
export interface LightingTerm {
  index: number;
  rgb: [number, number, number];
}

/// Keeps the `terms` coefficients of `coeffs` (dense RGB, index order) that rank highest under
/// `weighting` (`transportWeights`, one per index, for transport weighting). All-zero coefficients
/// are never kept; ties go to the lower index. Returns the kept indices, ascending.
export function approximateIndices(
  layout: CubemapLayout,
  coeffs: Float32Array,
  terms: number,
  weighting: Weighting,
  transportWeights?: Float32Array,
): Uint32Array {
  const n = layout.texelCount;
  if (coeffs.length !== 3 * n) {
    throw new RangeError(`${coeffs.length} floats for ${n} RGB coefficients`);
  }
  let weights: Float32Array | undefined;
  if (weighting === "area") {
    weights = supportFractions(layout);
  } else if (weighting === "transport") {
    if (!transportWeights || transportWeights.length !== n) {
      throw new RangeError(`transport weighting needs ${n} per-coefficient transport weights, got ${transportWeights?.length ?? 0}`);
    }
    weights = transportWeights;
  }
  const f = Math.fround;
  const keys = new Float32Array(n);
  const ranked: number[] = [];
  for (let i = 0; i < n; i++) {
    const r = coeffs[3 * i]!;
    const g = coeffs[3 * i + 1]!;
    const b = coeffs[3 * i + 2]!;
    if (r === 0 && g === 0 && b === 0) {
      continue;
    }
    const norm = f(Math.sqrt(f(f(f(r * r) + f(g * g)) + f(b * b))));
    keys[i] = weights ? f(norm * weights[i]!) : norm;
    ranked.push(i);
  }
  ranked.sort((a, b) => keys[b]! - keys[a]! || a - b);
  const kept = Uint32Array.from(ranked.slice(0, Math.max(0, terms)));
  return kept.sort();
}

/// The kept terms of an approximation, ascending by index.
export function approximate(
  layout: CubemapLayout,
  coeffs: Float32Array,
  terms: number,
  weighting: Weighting,
  transportWeights?: Float32Array,
): LightingTerm[] {
  return Array.from(approximateIndices(layout, coeffs, terms, weighting, transportWeights), (index) => ({
    index,
    rgb: [coeffs[3 * index]!, coeffs[3 * index + 1]!, coeffs[3 * index + 2]!],
  }));
}

/// Relative L2 error ‖approx − exact‖ / ‖exact‖ over all coefficients and channels (by Parseval,
/// also the error of the reconstructed cubemap), for an approximation that keeps `kept` of `exact`.
export function relativeError(exact: Float32Array, kept: ArrayLike<number>): number {
  const residual = Float32Array.from(exact);
  for (let k = 0; k < kept.length; k++) {
    const i = kept[k]!;
    residual[3 * i] = 0;
    residual[3 * i + 1] = 0;
    residual[3 * i + 2] = 0;
  }
  const sq = (v: Float32Array) => {
    let s = 0;
    for (let i = 0; i < v.length; i++) {
      s += v[i]! * v[i]!;
    }
    return s;
  };
  const denominator = sq(exact);
  return denominator === 0 ? 0 : Math.sqrt(sq(residual) / denominator);
}
