//! The in–out mode's evaluation (Wang et al. 2004, Liu et al. 2004): `B_v = Σ_k h_k(ω_o) ⊙
//! (T_k(v) · L)` per vertex, in two steps with different triggers.
//!
//! * **A lighting change** ([`factor_light`]): the dot products `C_k(v) = T_k(v) · L`, RGB, for
//!   every factor of every vertex. A plain transport is the wavelet mode's sparse kernel over its
//!   `(factor, vertex)` receivers; a clustered one is the same kernel over the clusters' mean and
//!   vector rows (`(M + 1) · K` a cluster) and then `K · M` multiply-adds per vertex with its
//!   weights. [`scene::InOutScene`] keeps the result for the most recent lightings.
//! * **A view change** ([`exit`]): per vertex, `ω_o` in its local frame
//!   ([`scenes::brdf::factor::local_frame`], built once per vertex at load), the `K` outgoing
//!   factors there, and `K` RGB multiply-adds.
//!
//! The brute-force reference is [`scenes::inout::bake::reference_radiance`]: the full BRDF over
//! the bake's own rays.

pub mod scene;

use glam::Vec3;
use protocol::SparseLighting;
use rayon::prelude::*;
use scenes::brdf::factor::{local_frame, FactorTables};
use scenes::inout::InOutTransport;

use crate::evaluate::{relight_transport, RelightError};

pub use scene::InOutScene;

/// Vertices in a parallel task of the per-vertex steps.
const CHUNK: usize = 4_096;

/// The vertices' positions and local shading frames (world space).
#[derive(Clone, Debug)]
pub struct VertexFrames {
    /// Positions.
    pub positions: Vec<Vec3>,
    /// `(tangent, bitangent, normal)` per vertex.
    pub frames: Vec<[Vec3; 3]>,
}

impl VertexFrames {
    /// From positions and unit normals.
    pub fn new(positions: &[[f32; 3]], normals: &[[f32; 3]]) -> Self {
        Self {
            positions: positions.iter().map(|&p| Vec3::from(p)).collect(),
            frames: normals
                .iter()
                .map(|&n| {
                    let n = Vec3::from(n);
                    let (t, b) = local_frame(n);
                    [t, b, n]
                })
                .collect(),
        }
    }
}

/// `C_k(v) = T_k(v) · L` (RGB, the lighting's units times sr⁻¹ of the factors) for every factor
/// and vertex, factor-major (`[k · V + v]`); `ones` holds at least as many unit tints as the
/// transport's matrix has receivers.
pub fn factor_light(
    transport: &InOutTransport,
    vertices: usize,
    ones: &[[f32; 3]],
    lighting: &SparseLighting,
) -> Result<Vec<[f32; 3]>, RelightError> {
    let matrix = transport.matrix();
    let tints = &ones[..matrix.receivers as usize];
    match transport {
        InOutTransport::Plain { .. } => relight_transport(matrix, tints, None, lighting),
        InOutTransport::Clustered(c) => {
            let projected = relight_transport(matrix, tints, None, lighting)?;
            let (k, m) = (c.factors as usize, c.vectors as usize);
            let mut out = vec![[0f32; 3]; k * vertices];
            out.par_chunks_mut(CHUNK)
                .enumerate()
                .for_each(|(chunk, out)| {
                    let first = chunk * CHUNK;
                    for (i, o) in out.iter_mut().enumerate() {
                        let (f, v) = ((first + i) / vertices, (first + i) % vertices);
                        let base = c.cluster_of[v] as usize * (m + 1) * k;
                        let mut acc = projected[base + f];
                        for (j, &w) in c.weights[v * m..(v + 1) * m].iter().enumerate() {
                            let p = projected[base + (j + 1) * k + f];
                            for ch in 0..3 {
                                acc[ch] += w * p[ch];
                            }
                        }
                        *o = acc;
                    }
                });
            Ok(out)
        }
    }
}

/// Each vertex's radiance towards `eye` (RGB): `Σ_k h_k(ω_o) ⊙ C_k(v)` with `ω_o` in the
/// vertex's local frame, `outgoing[material]` its material's outgoing factors (the first `K_m`
/// of the `k` factor planes of `light`, which [`factor_light`] made).
pub fn exit(
    frames: &VertexFrames,
    vertex_material: &[u16],
    outgoing: &[std::sync::Arc<FactorTables>],
    light: &[[f32; 3]],
    k: usize,
    eye: Vec3,
) -> Vec<[f32; 3]> {
    let n = frames.positions.len();
    let mut out = vec![[0f32; 3]; n];
    out.par_chunks_mut(CHUNK).enumerate().for_each_init(
        || (Vec::new(), vec![[0f32; 3]; k]),
        |(scratch, h), (chunk, out)| {
            let first = chunk * CHUNK;
            for (i, o) in out.iter_mut().enumerate() {
                let v = first + i;
                let [t, b, nrm] = frames.frames[v];
                let wo = (eye - frames.positions[v]).normalize_or_zero();
                let local = Vec3::new(wo.dot(t), wo.dot(b), wo.dot(nrm));
                let tables = &outgoing[vertex_material[v] as usize];
                let km = tables.len();
                tables.outgoing(local, scratch, &mut h[..km]);
                let mut acc = [0f32; 3];
                for (f, h) in h[..km].iter().enumerate() {
                    let c = light[f * n + v];
                    for ch in 0..3 {
                        acc[ch] += h[ch] * c[ch];
                    }
                }
                *o = acc;
            }
        },
    );
    out
}

#[cfg(test)]
mod tests;
