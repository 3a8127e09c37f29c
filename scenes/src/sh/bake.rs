//! Baking SH transfer vectors: the wavelet bake's texel rows, projected onto SH.

use std::ops::Range;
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
use crate::transport::{ReceiverGeometry, TransportMeta};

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
    let count = spec.receiver_count(scene);
    let rows = sh_range(scene, spec, settings, order, 0..count, progress)?;
    let meta = meta(scene, spec, settings, count, start, rows.rays);
    Ok(rows.assemble(meta, order, receiver_geometry(scene, spec)))
}

/// The dense SH rows of a range of receivers: what a whole bake and a shard of one
/// ([`crate::shard`]) both produce.
#[derive(Clone, Debug, PartialEq)]
pub struct ShRows {
    /// Per receiver, its `terms(order)` scalar transfer coefficients.
    pub direct: Vec<Vec<f32>>,
    /// Per receiver, the RGB transfer of light bounced off coloured surfaces, channel-planar
    /// (`3 · terms(order)`), when the bake has it.
    pub indirect: Option<Vec<Vec<f32>>>,
    /// Per receiver: the tint.
    pub tints: Vec<[f32; 3]>,
    /// Pixel receivers: per pixel, the fraction of its camera rays that hit a surface.
    pub coverage: Option<Vec<f32>>,
    /// Rays traced for these receivers, and for the vertex pre-pass when there is one.
    pub rays: u64,
    /// Of `rays`, the vertex pre-pass's (pixel receivers with interreflection; see
    /// [`crate::bake::RangeRows::shared_rays`]).
    pub shared_rays: u64,
}

impl ShRows {
    /// The transport file of every receiver's rows: `meta.bake.block_size` receivers a block;
    /// `geometry`'s pixel coverage is replaced by the rows' own.
    pub fn assemble(
        self,
        meta: TransportMeta,
        order: u32,
        geometry: ReceiverGeometry,
    ) -> ShTransportFile {
        let block = meta.bake.block_size;
        let transfer = ShTransfer::from_rows(order, 1, block, &self.direct);
        let indirect = self
            .indirect
            .map(|rgb| ShTransfer::from_rows(order, 3, block, &rgb));
        let geometry = geometry.with_coverage(self.coverage);
        ShTransportFile {
            meta,
            order,
            shadowed: true,
            tints: self.tints,
            geometry,
            transfer,
            indirect,
            glossy: None,
        }
    }
}

/// [`ShRows`] of the receivers in `range` ([`bake_sh`] bakes them all); each receiver's rows are
/// those a whole bake gives it. Refused where [`bake_sh`] refuses.
pub fn sh_range(
    scene: &Scene,
    spec: &ReceiverSpec,
    settings: &BakeSettings,
    order: u32,
    range: Range<usize>,
    progress: &ProgressBar,
) -> Result<ShRows, BakeError> {
    let layout = check_bake(scene, spec, settings)?;
    check_order(order).map_err(|e| BakeError::Settings(e.to_string()))?;
    if settings.adaptive_vertices.is_some() {
        return Err(BakeError::Settings(
            "adaptive vertices are not available for the SH mode".into(),
        ));
    }
    let projection = CubemapSh::new(layout, order);
    let first = range.start;
    let t = terms(order);
    let empty = |n: usize| -> Vec<Mutex<Vec<f32>>> { (0..n).map(|_| Default::default()).collect() };
    let (direct, indirect) = (empty(range.len()), empty(range.len()));
    let TracedRows {
        tints,
        rays,
        shared_rays,
        coloured,
        coverage,
    } = trace_rows(
        scene,
        spec,
        settings,
        layout,
        range,
        progress,
        &RowSinks {
            direct: &|r, row| {
                let mut out = vec![0f32; t];
                projection.transfer(row, &mut out);
                *direct[r - first].lock().unwrap() = out;
            },
            indirect: &|r, c, row| {
                let mut out = vec![0f32; t];
                projection.transfer(row, &mut out);
                let mut rgb = indirect[r - first].lock().unwrap();
                rgb.resize(3 * t, 0.0);
                rgb[c * t..(c + 1) * t].copy_from_slice(&out);
            },
        },
    );
    let rows = |m: Vec<Mutex<Vec<f32>>>| -> Vec<Vec<f32>> {
        m.into_iter().map(|r| r.into_inner().unwrap()).collect()
    };
    Ok(ShRows {
        direct: rows(direct),
        indirect: coloured.then(|| rows(indirect)),
        tints,
        coverage,
        rays,
        shared_rays,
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
