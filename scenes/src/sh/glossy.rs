//! Glossy transfer matrices (Sloan, Kautz and Snyder 2002, section 6): per vertex, the symmetric
//! matrix that takes the lighting's SH coefficients to those of the light it receives, shadowed
//! and cosine-weighted,
//!
//! ```text
//! M_ij(v) = ∫ V_v(ω) max(n_v · ω, 0) Y_i(ω) Y_j(ω) dω  ≈  Σ_t R_v(t) Ȳ_i(t) Ȳ_j(t)
//! ```
//!
//! with `R_v(t) = ∫_t V cos dω` the texel row the triple-product mode bakes (the same rays and
//! random streams). `F = M L` is then the SH projection of `L · V · cos` at the vertex, which any
//! BRDF in the reflection parameterization ([`crate::brdf::lobe`]: `s(μ_o) lobe(ω·r) + d(μ_o)`)
//! reflects as `d(μ_o) √(4π) F₀₀ + s(μ_o) Σ_lm λ_l F_lm Y_lm(r)` (`λ_l` the lobe's Funk–Hecke
//! coefficients, [`protocol::sh::zonal_coefficients`]): a view change costs `(L+1)²` per vertex, a
//! material change nothing but its `λ_l`, with no rebake. The cosine lives with the visibility,
//! as in the triple-product mode, so that the lobe is a function of the angle to `r` alone.
//!
//! Storage: the upper triangle, row by row (`i ≤ j`), of each vertex's matrix, vertex after
//! vertex: `T(T+1)/2` floats a vertex for `T = (L+1)²` terms (2.6 KB at order 5).

use indicatif::ProgressBar;
use protocol::sh::{check_order, terms, CubemapSh};
use rayon::prelude::*;

use crate::bake::{receiver_rng, BakeError, BakeSettings, Context, Tracer};
use crate::mesh::Scene;

/// Highest order of the glossy matrices (81 terms, 13 KB a vertex; the bake's cost grows as the
/// square of the terms).
pub const MAX_GLOSSY_ORDER: u32 = 8;

/// Per-vertex glossy transfer matrices.
#[derive(Clone, Debug, PartialEq)]
pub struct GlossyTransfer {
    /// Order `L`.
    pub order: u32,
    /// Per vertex: its object's material, an index into the header's materials in name order.
    pub vertex_material: Vec<u16>,
    /// Per vertex, its matrix's upper triangle, row-major (`i ≤ j`).
    pub values: Vec<f32>,
}

/// Floats of one vertex's packed matrix at `order`.
pub fn packed_len(order: u32) -> usize {
    let t = terms(order);
    t * (t + 1) / 2
}

impl GlossyTransfer {
    /// Vertices.
    pub fn vertices(&self) -> usize {
        self.vertex_material.len()
    }

    /// Bytes of the matrices.
    pub fn bytes(&self) -> usize {
        self.values.len() * 4
    }

    /// Vertex `v`'s packed matrix.
    pub fn packed(&self, v: usize) -> &[f32] {
        let n = packed_len(self.order);
        &self.values[v * n..(v + 1) * n]
    }

    /// `out = M_v · lighting` (RGB, `terms(order)` entries of each).
    pub fn apply(&self, v: usize, lighting: &[[f32; 3]], out: &mut [[f32; 3]]) {
        let t = terms(self.order);
        let m = self.packed(v);
        out[..t].iter_mut().for_each(|o| *o = [0.0; 3]);
        let mut k = 0;
        for i in 0..t {
            let li = lighting[i];
            // Diagonal, then the rest of row i (and, by symmetry, of column i).
            let d = m[k];
            let mut acc = [d * li[0], d * li[1], d * li[2]];
            k += 1;
            for j in i + 1..t {
                let w = m[k];
                k += 1;
                let lj = lighting[j];
                for c in 0..3 {
                    acc[c] += w * lj[c];
                    out[j][c] += w * li[c];
                }
            }
            for c in 0..3 {
                out[i][c] += acc[c];
            }
        }
    }
}

/// Bakes the glossy transfer matrices of the scene's vertices at `order` from their texel rows of
/// `∫_t V cos dω` (each vertex the rays and random stream of its wavelet and triple-product bakes).
/// Direct light only: refused with `bounces > 0`, with adaptive refinement, and above
/// [`MAX_GLOSSY_ORDER`].
pub fn bake_glossy(
    scene: &Scene,
    settings: &BakeSettings,
    order: u32,
    progress: &ProgressBar,
) -> Result<GlossyTransfer, BakeError> {
    let count = scene.mesh.positions.len();
    Ok(GlossyTransfer {
        order,
        vertex_material: scene.mesh.vertex_material.clone(),
        values: glossy_range(scene, settings, order, 0..count, progress)?,
    })
}

/// One vertex's packed matrix ([`GlossyTransfer::packed`]) from its texel row of `∫_t V cos dω`
/// on `projection`'s cubemap (`row[t]`, sr): `M_ij = Σ_t R(t) Ȳ_i(t) Ȳ_j(t)` with `Ȳ_i(t)` the
/// basis function's mean over texel `t`, the upper triangle row by row.
pub fn packed_matrix(projection: &CubemapSh, row: &[f32]) -> Vec<f32> {
    let t = terms(projection.order());
    let mut m = vec![0f32; packed_len(projection.order())];
    for (texel, &r) in row.iter().enumerate() {
        if r == 0.0 {
            continue;
        }
        let y = projection.texel(texel);
        let mut k = 0;
        for i in 0..t {
            let w = r * y[i];
            for (mk, &yj) in m[k..k + t - i].iter_mut().zip(&y[i..]) {
                *mk += w * yj;
            }
            k += t - i;
        }
    }
    m
}

/// The packed matrices of vertices `range` ([`GlossyTransfer::values`] of those vertices), as
/// [`bake_glossy`] bakes them: each vertex's depend on its index and the seed alone, so the
/// matrices of a sharded bake's parts, put end to end, are the whole bake's.
pub fn glossy_range(
    scene: &Scene,
    settings: &BakeSettings,
    order: u32,
    range: std::ops::Range<usize>,
    progress: &ProgressBar,
) -> Result<Vec<f32>, BakeError> {
    let layout = settings.validate()?;
    check_order(order).map_err(|e| BakeError::Settings(e.to_string()))?;
    if order > MAX_GLOSSY_ORDER {
        return Err(BakeError::Settings(format!(
            "glossy transfer matrices go to order {MAX_GLOSSY_ORDER} ({order} asked): each is (L+1)⁴/2 floats a vertex"
        )));
    }
    if settings.bounces > 0 {
        return Err(BakeError::Settings(
            "glossy transfer matrices hold direct light only: bounces must be 0".into(),
        ));
    }
    if settings.adaptive_vertices.is_some() {
        return Err(BakeError::Settings(
            "adaptive vertices are not available for glossy transfer".into(),
        ));
    }
    let projection = CubemapSh::new(layout, order);
    let tracer = Tracer::new(scene);
    let mut ctx = Context::new(scene, &tracer, layout, settings);
    // The vertex "BRDF" becomes 1 (factor · 1/π with factor π): rows of ∫ V cos.
    ctx.vertex_factors = vec![std::f32::consts::PI; scene.materials.len()];
    assert!(
        range.end <= scene.mesh.positions.len(),
        "vertices {range:?}"
    );
    progress.set_length(range.len() as u64);
    let matrices: Vec<Vec<f32>> = range
        .into_par_iter()
        .map_init(
            || vec![0f32; layout.texel_count()],
            |row, v| {
                let mut rng = receiver_rng(settings.seed, 1, v);
                ctx.trace_row(&[Some(ctx.vertex_point(v))], &mut rng, row, false);
                let m = packed_matrix(&projection, row);
                progress.inc(1);
                m
            },
        )
        .collect();
    Ok(matrices.concat())
}
