//! Sharded bakes: one bake cut into contiguous ranges of receivers, each baked apart (the pods of a
//! Kubernetes Indexed Job, or processes on one machine) into a *part file*, and merged into the
//! transport file a single bake writes, byte for byte apart from the header's `bake_seconds` (the
//! merged file's is the parts' sum, machine time rather than wall time).
//!
//! This works because the bake is deterministic per receiver (each receiver's random stream depends
//! only on the seed and its index) and a part stores its receivers' rows *before* they are cut into
//! blocks and quantized: a block's 16-bit scales depend on every receiver of the block, which may
//! span parts, so the merge quantizes (the triple-product mode quantizes per row, which the merge
//! repeats identically). Not every bake can be cut: see [`crate::bake::check_shardable`].
//!
//! Shard `i/n` of `R` receivers bakes receivers `⌊iR/n⌋ .. ⌊(i+1)R/n⌋`: the parts are disjoint and
//! cover every receiver, and their sizes differ by at most one.
//!
//! # Part file
//! ```text
//! magic      8 bytes  "RLPART\0\0"
//! version    u32      PartFile::VERSION
//! header_len u32      bytes of the JSON header
//! header     JSON     PartMeta: mode, shard, the part's receiver range, and the whole bake's
//!                     TransportMeta (receivers: all of them; bake_seconds and rays: this part's)
//! payload    arrays   geometry: vertices: positions, normals (f32 ×3), triangles (u32 ×3), vertex
//!                     materials (u16; triple mode, else empty); pixels: the camera (JSON bytes)
//!                     tints (f32 ×3, the part's receivers; empty in the triple mode)
//!                     coverage (f32, the part's pixels; empty for vertices)
//!                     rows: offsets (u64, receivers + 1), coefficient indices (u32), values (f32);
//!                     the SH mode's dense rows hold every index of `0 .. terms(order)`
//!                     indirect flag (u32 array of one: 0 none, 1 present), then, if present, the
//!                     RGB rows: offsets (u64), indices (u32), values (f32 ×3, red, green, blue)
//!                     the SH mode with a glossy order only: the part's vertices' packed glossy
//!                     matrices (f32), vertex after vertex (the vertex materials above then hold
//!                     every vertex's, as in the triple mode)
//! checksum   u32      CRC-32 (IEEE) of every byte before it
//! ```

use std::ops::Range;
use std::path::Path;
use std::time::Instant;

use indicatif::ProgressBar;
use protocol::{Camera, CubemapLayout};
use serde::{Deserialize, Serialize};

use crate::bake::{self, BakeError, BakeSettings, RangeRows, ReceiverSpec};
use crate::mesh::Scene;
use crate::sh::bake::ShRows;
use crate::sh::glossy::{packed_len, MAX_GLOSSY_ORDER};
use crate::sh::{GlossyTransfer, ShTransportFile};
use crate::transport::{
    open, put, read_file, seal, triples, write_atomic, Reader, ReceiverGeometry, ReceiverKind,
    TransportError, TransportMeta,
};
use crate::triple::{TripleTransportFile, VisibilityRows};
use crate::wavelet::WaveletTransportFile;
use protocol::sh::{check_order, terms};

/// One of `count` equal parts, `index` counted from 0; written `index/count`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Shard {
    /// Which part, `0 .. count`.
    pub index: u32,
    /// How many parts.
    pub count: u32,
}

/// The most parts one bake (or one catalogue) may be cut into.
pub const MAX_SHARDS: u32 = 4096;

impl Shard {
    /// The whole: one part of one.
    pub const WHOLE: Shard = Shard { index: 0, count: 1 };

    /// The part of `0 .. total` this shard takes: `⌊index·total/count⌋ .. ⌊(index+1)·total/count⌋`.
    pub fn range(self, total: usize) -> Range<usize> {
        let at = |i: u32| (i as u128 * total as u128 / self.count as u128) as usize;
        at(self.index)..at(self.index + 1)
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl std::str::FromStr for Shard {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || {
            format!(
                "shard {s:?}: expected INDEX/COUNT with 0 ≤ INDEX < COUNT ≤ {MAX_SHARDS}, e.g. 0/4"
            )
        };
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let (index, count): (u32, u32) = (
            i.trim().parse().map_err(|_| bad())?,
            n.trim().parse().map_err(|_| bad())?,
        );
        if count == 0 || count > MAX_SHARDS || index >= count {
            return Err(bad());
        }
        Ok(Shard { index, count })
    }
}

/// Which transport a part belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PartMode {
    /// A wavelet-mode transport file ([`WaveletTransportFile`]).
    Wavelet,
    /// A triple-product transport file ([`TripleTransportFile`]).
    Triple,
    /// An SH transport file of this order ([`ShTransportFile`]; shadowed), with glossy transfer
    /// matrices where `glossy_order` is set. Its dense rows are stored as every `(index, value)`
    /// of `0 .. terms(order)`.
    Sh {
        /// The SH order `L`.
        order: u32,
        /// The order of the glossy transfer matrices baked beside the rows (vertex receivers,
        /// direct light: [`crate::sh::glossy`]), if any. Absent from the header when there are
        /// none, so such parts read as they did before glossy parts existed.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        glossy_order: Option<u32>,
    },
}

impl PartMode {
    fn name(self) -> String {
        match self {
            PartMode::Wavelet => "wavelet".into(),
            PartMode::Triple => "triple".into(),
            PartMode::Sh {
                order,
                glossy_order: None,
            } => format!("SH order {order}"),
            PartMode::Sh {
                order,
                glossy_order: Some(g),
            } => format!("SH order {order} with glossy matrices of order {g}"),
        }
    }

    /// Whether its parts hold one tint per receiver (the triple mode's tints are the materials').
    fn tinted(self) -> bool {
        !matches!(self, PartMode::Triple)
    }
}

/// The JSON header of a part file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PartMeta {
    /// The mode of the transport the parts make.
    pub mode: PartMode,
    /// Which part.
    pub shard: Shard,
    /// The part's first receiver (global index).
    pub first_receiver: u32,
    /// The part's receivers.
    pub receivers: u32,
    /// Of this part's rays, those of the vertex pre-pass that every part of a pixel bake with
    /// interreflection traces alike (0 otherwise): the merge counts them once.
    pub shared_rays: u64,
    /// The whole bake's header: `receivers` counts every part's; `bake_seconds` and `rays` are this
    /// part's.
    pub bake: TransportMeta,
}

/// One part of a sharded bake, in memory.
#[derive(Clone, Debug, PartialEq)]
pub struct PartFile {
    /// Header.
    pub meta: PartMeta,
    /// The whole bake's receiver geometry (pixel receivers: the camera; coverage is in `rows`).
    pub geometry: ReceiverGeometry,
    /// The triple mode, and the SH mode with glossy matrices: every vertex's material (indices
    /// into the header's materials); empty otherwise.
    pub vertex_material: Vec<u16>,
    /// The SH mode with glossy matrices: the part's vertices' packed matrices
    /// ([`GlossyTransfer::values`] of its receiver range); empty otherwise.
    pub glossy: Vec<f32>,
    /// The part's receivers' rows, tints (wavelet mode) and coverage (pixel receivers).
    pub rows: RangeRows,
}

/// Bakes shard `shard` of `scene`'s transport for `spec` in `mode` (the triple mode takes vertex
/// receivers only). Refused where [`bake::check_shardable`] refuses, and wherever a whole bake of
/// the same settings would be.
pub fn bake_part(
    scene: &Scene,
    spec: &ReceiverSpec,
    settings: &BakeSettings,
    mode: PartMode,
    shard: Shard,
    progress: &ProgressBar,
) -> Result<PartFile, BakeError> {
    bake::check_shardable(spec, settings)?;
    let start = Instant::now();
    let total = spec.receiver_count(scene);
    let range = shard.range(total);
    let (rows, vertex_material, glossy) = match mode {
        PartMode::Wavelet => (
            crate::wavelet::bake_range(scene, spec, settings, range.clone(), progress)?,
            Vec::new(),
            Vec::new(),
        ),
        PartMode::Triple => {
            if *spec != ReceiverSpec::Vertices {
                return Err(BakeError::Settings(
                    "the triple-product mode bakes vertex receivers only".into(),
                ));
            }
            let (rows, rays) =
                crate::triple::bake::visibility_range(scene, settings, range.clone(), progress)?;
            (
                RangeRows {
                    rows,
                    indirect: None,
                    tints: Vec::new(),
                    coverage: None,
                    rays,
                    shared_rays: 0,
                },
                scene.mesh.vertex_material.clone(),
                Vec::new(),
            )
        }
        PartMode::Sh {
            order,
            glossy_order,
        } => {
            let rows =
                crate::sh::bake::sh_range(scene, spec, settings, order, range.clone(), progress)?;
            let (vertex_material, glossy) = match glossy_order {
                None => (Vec::new(), Vec::new()),
                Some(g) => {
                    if *spec != ReceiverSpec::Vertices {
                        return Err(BakeError::Settings(
                            "glossy transfer matrices are baked for vertex receivers only".into(),
                        ));
                    }
                    // As `relight bake --glossy-order` bakes them: direct light only.
                    let direct = BakeSettings {
                        bounces: 0,
                        ..settings.clone()
                    };
                    let values = crate::sh::glossy::glossy_range(
                        scene,
                        &direct,
                        g,
                        range.clone(),
                        progress,
                    )?;
                    (scene.mesh.vertex_material.clone(), values)
                }
            };
            (sh_part_rows(rows), vertex_material, glossy)
        }
    };
    let geometry = bake::receiver_geometry(scene, spec);
    Ok(PartFile {
        meta: PartMeta {
            mode,
            shard,
            first_receiver: range.start as u32,
            receivers: range.len() as u32,
            shared_rays: rows.shared_rays,
            bake: bake::meta(scene, spec, settings, total, start, rows.rays),
        },
        geometry,
        vertex_material,
        glossy,
        rows,
    })
}

/// An SH part's rows as the part file stores them: every coefficient, dense.
fn sh_part_rows(rows: ShRows) -> RangeRows {
    let pairs = |row: &[f32]| -> Vec<(u32, f32)> {
        row.iter()
            .enumerate()
            .map(|(i, &v)| (i as u32, v))
            .collect()
    };
    RangeRows {
        rows: rows.direct.iter().map(|r| pairs(r)).collect(),
        indirect: rows.indirect.map(|rgb| {
            rgb.iter()
                .map(|planar| {
                    let t = planar.len() / 3;
                    (0..t)
                        .map(|i| (i as u32, [planar[i], planar[t + i], planar[2 * t + i]]))
                        .collect()
                })
                .collect()
        }),
        tints: rows.tints,
        coverage: rows.coverage,
        rays: rows.rays,
        shared_rays: rows.shared_rays,
    }
}

/// The dense SH rows of merged part rows (each checked on reading to hold every coefficient).
fn sh_rows(rows: RangeRows) -> ShRows {
    ShRows {
        direct: rows
            .rows
            .into_iter()
            .map(|r| r.into_iter().map(|(_, v)| v).collect())
            .collect(),
        indirect: rows.indirect.map(|rgb| {
            rgb.into_iter()
                .map(|r| (0..3).flat_map(|c| r.iter().map(move |e| e.1[c])).collect())
                .collect()
        }),
        tints: rows.tints,
        coverage: rows.coverage,
        rays: rows.rays,
        shared_rays: rows.shared_rays,
    }
}

impl PartFile {
    /// Magic bytes.
    pub const MAGIC: [u8; 8] = *b"RLPART\0\0";
    /// Format version this build writes and reads.
    pub const VERSION: u32 = 1;

    /// The receivers this part holds.
    pub fn receiver_range(&self) -> Range<usize> {
        let first = self.meta.first_receiver as usize;
        first..first + self.meta.receivers as usize
    }

    /// Serializes the whole file.
    pub fn to_bytes(&self) -> Vec<u8> {
        let header = serde_json::to_vec(&self.meta).expect("meta serializes");
        let mut out = Vec::new();
        match &self.geometry {
            ReceiverGeometry::Vertices {
                positions,
                normals,
                triangles,
            } => {
                put(
                    &mut out,
                    positions.as_flattened().iter().copied(),
                    f32::to_le_bytes,
                );
                put(
                    &mut out,
                    normals.as_flattened().iter().copied(),
                    f32::to_le_bytes,
                );
                put(
                    &mut out,
                    triangles.as_flattened().iter().copied(),
                    u32::to_le_bytes,
                );
                put(
                    &mut out,
                    self.vertex_material.iter().copied(),
                    u16::to_le_bytes,
                );
            }
            ReceiverGeometry::Pixels { camera, .. } => put(
                &mut out,
                serde_json::to_vec(camera).unwrap().into_iter(),
                |b: u8| [b],
            ),
        }
        let rows = &self.rows;
        put(
            &mut out,
            rows.tints.as_flattened().iter().copied(),
            f32::to_le_bytes,
        );
        put(
            &mut out,
            rows.coverage.as_deref().unwrap_or(&[]).iter().copied(),
            f32::to_le_bytes,
        );
        write_rows(&mut out, &rows.rows);
        match &rows.indirect {
            None => put(&mut out, [0u32].into_iter(), u32::to_le_bytes),
            Some(rgb) => {
                put(&mut out, [1u32].into_iter(), u32::to_le_bytes);
                write_rows(&mut out, rgb);
            }
        }
        if let PartMode::Sh {
            glossy_order: Some(_),
            ..
        } = self.meta.mode
        {
            put(&mut out, self.glossy.iter().copied(), f32::to_le_bytes);
        }
        seal(Self::MAGIC, Self::VERSION, &header, &out)
    }

    /// Writes atomically (a temporary file beside `path`, synced, renamed into place).
    pub fn write(&self, path: &Path) -> Result<(), TransportError> {
        write_atomic(path, &self.to_bytes())
    }

    /// Reads and fully validates a file.
    pub fn read(path: &Path) -> Result<Self, TransportError> {
        read_file(path, Self::from_bytes)
    }

    /// Parses and validates bytes; `name` is used in messages.
    pub fn from_bytes(bytes: &[u8], name: &str) -> Result<Self, TransportError> {
        open(bytes, Self::MAGIC, Self::VERSION, name)?.parse(read_payload)
    }
}

/// A row entry the part file stores: a coefficient index and one or three values.
trait PartEntry: Sized + Copy {
    const CHANNELS: usize;
    fn index(&self) -> u32;
    fn values(&self) -> impl Iterator<Item = f32>;
    fn from_values(index: u32, values: &[f32]) -> Self;
}

impl PartEntry for (u32, f32) {
    const CHANNELS: usize = 1;
    fn index(&self) -> u32 {
        self.0
    }
    fn values(&self) -> impl Iterator<Item = f32> {
        std::iter::once(self.1)
    }
    fn from_values(index: u32, values: &[f32]) -> Self {
        (index, values[0])
    }
}

impl PartEntry for (u32, [f32; 3]) {
    const CHANNELS: usize = 3;
    fn index(&self) -> u32 {
        self.0
    }
    fn values(&self) -> impl Iterator<Item = f32> {
        self.1.into_iter()
    }
    fn from_values(index: u32, values: &[f32]) -> Self {
        (index, [values[0], values[1], values[2]])
    }
}

fn write_rows<E: PartEntry>(out: &mut Vec<u8>, rows: &[Vec<E>]) {
    let offsets = std::iter::once(0u64).chain(rows.iter().scan(0u64, |at, r| {
        *at += r.len() as u64;
        Some(*at)
    }));
    put(
        out,
        offsets.collect::<Vec<_>>().into_iter(),
        u64::to_le_bytes,
    );
    let entries: usize = rows.iter().map(Vec::len).sum();
    put(
        out,
        rows.iter()
            .flatten()
            .map(E::index)
            .collect::<Vec<_>>()
            .into_iter(),
        u32::to_le_bytes,
    );
    let mut values = Vec::with_capacity(entries * E::CHANNELS);
    values.extend(rows.iter().flatten().flat_map(E::values));
    put(out, values.into_iter(), f32::to_le_bytes);
}

fn read_rows<E: PartEntry>(
    r: &mut Reader,
    what: &str,
    receivers: usize,
    coefficients: usize,
) -> Result<Vec<Vec<E>>, String> {
    let offsets = r.array(&format!("{what} offsets"), u64::from_le_bytes)?;
    let indices = r.u32s(&format!("{what} indices"))?;
    let values = r.f32s(&format!("{what} values"))?;
    if offsets.len() != receivers + 1
        || offsets[0] != 0
        || offsets.windows(2).any(|w| w[0] > w[1])
        || offsets[receivers] != indices.len() as u64
        || values.len() != indices.len() * E::CHANNELS
    {
        return Err(format!("{what}: inconsistent rows"));
    }
    let mut rows = Vec::with_capacity(receivers);
    for w in offsets.windows(2) {
        let (a, b) = (w[0] as usize, w[1] as usize);
        let row = &indices[a..b];
        if row.windows(2).any(|p| p[0] >= p[1]) || row.iter().any(|&i| i as usize >= coefficients) {
            return Err(format!(
                "{what}: coefficient indices out of order or out of range"
            ));
        }
        if values[a * E::CHANNELS..b * E::CHANNELS]
            .iter()
            .any(|v| !v.is_finite())
        {
            return Err(format!("{what}: non-finite value"));
        }
        rows.push(
            row.iter()
                .enumerate()
                .map(|(k, &i)| {
                    let at = (a + k) * E::CHANNELS;
                    E::from_values(i, &values[at..at + E::CHANNELS])
                })
                .collect(),
        );
    }
    Ok(rows)
}

fn read_payload(meta: PartMeta, r: &mut Reader) -> Result<PartFile, String> {
    let whole = &meta.bake;
    let layout = CubemapLayout::new(whole.resolution).map_err(|e| e.to_string())?;
    let total = whole.receivers as usize;
    if meta.shard.count == 0
        || meta.shard.count > MAX_SHARDS
        || meta.shard.index >= meta.shard.count
    {
        return Err(format!("shard {} is not a part of a whole", meta.shard));
    }
    let expected = meta.shard.range(total);
    let range =
        meta.first_receiver as usize..meta.first_receiver as usize + meta.receivers as usize;
    if range != expected {
        return Err(format!(
            "shard {} of {total} receivers holds receivers {}..{}, not {}..{}",
            meta.shard, range.start, range.end, expected.start, expected.end
        ));
    }
    let n = range.len();
    let (geometry, vertex_material) = match whole.receiver_kind {
        ReceiverKind::Vertices => {
            let positions = triples(r.f32s("positions")?, "positions")?;
            let normals = triples(r.f32s("normals")?, "normals")?;
            let triangles = triples(r.u32s("triangles")?, "triangles")?;
            let materials = r.array("vertex materials", u16::from_le_bytes)?;
            crate::transport::check_vertex_geometry(&positions, &normals, &triangles, total)?;
            let expected = match meta.mode {
                PartMode::Triple
                | PartMode::Sh {
                    glossy_order: Some(_),
                    ..
                } => total,
                PartMode::Wavelet | PartMode::Sh { .. } => 0,
            };
            if materials.len() != expected
                || materials
                    .iter()
                    .any(|&m| m as usize >= whole.materials.len())
            {
                return Err("vertex materials do not match the mode or the materials".into());
            }
            (
                ReceiverGeometry::Vertices {
                    positions,
                    normals,
                    triangles,
                },
                materials,
            )
        }
        ReceiverKind::Pixels => {
            if meta.mode == PartMode::Triple {
                return Err("the triple-product mode has vertex receivers only".into());
            }
            if let PartMode::Sh {
                glossy_order: Some(_),
                ..
            } = meta.mode
            {
                return Err("glossy transfer of pixel receivers".into());
            }
            let json = r.array("camera", |b: [u8; 1]| b[0])?;
            let camera: Camera =
                serde_json::from_slice(&json).map_err(|e| format!("camera: {e}"))?;
            if (camera.width as usize) * (camera.height as usize) != total {
                return Err(format!(
                    "camera {}x{} for {total} pixel receivers",
                    camera.width, camera.height
                ));
            }
            (
                ReceiverGeometry::Pixels {
                    camera,
                    coverage: Vec::new(),
                },
                Vec::new(),
            )
        }
    };
    let tints = triples(r.f32s("tints")?, "tints")?;
    let expected_tints = if meta.mode.tinted() { n } else { 0 };
    if tints.len() != expected_tints {
        return Err(format!("{} tints for {n} receivers", tints.len()));
    }
    crate::transport::check_tints(&tints)?;
    let coverage = r.f32s("coverage")?;
    let coverage = match whole.receiver_kind {
        ReceiverKind::Pixels => {
            if coverage.len() != n || coverage.iter().any(|c| !(0.0..=1.0).contains(c)) {
                return Err(format!(
                    "{} coverage values for {n} pixels, or outside [0, 1]",
                    coverage.len()
                ));
            }
            Some(coverage)
        }
        ReceiverKind::Vertices if coverage.is_empty() => None,
        ReceiverKind::Vertices => return Err("coverage for vertex receivers".into()),
    };
    let coefficients = match meta.mode {
        PartMode::Sh { order, .. } => {
            check_order(order).map_err(|e| e.to_string())?;
            terms(order)
        }
        PartMode::Wavelet | PartMode::Triple => layout.texel_count(),
    };
    let rows: Vec<Vec<(u32, f32)>> = read_rows(r, "rows", n, coefficients)?;
    let indirect = match r.u32s("indirect flag")?[..] {
        [0] => None,
        [1] if meta.mode.tinted() => Some(read_rows(r, "indirect rows", n, coefficients)?),
        _ => return Err("bad indirect flag".into()),
    };
    // SH rows are dense (every coefficient of the order, in order) and within what an SH file
    // holds, so that the merge writes a file that reads.
    if matches!(meta.mode, PartMode::Sh { .. }) {
        let dense = |len: usize| len == coefficients;
        if !rows.iter().all(|r| dense(r.len()))
            || !indirect.iter().flatten().all(|r| dense(r.len()))
        {
            return Err(format!("SH rows without all {coefficients} coefficients"));
        }
        let bound = crate::sh::file::MAX_TRANSFER;
        let within = |v: f32| (-bound..=bound).contains(&v);
        if !rows.iter().flatten().all(|e: &(u32, f32)| within(e.1))
            || !indirect
                .iter()
                .flatten()
                .flatten()
                .all(|e: &(u32, [f32; 3])| e.1.into_iter().all(within))
        {
            return Err(format!("an SH transfer value beyond ±{bound:e}"));
        }
    }
    // Glossy matrices within what an SH file holds, as the rows are.
    let glossy = match meta.mode {
        PartMode::Sh {
            glossy_order: Some(order),
            ..
        } => {
            if order > MAX_GLOSSY_ORDER {
                return Err(format!(
                    "glossy order {order} above the maximum of {MAX_GLOSSY_ORDER}"
                ));
            }
            let values = r.f32s("glossy transfer")?;
            if values.len() != n * packed_len(order) {
                return Err(format!(
                    "glossy transfer: {} values for {n} vertices at order {order}",
                    values.len()
                ));
            }
            let bound = crate::sh::file::MAX_TRANSFER;
            if !values.iter().all(|v| (-bound..=bound).contains(v)) {
                return Err(format!(
                    "glossy transfer: a value is not finite or beyond ±{bound:e}"
                ));
            }
            values
        }
        _ => Vec::new(),
    };
    let (rays, shared_rays) = (whole.rays, meta.shared_rays);
    if shared_rays > rays {
        return Err(format!("{shared_rays} shared rays of {rays}"));
    }
    Ok(PartFile {
        meta,
        geometry,
        vertex_material,
        glossy,
        rows: RangeRows {
            rows,
            indirect,
            tints,
            coverage,
            rays,
            shared_rays,
        },
    })
}

/// Why parts could not be merged. Every part is read and checked (checksum, structure) first.
#[derive(Debug, thiserror::Error)]
pub enum MergeError {
    /// A part could not be read, or is damaged.
    #[error(transparent)]
    Part(#[from] TransportError),
    /// Nothing to merge.
    #[error("no part files given")]
    NoParts,
    /// A part of another bake: another scene or version of it, other settings, mode or cut.
    #[error("{path} is not a part of the same bake as {reference}: {what}")]
    Foreign {
        path: String,
        reference: String,
        what: String,
    },
    /// Two parts claim the same shard.
    #[error("{first} and {second} are both shard {shard}")]
    Duplicate {
        shard: Shard,
        first: String,
        second: String,
    },
    /// Shards of the cut are not among the parts.
    #[error("{} of {count} shards missing: {}", missing.len(), missing.iter().map(|i| format!("{i}/{count}")).collect::<Vec<_>>().join(", "))]
    Missing { count: u32, missing: Vec<u32> },
}

/// A merged transport file of either mode.
#[derive(Clone, Debug, PartialEq)]
pub enum Merged {
    /// The wavelet mode's.
    Wavelet(WaveletTransportFile),
    /// The triple-product mode's.
    Triple(TripleTransportFile),
    /// The SH mode's.
    Sh(ShTransportFile),
}

impl Merged {
    /// The header.
    pub fn meta(&self) -> &TransportMeta {
        match self {
            Merged::Wavelet(f) => &f.meta,
            Merged::Triple(f) => &f.meta,
            Merged::Sh(f) => &f.meta,
        }
    }

    /// Writes atomically.
    pub fn write(&self, path: &Path) -> Result<(), TransportError> {
        match self {
            Merged::Wavelet(f) => f.write(path),
            Merged::Triple(f) => f.write(path),
            Merged::Sh(f) => f.write(path),
        }
    }
}

/// How `part` differs from `reference` as a part of one bake, if it does.
fn difference(part: &PartFile, reference: &PartFile) -> Option<String> {
    let (a, b) = (&part.meta, &reference.meta);
    if a.bake.scene != b.bake.scene {
        return Some(format!("scene {:?}, not {:?}", a.bake.scene, b.bake.scene));
    }
    if a.bake.scene_hash != b.bake.scene_hash {
        return Some(format!(
            "baked from another version of the scene (hash {}, not {})",
            a.bake.scene_hash, b.bake.scene_hash
        ));
    }
    if a.mode != b.mode {
        return Some(format!("{} mode, not {}", a.mode.name(), b.mode.name()));
    }
    if a.bake.receiver_kind != b.bake.receiver_kind || a.bake.receivers != b.bake.receivers {
        return Some(format!(
            "{} {:?} receivers, not {} {:?}",
            a.bake.receivers, a.bake.receiver_kind, b.bake.receivers, b.bake.receiver_kind
        ));
    }
    if a.bake.bake != b.bake.bake {
        return Some("baked with other settings".into());
    }
    if a.shard.count != b.shard.count {
        return Some(format!(
            "one of {} parts, not {}",
            a.shard.count, b.shard.count
        ));
    }
    let normalized = |m: &TransportMeta| TransportMeta {
        bake_seconds: 0.0,
        rays: 0,
        ..m.clone()
    };
    if normalized(&a.bake) != normalized(&b.bake)
        || part.geometry != reference.geometry
        || part.vertex_material != reference.vertex_material
        || part.rows.indirect.is_some() != reference.rows.indirect.is_some()
        || part.meta.shared_rays != reference.meta.shared_rays
    {
        return Some("a different header or geometry".into());
    }
    None
}

/// Merges the parts of one sharded bake, given with the names their errors use, into the transport
/// file a single bake writes: every shard of the cut exactly once, all of the same bake.
pub fn merge(parts: Vec<(String, PartFile)>) -> Result<Merged, MergeError> {
    let Some((reference_name, reference)) = parts.first() else {
        return Err(MergeError::NoParts);
    };
    for (name, part) in &parts[1..] {
        if let Some(what) = difference(part, reference) {
            return Err(MergeError::Foreign {
                path: name.clone(),
                reference: reference_name.clone(),
                what,
            });
        }
    }
    let count = reference.meta.shard.count;
    let mut slots: Vec<Option<(String, PartFile)>> = (0..count).map(|_| None).collect();
    for (name, part) in parts {
        let slot = &mut slots[part.meta.shard.index as usize];
        if let Some((first, _)) = slot {
            return Err(MergeError::Duplicate {
                shard: part.meta.shard,
                first: first.clone(),
                second: name,
            });
        }
        *slot = Some((name, part));
    }
    let missing: Vec<u32> = (0..count)
        .filter(|&i| slots[i as usize].is_none())
        .collect();
    if !missing.is_empty() {
        return Err(MergeError::Missing { count, missing });
    }
    let parts: Vec<PartFile> = slots.into_iter().map(|s| s.unwrap().1).collect();
    let mut meta = parts[0].meta.bake.clone();
    meta.bake_seconds = parts.iter().map(|p| p.meta.bake.bake_seconds).sum();
    // The vertex pre-pass every part repeated counts once: the rays a single bake traces.
    meta.rays = parts[0].meta.shared_rays
        + parts
            .iter()
            .map(|p| p.meta.bake.rays - p.meta.shared_rays)
            .sum::<u64>();
    let mode = parts[0].meta.mode;
    let geometry = parts[0].geometry.clone();
    let vertex_material = parts[0].vertex_material.clone();
    let coloured = parts[0].rows.indirect.is_some();
    let pixels = matches!(geometry, ReceiverGeometry::Pixels { .. });
    let mut all = RangeRows {
        rows: Vec::with_capacity(meta.receivers as usize),
        indirect: coloured.then(Vec::new),
        tints: Vec::new(),
        coverage: pixels.then(Vec::new),
        rays: meta.rays,
        shared_rays: 0,
    };
    let mut glossy = Vec::new();
    for part in parts {
        glossy.extend(part.glossy);
        let r = part.rows;
        all.rows.extend(r.rows);
        all.tints.extend(r.tints);
        if let (Some(out), Some(rgb)) = (&mut all.indirect, r.indirect) {
            out.extend(rgb);
        }
        if let (Some(out), Some(c)) = (&mut all.coverage, r.coverage) {
            out.extend(c);
        }
    }
    Ok(match mode {
        PartMode::Wavelet => Merged::Wavelet(all.assemble(meta, geometry)),
        PartMode::Sh {
            order,
            glossy_order,
        } => {
            let mut file = sh_rows(all).assemble(meta, order, geometry);
            file.glossy = glossy_order.map(|order| GlossyTransfer {
                order,
                vertex_material,
                values: glossy,
            });
            Merged::Sh(file)
        }
        PartMode::Triple => {
            let layout = CubemapLayout::new(meta.resolution).expect("checked on read");
            let ReceiverGeometry::Vertices {
                positions,
                normals,
                triangles,
            } = geometry
            else {
                unreachable!("triple parts are checked to hold vertices")
            };
            Merged::Triple(TripleTransportFile {
                meta,
                positions,
                normals,
                triangles,
                vertex_material,
                visibility: VisibilityRows::from_rows(layout, &all.rows),
            })
        }
    })
}

/// Reads every part file and merges them ([`merge`]).
pub fn merge_files(paths: &[impl AsRef<Path>]) -> Result<Merged, MergeError> {
    let parts = paths
        .iter()
        .map(|p| {
            let p = p.as_ref();
            Ok((p.display().to_string(), PartFile::read(p)?))
        })
        .collect::<Result<Vec<_>, TransportError>>()?;
    merge(parts)
}

#[cfg(test)]
mod tests;
