// Material overrides as the material panel builds them: a family member (its parameter on the
// family's grid) and, where the family's material has one, its colour. Materials are the scene
// format's (scenes/src/brdf/mod.rs); colours are linear RGB in [0, 1].

import { FAMILY_MATERIAL, type MaterialFamilyInfo } from "../protocol";

/// A material panel row's choice, as a shared URL keeps it: the family, its parameter's index on
/// the family's grid, and the swatch (`#rrggbb`).
export interface MaterialChoice {
  family: string;
  index: number;
  colour: string;
}

/// Linear RGB of an `<input type="color">` value (`#rrggbb`, sRGB-encoded), each channel rounded
/// to 4 decimals so that the same swatch always makes the same material (the server caches
/// projected materials by their JSON).
export function linearFromHex(hex: string): [number, number, number] {
  const m = /^#([0-9a-f]{2})([0-9a-f]{2})([0-9a-f]{2})$/i.exec(hex);
  if (!m) {
    throw new Error(`not a #rrggbb colour: ${hex}`);
  }
  const decode = (h: string) => {
    const c = parseInt(h, 16) / 255;
    const linear = c <= 0.04045 ? c / 12.92 : Math.pow((c + 0.055) / 1.055, 2.4);
    return Math.round(linear * 1e4) / 1e4;
  };
  return [decode(m[1]!), decode(m[2]!), decode(m[3]!)];
}

/// What the colour means for a family's material, or null when its material has no colour (rough
/// plastic's diffuse base is grey).
export function colourRole(kind: string): string | null {
  switch (kind) {
    case "ggx":
      return "specular colour (Fresnel factor)";
    case "phong":
      return "diffuse colour (k_d, beside a grey k_s of 0.5)";
    default:
      return null;
  }
}

/// Phong's specular reflectance beside the picked diffuse colour: `k_d + k_s ≤ 1` holds for any
/// colour when `k_d` is at most `1 − k_s`.
const PHONG_SPECULAR = 0.5;

/// The override of family `kind` at its parameter `value`, coloured by `rgb` (linear) where the
/// family's material has a colour.
export function familyMaterial(kind: string, info: MaterialFamilyInfo, value: number, rgb: [number, number, number]): Record<string, unknown> {
  const material: Record<string, unknown> = { type: FAMILY_MATERIAL[kind] ?? kind, [info.parameter]: value };
  switch (kind) {
    case "ggx":
      material.specular_reflectance = rgb;
      break;
    case "phong":
      material.specular_reflectance = [PHONG_SPECULAR, PHONG_SPECULAR, PHONG_SPECULAR];
      material.diffuse_reflectance = rgb.map((c) => Math.round(c * (1 - PHONG_SPECULAR) * 1e4) / 1e4);
      break;
  }
  return material;
}
