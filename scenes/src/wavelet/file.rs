//! The wavelet mode's transport file (`.rlt`, kind "wavelet"): the shared container (magic,
//! version, JSON header, payload arrays, CRC-32, atomic writes; see [`crate::transport`]) around
//! the receivers and their matrices.
//!
//! ```text
//! magic      8 bytes  "RLTRANS\0"
//! version    u32      WaveletTransportFile::VERSION
//! header_len u32      bytes of the JSON header
//! header     JSON     TransportMeta (scene, scene hash, basis, receivers, bake settings, presets)
//! payload    arrays   tints (f32 ×3); geometry (vertices: positions, normals (f32 ×3), triangles
//!                     (u32 ×3); pixels: the camera (JSON bytes), coverage (f32)); the direct
//!                     matrix; the indirect flag (u32 array of one: 0 none, 1 present) and, if
//!                     present, the indirect matrix (matrices as `crate::transport` writes them)
//! checksum   u32      CRC-32 (IEEE) of every byte before it
//! ```
//!
//! The matrices are column-major within each block of receivers (by lighting coefficient): the
//! wavelet mode's dot products read only the lit columns ([`crate::transport::SparseTransport`]).

use std::path::Path;

use protocol::CubemapLayout;

use crate::transport::{
    open, put, read_file, read_matrix, read_receivers, seal, write_atomic, write_matrix,
    write_receivers, Reader, ReceiverGeometry, SparseTransport, TransportError, TransportMeta,
};

/// A whole transport file in memory.
#[derive(Clone, Debug, PartialEq)]
pub struct WaveletTransportFile {
    /// Header.
    pub meta: TransportMeta,
    /// Receiver geometry.
    pub geometry: ReceiverGeometry,
    /// Per receiver: the RGB factor applied after the scalar transport.
    pub tints: Vec<[f32; 3]>,
    /// The matrix: scalar, the receivers' direct transport (and, in scenes whose surfaces are all
    /// grey, their interreflections too).
    pub transport: SparseTransport,
    /// RGB transport of the light that reached each receiver after bouncing off coloured surfaces
    /// (receiver colour included, no tint applied), in blocks matching [`Self::transport`]'s. Baked
    /// only with interreflections in a scene with a non-grey material; `None` otherwise.
    pub indirect: Option<SparseTransport>,
}

impl WaveletTransportFile {
    /// Magic bytes.
    pub const MAGIC: [u8; 8] = *b"RLTRANS\0";
    /// Format version this build writes and reads.
    pub const VERSION: u32 = 3;

    /// Serializes the whole file.
    pub fn to_bytes(&self) -> Vec<u8> {
        let header = serde_json::to_vec(&self.meta).expect("meta serializes");
        let mut payload = Vec::with_capacity(self.transport.bytes() + 1024);
        write_payload(&mut payload, self);
        seal(Self::MAGIC, Self::VERSION, &header, &payload)
    }

    /// Writes atomically: a temporary file in the same directory, synced, then renamed over `path`.
    pub fn write(&self, path: &Path) -> Result<(), TransportError> {
        write_atomic(path, &self.to_bytes())
    }

    /// Reads and fully validates a file.
    pub fn read(path: &Path) -> Result<Self, TransportError> {
        read_file(path, Self::from_bytes)
    }

    /// Parses and validates bytes; `name` is used in messages.
    pub fn from_bytes(bytes: &[u8], name: &str) -> Result<Self, TransportError> {
        let opened = open(bytes, Self::MAGIC, Self::VERSION, name)?;
        opened.parse(|meta: TransportMeta, r| read_payload(r, meta))
    }

    /// Bytes of the transport matrices in memory (direct and indirect).
    pub fn transport_bytes(&self) -> usize {
        self.transport.bytes() + self.indirect.as_ref().map_or(0, |t| t.bytes())
    }

    /// Per coefficient: the transport-weighted selection weights of every matrix the file holds.
    pub fn column_weights(&self) -> std::borrow::Cow<'_, [f32]> {
        match &self.indirect {
            None => std::borrow::Cow::Borrowed(&self.transport.column_weights),
            Some(b) => std::borrow::Cow::Owned(
                self.transport
                    .column_weights
                    .iter()
                    .zip(&b.column_weights)
                    .map(|(a, b)| a + b)
                    .collect(),
            ),
        }
    }

    /// Reads only the JSON header of the file at `path` (magic, version and header checked; the
    /// payload and its checksum are not read): what a listing of files needs.
    pub fn read_header(path: &Path) -> Result<TransportMeta, TransportError> {
        crate::transport::read_header(path, Self::MAGIC, Self::VERSION, None)
    }

    /// Refuses the file if it was baked from a different version of `scene`.
    pub fn check_scene(&self, scene: &crate::mesh::Scene) -> Result<(), TransportError> {
        self.meta.check_scene(scene)
    }
}

fn write_payload(out: &mut Vec<u8>, f: &WaveletTransportFile) {
    write_receivers(out, &f.tints, &f.geometry);
    write_matrix(out, &f.transport);
    match &f.indirect {
        None => put(out, [0u32].into_iter(), u32::to_le_bytes),
        Some(t) => {
            put(out, [1u32].into_iter(), u32::to_le_bytes);
            write_matrix(out, t);
        }
    }
}

fn read_payload(r: &mut Reader, meta: TransportMeta) -> Result<WaveletTransportFile, String> {
    let layout = CubemapLayout::new(meta.resolution).map_err(|e| e.to_string())?;
    let n = meta.receivers as usize;
    let (tints, geometry) = read_receivers(r, &meta)?;
    let transport = read_matrix(r, layout, n, "transport")?;
    if transport.channels() != 1 {
        return Err("transport: the direct transport must be scalar".into());
    }
    let indirect = match r.u32s("indirect flag")?[..] {
        [0] => None,
        [1] => {
            let t = read_matrix(r, layout, n, "indirect transport")?;
            if t.channels() != 3 {
                return Err("indirect transport: not RGB".into());
            }
            if !t.has_blocks_of(&transport) {
                return Err("indirect transport: blocks differ from the direct transport's".into());
            }
            Some(t)
        }
        _ => return Err("bad indirect flag".into()),
    };
    Ok(WaveletTransportFile {
        transport,
        indirect,
        meta,
        geometry,
        tints,
    })
}
