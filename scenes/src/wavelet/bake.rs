//! The wavelet mode's bake (Ng 2003): each receiver's texel-domain transport row from the shared
//! baker ([`crate::bake`]), Haar-transformed and truncated, cut into blocks of receivers and
//! quantized into the [`WaveletTransportFile`]'s column-major matrices; with
//! `adaptive_vertices`, the mesh is first refined where neighbouring vertices' transport differs
//! (`wavelet::refine`).

use std::time::Instant;

use indicatif::ProgressBar;
use protocol::CubemapLayout;
use rayon::prelude::*;

use super::WaveletTransportFile;
use crate::bake::{
    check_bake, check_shardable, compress_row, meta, receiver_geometry, trace_rows, BakeError,
    BakeSettings, RangeRows, ReceiverSpec, RowSinks, TracedRows,
};
use crate::mesh::Scene;
use crate::transport::{ReceiverGeometry, SparseTransport, TransportMeta};

/// Bakes a scene's transport for `spec` into a complete transport file.
pub fn bake_wavelet(
    scene: &Scene,
    spec: &ReceiverSpec,
    settings: &BakeSettings,
    progress: &ProgressBar,
) -> Result<WaveletTransportFile, BakeError> {
    let start = Instant::now();
    if let (ReceiverSpec::Vertices, Some(budget)) = (spec, settings.adaptive_vertices) {
        let layout = check_bake(scene, spec, settings)?;
        let refined = super::refine::bake_refined(scene, settings, layout, budget, progress)?;
        let transport = SparseTransport::from_rows(
            layout,
            &refined.rows,
            settings.block_size,
            settings.quantization,
        );
        return Ok(WaveletTransportFile {
            meta: meta(
                scene,
                spec,
                settings,
                refined.positions.len(),
                start,
                refined.rays,
            ),
            geometry: ReceiverGeometry::Vertices {
                positions: refined.positions,
                normals: refined.normals,
                triangles: refined.triangles,
            },
            tints: refined.tints,
            transport,
            indirect: None,
        });
    }
    let count = spec.receiver_count(scene);
    let rows = bake_range(scene, spec, settings, 0..count, progress)?;
    let rays = rows.rays;
    Ok(rows.assemble(
        meta(scene, spec, settings, count, start, rays),
        receiver_geometry(scene, spec),
    ))
}

impl RangeRows {
    /// The transport file of every receiver's rows: blocks and quantization as `meta.bake` says.
    /// `geometry`'s pixel coverage is replaced by the rows' own.
    pub fn assemble(self, meta: TransportMeta, geometry: ReceiverGeometry) -> WaveletTransportFile {
        let layout = CubemapLayout::new(meta.resolution).expect("validated settings");
        let settings = &meta.bake;
        let transport = SparseTransport::from_rows(
            layout,
            &self.rows,
            settings.block_size,
            settings.quantization,
        );
        drop(self.rows);
        let indirect = self.indirect.map(|rgb| {
            SparseTransport::from_rows(layout, &rgb, settings.block_size, settings.quantization)
        });
        let geometry = geometry.with_coverage(self.coverage);
        WaveletTransportFile {
            meta,
            geometry,
            tints: self.tints,
            transport,
            indirect,
        }
    }
}

/// Bakes the rows of the receivers in `receivers` (a sub-range of the spec's) with their tints,
/// coverage and ray count. The whole range gives the rows of [`bake_wavelet`]; any partition of it into
/// ranges gives the same rows, bit for bit (each receiver's random stream depends only on the seed
/// and its index). Ranges other than the whole must pass [`check_shardable`]. Adaptive refinement
/// is [`bake_wavelet`]'s alone.
pub fn bake_range(
    scene: &Scene,
    spec: &ReceiverSpec,
    settings: &BakeSettings,
    receivers: std::ops::Range<usize>,
    progress: &ProgressBar,
) -> Result<RangeRows, BakeError> {
    let layout = check_bake(scene, spec, settings)?;
    let count = spec.receiver_count(scene);
    if receivers.start > receivers.end || receivers.end > count {
        return Err(BakeError::Settings(format!(
            "receivers {}..{} outside the scene's {count}",
            receivers.start, receivers.end
        )));
    }
    if receivers != (0..count) || settings.adaptive_vertices.is_some() {
        check_shardable(spec, settings)?;
    }
    let first = receivers.start;
    let n = receivers.len();
    let indirect_truncation = settings.indirect_truncation.unwrap_or(settings.truncation);
    type Rows = Vec<std::sync::Mutex<Vec<(u32, f32)>>>;
    let empty = |n: usize| -> Rows { (0..n).map(|_| Default::default()).collect() };
    let (rows, indirect) = (empty(n), empty(n * 3));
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
        receivers,
        progress,
        &RowSinks {
            direct: &|r, row| {
                *rows[r - first].lock().unwrap() = compress_row(layout, row, settings.truncation);
            },
            indirect: &|r, c, row| {
                *indirect[(r - first) * 3 + c].lock().unwrap() =
                    compress_row(layout, row, indirect_truncation);
            },
        },
    );
    let rows: Vec<Vec<(u32, f32)>> = rows.into_iter().map(|m| m.into_inner().unwrap()).collect();
    let indirect = coloured.then(|| {
        let channels: Vec<Vec<(u32, f32)>> = indirect
            .into_iter()
            .map(|m| m.into_inner().unwrap())
            .collect();
        channels
            .par_chunks(3)
            .map(|c| merge_channels([&c[0], &c[1], &c[2]]))
            .collect()
    });
    Ok(RangeRows {
        rows,
        indirect,
        tints,
        coverage,
        rays,
        shared_rays,
    })
}

/// Merges one receiver's three truncated channel rows (indices ascending) into an RGB row: a
/// coefficient is stored when any channel kept it, the other channels holding 0 there.
fn merge_channels(channels: [&[(u32, f32)]; 3]) -> Vec<(u32, [f32; 3])> {
    let mut out: Vec<(u32, [f32; 3])> = Vec::new();
    let mut at = [0usize; 3];
    loop {
        let next = (0..3)
            .filter_map(|c| channels[c].get(at[c]).map(|e| e.0))
            .min();
        let Some(i) = next else { return out };
        let mut rgb = [0f32; 3];
        for c in 0..3 {
            if let Some(&(j, v)) = channels[c].get(at[c]) {
                if j == i {
                    rgb[c] = v;
                    at[c] += 1;
                }
            }
        }
        out.push((i, rgb));
    }
}
