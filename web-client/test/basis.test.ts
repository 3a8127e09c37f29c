// The TypeScript basis against vectors the Rust protocol crate writes
// (protocol/tests/web_vectors.rs keeps vectors.json current). Pure f32 arithmetic ported operation
// by operation must agree bit for bit; values that pass through transcendental functions (atan2,
// acos, sin, cos, pow), whose last bit may differ between Rust's libm and the JavaScript engine,
// agree within a stated tolerance.
import { readFileSync } from "node:fs";
import { describe, expect, test } from "vitest";
import {
  basisFunction,
  basisIndex,
  CubemapLayout,
  directionToUv,
  faceCoordsOfDirection,
  forwardCubemap,
  inverseCubemap,
  relativeError,
  sampleUv,
  supportFractions,
  toCubemap,
  uvToDirection,
  approximateIndices,
  CubemapSh,
  gaussLegendre,
  shBand,
  shCosineLobe,
  shEvaluate,
  shIndex,
  ShRotation,
  shTerms,
  shToOrder,
  SH_MAX_ORDER,
  type Vec3,
  type Weighting,
} from "../src/basis";

interface Vectors {
  resolution: number;
  texels: { direction: number[]; solid_angle: number }[];
  directions: { direction: Vec3; face: number; a: number; b: number; texel: number }[];
  basis: [number, string, number, number, number][];
  support_fractions: number[];
  image: { width: number; height: number; texels: number[] };
  lookups: { u: number; v: number; rgb: number[] }[];
  mappings: { direction: Vec3; rotation_deg: number; u: number; v: number; back: number[] }[];
  projections: { rotation_deg: number; exposure_ev: number; texels: number[] }[];
  haar: { texels: number[]; coefficients: number[]; random_coefficients: number[]; random_inverse: number[] };
  transport_weights: number[];
  approximations: { weighting: Weighting; terms: number; indices: number[]; relative_error: number }[];
  spherical_harmonics: {
    evaluations: { direction: number[]; order: number; values: number[] }[];
    cosine_lobe: number[];
    gauss_legendre: { count: number; rule: [number, number][] }[];
    order: number;
    texel_means: number[];
    projection: number[];
    rotations: { degrees: number; bands: number[][]; rotated: number[] }[];
  };
}

const vectors: Vectors = JSON.parse(readFileSync(new URL("./vectors.json", import.meta.url), "utf8"));
const layout = new CubemapLayout(vectors.resolution);
const f32 = (v: number[]) => Float32Array.from(v);

/// Largest |a − b| / max(|b|, floor).
function maxRelative(a: ArrayLike<number>, b: ArrayLike<number>, floor: number): number {
  expect(a.length).toBe(b.length);
  let worst = 0;
  for (let i = 0; i < a.length; i++) {
    worst = Math.max(worst, Math.abs(a[i]! - b[i]!) / Math.max(Math.abs(b[i]!), floor));
  }
  return worst;
}

describe("cubemap", () => {
  test("rejects resolutions the protocol does not support", () => {
    for (const n of [0, 4, 12, 256, 8.5]) {
      expect(() => new CubemapLayout(n)).toThrow(/power of two/);
    }
  });

  test("texel directions are the Rust ones, bit for bit", () => {
    expect(layout.texelCount).toBe(vectors.texels.length);
    vectors.texels.forEach((t, i) => expect(layout.texelDirection(i)).toEqual(t.direction));
  });

  test("solid angles agree within 1e-14 relative and sum to 4π", () => {
    const ours = vectors.texels.map((_, i) => layout.texelSolidAngle(i));
    expect(maxRelative(ours, vectors.texels.map((t) => t.solid_angle), 0)).toBeLessThan(1e-14);
    expect(Math.abs(ours.reduce((s, x) => s + x, 0) - 4 * Math.PI)).toBeLessThan(1e-12);
  });

  test("directions map to the same face, face coordinates and texel", () => {
    for (const d of vectors.directions) {
      expect(faceCoordsOfDirection(d.direction)).toEqual([d.face, d.a, d.b]);
      expect(layout.texelOfDirection(d.direction)).toBe(d.texel);
    }
  });
});

describe("haar", () => {
  test("every coefficient index decodes as in Rust and encodes back", () => {
    vectors.basis.forEach(([face, kind, level, x, y], i) => {
      const f = basisFunction(layout, i);
      expect(f).toEqual({ face, kind, level, x, y });
      expect(basisIndex(layout, f)).toBe(i);
    });
    expect(() => basisFunction(layout, layout.texelCount)).toThrow(RangeError);
    expect(Array.from(supportFractions(layout))).toEqual(vectors.support_fractions);
  });

  test("the forward transform equals Rust's bit for bit", () => {
    const coeffs = forwardCubemap(layout, f32(vectors.haar.texels));
    expect(Array.from(coeffs)).toEqual(vectors.haar.coefficients);
  });

  test("the inverse transform equals Rust's bit for bit and undoes the forward one", () => {
    expect(Array.from(inverseCubemap(layout, f32(vectors.haar.random_coefficients)))).toEqual(vectors.haar.random_inverse);
    const texels = f32(vectors.haar.texels);
    const back = inverseCubemap(layout, forwardCubemap(layout, texels));
    expect(maxRelative(back, texels, 1e-3)).toBeLessThan(1e-5);
  });

  test("a wrong length is refused", () => {
    expect(() => forwardCubemap(layout, new Float32Array(10))).toThrow(/RGB cubemap/);
  });
});

describe("environment", () => {
  const image = { width: vectors.image.width, height: vectors.image.height, texels: f32(vectors.image.texels) };

  test("bilinear lookups equal Rust's bit for bit", () => {
    for (const l of vectors.lookups) {
      expect(sampleUv(image, l.u, l.v)).toEqual(l.rgb);
    }
  });

  test("direction ↔ (u, v) agree within 1e-15 and 1 f32 ulp", () => {
    for (const m of vectors.mappings) {
      const [u, v] = directionToUv(m.direction, m.rotation_deg);
      expect(Math.abs(u - m.u)).toBeLessThan(1e-15);
      expect(Math.abs(v - m.v)).toBeLessThan(1e-15);
      const back = uvToDirection(m.u, m.v, m.rotation_deg);
      expect(maxRelative(back, m.back, 1e-6)).toBeLessThan(1.2e-7);
    }
  });

  test("the area-correct projection agrees within 1e-6 relative under rotation and exposure", () => {
    for (const p of vectors.projections) {
      const ours = toCubemap(image, layout, { rotationDeg: p.rotation_deg, exposureEv: p.exposure_ev });
      expect(maxRelative(ours, p.texels, 1e-3)).toBeLessThan(1e-6);
    }
  });
});

describe("approximation", () => {
  const coeffs = f32(vectors.haar.coefficients);
  const transport = f32(vectors.transport_weights);

  test("each weighting keeps the same indices as Rust, with the same error", () => {
    for (const a of vectors.approximations) {
      const kept = approximateIndices(layout, coeffs, a.terms, a.weighting, transport);
      expect(Array.from(kept), `${a.weighting} ${a.terms}`).toEqual(a.indices);
      expect(relativeError(coeffs, kept)).toBe(a.relative_error);
    }
  });

  test("transport weighting without weights is refused", () => {
    expect(() => approximateIndices(layout, coeffs, 10, "transport")).toThrow(/transport weights/);
  });
});

describe("frame header", async () => {
  const { decodeFrame, PROTOCOL_VERSION } = await import("../src/protocol");
  const h = (vectors as unknown as { frame_header: Record<string, number | string | number[]> }).frame_header;

  test("decodes the bytes the Rust encoder writes, with the image after them", () => {
    const bytes = Uint8Array.from([...(h.bytes as number[]), 9, 8, 7]);
    const { header, image } = decodeFrame(bytes.buffer);
    expect(header).toEqual({
      frame: h.frame,
      controlSeq: h.control_seq,
      width: h.width,
      height: h.height,
      format: h.format,
      evaluateUs: h.evaluate_us,
      rasterizeUs: h.rasterize_us,
      encodeUs: h.encode_us,
      lightingUs: h.lighting_us,
    });
    expect(Array.from(image)).toEqual([9, 8, 7]);
  });

  test("refuses what is not a frame, each with its reason", () => {
    const good = Uint8Array.from(h.bytes as number[]);
    expect(() => decodeFrame(good.slice(0, 20).buffer)).toThrow(/shorter/);
    const magic = good.slice();
    magic[0] = 0;
    expect(() => decodeFrame(magic.buffer)).toThrow(/magic/);
    const version = good.slice();
    version[4] = 9;
    expect(() => decodeFrame(version.buffer)).toThrow(/version 9/);
    const format = good.slice();
    format[24] = 5;
    expect(() => decodeFrame(format.buffer)).toThrow(/format code 5/);
  });

  test("speaks the protocol version the server does", () => {
    expect(PROTOCOL_VERSION).toBe((vectors as unknown as { protocol_version: number }).protocol_version);
  });
});

describe("lighting on the wire", async () => {
  const { f32Json, encodeControl } = await import("../src/protocol");

  test("every f32 is written in at most 9 significant digits and reads back exactly", () => {
    const values = [...vectors.haar.coefficients, ...vectors.haar.random_coefficients, 1e-30, -3.4e38, 0.1, 1 / 3];
    for (const v of values) {
      const x = Math.fround(v);
      const s = f32Json(x);
      expect(Math.fround(Number(s)), s).toBe(x);
      expect(s.replace(/^-/, "").replace(/e.*$/, "").replace(".", "").replace(/^0+/, "").length).toBeLessThanOrEqual(9);
    }
    expect(f32Json(0)).toBe("0");
    expect(() => f32Json(NaN)).toThrow(RangeError);
  });

  test("update_lighting encodes as the JSON the server parses, shorter than JSON.stringify", () => {
    const changes = [0, 5, 17].map((i) => ({ index: i, rgb: [vectors.haar.coefficients[3 * i]!, vectors.haar.coefficients[3 * i + 1]!, 0] as [number, number, number] }));
    const message = { type: "update_lighting" as const, seq: 4, resolution: 8, changes };
    const text = encodeControl(message);
    const parsed = JSON.parse(text);
    expect(parsed.type).toBe("update_lighting");
    expect(parsed.changes.map((c: { index: number; rgb: number[] }) => [c.index, c.rgb.map(Math.fround)])).toEqual(changes.map((c) => [c.index, c.rgb]));
    expect(text.length).toBeLessThan(JSON.stringify(message).length);
    expect("backdrop" in parsed).toBe(false);
    const backdrop = { name: "sunset", rotation_deg: -12.5, exposure_ev: 1 };
    expect(JSON.parse(encodeControl({ ...message, backdrop })).backdrop).toEqual(backdrop);
  });

  test("SH set_lighting encodes every coefficient's f32 and the backdrop, as the protocol's ShLighting", () => {
    const c = vectors.spherical_harmonics.projection.map(Math.fround);
    const coefficients = Array.from({ length: c.length / 3 }, (_, i) => [c[3 * i]!, c[3 * i + 1]!, c[3 * i + 2]!] as [number, number, number]);
    const backdrop = { name: "sunset", rotation_deg: 30, exposure_ev: -1 };
    const message = { type: "set_lighting" as const, seq: 9, lighting: { kind: "sh" as const, lighting: { order: 4, coefficients }, backdrop } };
    const parsed = JSON.parse(encodeControl(message));
    expect(parsed).toEqual({ ...message, lighting: { ...message.lighting, lighting: { order: 4, coefficients: parsed.lighting.lighting.coefficients } } });
    expect(parsed.lighting.lighting.coefficients.map((v: number[]) => v.map(Math.fround))).toEqual(coefficients);
    const bare = JSON.parse(encodeControl({ ...message, lighting: { kind: "sh", lighting: { order: 4, coefficients } } }));
    expect("backdrop" in bare.lighting).toBe(false);
  });
});

describe("spherical harmonics", () => {
  const sh = vectors.spherical_harmonics;

  test("indices and bands follow l² + l + m", () => {
    expect(shTerms(2)).toBe(9);
    expect(shTerms(SH_MAX_ORDER)).toBe(961);
    for (let l = 0; l <= SH_MAX_ORDER; l++) {
      for (let m = -l; m <= l; m++) {
        expect(shBand(shIndex(l, m))).toBe(l);
      }
    }
  });

  test("the functions equal Rust's bit for bit, to order 30 and at the poles", () => {
    // Square roots, products and sums only: correctly rounded in both, so the same bits.
    expect(sh.evaluations.some((e) => e.order === SH_MAX_ORDER)).toBe(true);
    for (const e of sh.evaluations) {
      const out = new Float64Array(shTerms(e.order));
      shEvaluate(e.order, e.direction, out);
      expect(Array.from(out)).toEqual(e.values);
    }
  });

  test("an order above 30 is refused", () => {
    expect(() => shEvaluate(31, [0, 0, 1], new Float64Array(shTerms(31)))).toThrow(/above 30/);
  });

  test("the clamped-cosine lobe equals Rust's bit for bit", () => {
    expect(sh.cosine_lobe.map((_, l) => shCosineLobe(l))).toEqual(sh.cosine_lobe);
  });

  test("Gauss–Legendre rules agree within 1e-15 (the first guess passes through cos)", () => {
    for (const { count, rule } of sh.gauss_legendre) {
      expect(maxRelative(gaussLegendre(count).flat(), rule.flat(), 1e-3)).toBeLessThan(1e-15);
    }
  });

  test("texel means agree within 1e-12 of 1e-3 (pow's last bit moves only means near zero), the projection within 1e-6 relative", () => {
    const projection = new CubemapSh(layout, sh.order);
    expect(maxRelative(projection.means, sh.texel_means, 1e-3)).toBeLessThan(1e-12);
    const projected = projection.project(f32(vectors.haar.texels));
    expect(projected.order).toBe(sh.order);
    expect(maxRelative(projected.coefficients, sh.projection, 1e-3)).toBeLessThan(1e-6);
  });

  test("rotations about +Y agree within 1e-14 per band matrix and 1e-6 on coefficients", () => {
    const projected = { order: sh.order, coefficients: f32(sh.projection) };
    for (const r of sh.rotations) {
      const ours = ShRotation.aboutY(sh.order, r.degrees);
      r.bands.forEach((band, l) => {
        expect(ours.bands[l]!.length).toBe(band.length);
        expect(maxRelative(ours.bands[l]!, band, 1)).toBeLessThan(1e-14);
      });
      expect(maxRelative(ours.apply(projected).coefficients, r.rotated, 1e-3)).toBeLessThan(1e-6);
    }
  });

  test("a turn and its inverse give the coefficients back; a lower order is the first terms", () => {
    const projected = { order: sh.order, coefficients: f32(sh.projection) };
    const back = ShRotation.aboutY(sh.order, -53).apply(ShRotation.aboutY(sh.order, 53).apply(projected));
    expect(maxRelative(back.coefficients, projected.coefficients, 1e-2)).toBeLessThan(1e-5);
    const low = shToOrder(projected, 2);
    expect(Array.from(low.coefficients)).toEqual(Array.from(projected.coefficients.subarray(0, 27)));
    expect(shToOrder(low, 3).coefficients.subarray(27)).toEqual(new Float32Array(21));
  });
});
