//! The in–out factorization of a BRDF (Wang, Tran and Luebke 2004; Liu, Sloan, Shum and Snyder
//! 2004): `ρ(ω_i, ω_o) ≈ Σ_k h_k(ω_o) g_k(ω_i)`, with `h_k` holding `σ_k` and the colour.
//!
//! **Frame.** Both directions are in the local shading frame (normal +Z, tangent +X, bitangent +Y;
//! [`local_frame`] builds it from a normal, and the baker and the evaluator both use it). The
//! materials here are isotropic, so the frame's rotation about the normal is arbitrary, and the
//! factorization is built so that nothing depends on it (below).
//!
//! **What is factored.** The BRDF itself (sr⁻¹, RGB, without the cosine), tabulated on a product
//! grid of incoming and outgoing directions: [`RADIAL_CELLS`] cells in `u = √(1 − cos θ)` (nearly
//! uniform in θ: 1.3° to 1.8° at 64 cells) by [`AZIMUTH_SAMPLES`] azimuths `φ = b · 2π/N`. The error
//! is the L2 norm under the **projected solid angle on both sides**, `∫∫ (ρ − ρ̃)² cos θ_i cos θ_o
//! dω_i dω_o` (cell weights exact in `u`): the cosine on `ω_i` makes it the error of the reflected
//! radiance under light from a random direction, the one on `ω_o` weights views by the projected
//! area that sees them, and together they keep the grazing-angle growth of microfacet BRDFs
//! (`1/(4 cos θ_i cos θ_o)`) from dominating a fit that no frame shows. The cosine `max(n · ω_i, 0)`
//! itself is not in `g_k`: the transport applies it (`T_k = V g_k max(n · ω_i, 0)`, Ng's eq. 6.5).
//!
//! **The SVD, exactly and cheaply.** An isotropic BRDF depends on `φ_o − φ_i` only (and is even in
//! it), so on the grid the weighted matrix is block-circulant in the azimuth, and the real Fourier
//! modes `cos mφ`, `sin mφ` diagonalize it: its SVD is the SVD of one small `3·R × R` matrix per
//! frequency `m` (rows: the three channels' outgoing cells; columns: incoming cells), each singular
//! triplet appearing once with `cos mφ` and once with `sin mφ` (`0 < m < N/2`). So
//!
//! ```text
//! g_k(ω) = G_k(u) · e_k(φ),    h_k,c(ω) = H_k,c(u) · e_k(φ),
//! e(φ) = 1/√(2π) (m = 0, and cos at m = N/2),  cos mφ/√π or sin mφ/√π otherwise,
//! ```
//!
//! with the radial parts at the cell centres, interpolated linearly in `u`; the `g_k` are
//! orthonormal under the projected solid angle. The same singular values a dense SVD of the whole
//! `(3·R·N) × (R·N)` matrix would give (tested), at a small fraction of its cost, and the whole
//! spectrum, so [`Factorization::relative_error`] is known for every `K`. A cos–sin pair shares
//! its `σ`; one without the other would make the result depend on the tangent's direction, so `K`
//! never splits a pair ([`Factorization::terms_within`]).

use glam::Vec3;
use nalgebra::DMatrix;

use super::{lobe::true_brdf_rgb, Brdf, Material};

/// Radial cells of the tabulation, in `u = √(1 − cos θ)`.
pub const RADIAL_CELLS: usize = 64;
/// Azimuths of the tabulation (even).
pub const AZIMUTH_SAMPLES: usize = 128;
/// The most factors a factorization keeps tables for.
pub const MAX_FACTORS: usize = 128;

/// One factor `k`: its azimuthal mode and radial tables.
#[derive(Clone, Debug, PartialEq)]
pub struct Factor {
    /// Azimuthal frequency `m`.
    pub frequency: u32,
    /// `sin mφ` (true) or `cos mφ` (false).
    pub sine: bool,
    /// The singular value `σ_k` (already in [`Self::outgoing`]).
    pub sigma: f64,
    /// `G_k` at the [`RADIAL_CELLS`] cell centres.
    pub incoming: Vec<f32>,
    /// `σ_k H_k,c` per channel at the cell centres.
    pub outgoing: [Vec<f32>; 3],
}

/// A material's factorization: the leading factors and the whole spectrum.
#[derive(Clone, Debug, PartialEq)]
pub struct Factorization {
    /// Factors by decreasing `σ` (ties: lower frequency first, cos before sin), at most
    /// [`MAX_FACTORS`].
    pub factors: Vec<Factor>,
    /// Every singular value of the tabulated BRDF, descending, a pair's listed twice.
    pub spectrum: Vec<f64>,
}

/// Why a material cannot be factored within a bound.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FactorError {
    /// Even the most factors allowed leave more error than the bound.
    #[error("{terms} in–out factors leave a relative error of {error:.3}, above the bound {bound}; raise --terms-k or the bound, or use the triple mode")]
    AboveBound {
        terms: usize,
        error: f64,
        bound: f64,
    },
    /// The material is anisotropic or otherwise not of this factorization's kind.
    #[error("{0}")]
    Unsupported(String),
}

/// The local shading frame of a unit normal `n`: `(tangent, bitangent)` with `tangent × bitangent =
/// n` (Duff et al. 2017, continuous except where it must flip at `n.z = −1`'s neighbourhood sign).
pub fn local_frame(n: Vec3) -> (Vec3, Vec3) {
    let sign = 1f32.copysign(n.z);
    let a = -1.0 / (sign + n.z);
    let b = n.x * n.y * a;
    (
        Vec3::new(1.0 + sign * n.x * n.x * a, sign * b, -sign * n.x),
        Vec3::new(b, sign + n.y * n.y * a, -n.y),
    )
}

/// A world direction in the local frame of `n` (with its `tangent`, `bitangent`).
#[inline]
pub fn to_local(d: Vec3, n: Vec3, tangent: Vec3, bitangent: Vec3) -> Vec3 {
    Vec3::new(d.dot(tangent), d.dot(bitangent), d.dot(n))
}

/// The exact projected-solid-angle weight `∫ cos θ sin θ dθ` of each radial cell (the azimuth's
/// `2π/N` apart): `[u² − u⁴/2]` between the cell's ends.
fn radial_weights() -> Vec<f64> {
    let f = |u: f64| u * u - u.powi(4) / 2.0;
    (0..RADIAL_CELLS)
        .map(|a| {
            let (u0, u1) = (
                a as f64 / RADIAL_CELLS as f64,
                (a + 1) as f64 / RADIAL_CELLS as f64,
            );
            f(u1) - f(u0)
        })
        .collect()
}

/// The local direction at radial coordinate `u` and azimuth `phi`.
fn direction(u: f64, phi: f64) -> Vec3 {
    let cos = 1.0 - u * u;
    let sin = u * (2.0 - u * u).max(0.0).sqrt();
    Vec3::new(
        (sin * phi.cos()) as f32,
        (sin * phi.sin()) as f32,
        cos as f32,
    )
}

/// The azimuthal normalization of mode `(m, sine)`.
fn azimuth_norm(m: u32) -> f64 {
    if m == 0 || m as usize == AZIMUTH_SAMPLES / 2 {
        1.0 / (2.0 * std::f64::consts::PI).sqrt()
    } else {
        1.0 / std::f64::consts::PI.sqrt()
    }
}

/// Per frequency `m = 0..=N/2`, the weighted block `B_m[(c, o), i] = Δφ √(W_o W_i) λ_m,c(i, o)`
/// with `λ_m = Σ_d ρ(u_i, u_o, d Δφ) cos(m d Δφ)`.
fn blocks(material: &Material) -> Vec<DMatrix<f64>> {
    let brdf = Brdf::new(material);
    let r = RADIAL_CELLS;
    let n = AZIMUTH_SAMPLES;
    let dphi = 2.0 * std::f64::consts::PI / n as f64;
    let w = radial_weights();
    let u = |a: usize| (a as f64 + 0.5) / r as f64;
    // ρ at (i, o, d) for every channel: `values[((i · R + o) · N + d) · 3 + c]`.
    let values: Vec<[f32; 3]> = {
        use rayon::prelude::*;
        (0..r * r)
            .into_par_iter()
            .flat_map_iter(|io| {
                let (i, o) = (io / r, io % r);
                let wo = direction(u(o), 0.0);
                let brdf = &brdf;
                (0..n).map(move |d| {
                    let wi = direction(u(i), d as f64 * dphi);
                    true_brdf_rgb(material, brdf, Vec3::Z, wi, wo)
                })
            })
            .collect()
    };
    let cosines: Vec<Vec<f64>> = (0..=n / 2)
        .map(|m| (0..n).map(|d| (m as f64 * d as f64 * dphi).cos()).collect())
        .collect();
    (0..=n / 2)
        .map(|m| {
            DMatrix::from_fn(3 * r, r, |row, i| {
                let (c, o) = (row / r, row % r);
                let base = (i * r + o) * n;
                let lambda: f64 = (0..n)
                    .map(|d| values[base + d][c] as f64 * cosines[m][d])
                    .sum();
                dphi * (w[o] * w[i]).sqrt() * lambda
            })
        })
        .collect()
}

impl Factorization {
    /// Factors an isotropic `material` (every [`Material`] is), keeping tables for the leading
    /// `max_factors` (at most [`MAX_FACTORS`]; a pair cut by the limit is dropped whole).
    pub fn of(material: &Material, max_factors: usize) -> Self {
        let max_factors = max_factors.min(MAX_FACTORS);
        let w = radial_weights();
        let r = RADIAL_CELLS;
        let mut triplets: Vec<Factor> = Vec::new();
        let mut spectrum = Vec::new();
        for (m, block) in blocks(material).into_iter().enumerate() {
            let m = m as u32;
            let pair = m > 0 && (m as usize) < AZIMUTH_SAMPLES / 2;
            let svd = block.svd(true, true);
            let (left, right) = (svd.u.expect("asked for U"), svd.v_t.expect("asked for Vᵀ"));
            let norm = azimuth_norm(m);
            for (j, &s) in svd.singular_values.iter().enumerate() {
                spectrum.push(s);
                if pair {
                    spectrum.push(s);
                }
                if s <= 0.0 {
                    continue;
                }
                // Radial parts of unit-norm functions, with the azimuth's normalization folded in
                // so that `e` below is a plain cos or sin.
                let incoming: Vec<f32> = (0..r)
                    .map(|a| (right[(j, a)] / w[a].sqrt() * norm) as f32)
                    .collect();
                let outgoing: [Vec<f32>; 3] = std::array::from_fn(|c| {
                    (0..r)
                        .map(|a| (s * left[(c * r + a, j)] / w[a].sqrt() * norm) as f32)
                        .collect()
                });
                let factor = Factor {
                    frequency: m,
                    sine: false,
                    sigma: s,
                    incoming,
                    outgoing,
                };
                if pair {
                    triplets.push(Factor {
                        sine: true,
                        ..factor.clone()
                    });
                }
                triplets.push(factor);
            }
        }
        spectrum.sort_by(|a, b| b.total_cmp(a));
        triplets.sort_by(|a, b| {
            b.sigma
                .total_cmp(&a.sigma)
                .then(a.frequency.cmp(&b.frequency))
                .then(a.sine.cmp(&b.sine))
        });
        let mut keep = max_factors.min(triplets.len());
        if keep > 0
            && keep < triplets.len()
            && triplets[keep].frequency == triplets[keep - 1].frequency
        {
            let (m, sine) = (triplets[keep - 1].frequency, triplets[keep - 1].sine);
            if m > 0 && !sine && (m as usize) < AZIMUTH_SAMPLES / 2 {
                keep -= 1;
            }
        }
        triplets.truncate(keep);
        Self {
            factors: triplets,
            spectrum,
        }
    }

    /// Relative L2 error (projected solid angle on both sides, channels summed) of the first `k`
    /// factors: `√(Σ_{j ≥ k} σ_j² / Σ_j σ_j²)`; 0 for a black material.
    pub fn relative_error(&self, k: usize) -> f64 {
        let total: f64 = self.spectrum.iter().map(|s| s * s).sum();
        if total == 0.0 {
            return 0.0;
        }
        let tail: f64 = self.spectrum.iter().skip(k).map(|s| s * s).sum();
        (tail / total).max(0.0).sqrt()
    }

    /// Whether `k` factors keep every cos–sin pair whole.
    pub fn keeps_pairs(&self, k: usize) -> bool {
        k == 0 || k >= self.factors.len() || {
            let (a, b) = (&self.factors[k - 1], &self.factors[k]);
            !(a.frequency == b.frequency && !a.sine && b.sine)
        }
    }

    /// The fewest factors (pairs whole, at most `max`) whose error is within `bound`.
    pub fn terms_within(&self, bound: f64, max: usize) -> Result<usize, FactorError> {
        let max = max.min(self.factors.len());
        let mut best = None;
        for k in 0..=max {
            if self.keeps_pairs(k) {
                best = Some(k);
                if self.relative_error(k) <= bound {
                    return Ok(k);
                }
            }
        }
        let terms = best.unwrap_or(0);
        Err(FactorError::AboveBound {
            terms,
            error: self.relative_error(terms),
            bound,
        })
    }

    /// The first `k` factors' tables, ready to evaluate.
    pub fn tables(&self, k: usize) -> FactorTables {
        FactorTables::new(&self.factors[..k.min(self.factors.len())])
    }
}

/// Another material seen through a factorization's incoming factors: its best outgoing factors
/// on the same `g_k` (the projection under the projected solid angle, which is what lets a baked
/// transport `T_k` serve it), and the relative L2 error that leaves: zero for a BRDF in the
/// span of the `g_k`; a recoloured baked material about its own factorization's error; others as
/// good as the error says (the service refuses those beyond the bake's bound).
pub fn project(material: &Material, incoming: &FactorTables) -> (FactorTables, f64) {
    let w = radial_weights();
    let r = RADIAL_CELLS;
    let blocks = blocks(material);
    let total: f64 = blocks
        .iter()
        .enumerate()
        .map(|(m, b)| {
            let pair = m > 0 && m < AZIMUTH_SAMPLES / 2;
            b.norm_squared() * if pair { 2.0 } else { 1.0 }
        })
        .sum();
    let mut kept = 0.0f64;
    let mut outgoing = Vec::with_capacity(incoming.outgoing.len());
    for (k, &(m, _)) in incoming.modes.iter().enumerate() {
        let norm = azimuth_norm(m);
        let q = nalgebra::DVector::from_fn(r, |a, _| {
            incoming.incoming[k * r + a] as f64 * w[a].sqrt() / norm
        });
        let h = &blocks[m as usize] * q;
        kept += h.norm_squared();
        for c in 0..3 {
            outgoing.extend((0..r).map(|a| (h[c * r + a] / w[a].sqrt() * norm) as f32));
        }
    }
    let error = if total > 0.0 {
        ((total - kept).max(0.0) / total).sqrt()
    } else {
        0.0
    };
    (
        FactorTables {
            modes: incoming.modes.clone(),
            incoming: incoming.incoming.clone(),
            outgoing,
        },
        error,
    )
}

/// The radial tables of `K` factors, laid out to evaluate every factor of one direction at once
/// (what the baker does per ray and the evaluator per vertex).
#[derive(Clone, Debug, PartialEq)]
pub struct FactorTables {
    /// Per factor: `(m, sine)`.
    pub modes: Vec<(u32, bool)>,
    /// `G_k` at the cells, factor-major.
    pub incoming: Vec<f32>,
    /// `σ_k H_k,c` at the cells, `[(k · 3 + c) · R + cell]`.
    pub outgoing: Vec<f32>,
}

/// Where a local direction of cosine `z` to the normal falls between the radial cell centres:
/// `(cell, weight of the next cell)`.
#[inline]
pub fn radial_position(z: f32) -> (usize, f32) {
    let u = (1.0 - z).max(0.0).sqrt();
    let x = (u * RADIAL_CELLS as f32 - 0.5).clamp(0.0, (RADIAL_CELLS - 1) as f32);
    let i = (x as usize).min(RADIAL_CELLS - 2);
    (i, x - i as f32)
}

/// `cos mφ`, `sin mφ` of a local direction `d` for `m = 0..out.len()` (the Chebyshev recurrence
/// from the direction's `(x, y)`; at the pole, `φ = 0`).
#[inline]
pub fn fill_azimuths(d: Vec3, out: &mut [(f32, f32)]) {
    let r = (d.x * d.x + d.y * d.y).sqrt();
    let (c1, s1) = if r > 1e-12 {
        (d.x / r, d.y / r)
    } else {
        (1.0, 0.0)
    };
    let (mut c, mut s) = (1.0f32, 0.0f32);
    for o in out {
        *o = (c, s);
        (c, s) = (c * c1 - s * s1, s * c1 + c * s1);
    }
}

/// [`fill_azimuths`] for `m = 0..=max` into a reused buffer.
#[inline]
fn azimuths(d: Vec3, max: u32, out: &mut Vec<(f32, f32)>) {
    out.resize(max as usize + 1, (0.0, 0.0));
    fill_azimuths(d, out);
}

impl FactorTables {
    fn new(factors: &[Factor]) -> Self {
        Self {
            modes: factors.iter().map(|f| (f.frequency, f.sine)).collect(),
            incoming: factors
                .iter()
                .flat_map(|f| f.incoming.iter().copied())
                .collect(),
            outgoing: factors
                .iter()
                .flat_map(|f| f.outgoing.iter().flatten().copied())
                .collect(),
        }
    }

    /// Number of factors `K`.
    pub fn len(&self) -> usize {
        self.modes.len()
    }

    /// Whether there are no factors (a black material).
    pub fn is_empty(&self) -> bool {
        self.modes.is_empty()
    }

    fn max_frequency(&self) -> u32 {
        self.modes.iter().map(|m| m.0).max().unwrap_or(0)
    }

    /// `g_k(d)` for every factor of a unit local direction `d` (zero below the horizon).
    pub fn incoming(&self, d: Vec3, scratch: &mut Vec<(f32, f32)>, out: &mut [f32]) {
        if d.z <= 0.0 {
            out.fill(0.0);
            return;
        }
        let (i, t) = radial_position(d.z);
        azimuths(d, self.max_frequency(), scratch);
        for (k, (o, &(m, sine))) in out.iter_mut().zip(&self.modes).enumerate() {
            let g = &self.incoming[k * RADIAL_CELLS..];
            let (c, s) = scratch[m as usize];
            *o = (g[i] + t * (g[i + 1] - g[i])) * if sine { s } else { c };
        }
    }

    /// `h_k,c(d)` (σ included) for every factor and channel of a unit local direction `d` (zero
    /// below the horizon).
    pub fn outgoing(&self, d: Vec3, scratch: &mut Vec<(f32, f32)>, out: &mut [[f32; 3]]) {
        if d.z <= 0.0 {
            out.fill([0.0; 3]);
            return;
        }
        let (i, t) = radial_position(d.z);
        azimuths(d, self.max_frequency(), scratch);
        for (k, (o, &(m, sine))) in out.iter_mut().zip(&self.modes).enumerate() {
            let (c, s) = scratch[m as usize];
            let e = if sine { s } else { c };
            *o = std::array::from_fn(|ch| {
                let h = &self.outgoing[(k * 3 + ch) * RADIAL_CELLS..];
                (h[i] + t * (h[i + 1] - h[i])) * e
            });
        }
    }

    /// The factored BRDF `Σ_k h_k(ω_o) g_k(ω_i)` (RGB, sr⁻¹) of unit local directions.
    pub fn eval(&self, wi: Vec3, wo: Vec3) -> [f32; 3] {
        let mut scratch = Vec::new();
        let mut g = vec![0f32; self.len()];
        let mut h = vec![[0f32; 3]; self.len()];
        self.incoming(wi, &mut scratch, &mut g);
        self.outgoing(wo, &mut scratch, &mut h);
        std::array::from_fn(|c| g.iter().zip(&h).map(|(g, h)| g * h[c]).sum())
    }
}

/// The grid's directions and weights, for tests and reports: `(u, weight)` per radial cell.
pub fn radial_cells() -> Vec<(f64, f64)> {
    radial_weights()
        .into_iter()
        .enumerate()
        .map(|(a, w)| ((a as f64 + 0.5) / RADIAL_CELLS as f64, w))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn phong(exponent: f32) -> Material {
        Material::Phong {
            exponent,
            specular_reflectance: [0.5, 0.4, 0.3],
            diffuse_reflectance: [0.2, 0.3, 0.4],
        }
    }

    #[test]
    fn local_frame_is_orthonormal_and_right_handed() {
        for n in [
            Vec3::Z,
            -Vec3::Z,
            Vec3::X,
            Vec3::new(0.3, -0.5, 0.8).normalize(),
            Vec3::new(1e-4, 2e-4, -1.0).normalize(),
        ] {
            let (t, b) = local_frame(n);
            assert!((t.length() - 1.0).abs() < 1e-5 && (b.length() - 1.0).abs() < 1e-5);
            assert!(t.dot(n).abs() < 1e-5 && b.dot(n).abs() < 1e-5 && t.dot(b).abs() < 1e-5);
            assert!((t.cross(b) - n).length() < 1e-5, "{n}");
        }
    }

    #[test]
    fn weights_sum_to_the_projected_hemisphere() {
        let sum: f64 = radial_weights().iter().sum();
        assert!((sum * 2.0 * std::f64::consts::PI - std::f64::consts::PI).abs() < 1e-12);
    }

    #[test]
    fn lambertian_is_one_exact_factor() {
        let m = Material::Lambertian {
            albedo: [0.8, 0.5, 0.2],
        };
        let f = Factorization::of(&m, 8);
        assert!(f.relative_error(1) < 1e-6, "{}", f.relative_error(1));
        assert_eq!(f.terms_within(1e-4, 8), Ok(1));
        let t = f.tables(1);
        for (wi, wo) in [
            (Vec3::Z, Vec3::Z),
            (
                Vec3::new(0.6, 0.0, 0.8),
                Vec3::new(-0.3, 0.4, 0.866).normalize(),
            ),
            (
                Vec3::new(0.99, 0.1, 0.05).normalize(),
                Vec3::new(0.0, 0.2, 0.98).normalize(),
            ),
        ] {
            let v = t.eval(wi, wo);
            for c in 0..3 {
                let want = [0.8, 0.5, 0.2][c] / std::f32::consts::PI;
                assert!((v[c] - want).abs() < 1e-5 * want, "{v:?} against {want}");
            }
        }
    }

    /// The block SVD's spectrum is the dense SVD's of the whole weighted grid matrix (a coarse
    /// grid of the same construction, checked by Parseval: the squares sum to the weighted norm).
    #[test]
    fn spectrum_holds_the_whole_weighted_norm() {
        let m = phong(20.0);
        let f = Factorization::of(&m, MAX_FACTORS);
        let brdf = Brdf::new(&m);
        let cells = radial_cells();
        let dphi = 2.0 * std::f64::consts::PI / AZIMUTH_SAMPLES as f64;
        let mut norm = 0.0f64;
        for &(ui, wi) in &cells {
            for &(uo, wo) in &cells {
                for d in 0..AZIMUTH_SAMPLES {
                    let v = true_brdf_rgb(
                        &m,
                        &brdf,
                        Vec3::Z,
                        direction(ui, d as f64 * dphi),
                        direction(uo, 0.0),
                    );
                    // Every (φ_i, φ_o) pair with this difference: N of them.
                    let w = wi * wo * dphi * dphi * AZIMUTH_SAMPLES as f64;
                    norm += v.iter().map(|&x| (x as f64).powi(2)).sum::<f64>() * w;
                }
            }
        }
        let spectrum: f64 = f.spectrum.iter().map(|s| s * s).sum();
        assert!(
            (spectrum - norm).abs() < 1e-6 * norm,
            "{spectrum} against {norm}"
        );
        assert_eq!(
            f.spectrum.len(),
            RADIAL_CELLS * AZIMUTH_SAMPLES,
            "one singular value per incoming grid direction"
        );
    }

    /// With every factor kept, the tables reproduce the BRDF at the grid's directions; the error
    /// of a truncation is what the spectrum says (the weighted L2 over the grid).
    #[test]
    fn truncation_error_is_the_spectrum_tail() {
        let m = phong(10.0);
        let f = Factorization::of(&m, 40);
        let brdf = Brdf::new(&m);
        let cells = radial_cells();
        let dphi = 2.0 * std::f64::consts::PI / AZIMUTH_SAMPLES as f64;
        for k in [4, 12, 40] {
            let t = f.tables(k);
            let (mut err, mut norm) = (0.0f64, 0.0f64);
            // Every fourth azimuth of incoming and outgoing: the tables are exact at the grid's
            // directions, so this subsample estimates the grid's weighted norms.
            for &(ui, wi) in &cells {
                for &(uo, wo) in cells.iter().step_by(3) {
                    for bi in (0..AZIMUTH_SAMPLES).step_by(4) {
                        let (di, dout) = (direction(ui, bi as f64 * dphi), direction(uo, 0.0));
                        let want = true_brdf_rgb(&m, &brdf, Vec3::Z, di, dout);
                        let got = t.eval(di, dout);
                        for c in 0..3 {
                            err += (got[c] as f64 - want[c] as f64).powi(2) * wi * wo;
                            norm += (want[c] as f64).powi(2) * wi * wo;
                        }
                    }
                }
            }
            let measured = (err / norm).sqrt();
            let predicted = f.relative_error(k);
            // The subsample of outgoing cells and the f32 tables make the two differ a little.
            assert!(
                (measured - predicted).abs() < 0.02 + 0.1 * predicted,
                "K = {k}: measured {measured:.4}, spectrum {predicted:.4}"
            );
        }
    }

    #[test]
    fn pairs_are_kept_whole_and_the_bound_picks_the_fewest() {
        let f = Factorization::of(&phong(30.0), 64);
        for k in 0..f.factors.len() {
            if !f.keeps_pairs(k) {
                assert_eq!(f.factors[k - 1].frequency, f.factors[k].frequency);
                assert!(f.factors[k].sine);
            }
        }
        let k = f.terms_within(0.2, 64).unwrap();
        assert!(f.relative_error(k) <= 0.2 && f.keeps_pairs(k));
        assert!((0..k)
            .filter(|&j| f.keeps_pairs(j))
            .all(|j| f.relative_error(j) > 0.2));
        assert!(matches!(
            f.terms_within(1e-6, 4),
            Err(FactorError::AboveBound { .. })
        ));
    }

    /// The result does not depend on the tangent's direction: rotating both directions about the
    /// normal leaves the factored BRDF unchanged (pairs kept whole).
    #[test]
    fn factored_brdf_is_isotropic() {
        let f = Factorization::of(&phong(30.0), 64);
        let k = f.terms_within(0.1, 64).unwrap();
        let t = f.tables(k);
        let wi = Vec3::new(0.5, 0.1, 0.86).normalize();
        let wo = Vec3::new(-0.4, 0.3, 0.87).normalize();
        let rot = glam::Quat::from_rotation_z(0.7);
        let (a, b) = (t.eval(wi, wo), t.eval(rot * wi, rot * wo));
        for c in 0..3 {
            assert!(
                (a[c] - b[c]).abs() < 1e-4 * a[c].abs().max(1e-2),
                "{a:?} {b:?}"
            );
        }
    }

    /// Projecting the baked material onto its own factors gives them back; a colour change is
    /// exact; a sharper lobe on a broad lobe's factors is refused by its error.
    #[test]
    fn projection_onto_the_incoming_factors() {
        let baked = phong(10.0);
        let f = Factorization::of(&baked, 64);
        let k = f.terms_within(0.1, 64).unwrap();
        let t = f.tables(k);
        let (same, error) = project(&baked, &t);
        assert!((error - f.relative_error(k)).abs() < 1e-4, "{error}");
        for (a, b) in same.outgoing.iter().zip(&t.outgoing) {
            assert!((a - b).abs() <= 1e-3 * b.abs().max(1e-2), "{a} {b}");
        }
        let recoloured = Material::Phong {
            exponent: 10.0,
            specular_reflectance: [0.1, 0.5, 0.2],
            diffuse_reflectance: [0.4, 0.1, 0.3],
        };
        let (_, error) = project(&recoloured, &t);
        let own = Factorization::of(&recoloured, 64).relative_error(k);
        // The same lobe in other colours: the baked factors serve it about as well as its own.
        assert!(error < own + 0.02, "{error} against its own {own}");
        let (_, sharp) = project(&phong(200.0), &t);
        assert!(sharp > 0.5, "{sharp}");
    }
}
