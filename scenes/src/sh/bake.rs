//! Baking SH transfer vectors: the wavelet bake's texel rows, projected onto SH.

use std::sync::Mutex;
use std::time::Instant;

use indicatif::ProgressBar;
use protocol::sh::{check_order, terms, CubemapSh};

use super::{ShTransfer, ShTransportFile};
use crate::bake::{
    check_bake, meta, receiver_geometry, trace_rows, BakeError, BakeSettings, ReceiverSpec,
    RowSinks, TracedRows,
};
use crate::mesh::Scene;
use crate::transport::ReceiverGeometry;

/// Bakes the SH mode's transport of `spec`'s receivers at `order`: each receiver's texel-domain
/// rows (`∫_texel f V cos dω`, shadowed, with `settings.bounces` of interreflection, the very rows
/// and random streams of the wavelet bake with the same settings) projected onto SH by
/// [`CubemapSh::transfer`]. Light bounced off coloured surfaces goes into an RGB transfer beside
/// the scalar one, as in the wavelet mode.
///
/// The SH rows are dense and stored as f32: `settings.truncation`, `indirect_truncation` and
/// `quantization` do not apply. The cubemap `settings.resolution` is the quadrature the rows are
/// integrated on; it should resolve the order (about 2L texels around a great circle: N ≥ L/2).
/// Refused: orders above [`protocol::sh::MAX_ORDER`] and adaptive refinement.
pub fn bake_sh(
    scene: &Scene,
    spec: &ReceiverSpec,
    settings: &BakeSettings,
    order: u32,
    progress: &ProgressBar,
) -> Result<ShTransportFile, BakeError> {
    let start = Instant::now();
    let layout = check_bake(scene, spec, settings)?;
    check_order(order).map_err(|e| BakeError::Settings(e.to_string()))?;
    if settings.adaptive_vertices.is_some() {
        return Err(BakeError::Settings(
            "adaptive vertices are not available for the SH mode".into(),
        ));
    }
    let projection = CubemapSh::new(layout, order);
    let count = spec.receiver_count(scene);
    let t = terms(order);
    let empty = |n: usize| -> Vec<Mutex<Vec<f32>>> { (0..n).map(|_| Default::default()).collect() };
    let (direct, indirect) = (empty(count), empty(count));
    let TracedRows {
        tints,
        rays,
        coloured,
        coverage,
        ..
    } = trace_rows(
        scene,
        spec,
        settings,
        layout,
        0..count,
        progress,
        &RowSinks {
            direct: &|r, row| {
                let mut out = vec![0f32; t];
                projection.transfer(row, &mut out);
                *direct[r].lock().unwrap() = out;
            },
            indirect: &|r, c, row| {
                let mut out = vec![0f32; t];
                projection.transfer(row, &mut out);
                let mut rgb = indirect[r].lock().unwrap();
                rgb.resize(3 * t, 0.0);
                rgb[c * t..(c + 1) * t].copy_from_slice(&out);
            },
        },
    );
    let rows = |m: Vec<Mutex<Vec<f32>>>| -> Vec<Vec<f32>> {
        m.into_iter().map(|r| r.into_inner().unwrap()).collect()
    };
    let block = settings.block_size;
    let transfer = ShTransfer::from_rows(order, 1, block, &rows(direct));
    let indirect = coloured.then(|| ShTransfer::from_rows(order, 3, block, &rows(indirect)));
    let geometry = match receiver_geometry(scene, spec) {
        ReceiverGeometry::Pixels { camera, .. } => ReceiverGeometry::Pixels {
            camera,
            coverage: coverage.expect("pixel receivers report their coverage"),
        },
        vertices => vertices,
    };
    Ok(ShTransportFile {
        meta: meta(scene, spec, settings, count, start, rays),
        order,
        shadowed: true,
        tints,
        geometry,
        transfer,
        indirect,
        glossy: None,
    })
}

/// The unshadowed diffuse transfer of the scene's vertices at `order`, with no rays: per vertex
/// `ρ̄ Â_l Y_lm(n)/π` (ρ̄ the mean of its material's diffuse albedo, whose chromaticity is the tint),
/// the transfer of a Lambertian surface that nothing shadows. At order 2 this is Ramamoorthi and
/// Hanrahan's 9-term irradiance environment map, the SH mode's cheapest setting: it sees no
/// shadows and no bounced light, and its bake takes no time. `settings` records the Haar basis the
/// scene's lighting uses; its ray settings do not apply.
pub fn bake_unshadowed(
    scene: &Scene,
    settings: &BakeSettings,
    order: u32,
) -> Result<ShTransportFile, BakeError> {
    let start = Instant::now();
    settings.validate()?;
    check_order(order).map_err(|e| BakeError::Settings(e.to_string()))?;
    let mesh = &scene.mesh;
    let (factors, tints): (Vec<f32>, Vec<[f32; 3]>) = scene
        .materials
        .iter()
        .map(|(_, m)| crate::bake::split_colour(m.diffuse_albedo()))
        .unzip();
    let t = terms(order);
    let rows: Vec<Vec<f32>> = mesh
        .normals
        .iter()
        .zip(&mesh.vertex_material)
        .map(|(n, &m)| {
            let mut row = vec![0f32; t];
            protocol::sh::unshadowed_transfer(
                order,
                [n.x as f64, n.y as f64, n.z as f64],
                &mut row,
            );
            row.iter_mut().for_each(|v| *v *= factors[m as usize]);
            row
        })
        .collect();
    let count = rows.len();
    Ok(ShTransportFile {
        meta: meta(scene, &ReceiverSpec::Vertices, settings, count, start, 0),
        order,
        shadowed: false,
        tints: mesh
            .vertex_material
            .iter()
            .map(|&m| tints[m as usize])
            .collect(),
        geometry: receiver_geometry(scene, &ReceiverSpec::Vertices),
        transfer: ShTransfer::from_rows(order, 1, settings.block_size, &rows),
        indirect: None,
        glossy: None,
    })
}
