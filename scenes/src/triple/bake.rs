//! Baking the triple-product mode's visibility rows.

use std::time::Instant;

use indicatif::ProgressBar;
use rayon::prelude::*;

use super::visibility::{VisibilityRows, MAX_RESOLUTION};
use super::TripleTransportFile;
use crate::bake::{
    compress_row, receiver_rng, BakeError, BakeSettings, Context, ReceiverSpec, Tracer,
};
use crate::mesh::Scene;
use crate::transport::Quantization;

/// Bakes the triple-product mode's transport of the scene's vertices: per vertex, the Haar row of
/// `∫_texel V cos dω` with no BRDF ([`super::visibility`]), truncated by `settings.truncation` and
/// quantized to 16 bits per row. Each vertex traces the same rays as in the wavelet mode's vertex
/// bake (the same random stream), so a Lambertian material in the triple-product mode reproduces
/// the wavelet mode's transport up to its albedo.
///
/// Refused, each with its reason: `bounces > 0` (the triple product factors visibility and BRDF,
/// which light that bounced does not allow), adaptive refinement (not available for this mode),
/// `quantization: f32` (rows are always 16-bit) and resolutions above [`MAX_RESOLUTION`].
pub fn bake_visibility(
    scene: &Scene,
    settings: &BakeSettings,
    progress: &ProgressBar,
) -> Result<VisibilityRows, BakeError> {
    trace_visibility(scene, settings, progress).map(|(rows, _)| rows)
}

/// [`bake_visibility`], and the rays it traced.
fn trace_visibility(
    scene: &Scene,
    settings: &BakeSettings,
    progress: &ProgressBar,
) -> Result<(VisibilityRows, u64), BakeError> {
    let vertices = scene.mesh.positions.len();
    let (rows, rays) = visibility_range(scene, settings, 0..vertices, progress)?;
    let layout = settings.validate()?;
    Ok((VisibilityRows::from_rows(layout, &rows), rays))
}

/// The truncated Haar rows (before quantization, which is per row) of the vertices in `vertices`,
/// and the rays traced: any partition of the vertices into ranges gives the rows of a whole bake,
/// bit for bit (each vertex's random stream depends only on the seed and its index).
pub fn visibility_range(
    scene: &Scene,
    settings: &BakeSettings,
    vertices: std::ops::Range<usize>,
    progress: &ProgressBar,
) -> Result<(Vec<crate::bake::SparseRow>, u64), BakeError> {
    let layout = crate::bake::check_direct_vertex_bake(
        scene,
        settings,
        &vertices,
        "triple-product",
        "direct visibility",
    )?;
    if settings.quantization != Quantization::I16 {
        return Err(BakeError::Settings(
            "the triple-product mode stores visibility as 16-bit codes: quantization must be i16"
                .into(),
        ));
    }
    if settings.resolution > MAX_RESOLUTION {
        return Err(BakeError::Settings(format!(
            "the triple-product mode's basis is at most 6×{MAX_RESOLUTION}² (resolution {} asked)",
            settings.resolution
        )));
    }
    let tracer = Tracer::new(scene);
    let mut ctx = Context::new(scene, &tracer, layout, settings);
    // The vertex "BRDF" becomes 1: factor · 1/π with factor π.
    ctx.vertex_factors = vec![std::f32::consts::PI; scene.materials.len()];
    progress.set_length(vertices.len() as u64);
    let rows: Vec<Vec<(u32, f32)>> = vertices
        .into_par_iter()
        .map_init(
            || vec![0f32; layout.texel_count()],
            |row, v| {
                let mut rng = receiver_rng(settings.seed, 1, v);
                ctx.trace_row(&[Some(ctx.vertex_point(v))], &mut rng, row, false);
                progress.inc(1);
                compress_row(layout, row, settings.truncation)
            },
        )
        .collect();
    let rays = ctx.rays.load(std::sync::atomic::Ordering::Relaxed);
    Ok((rows, rays))
}

/// Bakes a scene's triple-product transport file: [`bake_visibility`] with the mesh, the vertex
/// materials and the header.
pub fn bake_triple(
    scene: &Scene,
    settings: &BakeSettings,
    progress: &ProgressBar,
) -> Result<TripleTransportFile, BakeError> {
    let start = Instant::now();
    let (visibility, rays) = trace_visibility(scene, settings, progress)?;
    let n = scene.mesh.positions.len();
    let meta = crate::bake::meta(scene, &ReceiverSpec::Vertices, settings, n, start, rays);
    Ok(TripleTransportFile {
        meta,
        positions: scene.mesh.positions.iter().map(|p| p.to_array()).collect(),
        normals: scene.mesh.normals.iter().map(|p| p.to_array()).collect(),
        triangles: scene.mesh.triangles.clone(),
        vertex_material: scene.mesh.vertex_material.clone(),
        visibility,
    })
}
