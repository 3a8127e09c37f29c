//! The triple-product mode's transport file (`.rlt`, kind "triple"): the wavelet transport file's
//! container (magic, version, JSON header, payload arrays, CRC-32, atomic writes; see
//! [`crate::transport`]) around the mesh and its visibility rows.
//!
//! ```text
//! magic      8 bytes  "RLTRIPL\0"
//! version    u32      TripleTransportFile::VERSION
//! header_len u32      bytes of the JSON header
//! header     JSON     TransportMeta (as the wavelet mode's; receiver kind: vertices)
//! payload    arrays   positions, normals (f32 ×3), triangles (u32 ×3), vertex materials (u16,
//!                     indices into the header's materials in name order), block count (u64), then
//!                     per block [first, vertices] (u32), row offsets (u32, local, vertices + 1),
//!                     coefficient indices (u16), codes (i16), row scales (f32)
//! checksum   u32      CRC-32 (IEEE) of every byte before it
//! ```
//!
//! Blocks hold consecutive vertices (the bake's `block_size`), each a row-major run of whole rows:
//! a range of vertices is one contiguous read, the unit a sharded bake writes.

use std::path::Path;

use protocol::CubemapLayout;

use super::visibility::{VisibilityRows, MAX_RESOLUTION};
use crate::transport::{
    open, put, read_file, seal, triples, write_atomic, Reader, ReceiverKind, TransportError,
    TransportMeta,
};

/// A whole triple-product transport file in memory.
#[derive(Clone, Debug, PartialEq)]
pub struct TripleTransportFile {
    /// Header (the scene, its hash, the basis, the bake settings, cameras, materials as baked).
    pub meta: TransportMeta,
    /// World-space vertex positions.
    pub positions: Vec<[f32; 3]>,
    /// Unit shading normals (world space).
    pub normals: Vec<[f32; 3]>,
    /// Triangles.
    pub triangles: Vec<[u32; 3]>,
    /// Per vertex: its object's material, an index into `meta.materials` in name order.
    pub vertex_material: Vec<u16>,
    /// Per vertex: visibility × cosine, Haar rows.
    pub visibility: VisibilityRows,
}

impl TripleTransportFile {
    /// Magic bytes.
    pub const MAGIC: [u8; 8] = *b"RLTRIPL\0";
    /// Format version this build writes and reads.
    pub const VERSION: u32 = 1;

    /// Serializes the whole file; `block_size` vertices a block.
    pub fn to_bytes(&self) -> Vec<u8> {
        let header = serde_json::to_vec(&self.meta).expect("meta serializes");
        let mut out = Vec::with_capacity(self.visibility.bytes() + 64 * self.positions.len());
        put(
            &mut out,
            self.positions.as_flattened().iter().copied(),
            f32::to_le_bytes,
        );
        put(
            &mut out,
            self.normals.as_flattened().iter().copied(),
            f32::to_le_bytes,
        );
        put(
            &mut out,
            self.triangles.as_flattened().iter().copied(),
            u32::to_le_bytes,
        );
        put(
            &mut out,
            self.vertex_material.iter().copied(),
            u16::to_le_bytes,
        );
        let vis = &self.visibility;
        let n = vis.vertices();
        let block = self.meta.bake.block_size.max(1) as usize;
        let blocks = n.div_ceil(block);
        put(&mut out, [blocks as u64].into_iter(), u64::to_le_bytes);
        for b in 0..blocks {
            let (first, last) = (b * block, ((b + 1) * block).min(n));
            let base = vis.offsets[first];
            let range = base as usize..vis.offsets[last] as usize;
            put(
                &mut out,
                [first as u32, (last - first) as u32].into_iter(),
                u32::to_le_bytes,
            );
            put(
                &mut out,
                vis.offsets[first..=last].iter().map(|&o| (o - base) as u32),
                u32::to_le_bytes,
            );
            put(
                &mut out,
                vis.indices[range.clone()].iter().copied(),
                u16::to_le_bytes,
            );
            put(&mut out, vis.codes[range].iter().copied(), i16::to_le_bytes);
            put(
                &mut out,
                vis.scales[first..last].iter().copied(),
                f32::to_le_bytes,
            );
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

    /// Reads only the header of the file at `path` (magic, version and header checked; the
    /// payload and its checksum are not read): what a listing of files needs.
    pub fn read_header(path: &Path) -> Result<TransportMeta, TransportError> {
        crate::transport::read_header(path, Self::MAGIC, Self::VERSION, None)
    }

    /// Refuses the file if it was baked from a different version of `scene`.
    pub fn check_scene(&self, scene: &crate::mesh::Scene) -> Result<(), TransportError> {
        self.meta.check_scene(scene)
    }
}

fn read_payload(meta: TransportMeta, r: &mut Reader) -> Result<TripleTransportFile, String> {
    if meta.receiver_kind != ReceiverKind::Vertices {
        return Err("the triple-product mode has vertex receivers only".into());
    }
    if meta.resolution > MAX_RESOLUTION {
        return Err(format!(
            "resolution {} above the mode's {MAX_RESOLUTION}",
            meta.resolution
        ));
    }
    let layout = CubemapLayout::new(meta.resolution).map_err(|e| e.to_string())?;
    let n = meta.receivers as usize;
    let positions = triples(r.f32s("positions")?, "positions")?;
    let normals = triples(r.f32s("normals")?, "normals")?;
    let triangles = triples(r.u32s("triangles")?, "triangles")?;
    let vertex_material = r.array("vertex materials", u16::from_le_bytes)?;
    if positions.len() != n || normals.len() != n || vertex_material.len() != n {
        return Err(format!(
            "{} positions, {} normals and {} materials for {n} vertices",
            positions.len(),
            normals.len(),
            vertex_material.len()
        ));
    }
    if triangles.iter().flatten().any(|&i| i as usize >= n) {
        return Err("triangle index out of range".into());
    }
    if vertex_material
        .iter()
        .any(|&m| m as usize >= meta.materials.len())
    {
        return Err("vertex material out of range".into());
    }
    let blocks = r.array("block count", u64::from_le_bytes)?;
    let blocks = *blocks.first().ok_or("block count missing")? as usize;
    let mut vis = VisibilityRows {
        layout,
        offsets: vec![0],
        indices: Vec::new(),
        codes: Vec::new(),
        scales: Vec::with_capacity(n),
    };
    for b in 0..blocks {
        let head = r.u32s("block head")?;
        let (first, count) = match head[..] {
            [f, k] => (f as usize, k as usize),
            _ => return Err(format!("block {b}: bad head")),
        };
        if first != vis.vertices() || count == 0 || first + count > n {
            return Err(format!(
                "block {b}: vertices {first}+{count} do not follow {}",
                vis.vertices()
            ));
        }
        let offsets = r.u32s("row offsets")?;
        let indices = r.array("indices", u16::from_le_bytes)?;
        let codes = r.array("codes", i16::from_le_bytes)?;
        let scales = r.f32s("scales")?;
        if offsets.len() != count + 1
            || offsets[0] != 0
            || offsets.windows(2).any(|w| w[0] > w[1])
            || offsets[count] as usize != indices.len()
            || codes.len() != indices.len()
            || scales.len() != count
        {
            return Err(format!("block {b}: inconsistent rows"));
        }
        let base = vis.indices.len() as u64;
        vis.offsets
            .extend(offsets[1..].iter().map(|&o| base + o as u64));
        vis.indices.extend(indices);
        vis.codes.extend(codes);
        vis.scales.extend(scales);
    }
    if vis.vertices() != n {
        return Err(format!("blocks cover {} of {n} vertices", vis.vertices()));
    }
    vis.validate()?;
    Ok(TripleTransportFile {
        meta,
        positions,
        normals,
        triangles,
        vertex_material,
        visibility: vis,
    })
}
