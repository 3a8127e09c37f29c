//! The SH mode's glossy path: per vertex `F = M L` (the lighting through its glossy transfer
//! matrix, [`scenes::sh::glossy`]), then towards the viewer
//!
//! ```text
//! B_v = d(μ_o) √(4π) F₀₀  +  s(μ_o) ⊙ Σ_lm λ_l F_lm Y_lm(r_v)
//! ```
//!
//! for the vertex's material in the reflection parameterization (`s`, `d` and the lobe of
//! [`scenes::brdf::lobe::ReflectionBrdf`], `λ_l` the lobe's Funk–Hecke coefficients), `r_v` the
//! lobe's axis (the view mirrored about the normal, leaned by `t(μ_o)`,
//! [`ReflectionBrdf::axis`]) and `μ_o` the view's cosine. Any material and any parameter value
//! works (the lobe's coefficients are computed, not tabulated), at the matrices' low order: SH
//! blurs a lobe narrower than about `π / L`. [`relight_glossy_reference`] integrates the same
//! parameterized BRDF against the texel rows the matrices were made from, for the tests.

use glam::Vec3;
use protocol::sh::{evaluate, terms, zonal_coefficients, ShLighting};
use rayon::prelude::*;
use scenes::brdf::lobe::{LobeShape, ReflectionBrdf};
use scenes::brdf::Material;
use scenes::sh::GlossyTransfer;

/// A material ready for the glossy path.
#[derive(Clone, Debug)]
pub struct GlossyMaterial {
    /// Lobe scale and diffuse weight by view elevation, and the lobe.
    pub brdf: ReflectionBrdf,
    /// The lobe's Funk–Hecke coefficient per band (empty for a Lambertian material).
    pub lambda: Vec<f32>,
}

impl GlossyMaterial {
    /// `material` at the matrices' `order`, its parameterization integrated here.
    pub fn new(material: &Material, order: u32) -> Self {
        Self::of(ReflectionBrdf::new(material), order)
    }

    /// A material of parameterization `brdf` at the matrices' `order` (the service takes `brdf`
    /// from its family library, where a colour change costs no integration).
    pub fn of(brdf: ReflectionBrdf, order: u32) -> Self {
        let lambda = match brdf.shape {
            LobeShape::None => Vec::new(),
            shape => zonal_coefficients(order, 512, |z| shape.value(z as f32) as f64)
                .into_iter()
                .map(|v| v as f32)
                .collect(),
        };
        Self { brdf, lambda }
    }
}

/// Exit radiance of every vertex towards `eye` (world space) under `lighting` (the matrices'
/// order), each vertex with `materials[vertex_material]`: [`exit`] of [`transferred`].
///
/// # Panics
/// If the lighting's order is not the matrices', or a vertex's material is missing.
pub fn relight_glossy(
    glossy: &GlossyTransfer,
    positions: &[[f32; 3]],
    normals: &[[f32; 3]],
    materials: &[std::sync::Arc<GlossyMaterial>],
    lighting: &ShLighting,
    eye: Vec3,
) -> Vec<[f32; 3]> {
    let f = transferred(glossy, lighting);
    exit(glossy, &f, positions, normals, materials, eye)
}

/// `F = M L` of every vertex, the light each receives (shadowed, cosine-weighted) in SH:
/// `terms(order)` RGB values a vertex, vertex after vertex. It depends on the lighting only, so a
/// view or material change reuses it ([`crate::sh::ShScene::transferred`] keeps the recent ones).
///
/// # Panics
/// If the lighting's order is not the matrices'.
pub fn transferred(glossy: &GlossyTransfer, lighting: &ShLighting) -> Vec<[f32; 3]> {
    assert_eq!(lighting.order, glossy.order, "lighting of another order");
    let t = terms(glossy.order);
    let mut out = vec![[0f32; 3]; glossy.vertices() * t];
    out.par_chunks_mut(t)
        .enumerate()
        .for_each(|(v, f)| glossy.apply(v, &lighting.coefficients, f));
    out
}

/// Exit radiance of every vertex towards `eye` from its `F` ([`transferred`]): `(L+1)²` terms a
/// vertex, the view's whole cost.
pub fn exit(
    glossy: &GlossyTransfer,
    transferred: &[[f32; 3]],
    positions: &[[f32; 3]],
    normals: &[[f32; 3]],
    materials: &[std::sync::Arc<GlossyMaterial>],
    eye: Vec3,
) -> Vec<[f32; 3]> {
    let t = terms(glossy.order);
    assert_eq!(
        transferred.len(),
        glossy.vertices() * t,
        "F of other vertices"
    );
    transferred
        .par_chunks(t)
        .enumerate()
        .map_init(
            || vec![0f64; t],
            |y, (v, f)| {
                let m: &GlossyMaterial = &materials[glossy.vertex_material[v] as usize];
                let (p, n) = (Vec3::from(positions[v]), Vec3::from(normals[v]));
                exit_radiance(m, f, y, p, n, eye)
            },
        )
        .collect()
}

/// One vertex's exit radiance from its `F = M L` (`y` scratch for the SH values at `r`).
fn exit_radiance(
    m: &GlossyMaterial,
    f: &[[f32; 3]],
    y: &mut [f64],
    p: Vec3,
    n: Vec3,
    eye: Vec3,
) -> [f32; 3] {
    let wo = scenes::brdf::view_above_horizon(n, (eye - p).normalize_or_zero());
    let mu = n.dot(wo);
    let (s, d) = m.brdf.weights(mu);
    let dc = (4.0 * std::f32::consts::PI).sqrt();
    let mut out: [f32; 3] = std::array::from_fn(|c| d[c] * dc * f[0][c]);
    if !m.lambda.is_empty() {
        let r = m.brdf.axis(n, wo, mu);
        let order = m.lambda.len() as u32 - 1;
        evaluate(order, [r.x as f64, r.y as f64, r.z as f64], y);
        let mut lobe = [0f64; 3];
        for (i, (fi, yi)) in f.iter().zip(y.iter()).enumerate() {
            let w = m.lambda[protocol::sh::band(i) as usize] as f64 * yi;
            for c in 0..3 {
                lobe[c] += w * fi[c] as f64;
            }
        }
        for c in 0..3 {
            out[c] += s[c] * lobe[c] as f32;
        }
    }
    out
}

/// The brute force for the tests: per vertex, `Σ_t R_v(t) L(t) f(ω_t)` over the texel rows
/// `rows[v]` (`∫_t V cos dω`) that `glossy`'s matrices were baked from (its vertex materials
/// pick the materials), with `L(t)` the lighting's
/// reconstruction at texel `t`'s centre and `f` the parameterized BRDF.
#[allow(clippy::too_many_arguments)]
pub fn relight_glossy_reference(
    layout: protocol::CubemapLayout,
    rows: &[Vec<f32>],
    glossy: &GlossyTransfer,
    positions: &[[f32; 3]],
    normals: &[[f32; 3]],
    materials: &[std::sync::Arc<GlossyMaterial>],
    lighting: &ShLighting,
    eye: Vec3,
) -> Vec<[f32; 3]> {
    let radiance: Vec<[f32; 3]> = (0..layout.texel_count())
        .map(|t| {
            let d = layout.texel_direction(t);
            lighting.radiance([d.x as f64, d.y as f64, d.z as f64])
        })
        .collect();
    rows.iter()
        .enumerate()
        .map(|(v, row)| {
            let (p, n) = (Vec3::from(positions[v]), Vec3::from(normals[v]));
            let wo = scenes::brdf::view_above_horizon(n, (eye - p).normalize_or_zero());
            let m = &materials[glossy.vertex_material[v] as usize];
            let mut out = [0f64; 3];
            for (t, &r) in row.iter().enumerate() {
                if r == 0.0 {
                    continue;
                }
                let f = m.brdf.eval_rgb(n, layout.texel_direction(t), wo);
                for c in 0..3 {
                    out[c] += r as f64 * radiance[t][c] as f64 * f[c] as f64;
                }
            }
            out.map(|v| v as f32)
        })
        .collect()
}
