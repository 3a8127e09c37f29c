// The SH mode's lighting in the browser (src/app/lighting.ts, LightingEngine.evaluateSh): the
// environment and the painted lights projected unturned and turned by the SH rotation, against the
// projection of the turned cubemap; the reported error against a brute-force integral.
import { describe, expect, test } from "vitest";
import { LightingEngine, type LightingSetup } from "../src/app/lighting";
import { CubemapSh, faceDirection, gaussLegendre, shEvaluate, shTerms, CubemapLayout } from "../src/basis";

const ORDER = 6;

/// A 64×32 lat-long map: a sky brightening towards the zenith and a warm patch near the horizon.
function image() {
  const width = 64;
  const height = 32;
  const texels = new Float32Array(3 * width * height);
  for (let j = 0; j < height; j++) {
    for (let i = 0; i < width; i++) {
      const sky = 0.3 + 0.7 * Math.cos((Math.PI * (j + 0.5)) / height) ** 2;
      const patch = Math.exp(-(((i - 20) / 6) ** 2) - (((j - 13) / 4) ** 2)) * 3;
      texels.set([sky + patch, sky + 0.5 * patch, 1.2 * sky], 3 * (j * width + i));
    }
  }
  return { width, height, texels };
}

const setup = (rotationDeg: number, exposureEv: number, shOrder = ORDER): LightingSetup => ({
  environment: "test",
  rotationDeg,
  exposureEv,
  terms: 200,
  weighting: "area",
  lights: [{ u: 0.7, v: 0.3, radiusDeg: 20, color: [1, 0.8, 0.6], intensity: 4 }],
  shOrder,
});

function relativeL2(a: ArrayLike<number>, b: ArrayLike<number>): number {
  let num = 0;
  let den = 0;
  for (let i = 0; i < b.length; i++) {
    num += (a[i]! - b[i]!) ** 2;
    den += b[i]! ** 2;
  }
  return Math.sqrt(num / den);
}

describe("SH lighting", () => {
  const engine = new LightingEngine(16);
  engine.setImage(image());
  const projection = new CubemapSh(engine.layout, ORDER);

  test("unturned, it is the projection of the set-up's cubemap, to f32 rounding", () => {
    const ours = engine.evaluateSh(setup(0, 1.5), ORDER);
    const direct = projection.project(engine.texels(setup(0, 1.5)));
    expect(ours.lighting.order).toBe(ORDER);
    expect(relativeL2(ours.lighting.coefficients, direct.coefficients)).toBeLessThan(1e-6);
  });

  test("turned by the SH rotation, it is the projection of the turned cubemap: exact for a quarter turn, within the resampling's 0.5% otherwise", () => {
    for (const degrees of [37.5, -120, 90]) {
      const ours = engine.evaluateSh(setup(degrees, 0), ORDER).lighting.coefficients;
      const direct = projection.project(engine.texels(setup(degrees, 0))).coefficients;
      const unturned = projection.project(engine.texels(setup(0, 0))).coefficients;
      const d = relativeL2(ours, direct);
      // A quarter turn about +Y takes texels onto texels; other angles resample the map.
      expect(d, `${degrees}°`).toBeLessThan(degrees === 90 ? 1e-6 : 0.005);
      // And a turn is not nothing: the unturned coefficients are far off.
      expect(relativeL2(unturned, direct), `${degrees}°`).toBeGreaterThan(20 * d);
    }
  });

  test("a lower order is the first terms; the order is clamped to the scene's", () => {
    const full = engine.evaluateSh(setup(30, 0), ORDER).lighting.coefficients;
    const nine = engine.evaluateSh(setup(30, 0, 2), ORDER).lighting;
    expect(nine.order).toBe(2);
    expect(relativeL2(nine.coefficients, full.subarray(0, 27))).toBeLessThan(1e-6);
    expect(engine.evaluateSh(setup(0, 0, 40), ORDER).lighting.order).toBe(ORDER);
  });

  test("the reported error is the brute-force relative L2 against the cubemap's radiance, and falls with the order", () => {
    // ∫ (L − Σ cᵢ Yᵢ)² dω over every texel by a 6×6 Gauss–Legendre rule in face coordinates.
    const layout: CubemapLayout = engine.layout;
    const rule = gaussLegendre(6).map(([x, w]) => [0.5 * (x + 1), 0.5 * w] as const);
    const bruteForce = (order: number) => {
      const s = setup(25, -0.5, order);
      const texels = engine.texels(s);
      const c = engine.evaluateSh(s, ORDER).lighting.coefficients;
      const y = new Float64Array(shTerms(order));
      let num = 0;
      let den = 0;
      for (let t = 0; t < layout.texelCount; t++) {
        const [face, si, ti] = layout.texelCoords(t);
        for (const [v, wv] of rule) {
          for (const [u, wu] of rule) {
            const [a, b] = layout.faceCoords(si, ti, u, v);
            const w = ((wu * wv * 4) / (layout.resolution * layout.resolution)) * CubemapLayout.solidAngleDensity(a, b);
            shEvaluate(order, faceDirection(face, a, b), y);
            for (let k = 0; k < 3; k++) {
              let r = 0;
              for (let i = 0; i < y.length; i++) {
                r += c[3 * i + k]! * y[i]!;
              }
              num += w * (texels[3 * t + k]! - r) ** 2;
              den += w * texels[3 * t + k]! ** 2;
            }
          }
        }
      }
      return [engine.evaluateSh(s, ORDER).error, Math.sqrt(num / den)] as const;
    };
    let previous = Infinity;
    for (const order of [0, 2, 4, 6]) {
      const [reported, brute] = bruteForce(order);
      expect(Math.abs(reported - brute) / brute, `order ${order}: ${reported} against ${brute}`).toBeLessThan(0.01);
      expect(reported).toBeLessThan(previous);
      previous = reported;
    }
  });

  test("the reconstruction's texel means rebuild a band-limited cubemap", () => {
    const s = setup(0, 0, ORDER);
    const lighting = engine.evaluateSh(s, ORDER).lighting;
    const rebuilt = engine.shTexels(lighting);
    const again = projection.project(rebuilt).coefficients;
    // Projecting the texel means of an order-6 function gives it back within the texel means' blur.
    expect(relativeL2(again, lighting.coefficients)).toBeLessThan(0.02);
  });
});
