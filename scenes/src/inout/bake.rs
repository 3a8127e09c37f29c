//! Baking the in–out mode's transport: per vertex and factor, the Haar row of
//! `∫_texel V(ω) g_k(ω) max(n · ω, 0) dω`.

use std::time::Instant;

use indicatif::ProgressBar;
use protocol::haar;
use rayon::prelude::*;

use super::cpca::{self, ClusterSettings};
use super::file::{InOutTransport, InOutTransportFile, MaterialFactors};
use crate::bake::{
    receiver_rng, BakeError, BakeSettings, Context, ReceiverSpec, SparseRow, Tracer,
};
use crate::brdf::factor::{local_frame, to_local, Factorization};
use crate::mesh::Scene;
use crate::transport::SparseTransport;

/// The in–out mode's own settings (the rays, basis and truncation are [`BakeSettings`]').
#[derive(Clone, Debug, PartialEq)]
pub struct InOutSettings {
    /// The most factors any material keeps (`--terms-k`).
    pub max_terms: usize,
    /// The largest relative L2 error of a material's factorization
    /// ([`Factorization::relative_error`]); a material needing more than `max_terms` factors for
    /// it is refused (`--factor-error`).
    pub bound: f64,
    /// Clustered PCA across vertices, or the plain per-vertex rows.
    pub clustering: Option<ClusterSettings>,
}

impl Default for InOutSettings {
    fn default() -> Self {
        Self {
            max_terms: 16,
            bound: 0.5,
            clustering: None,
        }
    }
}

/// Factors every scene material (name order), each with the fewest factors within `bound`, or
/// the error naming the first that needs more than `max_terms`.
pub fn factor_materials(
    scene: &Scene,
    settings: &InOutSettings,
) -> Result<Vec<MaterialFactors>, BakeError> {
    if !(1..=crate::brdf::factor::MAX_FACTORS).contains(&settings.max_terms) {
        return Err(BakeError::Settings(format!(
            "--terms-k must lie in 1..={}",
            crate::brdf::factor::MAX_FACTORS
        )));
    }
    if !(settings.bound.is_finite() && (0.0..1.0).contains(&settings.bound)) {
        return Err(BakeError::Settings(
            "the factorization's error bound must lie in [0, 1)".into(),
        ));
    }
    scene
        .materials
        .par_iter()
        .map(|(name, m)| {
            let f = Factorization::of(m, settings.max_terms);
            let k = f
                .terms_within(settings.bound, settings.max_terms)
                .map_err(|e| BakeError::Settings(format!("material {name:?}: {e}")))?;
            Ok(MaterialFactors {
                error: f.relative_error(k),
                tables: f.tables(k),
            })
        })
        .collect()
}

/// The truncated Haar rows of the vertices in `vertices`, vertex-major (`K` rows a vertex, `K` the
/// most factors of any material; rows past a material's own count are empty), and the rays
/// traced. Each vertex traces the wavelet mode's vertex bake's rays (the same random stream), so a
/// Lambertian material's one factor reproduces the wavelet mode's transport.
pub fn factor_rows(
    scene: &Scene,
    settings: &BakeSettings,
    factors: &[MaterialFactors],
    vertices: std::ops::Range<usize>,
    progress: &ProgressBar,
) -> Result<(Vec<SparseRow>, u64), BakeError> {
    let layout = crate::bake::check_direct_vertex_bake(
        scene,
        settings,
        &vertices,
        "in–out",
        "direct light",
    )?;
    if factors.len() != scene.materials.len() {
        return Err(BakeError::Settings(format!(
            "{} factorizations for {} materials",
            factors.len(),
            scene.materials.len()
        )));
    }
    let k_max = factors.iter().map(|f| f.tables.len()).max().unwrap_or(0);
    let texels = layout.texel_count();
    let tracer = Tracer::new(scene);
    let ctx = Context::new(scene, &tracer, layout, settings);
    let rays = std::sync::atomic::AtomicU64::new(0);
    progress.set_length(vertices.len() as u64);
    let rows: Vec<Vec<(u32, f32)>> = vertices
        .into_par_iter()
        .map_init(
            || (vec![0f32; k_max * texels], vec![0f32; k_max], Vec::new()),
            |(dense, g, scratch), v| {
                dense.fill(0.0);
                let p = ctx.vertex_point(v);
                let tables = &factors[p.material as usize].tables;
                let k = tables.len();
                let (tangent, bitangent) = local_frame(p.normal);
                let mut rng = receiver_rng(settings.seed, 1, v);
                let mut traced = 0u64;
                ctx.for_each_sample(&[Some(p)], &mut rng, |t, p, dir, w| {
                    let c = p.normal.dot(dir);
                    if c <= 0.0 || k == 0 {
                        return;
                    }
                    traced += 1;
                    if !ctx.tracer.unoccluded(ctx.ray_origin(p), dir) {
                        return;
                    }
                    tables.incoming(
                        to_local(dir, p.normal, tangent, bitangent),
                        scratch,
                        &mut g[..k],
                    );
                    let weight = c * w;
                    for (j, g) in g[..k].iter().enumerate() {
                        dense[j * texels + t] += g * weight;
                    }
                });
                rays.fetch_add(traced, std::sync::atomic::Ordering::Relaxed);
                progress.inc(1);
                (0..k_max)
                    .map(|j| match j < k {
                        true => settings.truncation.apply(&haar::forward_cubemap(
                            layout,
                            &dense[j * texels..(j + 1) * texels],
                        )),
                        false => Vec::new(),
                    })
                    .collect::<Vec<_>>()
            },
        )
        .flatten_iter()
        .collect();
    Ok((rows, rays.into_inner()))
}

/// Bakes a scene's in–out transport file: the materials' factorizations, every vertex's factor
/// rows ([`factor_rows`]) and, with `inout.clustering`, their clustered PCA.
pub fn bake_inout(
    scene: &Scene,
    settings: &BakeSettings,
    inout: &InOutSettings,
    progress: &ProgressBar,
) -> Result<InOutTransportFile, BakeError> {
    let start = Instant::now();
    let layout = settings.validate()?;
    let factors = factor_materials(scene, inout)?;
    let n = scene.mesh.positions.len();
    let (rows, rays) = factor_rows(scene, settings, &factors, 0..n, progress)?;
    let k = factors.iter().map(|f| f.tables.len()).max().unwrap_or(0);
    let transport = match &inout.clustering {
        None => {
            // Vertex-major to factor-major.
            let mut by_factor: Vec<Vec<(u32, f32)>> = Vec::with_capacity(rows.len());
            let mut rows: Vec<Option<Vec<(u32, f32)>>> = rows.into_iter().map(Some).collect();
            for j in 0..k {
                for v in 0..n {
                    by_factor.push(rows[v * k + j].take().expect("each row moved once"));
                }
            }
            InOutTransport::Plain {
                factors: k as u32,
                matrix: SparseTransport::from_rows(
                    layout,
                    &by_factor,
                    settings.block_size,
                    settings.quantization,
                ),
            }
        }
        Some(c) => {
            let materials = &scene.mesh.vertex_material;
            InOutTransport::Clustered(cpca::compress(layout, &rows, k, materials, c, settings)?)
        }
    };
    let meta = crate::bake::meta(scene, &ReceiverSpec::Vertices, settings, n, start, rays);
    Ok(InOutTransportFile {
        meta,
        bound: inout.bound,
        positions: scene.mesh.positions.iter().map(|p| p.to_array()).collect(),
        normals: scene.mesh.normals.iter().map(|p| p.to_array()).collect(),
        triangles: scene.mesh.triangles.clone(),
        vertex_material: scene.mesh.vertex_material.clone(),
        materials: factors,
        transport,
    })
}

/// The brute-force reference of the in–out mode: each vertex's radiance towards `eye` (RGB, the
/// lighting's units) under texel radiance `lighting` (RGB per cubemap texel), integrated with the
/// scene's full BRDFs over the same rays as [`factor_rows`] (`L(texel) V ρ(ω, ω_o) cos dω` per
/// sample), so the fast path differs from it by the factorization, the Haar truncation and the
/// clustering alone.
pub fn reference_radiance(
    scene: &Scene,
    settings: &BakeSettings,
    lighting: &[[f32; 3]],
    eye: glam::Vec3,
) -> Result<Vec<[f32; 3]>, BakeError> {
    let layout = settings.validate()?;
    if lighting.len() != layout.texel_count() {
        return Err(BakeError::Settings(format!(
            "{} lighting texels for a basis of {}",
            lighting.len(),
            layout.texel_count()
        )));
    }
    let tracer = Tracer::new(scene);
    let ctx = Context::new(scene, &tracer, layout, settings);
    let brdfs: Vec<crate::brdf::Brdf> = scene
        .materials
        .iter()
        .map(|(_, m)| crate::brdf::Brdf::new(m))
        .collect();
    Ok((0..scene.mesh.positions.len())
        .into_par_iter()
        .map(|v| {
            let p = ctx.vertex_point(v);
            let wo = crate::brdf::view_above_horizon(p.normal, (eye - p.position).normalize());
            let (material, brdf) = (
                &scene.materials[p.material as usize].1,
                &brdfs[p.material as usize],
            );
            let mut rng = receiver_rng(settings.seed, 1, v);
            let mut out = [0f64; 3];
            ctx.for_each_sample(&[Some(p)], &mut rng, |t, p, dir, w| {
                let c = p.normal.dot(dir);
                if c <= 0.0 || !ctx.tracer.unoccluded(ctx.ray_origin(p), dir) {
                    return;
                }
                let f = crate::brdf::lobe::true_brdf_rgb(material, brdf, p.normal, dir, wo);
                for ch in 0..3 {
                    out[ch] += (lighting[t][ch] * f[ch] * c * w) as f64;
                }
            });
            out.map(|x| x as f32)
        })
        .collect())
}
