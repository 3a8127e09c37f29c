//! A lobe tabulated in the global frame: for each reflection direction of a grid, the lobe over the
//! lighting cubemap, Haar-transformed and sparse. What the triple-product mode multiplies with
//! lighting and visibility.
//!
//! Row `e` is the lobe around `r_e`, the centre of texel `e` of the reflection grid (a cubemap
//! layout of its own, usually coarser than the lighting's): texel `t` of the lighting cubemap holds
//! the lobe's mean over the texel, `(1/Ω_t) ∫_t lobe(ω · r_e) dω` (4×4 samples weighted by solid
//! angle, so lobes narrower than a texel are not aliased). A vertex whose reflection direction
//! falls between grid centres blends the four rows around it bilinearly
//! ([`protocol::CubemapLayout::bilinear_texels`]).
//!
//! Rows keep their largest Haar coefficients until what is dropped has at most `tolerance²` of the
//! row's energy (relative L2 error at most `tolerance` per row).

use protocol::haar::forward_cubemap;
use protocol::CubemapLayout;
use rayon::prelude::*;

use super::lobe::LobeShape;

/// Sub-samples per texel side when a row is tabulated.
const SUBSAMPLES: u32 = 4;

/// One lobe on a grid of reflection directions, Haar rows over the lighting cubemap.
#[derive(Clone, Debug, PartialEq)]
pub struct LobeTable {
    /// The lighting basis the rows are in.
    pub layout: CubemapLayout,
    /// The grid of reflection directions (texel centres of this layout).
    pub reflections: CubemapLayout,
    /// `offsets[e] .. offsets[e + 1]` are row `e`'s entries (`6R² + 1` offsets).
    pub offsets: Vec<u32>,
    /// Per entry: the Haar coefficient index, ascending within a row.
    pub indices: Vec<u32>,
    /// Per entry: the coefficient (sr⁻¹).
    pub values: Vec<f32>,
}

impl LobeTable {
    /// Tabulates `shape` at every reflection direction of `reflections` over `layout`.
    pub fn build(
        shape: LobeShape,
        layout: CubemapLayout,
        reflections: CubemapLayout,
        tolerance: f32,
    ) -> Self {
        let texel_dirs: Vec<Vec<(glam::Vec3, f32)>> = (0..layout.texel_count())
            .map(|t| texel_samples(layout, t))
            .collect();
        // Texels wholly beyond the lobe's reach (every sample past the angle where the lobe is
        // below 1e-7 of its peak) hold zero without evaluating it: a narrow lobe's row then costs
        // the texels around its axis, not the whole sphere.
        let reach = shape.reach(1e-7);
        let bounds: Vec<(glam::Vec3, f32)> = (0..layout.texel_count())
            .map(|t| {
                let centre = layout.texel_direction(t);
                let radius = [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)]
                    .iter()
                    .map(|&(u, v)| {
                        centre
                            .dot(layout.texel_direction_at(t, u, v))
                            .clamp(-1.0, 1.0)
                            .acos()
                    })
                    .fold(0.0f32, f32::max);
                (centre, (reach + radius).min(std::f32::consts::PI).cos())
            })
            .collect();
        let rows: Vec<Vec<(u32, f32)>> = (0..reflections.texel_count())
            .into_par_iter()
            .map(|e| {
                let r = reflections.texel_direction(e);
                let texels: Vec<f64> = texel_dirs
                    .iter()
                    .zip(&bounds)
                    .map(|(samples, &(centre, min_cos))| {
                        if centre.dot(r) < min_cos {
                            return 0.0;
                        }
                        samples
                            .iter()
                            .map(|&(w, weight)| shape.value(w.dot(r)) as f64 * weight as f64)
                            .sum()
                    })
                    .collect();
                keep_energy(&forward_cubemap(layout, &texels), tolerance)
            })
            .collect();
        let mut offsets = Vec::with_capacity(rows.len() + 1);
        let mut indices = Vec::new();
        let mut values = Vec::new();
        offsets.push(0);
        for row in &rows {
            for &(i, v) in row {
                indices.push(i);
                values.push(v);
            }
            offsets.push(indices.len() as u32);
        }
        Self {
            layout,
            reflections,
            offsets,
            indices,
            values,
        }
    }

    /// A table of empty rows (a material with no lobe).
    pub fn empty(layout: CubemapLayout, reflections: CubemapLayout) -> Self {
        Self {
            layout,
            reflections,
            offsets: vec![0; reflections.texel_count() + 1],
            indices: Vec::new(),
            values: Vec::new(),
        }
    }

    /// Row `e`: its coefficient indices and values.
    pub fn row(&self, e: usize) -> (&[u32], &[f32]) {
        let range = self.offsets[e] as usize..self.offsets[e + 1] as usize;
        (&self.indices[range.clone()], &self.values[range])
    }

    /// Bytes of the rows (indices and values).
    pub fn bytes(&self) -> usize {
        4 * (self.offsets.len() + self.indices.len() + self.values.len())
    }

    /// Bytes the rows would take dense (one f32 per coefficient).
    pub fn dense_bytes(&self) -> usize {
        4 * self.reflections.texel_count() * self.layout.texel_count()
    }
}

/// Sample directions of a texel and their weights (solid angle fractions, summing to 1).
fn texel_samples(layout: CubemapLayout, t: usize) -> Vec<(glam::Vec3, f32)> {
    let (_, s, tt) = layout.texel_coords(t);
    let mut out = Vec::with_capacity((SUBSAMPLES * SUBSAMPLES) as usize);
    let mut total = 0.0f64;
    for j in 0..SUBSAMPLES {
        for i in 0..SUBSAMPLES {
            let (u, v) = (
                (i as f64 + 0.5) / SUBSAMPLES as f64,
                (j as f64 + 0.5) / SUBSAMPLES as f64,
            );
            let (a, b) = layout.face_coords(s, tt, u, v);
            let w = CubemapLayout::solid_angle_density(a, b);
            total += w;
            out.push((layout.texel_direction_at(t, u, v), w as f32));
        }
    }
    for e in &mut out {
        e.1 = (e.1 as f64 / total) as f32;
    }
    out
}

/// The largest coefficients of `coeffs` whose sum of squares is at least `1 − tolerance²` of the
/// whole, in ascending index order.
fn keep_energy(coeffs: &[f64], tolerance: f32) -> Vec<(u32, f32)> {
    let total: f64 = coeffs.iter().map(|c| c * c).sum();
    let mut order: Vec<u32> = (0..coeffs.len() as u32)
        .filter(|&i| coeffs[i as usize] != 0.0)
        .collect();
    order.sort_unstable_by(|&a, &b| {
        coeffs[b as usize]
            .abs()
            .total_cmp(&coeffs[a as usize].abs())
    });
    let allowed = total * (tolerance as f64).powi(2);
    let mut dropped = 0.0;
    let mut keep = order.len();
    while keep > 0 {
        let c = coeffs[order[keep - 1] as usize];
        if dropped + c * c > allowed {
            break;
        }
        dropped += c * c;
        keep -= 1;
    }
    let mut kept: Vec<(u32, f32)> = order[..keep]
        .iter()
        .map(|&i| (i, coeffs[i as usize] as f32))
        .collect();
    kept.sort_unstable_by_key(|e| e.0);
    kept
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::haar::inverse_cubemap;

    #[test]
    fn rows_are_the_lobe_within_their_tolerance() {
        let layout = CubemapLayout::new(16).unwrap();
        let reflections = CubemapLayout::new(8).unwrap();
        let shape = LobeShape::Phong { exponent: 60.0 };
        let table = LobeTable::build(shape, layout, reflections, 1e-2);
        let full = LobeTable::build(shape, layout, reflections, 0.0);
        for e in [0usize, 100, 383] {
            let r = reflections.texel_direction(e);
            let dense = |t: &LobeTable| {
                let mut c = vec![0.0f64; layout.texel_count()];
                let (i, v) = t.row(e);
                for (&i, &v) in i.iter().zip(v) {
                    c[i as usize] = v as f64;
                }
                inverse_cubemap(layout, &c)
            };
            let (kept, whole) = (dense(&table), dense(&full));
            // Untruncated: the texel means themselves (the centre sample is close for this lobe).
            let peak = layout.texel_of_direction(r);
            assert!(whole[peak] > 0.5 * shape.value(1.0) as f64, "row {e}");
            let err: f64 = kept.iter().zip(&whole).map(|(a, b)| (a - b).powi(2)).sum();
            let norm: f64 = whole.iter().map(|b| b * b).sum();
            assert!(
                (err / norm).sqrt() <= 1e-2 + 1e-6,
                "row {e}: {}",
                (err / norm).sqrt()
            );
            assert!(table.row(e).0.windows(2).all(|w| w[0] < w[1]));
        }
        assert!(table.bytes() < full.bytes());
    }
}
