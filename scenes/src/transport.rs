//! Sparse light transport, receivers, and the versioned container every Relight file shares.
//!
//! # The matrix
//! Transport maps lighting coefficients to receiver radiance:
//! `radiance_r = tint_r ⊙ Σ_i T_ri L_i + Σ_i B_ri ⊙ L_i`
//! (`L_i` RGB Haar coefficients of texel radiance; `T_ri` the Haar transform of receiver `r`'s direct
//! texel transport `∫_texel f V cos dω`, scalar; `tint_r` RGB; `B_ri` the optional per-channel
//! transport of light that bounced off coloured surfaces, see
//! [`crate::wavelet::WaveletTransportFile::indirect`]). A [`SparseTransport`] holds either kind: one
//! value per entry (scalar) or three (RGB, one per channel). Receivers are split into blocks of at
//! most 65,536; each block stores its entries **column-major** (by lighting coefficient), so
//! relighting with `n` lighting terms reads exactly `n` columns per block and nothing else, and
//! accumulates into a block-sized buffer that stays in cache. The wavelet mode's matrices and the
//! in–out mode's factor matrix are of this kind.
//!
//! # The container (little-endian)
//! ```text
//! magic      8 bytes  the file's kind (KINDS lists them)
//! version    u32      the kind's format version
//! header_len u32      bytes of the JSON header
//! header     JSON     the kind's header (a TransportMeta, alone or inside it)
//! payload    arrays   each a u64 element count followed by the elements (see put)
//! checksum   u32      CRC-32 (IEEE) of every byte before it
//! ```
//! Files are written to a temporary file beside the target and renamed into place. Each mode's
//! file (`crate::wavelet::file`, `crate::triple::file`, `crate::sh::file`, `crate::inout::file`)
//! says what its payload holds.

use std::io::Write;
use std::path::Path;

use protocol::{Camera, CubemapLayout};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// How transport values are stored.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Quantization {
    /// 32-bit floats (exact).
    F32,
    /// 16-bit signed codes with one scale per block column: `value = code · scale`, relative error at
    /// most `1/65534` of the column's largest entry.
    I16,
}

/// Which Haar coefficients of a transport row are kept.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind", content = "value")]
pub enum Truncation {
    /// Keep every non-zero coefficient.
    None,
    /// Drop coefficients of magnitude below this (transport units, sr).
    Threshold(f32),
    /// Keep the k largest coefficients of each row.
    TopK(u32),
}

impl std::str::FromStr for Truncation {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s == "none" {
            return Ok(Truncation::None);
        }
        let (kind, v) = s
            .split_once(':')
            .ok_or_else(|| format!("truncation {s:?}: expected none, threshold:X or topk:K"))?;
        match kind {
            "threshold" => v
                .parse::<f32>()
                .ok()
                .filter(|x| x.is_finite() && *x >= 0.0)
                .map(Truncation::Threshold),
            "topk" => v
                .parse::<u32>()
                .ok()
                .filter(|&k| k > 0)
                .map(Truncation::TopK),
            _ => None,
        }
        .ok_or_else(|| {
            format!("truncation {s:?}: expected none, threshold:X (X ≥ 0) or topk:K (K > 0)")
        })
    }
}

impl Truncation {
    /// Applies the rule to a dense Haar row, returning `(index, value)` of the kept coefficients in
    /// index order.
    pub fn apply(self, row: &[f32]) -> Vec<(u32, f32)> {
        let nonzero = row
            .iter()
            .enumerate()
            .filter(|(_, v)| **v != 0.0)
            .map(|(i, &v)| (i as u32, v));
        match self {
            Truncation::None => nonzero.collect(),
            Truncation::Threshold(t) => nonzero.filter(|(_, v)| v.abs() >= t).collect(),
            Truncation::TopK(k) => {
                let mut all: Vec<(u32, f32)> = nonzero.collect();
                if all.len() > k as usize {
                    all.select_nth_unstable_by(k as usize, |a, b| {
                        b.1.abs().total_cmp(&a.1.abs()).then(a.0.cmp(&b.0))
                    });
                    all.truncate(k as usize);
                    // Rows a bake keeps (the in–out mode's, K a vertex) must not hold the whole
                    // row's capacity: 48 KiB a row at 6×32².
                    all.shrink_to_fit();
                    all.sort_unstable_by_key(|e| e.0);
                }
                all
            }
        }
    }
}

/// Values of one block's entries, channel-planar: with `C` channels and `E` entries, channel `c` of
/// entry `k` is element `c · E + k` (so a run of consecutive receivers is contiguous in each
/// channel).
#[derive(Clone, Debug, PartialEq)]
pub enum BlockValues {
    /// Exact.
    F32(Vec<f32>),
    /// Quantized codes with one scale per column and channel.
    I16 {
        /// Per channel `c` and column `i`, element `c · 6N² + i`: the value of code 1.
        scales: Vec<f32>,
        /// Per channel and entry.
        codes: Vec<i16>,
    },
}

/// The transport of up to 65,536 consecutive receivers, column-major.
#[derive(Clone, Debug, PartialEq)]
pub struct TransportBlock {
    /// Global index of the block's first receiver.
    pub first_receiver: u32,
    /// Receivers in the block.
    pub receivers: u32,
    /// `column_offsets[i] .. column_offsets[i + 1]` are coefficient `i`'s entries (`6N² + 1` offsets).
    pub column_offsets: Vec<u32>,
    /// Per entry: receiver index within the block, ascending within a column.
    pub rows: Vec<u16>,
    /// Values per entry: 1 (scalar transport) or 3 (RGB transport, red, green, blue).
    pub channels: u32,
    /// Per entry and channel: the transport value.
    pub values: BlockValues,
    /// The rows again, as bit masks over groups of consecutive receivers (derived, never stored).
    pub groups: RowGroups,
}

/// Receivers per [`RowGroups`] group.
pub const GROUP: usize = 16;

/// Each column's rows as bit masks over aligned groups of [`GROUP`] consecutive receivers (group
/// `g` is receivers `16g .. 16g + 16`), so that relighting adds a group with one vector operation
/// per channel and reads no row index (most entries lie in long runs: neighbouring receivers see
/// the same light). Derived from [`TransportBlock::rows`] when a block is built or read.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RowGroups {
    /// `offsets[i] .. offsets[i + 1]` are column `i`'s groups, ascending.
    pub offsets: Vec<u32>,
    /// Per group: its index `g` (high 16 bits) and its mask (low 16 bits: bit `b` is receiver
    /// `16g + b`); the group's entries are the next `mask.count_ones()` of the column's entries,
    /// in receiver order. A mask is never zero.
    pub groups: Vec<u32>,
}

impl RowGroups {
    /// The groups of each column `column_offsets[i] .. column_offsets[i + 1]` of `rows` (ascending
    /// within a column).
    pub fn of(column_offsets: &[u32], rows: &[u16]) -> Self {
        let mut offsets = Vec::with_capacity(column_offsets.len());
        let mut groups: Vec<u32> = Vec::new();
        offsets.push(0);
        for w in column_offsets.windows(2) {
            let start = groups.len();
            for &r in &rows[w[0] as usize..w[1] as usize] {
                let (g, bit) = (r as u32 / GROUP as u32, 1u32 << (r as usize % GROUP));
                match groups[start..].last_mut() {
                    Some(last) if *last >> 16 == g => *last |= bit,
                    _ => groups.push(g << 16 | bit),
                }
            }
            offsets.push(groups.len() as u32);
        }
        Self { offsets, groups }
    }

    /// Column `i`'s groups as `(first receiver, mask)`.
    pub fn column(&self, i: usize) -> impl Iterator<Item = (usize, u32)> + '_ {
        self.groups[self.offsets[i] as usize..self.offsets[i + 1] as usize]
            .iter()
            .map(|&g| ((g >> 16) as usize * GROUP, g & 0xffff))
    }

    /// How many groups column `i` has.
    pub fn count(&self, i: usize) -> usize {
        (self.offsets[i + 1] - self.offsets[i]) as usize
    }
}

impl TransportBlock {
    /// Stored entries.
    pub fn entries(&self) -> usize {
        self.rows.len()
    }

    /// Whether column `i`'s groups average under two entries: relighting then reads its row
    /// indices instead of its groups.
    pub fn column_is_scattered(&self, i: usize) -> bool {
        let n = (self.column_offsets[i + 1] - self.column_offsets[i]) as usize;
        self.groups.count(i) * 2 > n
    }

    /// Column `i`'s entries, as a range of `rows` (and of each channel's values).
    pub fn column(&self, i: usize) -> std::ops::Range<usize> {
        self.column_offsets[i] as usize..self.column_offsets[i + 1] as usize
    }

    /// Bytes relighting reads for coefficient `i`: the column's values, its groups (4 bytes each)
    /// or, for a scattered column, its row indices (2 bytes each), and its value and group offsets.
    pub fn column_bytes(&self, i: usize) -> usize {
        let n = (self.column_offsets[i + 1] - self.column_offsets[i]) as usize;
        let per = match self.values {
            BlockValues::F32(_) => 4,
            BlockValues::I16 { .. } => 2,
        };
        let index = if self.column_is_scattered(i) {
            n * 2
        } else {
            self.groups.count(i) * 4
        };
        n * per * self.channels as usize + index + 16
    }
}

/// One entry of a sparse Haar row handed to [`SparseTransport::from_rows`]: `(coefficient, value)`
/// for scalar transport, `(coefficient, [r, g, b])` for RGB transport.
pub trait RowEntry: Sync {
    /// Values per entry.
    const CHANNELS: usize;
    /// The coefficient index.
    fn index(&self) -> u32;
    /// Channel `c`'s value.
    fn value(&self, c: usize) -> f32;
}

impl RowEntry for (u32, f32) {
    const CHANNELS: usize = 1;
    fn index(&self) -> u32 {
        self.0
    }
    fn value(&self, _: usize) -> f32 {
        self.1
    }
}

impl RowEntry for (u32, [f32; 3]) {
    const CHANNELS: usize = 3;
    fn index(&self) -> u32 {
        self.0
    }
    fn value(&self, c: usize) -> f32 {
        self.1[c]
    }
}

/// A sparse transport matrix in the Haar basis: receivers × `6N²` coefficients, scalar or RGB.
#[derive(Clone, Debug, PartialEq)]
pub struct SparseTransport {
    /// The lighting basis.
    pub layout: CubemapLayout,
    /// Number of receivers (rows).
    pub receivers: u32,
    /// Blocks, covering the receivers in order.
    pub blocks: Vec<TransportBlock>,
    /// Per coefficient: mean |T_ri| over receivers and channels (the weights of transport-weighted
    /// selection).
    pub column_weights: Vec<f32>,
}

/// Largest receiver block (the `u16` row index bound).
pub const MAX_BLOCK: u32 = 65_536;

impl SparseTransport {
    /// Builds the matrix from sparse Haar rows (entries with ascending indices), one per receiver;
    /// scalar or RGB after the entry type.
    pub fn from_rows<E: RowEntry>(
        layout: CubemapLayout,
        rows: &[Vec<E>],
        block_size: u32,
        quantization: Quantization,
    ) -> Self {
        let block_size = block_size.clamp(1, MAX_BLOCK);
        let coeffs = layout.texel_count();
        let blocks: Vec<TransportBlock> = rows
            .par_chunks(block_size as usize)
            .enumerate()
            .map(|(b, chunk)| build_block(coeffs, (b as u32) * block_size, chunk, quantization))
            .collect();
        let mut column_weights = vec![0.0f64; coeffs];
        for row in rows {
            for e in row {
                for c in 0..E::CHANNELS {
                    column_weights[e.index() as usize] += e.value(c).abs() as f64;
                }
            }
        }
        let n = (rows.len() * E::CHANNELS).max(1) as f64;
        Self {
            layout,
            receivers: rows.len() as u32,
            blocks,
            column_weights: column_weights.into_iter().map(|w| (w / n) as f32).collect(),
        }
    }

    /// Whether `other` cuts the same receivers into the same blocks (so that the two can be
    /// evaluated block by block into one accumulator).
    pub fn has_blocks_of(&self, other: &SparseTransport) -> bool {
        self.blocks.len() == other.blocks.len()
            && self
                .blocks
                .iter()
                .zip(&other.blocks)
                .all(|(a, b)| (a.first_receiver, a.receivers) == (b.first_receiver, b.receivers))
    }

    /// Values per entry: 1 (scalar) or 3 (RGB).
    pub fn channels(&self) -> u32 {
        self.blocks.first().map_or(1, |b| b.channels)
    }

    /// Total stored entries.
    pub fn entries(&self) -> usize {
        self.blocks.iter().map(|b| b.entries()).sum()
    }

    /// Bytes of the matrix in memory (entries, offsets and scales).
    pub fn bytes(&self) -> usize {
        self.blocks
            .iter()
            .map(|b| {
                let vals = match &b.values {
                    BlockValues::F32(v) => v.len() * 4,
                    BlockValues::I16 { scales, codes } => scales.len() * 4 + codes.len() * 2,
                };
                b.rows.len() * 2 + vals + b.column_offsets.len() * 4
            })
            .sum()
    }
}

fn build_block<E: RowEntry>(
    coeffs: usize,
    first: u32,
    rows: &[Vec<E>],
    q: Quantization,
) -> TransportBlock {
    let channels = E::CHANNELS;
    let mut counts = vec![0u32; coeffs + 1];
    for row in rows {
        for e in row {
            counts[e.index() as usize + 1] += 1;
        }
    }
    for i in 0..coeffs {
        counts[i + 1] += counts[i];
    }
    let total = counts[coeffs] as usize;
    let mut cursor = counts.clone();
    let mut local = vec![0u16; total];
    let mut vals = vec![0f32; total * channels];
    // Rows are visited in receiver order, so each column's entries come out ascending.
    for (r, row) in rows.iter().enumerate() {
        for e in row {
            let i = e.index() as usize;
            let k = cursor[i] as usize;
            local[k] = r as u16;
            for c in 0..channels {
                vals[c * total + k] = e.value(c);
            }
            cursor[i] += 1;
        }
    }
    let values = match q {
        Quantization::F32 => BlockValues::F32(vals),
        Quantization::I16 => {
            let mut scales = vec![0f32; coeffs * channels];
            let mut codes = vec![0i16; total * channels];
            for c in 0..channels {
                for i in 0..coeffs {
                    let range = c * total + counts[i] as usize..c * total + counts[i + 1] as usize;
                    let max = vals[range.clone()].iter().fold(0f32, |m, v| m.max(v.abs()));
                    if max == 0.0 {
                        continue;
                    }
                    let scale = max / i16::MAX as f32;
                    scales[c * coeffs + i] = scale;
                    for k in range {
                        codes[k] = (vals[k] / scale).round().clamp(-32767.0, 32767.0) as i16;
                    }
                }
            }
            BlockValues::I16 { scales, codes }
        }
    };
    TransportBlock {
        first_receiver: first,
        receivers: rows.len() as u32,
        groups: RowGroups::of(&counts, &local),
        column_offsets: counts,
        rows: local,
        channels: channels as u32,
        values,
    }
}

/// What a receiver is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReceiverKind {
    /// Mesh vertices: view-independent diffuse transport; rasterized from any camera.
    Vertices,
    /// Pixels of one fixed camera: transport includes the BRDF towards that camera.
    Pixels,
}

/// The receivers' geometry, so that a transport file is enough to render.
#[derive(Clone, Debug, PartialEq)]
pub enum ReceiverGeometry {
    /// World-space mesh whose vertices are the receivers.
    Vertices {
        /// Positions.
        positions: Vec<[f32; 3]>,
        /// Unit shading normals.
        normals: Vec<[f32; 3]>,
        /// Triangles.
        triangles: Vec<[u32; 3]>,
    },
    /// The fixed camera whose pixels (row-major, top row first) are the receivers.
    Pixels {
        /// The camera, with the image size.
        camera: Camera,
        /// Per pixel, the fraction of its camera rays that hit a surface (0 to 1): the pixel's
        /// radiance is premultiplied by it (rays that miss add nothing), and the background shows
        /// through the rest.
        coverage: Vec<f32>,
    },
}

impl ReceiverGeometry {
    /// This geometry with a bake's pixel `coverage` (pixel receivers; vertices are unchanged).
    ///
    /// # Panics
    /// For pixel receivers without `coverage`: every bake of pixels reports it.
    pub fn with_coverage(self, coverage: Option<Vec<f32>>) -> Self {
        match self {
            ReceiverGeometry::Pixels { camera, .. } => ReceiverGeometry::Pixels {
                camera,
                coverage: coverage.expect("pixel receivers report their coverage"),
            },
            vertices => vertices,
        }
    }
}

/// The JSON header of a transport file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TransportMeta {
    /// Scene name from the manifest.
    pub scene: String,
    /// [`crate::mesh::Scene::hash`] at bake time.
    pub scene_hash: String,
    /// Cubemap face resolution of the basis.
    pub resolution: u32,
    /// Receiver kind.
    pub receiver_kind: ReceiverKind,
    /// Number of receivers.
    pub receivers: u32,
    /// The settings the transport was baked with.
    pub bake: crate::bake::BakeSettings,
    /// Camera presets of the scene.
    pub cameras: std::collections::BTreeMap<String, Camera>,
    /// Default camera name.
    pub default_camera: Option<String>,
    /// Environment names the scene suggests (files are not embedded).
    pub environments: Vec<String>,
    /// Default environment name.
    pub default_environment: Option<String>,
    /// Seconds the bake took.
    pub bake_seconds: f64,
    /// Rays the bake traced (camera, shadow and bounce rays).
    pub rays: u64,
    /// The scene's materials by name, as baked.
    pub materials: std::collections::BTreeMap<String, crate::brdf::Material>,
}

impl TransportMeta {
    /// Refuses a file whose header says it was baked from a different version of `scene` (its
    /// geometry or materials hash): every kind of transport file checks its scene here.
    pub fn check_scene(&self, scene: &crate::mesh::Scene) -> Result<(), TransportError> {
        if self.scene_hash != scene.hash {
            return Err(TransportError::SceneMismatch {
                scene: self.scene.clone(),
                expected: scene.hash.clone(),
                found: self.scene_hash.clone(),
            });
        }
        Ok(())
    }
}

/// Why a transport file could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// The operating system.
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    /// Not a transport file.
    #[error("{0}: not a Relight transport file (bad magic)")]
    BadMagic(String),
    /// A Relight file of another kind.
    #[error("{path}: {found}, not {expected}")]
    WrongKind {
        path: String,
        found: &'static str,
        expected: &'static str,
    },
    /// Written by another format version.
    #[error("{path}: transport format version {found}, this build reads version {expected}; rebake the scene")]
    Version {
        path: String,
        found: u32,
        expected: u32,
    },
    /// Shorter than its structure says.
    #[error("{path}: truncated transport file ({len} bytes): {what}")]
    Truncated {
        path: String,
        len: usize,
        what: String,
    },
    /// The checksum does not match.
    #[error("{path}: checksum mismatch (stored {stored:08x}, computed {computed:08x}): the file is corrupt")]
    Checksum {
        path: String,
        stored: u32,
        computed: u32,
    },
    /// The structure is inconsistent.
    #[error("{path}: malformed transport file: {what}")]
    Malformed { path: String, what: String },
    /// The file was baked from another version of the scene.
    #[error("transport for scene {scene:?} was baked from different geometry or materials (hash {found}, scene now {expected}); rebake it")]
    SceneMismatch {
        scene: String,
        expected: String,
        found: String,
    },
}

/// The kinds of file that share the container (magic, version, JSON header, payload, CRC-32), by
/// magic: how a reader names a file of another kind in its error.
const KINDS: [([u8; 8], &str); 6] = [
    (
        crate::wavelet::WaveletTransportFile::MAGIC,
        "a wavelet-mode transport file",
    ),
    (
        crate::triple::file::TripleTransportFile::MAGIC,
        "a triple-product transport file",
    ),
    (crate::brdf::family::FamilyFile::MAGIC, "a BRDF family file"),
    (
        crate::sh::file::ShTransportFile::MAGIC,
        "an SH-mode transport file",
    ),
    (
        crate::inout::file::InOutTransportFile::MAGIC,
        "an in–out-mode transport file",
    ),
    (
        crate::shard::PartFile::MAGIC,
        "a part of a sharded bake (merge the parts with `relight merge`)",
    ),
];

/// Frames a header and payload: magic, version, header length, header, payload, CRC-32 of all that.
pub(crate) fn seal(magic: [u8; 8], version: u32, header: &[u8], payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(20 + header.len() + payload.len());
    out.extend_from_slice(&magic);
    out.extend_from_slice(&version.to_le_bytes());
    out.extend_from_slice(&(header.len() as u32).to_le_bytes());
    out.extend_from_slice(header);
    out.extend_from_slice(payload);
    let crc = crc32fast::hash(&out);
    out.extend_from_slice(&crc.to_le_bytes());
    out
}

/// Reads the file at `path` and parses it with `parse` (bytes, and the path for messages).
pub(crate) fn read_file<T>(
    path: &Path,
    parse: impl FnOnce(&[u8], &str) -> Result<T, TransportError>,
) -> Result<T, TransportError> {
    let name = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|source| TransportError::Io {
        path: name.clone(),
        source,
    })?;
    parse(&bytes, &name)
}

/// Writes `bytes` atomically: a temporary file in the same directory, synced, then renamed over
/// `path` (a reader sees the old file or the new one, never a part).
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), TransportError> {
    let io = |source| TransportError::Io {
        path: path.display().to_string(),
        source,
    };
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(io)?;
    let tmp = dir.join(format!(
        ".{}.tmp-{}",
        path.file_name().and_then(|n| n.to_str()).unwrap_or("file"),
        std::process::id()
    ));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result.map_err(io)
}

/// A container whose magic, version and header length were checked; the checksum is checked by
/// [`Opened::parse`].
pub(crate) struct Opened<'a> {
    name: &'a str,
    len: usize,
    pub(crate) header: &'a [u8],
    /// Payload without the checksum.
    payload: &'a [u8],
    stored: u32,
    computed: u32,
}

/// Reads only the JSON header of the container of kind `magic` at `path` (magic, version and
/// header checked; the payload and its checksum are not read): its [`TransportMeta`], which is
/// the header itself, or with `field`, that field of it (the kinds whose headers say more).
pub(crate) fn read_header(
    path: &Path,
    magic: [u8; 8],
    version: u32,
    field: Option<&str>,
) -> Result<TransportMeta, TransportError> {
    use std::io::Read;
    let name = path.display().to_string();
    let io = |source| TransportError::Io {
        path: name.clone(),
        source,
    };
    let mut f = std::fs::File::open(path).map_err(io)?;
    let mut head = [0u8; 16];
    f.read_exact(&mut head).map_err(io)?;
    let len = u32::from_le_bytes(head[12..16].try_into().unwrap()) as usize;
    // The container's checks on the first 16 bytes, with a header as long as it says.
    if len > 16 << 20 {
        return Err(TransportError::Malformed {
            path: name,
            what: format!("a {len}-byte header"),
        });
    }
    let mut header = vec![0u8; len];
    f.read_exact(&mut header).map_err(io)?;
    let mut bytes = head.to_vec();
    bytes.extend_from_slice(&header);
    bytes.extend_from_slice(&[0; 4]);
    let opened = open(&bytes, magic, version, &name)?;
    let malformed = |e: serde_json::Error| TransportError::Malformed {
        path: name.clone(),
        what: format!("header: {e}"),
    };
    match field {
        None => serde_json::from_slice(opened.header).map_err(malformed),
        Some(field) => {
            let mut header: serde_json::Map<String, serde_json::Value> =
                serde_json::from_slice(opened.header).map_err(malformed)?;
            let meta = header.remove(field).unwrap_or(serde_json::Value::Null);
            serde_json::from_value(meta).map_err(malformed)
        }
    }
}

/// Checks magic, version and header length of a container of kind `magic`.
pub(crate) fn open<'a>(
    bytes: &'a [u8],
    magic: [u8; 8],
    version: u32,
    name: &'a str,
) -> Result<Opened<'a>, TransportError> {
    let truncated = |what: &str| TransportError::Truncated {
        path: name.into(),
        len: bytes.len(),
        what: what.into(),
    };
    if bytes.len() < 8 {
        return Err(if magic.starts_with(bytes) {
            truncated("no header")
        } else {
            TransportError::BadMagic(name.into())
        });
    }
    if bytes[..8] != magic {
        if let Some((_, kind)) = KINDS.iter().find(|(m, _)| *m == bytes[..8]) {
            let expected = KINDS.iter().find(|(m, _)| *m == magic).map_or("?", |k| k.1);
            return Err(TransportError::WrongKind {
                path: name.into(),
                found: kind,
                expected,
            });
        }
        return Err(TransportError::BadMagic(name.into()));
    }
    if bytes.len() < 20 {
        return Err(truncated("no header"));
    }
    let found = u32::from_le_bytes(bytes[8..12].try_into().unwrap());
    if found != version {
        return Err(TransportError::Version {
            path: name.into(),
            found,
            expected: version,
        });
    }
    let header_len = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    if 16 + header_len + 4 > bytes.len() {
        return Err(truncated("header runs past the end"));
    }
    let body = &bytes[..bytes.len() - 4];
    Ok(Opened {
        name,
        len: bytes.len(),
        header: &bytes[16..16 + header_len],
        payload: &body[16 + header_len..],
        stored: u32::from_le_bytes(bytes[bytes.len() - 4..].try_into().unwrap()),
        computed: crc32fast::hash(body),
    })
}

impl Opened<'_> {
    /// Parses the header as `H` and the payload with `read`, after the checksum. A file whose
    /// checksum fails because it was cut off (the arrays its header announces run past its end) is
    /// reported as truncated, any other as corrupt.
    pub(crate) fn parse<H: serde::de::DeserializeOwned, T>(
        &self,
        read: impl Fn(H, &mut Reader) -> Result<T, String>,
    ) -> Result<T, TransportError> {
        let meta: Result<H, _> = serde_json::from_slice(self.header);
        if self.stored != self.computed {
            if let Ok(meta) = meta {
                let mut r = Reader {
                    bytes: self.payload,
                    pos: 0,
                };
                if let Err(what) = read(meta, &mut r) {
                    if what.contains("past the end") || what.contains("missing count") {
                        return Err(TransportError::Truncated {
                            path: self.name.into(),
                            len: self.len,
                            what,
                        });
                    }
                }
            }
            return Err(TransportError::Checksum {
                path: self.name.into(),
                stored: self.stored,
                computed: self.computed,
            });
        }
        let meta = meta.map_err(|e| TransportError::Malformed {
            path: self.name.into(),
            what: format!("header: {e}"),
        })?;
        let mut r = Reader {
            bytes: self.payload,
            pos: 0,
        };
        let parsed = read(meta, &mut r).map_err(|what| TransportError::Malformed {
            path: self.name.into(),
            what,
        })?;
        if r.pos != r.bytes.len() {
            return Err(TransportError::Malformed {
                path: self.name.into(),
                what: format!("{} unexpected trailing bytes", r.bytes.len() - r.pos),
            });
        }
        Ok(parsed)
    }
}

// Receivers: tints (f32 ×3), geometry (vertices: positions f32×3, normals f32×3, triangles u32×3;
// pixels: the camera as a JSON blob, then coverage f32).
// A matrix: channels (u32 array of one: 1 or 3), column weights (f32), block count (u64 array of
// one), then per block: [first, receivers] (u32), column offsets (u32), rows (u16), values tag (u32
// array of one: 0 f32, 1 i16), values (f32) or scales (f32) + codes (i16), channel-planar.

/// Writes receivers' tints and geometry (the start of every payload over receivers).
pub(crate) fn write_receivers(out: &mut Vec<u8>, tints: &[[f32; 3]], geometry: &ReceiverGeometry) {
    put(out, tints.as_flattened().iter().copied(), f32::to_le_bytes);
    write_geometry(out, geometry);
}

/// Writes receivers' geometry (what [`read_geometry`] reads).
pub(crate) fn write_geometry(out: &mut Vec<u8>, geometry: &ReceiverGeometry) {
    match geometry {
        ReceiverGeometry::Vertices {
            positions,
            normals,
            triangles,
        } => {
            put(
                out,
                positions.as_flattened().iter().copied(),
                f32::to_le_bytes,
            );
            put(
                out,
                normals.as_flattened().iter().copied(),
                f32::to_le_bytes,
            );
            put(
                out,
                triangles.as_flattened().iter().copied(),
                u32::to_le_bytes,
            );
        }
        ReceiverGeometry::Pixels { camera, coverage } => {
            put(
                out,
                serde_json::to_vec(camera).unwrap().into_iter(),
                |b: u8| [b],
            );
            put(out, coverage.iter().copied(), f32::to_le_bytes);
        }
    }
}

pub(crate) fn write_matrix(out: &mut Vec<u8>, t: &SparseTransport) {
    put(out, [t.channels()].into_iter(), u32::to_le_bytes);
    put(out, t.column_weights.iter().copied(), f32::to_le_bytes);
    put(out, [t.blocks.len() as u64].into_iter(), u64::to_le_bytes);
    for b in &t.blocks {
        put(
            out,
            [b.first_receiver, b.receivers].into_iter(),
            u32::to_le_bytes,
        );
        put(out, b.column_offsets.iter().copied(), u32::to_le_bytes);
        put(out, b.rows.iter().copied(), u16::to_le_bytes);
        match &b.values {
            BlockValues::F32(v) => {
                put(out, [0u32].into_iter(), u32::to_le_bytes);
                put(out, v.iter().copied(), f32::to_le_bytes);
            }
            BlockValues::I16 { scales, codes } => {
                put(out, [1u32].into_iter(), u32::to_le_bytes);
                put(out, scales.iter().copied(), f32::to_le_bytes);
                put(out, codes.iter().copied(), i16::to_le_bytes);
            }
        }
    }
}

pub(crate) fn put<T, const N: usize>(
    out: &mut Vec<u8>,
    items: impl ExactSizeIterator<Item = T>,
    enc: impl Fn(T) -> [u8; N],
) {
    out.extend_from_slice(&(items.len() as u64).to_le_bytes());
    out.reserve(items.len() * N);
    for x in items {
        out.extend_from_slice(&enc(x));
    }
}

/// Reads the arrays [`put`] writes.
pub(crate) struct Reader<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl Reader<'_> {
    pub(crate) fn array<T, const N: usize>(
        &mut self,
        what: &str,
        dec: impl Fn([u8; N]) -> T,
    ) -> Result<Vec<T>, String> {
        let count_bytes = self
            .bytes
            .get(self.pos..self.pos + 8)
            .ok_or_else(|| format!("{what}: missing count"))?;
        let n = u64::from_le_bytes(count_bytes.try_into().unwrap()) as usize;
        self.pos += 8;
        let len = n
            .checked_mul(N)
            .ok_or_else(|| format!("{what}: absurd count {n}"))?;
        let data = self
            .bytes
            .get(self.pos..self.pos + len)
            .ok_or_else(|| format!("{what}: {n} elements run past the end"))?;
        self.pos += len;
        Ok(data
            .chunks_exact(N)
            .map(|c| dec(c.try_into().unwrap()))
            .collect())
    }
    pub(crate) fn f32s(&mut self, what: &str) -> Result<Vec<f32>, String> {
        self.array(what, f32::from_le_bytes)
    }
    pub(crate) fn u32s(&mut self, what: &str) -> Result<Vec<u32>, String> {
        self.array(what, u32::from_le_bytes)
    }
}

pub(crate) fn triples<T: Copy>(v: Vec<T>, what: &str) -> Result<Vec<[T; 3]>, String> {
    if !v.len().is_multiple_of(3) {
        return Err(format!("{what}: length {} is not a multiple of 3", v.len()));
    }
    Ok(v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect())
}

/// Refuses receiver tints no bake writes: a tint is a chromaticity (channels averaging 1, so each
/// at most 3), so a negative, non-finite or far larger one is damage, and would overflow a frame.
/// Every file holding tints (transport files of every mode, the parts of a sharded bake) checks
/// them here, so that what one reads another reads too.
pub(crate) fn check_tints(tints: &[[f32; 3]]) -> Result<(), String> {
    if tints.iter().flatten().any(|t| !(0.0..=1e4).contains(t)) {
        return Err("a tint is negative, not finite or beyond 1e4".into());
    }
    Ok(())
}

/// Reads what [`write_receivers`] wrote for the `meta.receivers` receivers of `meta.receiver_kind`.
pub(crate) fn read_receivers(
    r: &mut Reader,
    meta: &TransportMeta,
) -> Result<(Vec<[f32; 3]>, ReceiverGeometry), String> {
    let n = meta.receivers as usize;
    let tints = triples(r.f32s("tints")?, "tints")?;
    if tints.len() != n {
        return Err(format!("{} tints for {n} receivers", tints.len()));
    }
    check_tints(&tints)?;
    Ok((tints, read_geometry(r, meta)?))
}

/// Checks a vertex receiver set as every reader of one must (whole files and part files alike):
/// `n` positions and normals, all finite, normals of unit length (±0.1% in squared length) or zero,
/// and triangle indices below `n`.
pub(crate) fn check_vertex_geometry(
    positions: &[[f32; 3]],
    normals: &[[f32; 3]],
    triangles: &[[u32; 3]],
    n: usize,
) -> Result<(), String> {
    if positions.len() != n || normals.len() != n {
        return Err(format!(
            "{} positions and {} normals for {n} vertex receivers",
            positions.len(),
            normals.len()
        ));
    }
    if triangles.iter().flatten().any(|&i| i as usize >= n) {
        return Err("triangle index out of range".into());
    }
    if !positions
        .iter()
        .chain(normals)
        .flatten()
        .all(|v| v.is_finite())
    {
        return Err("a vertex position or normal is not finite".into());
    }
    // Bakes write unit normals (or zero, for a vertex no triangle uses); a finite normal of another
    // length lit NaN frames (fuzz/corpus/sh_transport/regressions).
    if normals.iter().any(|n| {
        let l2 = n[0] * n[0] + n[1] * n[1] + n[2] * n[2];
        l2 != 0.0 && !(0.998..=1.002).contains(&l2)
    }) {
        return Err("a vertex normal is not of unit length".into());
    }
    Ok(())
}

/// Reads what [`write_geometry`] wrote for the `meta.receivers` receivers of `meta.receiver_kind`:
/// positions and normals finite, normals of unit length (or zero), triangle indices in range,
/// coverage within [0, 1].
pub(crate) fn read_geometry(
    r: &mut Reader,
    meta: &TransportMeta,
) -> Result<ReceiverGeometry, String> {
    let n = meta.receivers as usize;
    let geometry = match meta.receiver_kind {
        ReceiverKind::Vertices => {
            let positions = triples(r.f32s("positions")?, "positions")?;
            let normals = triples(r.f32s("normals")?, "normals")?;
            let triangles = triples(r.u32s("triangles")?, "triangles")?;
            check_vertex_geometry(&positions, &normals, &triangles, n)?;
            ReceiverGeometry::Vertices {
                positions,
                normals,
                triangles,
            }
        }
        ReceiverKind::Pixels => {
            let json = r.array("camera", |b: [u8; 1]| b[0])?;
            let camera: Camera =
                serde_json::from_slice(&json).map_err(|e| format!("camera: {e}"))?;
            if (camera.width * camera.height) as usize != n {
                return Err(format!(
                    "camera {}x{} for {n} pixel receivers",
                    camera.width, camera.height
                ));
            }
            let coverage = r.f32s("coverage")?;
            if coverage.len() != n {
                return Err(format!("{} coverage values for {n} pixels", coverage.len()));
            }
            if coverage.iter().any(|c| !(0.0..=1.0).contains(c)) {
                return Err("coverage outside [0, 1]".into());
            }
            ReceiverGeometry::Pixels { camera, coverage }
        }
    };
    Ok(geometry)
}

/// Reads one matrix of `n` receivers (`what` names it in messages).
pub(crate) fn read_matrix(
    r: &mut Reader,
    layout: CubemapLayout,
    n: usize,
    what: &str,
) -> Result<SparseTransport, String> {
    read_matrix_inner(r, layout, n).map_err(|e| format!("{what}: {e}"))
}

fn read_matrix_inner(
    r: &mut Reader,
    layout: CubemapLayout,
    n: usize,
) -> Result<SparseTransport, String> {
    let coeffs = layout.texel_count();
    let channels = match r.u32s("channels")?[..] {
        [c @ (1 | 3)] => c,
        _ => return Err("channels must be 1 or 3".into()),
    };
    let column_weights = r.f32s("column weights")?;
    if column_weights.len() != coeffs {
        return Err(format!(
            "{} column weights for {coeffs} coefficients",
            column_weights.len()
        ));
    }
    let count = r.array("block count", u64::from_le_bytes)?;
    let count = *count.first().ok_or("block count missing")? as usize;
    let mut blocks = Vec::with_capacity(count.min(1 << 16));
    let mut next = 0u32;
    for bi in 0..count {
        let head = r.u32s("block head")?;
        let (first, receivers) = match head[..] {
            [f, k] => (f, k),
            _ => return Err(format!("block {bi}: bad head")),
        };
        if first != next || receivers == 0 || receivers > MAX_BLOCK {
            return Err(format!(
                "block {bi}: receivers {first}+{receivers} do not follow {next}"
            ));
        }
        next = first + receivers;
        let column_offsets = r.u32s("column offsets")?;
        let rows = r.array("rows", u16::from_le_bytes)?;
        if column_offsets.len() != coeffs + 1
            || column_offsets[0] != 0
            || column_offsets.windows(2).any(|w| w[0] > w[1])
            || column_offsets[coeffs] as usize != rows.len()
        {
            return Err(format!("block {bi}: inconsistent column offsets"));
        }
        if rows.iter().any(|&l| l as u32 >= receivers) {
            return Err(format!("block {bi}: receiver index out of range"));
        }
        // Relighting (CPU groups, GPU masks) relies on each column holding a receiver at most once.
        if column_offsets.windows(2).any(|w| {
            rows[w[0] as usize..w[1] as usize]
                .windows(2)
                .any(|p| p[0] >= p[1])
        }) {
            return Err(format!("block {bi}: rows not ascending within a column"));
        }
        let tag = r.u32s("values tag")?;
        let values = match tag[..] {
            [0] => BlockValues::F32(r.f32s("values")?),
            [1] => {
                let scales = r.f32s("scales")?;
                let codes = r.array("codes", i16::from_le_bytes)?;
                if scales.len() != coeffs * channels as usize {
                    return Err(format!("block {bi}: {} scales", scales.len()));
                }
                BlockValues::I16 { scales, codes }
            }
            _ => return Err(format!("block {bi}: unknown value encoding")),
        };
        let len = match &values {
            BlockValues::F32(v) => v.len(),
            BlockValues::I16 { codes, .. } => codes.len(),
        };
        if len != rows.len() * channels as usize {
            return Err(format!(
                "block {bi}: {len} values for {} entries of {channels} channels",
                rows.len()
            ));
        }
        blocks.push(TransportBlock {
            first_receiver: first,
            receivers,
            groups: RowGroups::of(&column_offsets, &rows),
            column_offsets,
            rows,
            channels,
            values,
        });
    }
    if next as usize != n {
        return Err(format!("blocks cover {next} of {n} receivers"));
    }
    Ok(SparseTransport {
        layout,
        receivers: n as u32,
        blocks,
        column_weights,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn row_groups_cover_each_column_exactly() {
        // Column 0: 0,1,2 5 15,16 33; column 1: empty; column 2: 3.
        let offsets = [0, 7, 7, 8];
        let rows = [0u16, 1, 2, 5, 15, 16, 33, 3];
        let groups = RowGroups::of(&offsets, &rows);
        assert_eq!(
            groups.column(0).collect::<Vec<_>>(),
            [(0, 0b1000_0000_0010_0111), (16, 1), (32, 2)]
        );
        assert_eq!(groups.column(1).count(), 0);
        assert_eq!(groups.column(2).collect::<Vec<_>>(), [(0, 0b1000)]);
        assert_eq!(
            (groups.count(0), groups.count(1), groups.count(2)),
            (3, 0, 1)
        );
        // Every receiver of the largest block.
        let all: Vec<u16> = (0..=u16::MAX).collect();
        let full = RowGroups::of(&[0, all.len() as u32], &all);
        assert_eq!(full.count(0), 4_096);
        assert!(full
            .column(0)
            .enumerate()
            .all(|(g, (first, mask))| first == 16 * g && mask == 0xffff));
    }
}
