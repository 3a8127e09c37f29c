//! The in–out mode's transport file (`.rlt`, kind "in–out"): the shared container (magic,
//! version, JSON header, payload arrays, CRC-32, atomic writes; see [`crate::transport`]) around
//! the mesh, each material's factor tables and the factor transport.
//!
//! ```text
//! magic      8 bytes  "RLINOUT\0"
//! version    u32      InOutTransportFile::VERSION
//! header_len u32      bytes of the JSON header
//! header     JSON     {"meta": TransportMeta, "factor_bound": bound, "factor_errors": [per
//!                     material], "cpca": null | {"vectors": M, "error": e}}
//! payload    arrays   positions, normals (f32 ×3), triangles (u32 ×3), vertex materials (u16,
//!                     name order), then per material: modes ([m, sine] u32 pairs, K_m of them),
//!                     G (f32, K_m × RADIAL_CELLS), σH (f32, K_m × 3 × RADIAL_CELLS); then [K] (u32)
//!                     and the transport: plain, the matrix of V·K receivers; clustered, [clusters]
//!                     (u32), the vertices' clusters (u32), weights (f32, V × M) and the matrix of
//!                     clusters·(M+1)·K receivers. A matrix as the wavelet file writes one.
//! checksum   u32      CRC-32 (IEEE) of every byte before it
//! ```

use std::path::Path;

use protocol::CubemapLayout;
use serde::{Deserialize, Serialize};

use super::cpca::{Clustered, MAX_CLUSTERS, MAX_VECTORS};
use crate::brdf::factor::{FactorTables, AZIMUTH_SAMPLES, MAX_FACTORS, RADIAL_CELLS};
use crate::transport::{
    open, put, read_file, read_geometry, read_matrix, seal, write_atomic, write_geometry,
    write_matrix, Reader, ReceiverGeometry, ReceiverKind, SparseTransport, TransportError,
    TransportMeta,
};

/// The largest factor table value or CPCA weight a file may hold: real ones stay orders of
/// magnitude below; larger ones are damage, and would overflow a frame.
pub const MAX_TABLE_VALUE: f32 = 1e6;

/// One material's factorization as the file keeps it.
#[derive(Clone, Debug, PartialEq)]
pub struct MaterialFactors {
    /// Its `K_m` factors' tables.
    pub tables: FactorTables,
    /// Their relative L2 error against the BRDF ([`crate::brdf::factor::Factorization`]).
    pub error: f64,
}

/// The factor transport, plain or clustered.
#[derive(Clone, Debug, PartialEq)]
pub enum InOutTransport {
    /// One scalar matrix of `(factor, vertex)` receivers, `r = k · V + v`.
    Plain {
        /// Factors per vertex, `K`.
        factors: u32,
        /// The rows.
        matrix: SparseTransport,
    },
    /// Clustered PCA ([`super::cpca`]).
    Clustered(Clustered),
}

impl InOutTransport {
    /// Factors per vertex, `K`.
    pub fn factors(&self) -> u32 {
        match self {
            InOutTransport::Plain { factors, .. } => *factors,
            InOutTransport::Clustered(c) => c.factors,
        }
    }

    /// The matrix the lighting meets.
    pub fn matrix(&self) -> &SparseTransport {
        match self {
            InOutTransport::Plain { matrix, .. } => matrix,
            InOutTransport::Clustered(c) => &c.matrix,
        }
    }

    /// Bytes in memory: the matrix, and the clusters' weights and indices.
    pub fn bytes(&self) -> usize {
        match self {
            InOutTransport::Plain { matrix, .. } => matrix.bytes(),
            InOutTransport::Clustered(c) => {
                c.matrix.bytes() + c.weights.len() * 4 + c.cluster_of.len() * 4
            }
        }
    }
}

/// A whole in–out transport file in memory.
#[derive(Clone, Debug, PartialEq)]
pub struct InOutTransportFile {
    /// Header (the scene, its hash, the basis, the bake settings, cameras, materials as baked).
    pub meta: TransportMeta,
    /// The factorization's error bound the bake used.
    pub bound: f64,
    /// World-space vertex positions.
    pub positions: Vec<[f32; 3]>,
    /// Unit shading normals (world space).
    pub normals: Vec<[f32; 3]>,
    /// Triangles.
    pub triangles: Vec<[u32; 3]>,
    /// Per vertex: an index into `meta.materials` in name order.
    pub vertex_material: Vec<u16>,
    /// Per material (name order): its factors.
    pub materials: Vec<MaterialFactors>,
    /// The factor transport.
    pub transport: InOutTransport,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Header {
    meta: TransportMeta,
    factor_bound: f64,
    factor_errors: Vec<f64>,
    cpca: Option<CpcaHeader>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct CpcaHeader {
    vectors: u32,
    error: f64,
}

impl InOutTransportFile {
    /// Magic bytes.
    pub const MAGIC: [u8; 8] = *b"RLINOUT\0";
    /// Format version this build writes and reads.
    pub const VERSION: u32 = 1;

    /// Serializes the whole file.
    pub fn to_bytes(&self) -> Vec<u8> {
        let header = serde_json::to_vec(&Header {
            meta: self.meta.clone(),
            factor_bound: self.bound,
            factor_errors: self.materials.iter().map(|m| m.error).collect(),
            cpca: match &self.transport {
                InOutTransport::Plain { .. } => None,
                InOutTransport::Clustered(c) => Some(CpcaHeader {
                    vectors: c.vectors,
                    error: c.error,
                }),
            },
        })
        .expect("header serializes");
        let mut out = Vec::with_capacity(self.transport.bytes() + 64 * self.positions.len());
        write_geometry(&mut out, &self.geometry());
        put(
            &mut out,
            self.vertex_material.iter().copied(),
            u16::to_le_bytes,
        );
        for m in &self.materials {
            let t = &m.tables;
            put(
                &mut out,
                t.modes
                    .iter()
                    .flat_map(|&(f, s)| [f, s as u32])
                    .collect::<Vec<_>>()
                    .into_iter(),
                u32::to_le_bytes,
            );
            put(&mut out, t.incoming.iter().copied(), f32::to_le_bytes);
            put(&mut out, t.outgoing.iter().copied(), f32::to_le_bytes);
        }
        put(
            &mut out,
            [self.transport.factors()].into_iter(),
            u32::to_le_bytes,
        );
        match &self.transport {
            InOutTransport::Plain { matrix, .. } => write_matrix(&mut out, matrix),
            InOutTransport::Clustered(c) => {
                put(
                    &mut out,
                    [c.clusters() as u32].into_iter(),
                    u32::to_le_bytes,
                );
                put(&mut out, c.cluster_of.iter().copied(), u32::to_le_bytes);
                put(&mut out, c.weights.iter().copied(), f32::to_le_bytes);
                write_matrix(&mut out, &c.matrix);
            }
        }
        seal(Self::MAGIC, Self::VERSION, &header, &out)
    }

    /// The vertices as receiver geometry.
    pub fn geometry(&self) -> ReceiverGeometry {
        ReceiverGeometry::Vertices {
            positions: self.positions.clone(),
            normals: self.normals.clone(),
            triangles: self.triangles.clone(),
        }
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

fn bounded(values: &[f32], what: &str) -> Result<(), String> {
    if values
        .iter()
        .all(|v| (-MAX_TABLE_VALUE..=MAX_TABLE_VALUE).contains(v))
    {
        Ok(())
    } else {
        Err(format!(
            "{what}: a value is not finite or beyond ±{MAX_TABLE_VALUE:e}"
        ))
    }
}

/// Refuses a matrix holding a value (or an i16 scale) beyond ±[`MAX_TABLE_VALUE`]: real rows are
/// radiance transfer and stay far below; larger ones are damage, and would overflow a frame.
fn bounded_matrix(m: &SparseTransport, what: &str) -> Result<(), String> {
    m.blocks.iter().try_for_each(|b| match &b.values {
        crate::transport::BlockValues::F32(v) => bounded(v, what),
        crate::transport::BlockValues::I16 { scales, .. } => bounded(scales, what),
    })
}

fn read_payload(header: Header, r: &mut Reader) -> Result<InOutTransportFile, String> {
    let Header {
        meta,
        factor_bound,
        factor_errors,
        cpca,
    } = header;
    if meta.receiver_kind != ReceiverKind::Vertices {
        return Err("the in–out mode has vertex receivers only".into());
    }
    if !(factor_bound.is_finite() && (0.0..1.0).contains(&factor_bound)) {
        return Err(format!("factor bound {factor_bound} outside [0, 1)"));
    }
    if factor_errors.len() != meta.materials.len()
        || factor_errors.iter().any(|e| !(e.is_finite() && *e >= 0.0))
    {
        return Err("factor errors: one finite, non-negative error per material".into());
    }
    let layout = CubemapLayout::new(meta.resolution).map_err(|e| e.to_string())?;
    let n = meta.receivers as usize;
    let ReceiverGeometry::Vertices {
        positions,
        normals,
        triangles,
    } = read_geometry(r, &meta)?
    else {
        unreachable!("vertex receivers read vertex geometry");
    };
    // The local frames the factors are evaluated in are built from the normals: `read_geometry`
    // refuses every length but one and zero, and a zero normal has no frame.
    if normals.contains(&[0.0; 3]) {
        return Err("a vertex normal is not of unit length".into());
    }
    let vertex_material = r.array("vertex materials", u16::from_le_bytes)?;
    if vertex_material.len() != n {
        return Err(format!(
            "{} vertex materials for {n} vertices",
            vertex_material.len()
        ));
    }
    if vertex_material
        .iter()
        .any(|&m| m as usize >= meta.materials.len())
    {
        return Err("vertex material out of range".into());
    }
    let mut materials = Vec::with_capacity(meta.materials.len());
    for (i, error) in factor_errors.into_iter().enumerate() {
        let modes = r.u32s("factor modes")?;
        if modes.len() % 2 != 0 || modes.len() / 2 > MAX_FACTORS {
            return Err(format!("material {i}: bad factor modes"));
        }
        let modes: Vec<(u32, bool)> = modes
            .chunks_exact(2)
            .map(|p| match (p[0], p[1]) {
                (m, s @ (0 | 1)) if m as usize <= AZIMUTH_SAMPLES / 2 => Ok((m, s == 1)),
                _ => Err(format!("material {i}: factor mode {p:?} out of range")),
            })
            .collect::<Result<_, _>>()?;
        let incoming = r.f32s("incoming factors")?;
        let outgoing = r.f32s("outgoing factors")?;
        let k = modes.len();
        if incoming.len() != k * RADIAL_CELLS || outgoing.len() != k * 3 * RADIAL_CELLS {
            return Err(format!(
                "material {i}: {} incoming and {} outgoing values for {k} factors",
                incoming.len(),
                outgoing.len()
            ));
        }
        bounded(&incoming, "incoming factors")?;
        bounded(&outgoing, "outgoing factors")?;
        materials.push(MaterialFactors {
            tables: FactorTables {
                modes,
                incoming,
                outgoing,
            },
            error,
        });
    }
    let k = match r.u32s("factor count")?[..] {
        [k] => k as usize,
        _ => return Err("bad factor count".into()),
    };
    if k != materials.iter().map(|m| m.tables.len()).max().unwrap_or(0) {
        return Err(format!(
            "{k} factors per vertex, not the most any material keeps"
        ));
    }
    let transport = match cpca {
        None => InOutTransport::Plain {
            factors: k as u32,
            matrix: read_matrix(r, layout, n * k, "factor transport")?,
        },
        Some(CpcaHeader { vectors, error }) => {
            let m = vectors as usize;
            if m > MAX_VECTORS || !(error.is_finite() && error >= 0.0) {
                return Err(format!("clustering: {m} vectors, error {error}"));
            }
            let clusters = match r.u32s("cluster count")?[..] {
                [c] if (1..=MAX_CLUSTERS as u32).contains(&c) => c as usize,
                _ => return Err("bad cluster count".into()),
            };
            let cluster_of = r.u32s("vertex clusters")?;
            let weights = r.f32s("cluster weights")?;
            if cluster_of.len() != n || weights.len() != n * m {
                return Err(format!(
                    "{} clusters and {} weights for {n} vertices of {m} vectors",
                    cluster_of.len(),
                    weights.len()
                ));
            }
            if cluster_of.iter().any(|&c| c as usize >= clusters) {
                return Err("vertex cluster out of range".into());
            }
            bounded(&weights, "cluster weights")?;
            let matrix = read_matrix(r, layout, clusters * (m + 1) * k, "cluster transport")?;
            InOutTransport::Clustered(Clustered {
                factors: k as u32,
                vectors,
                cluster_of,
                weights,
                matrix,
                error,
            })
        }
    };
    bounded_matrix(transport.matrix(), "factor transport")?;
    Ok(InOutTransportFile {
        meta,
        bound: factor_bound,
        positions,
        normals,
        triangles,
        vertex_material,
        materials,
        transport,
    })
}
