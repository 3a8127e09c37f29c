//! The SH mode's transport file (`.rlt`, kind "SH"): the shared container (magic, version, JSON
//! header, payload arrays, CRC-32, atomic writes; see [`crate::transport`]) around the receivers
//! and their dense transfer vectors.
//!
//! ```text
//! magic      8 bytes  "RLSHPRT\0"
//! version    u32      ShTransportFile::VERSION
//! header_len u32      bytes of the JSON header
//! header     JSON     {"meta": TransportMeta, "order": L, "shadowed": bool}
//! payload    arrays   tints and receivers as the wavelet file has them (vertices: positions,
//!                     normals, triangles; pixels: the camera as JSON, coverage), then the scalar
//!                     transfer, an indirect flag (u32: 0 or 1) and the RGB transfer when set.
//!                     A transfer: [channels, block size] (u32), values (f32, ShTransfer's layout).
//!                     Then a glossy flag (u32: [0], or [1, order] followed by the vertex
//!                     materials (u16) and the packed matrices (f32, GlossyTransfer's layout))
//! checksum   u32      CRC-32 (IEEE) of every byte before it
//! ```

use std::path::Path;

use protocol::sh::{check_order, terms};
use serde::{Deserialize, Serialize};

use super::glossy::{packed_len, GlossyTransfer, MAX_GLOSSY_ORDER};
use super::ShTransfer;
use crate::transport::{
    open, put, read_file, read_receivers, seal, write_atomic, write_receivers, Reader,
    ReceiverGeometry, ReceiverKind, TransportError, TransportMeta, MAX_BLOCK,
};

/// The largest transfer magnitude a file may hold: a receiver reflects at most its albedo's share
/// of the light (bounces included, `1/(1 − ρ)` at most), and `|Y_lm| ≤ 2.5` to order 30, so real
/// transfers stay far below; larger values are damage, and would overflow a frame.
pub const MAX_TRANSFER: f32 = 1e4;

/// A whole SH transport file in memory.
#[derive(Clone, Debug, PartialEq)]
pub struct ShTransportFile {
    /// Header (the scene, its hash, the cubemap the rows were integrated on, the bake settings,
    /// cameras, materials as baked).
    pub meta: TransportMeta,
    /// Order `L` of the SH basis.
    pub order: u32,
    /// Whether the transfer includes visibility (ray-traced, [`super::bake_sh`]) or is the
    /// analytic unshadowed cosine ([`super::bake::bake_unshadowed`]).
    pub shadowed: bool,
    /// Per receiver: the RGB factor applied after the scalar transfer.
    pub tints: Vec<[f32; 3]>,
    /// Receiver geometry.
    pub geometry: ReceiverGeometry,
    /// Scalar transfer per receiver.
    pub transfer: ShTransfer,
    /// RGB transfer of light bounced off coloured surfaces (untinted), when the bake has it.
    pub indirect: Option<ShTransfer>,
    /// Glossy transfer matrices of the vertices, when the bake has them (`--glossy-order`).
    pub glossy: Option<GlossyTransfer>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Header {
    meta: TransportMeta,
    order: u32,
    shadowed: bool,
}

impl ShTransportFile {
    /// Magic bytes.
    pub const MAGIC: [u8; 8] = *b"RLSHPRT\0";
    /// Format version this build writes and reads.
    pub const VERSION: u32 = 1;

    /// Serializes the whole file.
    pub fn to_bytes(&self) -> Vec<u8> {
        let header = serde_json::to_vec(&Header {
            meta: self.meta.clone(),
            order: self.order,
            shadowed: self.shadowed,
        })
        .expect("header serializes");
        let mut out = Vec::with_capacity(self.bytes() + 1024);
        write_receivers(&mut out, &self.tints, &self.geometry);
        write_transfer(&mut out, &self.transfer);
        match &self.indirect {
            None => put(&mut out, [0u32].into_iter(), u32::to_le_bytes),
            Some(t) => {
                put(&mut out, [1u32].into_iter(), u32::to_le_bytes);
                write_transfer(&mut out, t);
            }
        }
        match &self.glossy {
            None => put(&mut out, [0u32].into_iter(), u32::to_le_bytes),
            Some(g) => {
                put(&mut out, [1u32, g.order].into_iter(), u32::to_le_bytes);
                put(
                    &mut out,
                    g.vertex_material.iter().copied(),
                    u16::to_le_bytes,
                );
                put(&mut out, g.values.iter().copied(), f32::to_le_bytes);
            }
        }
        seal(Self::MAGIC, Self::VERSION, &header, &out)
    }

    /// Bytes of the transfer values.
    pub fn bytes(&self) -> usize {
        self.transfer.bytes()
            + self.indirect.as_ref().map_or(0, ShTransfer::bytes)
            + self.glossy.as_ref().map_or(0, GlossyTransfer::bytes)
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
        crate::transport::read_header(path, Self::MAGIC, Self::VERSION, Some("meta"))
    }

    /// Refuses the file if it was baked from a different version of `scene`.
    pub fn check_scene(&self, scene: &crate::mesh::Scene) -> Result<(), TransportError> {
        self.meta.check_scene(scene)
    }
}

fn write_transfer(out: &mut Vec<u8>, t: &ShTransfer) {
    put(
        out,
        [t.channels, t.block_size].into_iter(),
        u32::to_le_bytes,
    );
    put(out, t.values.iter().copied(), f32::to_le_bytes);
}

fn read_transfer(
    r: &mut Reader,
    order: u32,
    receivers: u32,
    channels: u32,
    what: &str,
) -> Result<ShTransfer, String> {
    let head = r.u32s(what)?;
    let [c, block_size] = head[..] else {
        return Err(format!("{what}: bad head"));
    };
    if c != channels {
        return Err(format!("{what}: {c} channels, {channels} expected"));
    }
    if !(1..=MAX_BLOCK).contains(&block_size) {
        return Err(format!(
            "{what}: block size {block_size} outside 1..={MAX_BLOCK}"
        ));
    }
    let values = r.f32s(what)?;
    let expected = receivers as usize * channels as usize * terms(order);
    if values.len() != expected {
        return Err(format!(
            "{what}: {} values, {expected} expected ({receivers} receivers × {channels} × {} terms)",
            values.len(),
            terms(order)
        ));
    }
    if !values
        .iter()
        .all(|v| (-MAX_TRANSFER..=MAX_TRANSFER).contains(v))
    {
        return Err(format!(
            "{what}: a value is not finite or beyond ±{MAX_TRANSFER:e}"
        ));
    }
    Ok(ShTransfer {
        order,
        channels,
        receivers,
        block_size,
        values,
    })
}

fn read_payload(header: Header, r: &mut Reader) -> Result<ShTransportFile, String> {
    let Header {
        meta,
        order,
        shadowed,
    } = header;
    check_order(order).map_err(|e| e.to_string())?;
    let (tints, geometry) = read_receivers(r, &meta)?;
    let n = meta.receivers;
    let transfer = read_transfer(r, order, n, 1, "transfer")?;
    let indirect = match r.u32s("indirect flag")?[..] {
        [0] => None,
        [1] => {
            let t = read_transfer(r, order, n, 3, "indirect transfer")?;
            if t.block_size != transfer.block_size {
                return Err(format!(
                    "indirect transfer: blocks of {} receivers, the transfer's of {}",
                    t.block_size, transfer.block_size
                ));
            }
            Some(t)
        }
        _ => return Err("bad indirect flag".into()),
    };
    let glossy = match r.u32s("glossy flag")?[..] {
        [0] => None,
        [1, order] => {
            if order > MAX_GLOSSY_ORDER {
                return Err(format!(
                    "glossy order {order} above the maximum of {MAX_GLOSSY_ORDER}"
                ));
            }
            if meta.receiver_kind != ReceiverKind::Vertices {
                return Err("glossy transfer of pixel receivers".into());
            }
            let vertex_material = r.array("vertex materials", u16::from_le_bytes)?;
            let values = r.f32s("glossy transfer")?;
            if vertex_material.len() != n as usize || values.len() != n as usize * packed_len(order)
            {
                return Err(format!(
                    "glossy transfer: {} materials and {} values for {n} vertices at order {order}",
                    vertex_material.len(),
                    values.len()
                ));
            }
            if vertex_material
                .iter()
                .any(|&m| m as usize >= meta.materials.len())
            {
                return Err("glossy transfer: vertex material out of range".into());
            }
            if !values
                .iter()
                .all(|v| (-MAX_TRANSFER..=MAX_TRANSFER).contains(v))
            {
                return Err(format!(
                    "glossy transfer: a value is not finite or beyond ±{MAX_TRANSFER:e}"
                ));
            }
            Some(GlossyTransfer {
                order,
                vertex_material,
                values,
            })
        }
        _ => return Err("bad glossy flag".into()),
    };
    Ok(ShTransportFile {
        meta,
        order,
        shadowed,
        tints,
        geometry,
        transfer,
        indirect,
        glossy,
    })
}
