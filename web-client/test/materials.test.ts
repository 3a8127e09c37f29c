// The material panel's overrides: sRGB swatches to linear colours, and each family's fields.

import { describe, expect, it } from "vitest";

import { familyMaterial, linearFromHex } from "../src/app/materials";

describe("material colours", () => {
  it("decodes sRGB swatches to linear RGB", () => {
    expect(linearFromHex("#000000")).toEqual([0, 0, 0]);
    expect(linearFromHex("#ffffff")).toEqual([1, 1, 1]);
    // 0x80 = 128/255: ((0.50196 + 0.055) / 1.055)^2.4 = 0.21586; 0x0a is on the linear segment.
    expect(linearFromHex("#80FF0a")).toEqual([0.2159, 1, 0.003]);
    expect(() => linearFromHex("#fff")).toThrow(/#rrggbb/);
  });

  it("colours the field each family's material has", () => {
    const grid = { parameter: "alpha", grid: [0.05, 0.1] };
    expect(familyMaterial("ggx", grid, 0.1, [0.9, 0.5, 0.1])).toEqual({ type: "rough_conductor", alpha: 0.1, specular_reflectance: [0.9, 0.5, 0.1] });
    const phong = familyMaterial("phong", { parameter: "exponent", grid: [10] }, 10, [1, 0.2, 0]);
    expect(phong).toEqual({ type: "phong", exponent: 10, specular_reflectance: [0.5, 0.5, 0.5], diffuse_reflectance: [0.5, 0.1, 0] });
    // k_d + k_s ≤ 1 (scenes/src/brdf/mod.rs validates it) for the brightest swatch.
    const kd = phong.diffuse_reflectance as number[];
    const ks = phong.specular_reflectance as number[];
    expect(kd.every((d, c) => d + ks[c]! <= 1)).toBe(true);
    expect(familyMaterial("rough_plastic", grid, 0.05, [1, 0, 0])).toEqual({ type: "rough_plastic", alpha: 0.05 });
  });
});
