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

pub mod gpu;
pub mod scene;

use glam::Vec3;
use protocol::SparseLighting;
use rayon::prelude::*;
use scenes::brdf::factor::{
    fill_azimuths, local_frame, radial_position, FactorTables, RADIAL_CELLS,
};
use scenes::brdf::view_above_horizon;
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

/// A lighting's terms as bits, sorted: equal keys, equal lighting (the factor light's caches).
pub(crate) fn lighting_key(lighting: &SparseLighting) -> Vec<(u32, [u32; 3])> {
    let mut key: Vec<(u32, [u32; 3])> = lighting
        .terms
        .iter()
        .map(|t| (t.index, t.rgb.map(f32::to_bits)))
        .collect();
    key.sort_unstable();
    key
}

/// A material's outgoing factors laid out for the view step: the factors by ascending azimuthal
/// frequency (so that one recurrence steps `cos mφ`, `sin mφ` forward across them), and per
/// radial cell every factor's three channels side by side in that order
/// (`[(cell · K + j) · 3 + c]`), so a vertex reads two contiguous runs.
#[derive(Clone, Debug, PartialEq)]
pub struct ViewFactors {
    /// The factors' tables as baked or projected.
    pub tables: FactorTables,
    /// By ascending `(m, sine)`: the frequency, whether it is the sine, and the factor's place
    /// `k` in the tables (its plane of the factor light).
    order: Vec<(u32, bool, u32)>,
    /// `σ_k H_k,c` cell-major, in `order`.
    cells: Vec<f32>,
}

impl ViewFactors {
    /// From a material's tables.
    pub fn new(tables: FactorTables) -> Self {
        let k = tables.len();
        let r = RADIAL_CELLS;
        let mut order: Vec<(u32, bool, u32)> = tables
            .modes
            .iter()
            .enumerate()
            .map(|(plane, &(m, sine))| (m, sine, plane as u32))
            .collect();
        order.sort_unstable();
        let mut cells = vec![0f32; r * k * 3];
        for (j, &(_, _, f)) in order.iter().enumerate() {
            for c in 0..3 {
                for i in 0..r {
                    cells[(i * k + j) * 3 + c] = tables.outgoing[(f as usize * 3 + c) * r + i];
                }
            }
        }
        Self {
            order,
            cells,
            tables,
        }
    }

    /// Factors, `K_m`.
    pub fn len(&self) -> usize {
        self.order.len()
    }

    /// Whether the material has no factors (black).
    pub fn is_empty(&self) -> bool {
        self.order.is_empty()
    }

    /// The factors by ascending frequency: `(m, sine, k)`, `k` the factor's place in the tables.
    pub fn order(&self) -> &[(u32, bool, u32)] {
        &self.order
    }

    /// `σ_k H_k,c` per radial cell in [`Self::order`]: `[(cell · K + j) · 3 + c]`.
    pub fn cells(&self) -> &[f32] {
        &self.cells
    }

    /// `Σ_k h_k(ω_o) ⊙ light(k)` for a vertex's unit local view direction `d`, read above the
    /// horizon ([`view_above_horizon`]): the view step of one vertex. The azimuths are
    /// [`fill_azimuths`]' recurrence, stepped only as far as the factors need; the same
    /// arithmetic as [`FactorTables::outgoing`] at the raised direction (tested).
    #[inline]
    pub fn reflect(&self, d: Vec3, light: impl Fn(usize) -> [f32; 3]) -> [f32; 3] {
        self.reflect_at(&ViewPoint::of(d), light)
    }

    /// [`Self::reflect`] at a direction's [`ViewPoint`].
    #[inline]
    pub fn reflect_at(&self, p: &ViewPoint, light: impl Fn(usize) -> [f32; 3]) -> [f32; 3] {
        if self.order.is_empty() {
            return [0.0; 3];
        }
        let (i, t, c1, s1) = (p.cell, p.weight, p.cos, p.sin);
        let (mut c, mut s) = (1f32, 0f32);
        let mut frequency = 0;
        let row = self.order.len() * 3;
        let (lo, hi) = (
            &self.cells[i * row..(i + 1) * row],
            &self.cells[(i + 1) * row..(i + 2) * row],
        );
        let mut acc = [0f32; 3];
        for (j, &(m, sine, f)) in self.order.iter().enumerate() {
            while frequency < m {
                (c, s) = (c * c1 - s * s1, s * c1 + c * s1);
                frequency += 1;
            }
            let e = if sine { s } else { c };
            let l = light(f as usize);
            for ch in 0..3 {
                let (a, b) = (lo[j * 3 + ch], hi[j * 3 + ch]);
                acc[ch] += (a + t * (b - a)) * e * l[ch];
            }
        }
        acc
    }
}

/// Where a unit local direction falls in the outgoing factors' tables: its radial cell and the
/// next cell's weight ([`radial_position`]), and `cos φ`, `sin φ` ([`fill_azimuths`]' first
/// step). The part of the view step that does not depend on the material.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ViewPoint {
    /// The radial cell.
    pub cell: usize,
    /// The next cell's weight.
    pub weight: f32,
    /// `cos φ` (1 at the pole).
    pub cos: f32,
    /// `sin φ` (0 at the pole).
    pub sin: f32,
}

impl ViewPoint {
    /// Of a vertex's unit local view direction `d`, read above the horizon
    /// ([`relight_scenes::brdf::view_above_horizon`]).
    #[inline]
    pub fn of(d: Vec3) -> Self {
        let d = view_above_horizon(Vec3::Z, d);
        let (cell, weight) = radial_position(d.z);
        let mut step = [(0f32, 0f32); 2];
        fill_azimuths(d, &mut step);
        Self {
            cell,
            weight,
            cos: step[1].0,
            sin: step[1].1,
        }
    }
}

/// Vertices whose view points [`exit`] makes together before their factor sums: independent
/// square roots and divisions, which overlap, instead of one vertex's chain at a time.
const VIEW_BATCH: usize = 16;

/// Each vertex's radiance towards `eye` (RGB): `Σ_k h_k(ω_o) ⊙ C_k(v)` with `ω_o` in the
/// vertex's local frame, `outgoing[material]` its material's outgoing factors (the first `K_m`
/// of the `k` factor planes of `light`, which [`factor_light`] made).
pub fn exit(
    frames: &VertexFrames,
    vertex_material: &[u16],
    outgoing: &[std::sync::Arc<ViewFactors>],
    light: &[[f32; 3]],
    k: usize,
    eye: Vec3,
) -> Vec<[f32; 3]> {
    let n = frames.positions.len();
    debug_assert!(light.len() >= k * n);
    let mut out = vec![[0f32; 3]; n];
    out.par_chunks_mut(CHUNK)
        .enumerate()
        .for_each(|(chunk, out)| {
            let mut points = [ViewPoint::default(); VIEW_BATCH];
            for (batch, out) in out.chunks_mut(VIEW_BATCH).enumerate() {
                let first = chunk * CHUNK + batch * VIEW_BATCH;
                let vertices = first..first + out.len();
                for ((p, pos), &[t, b, nrm]) in points
                    .iter_mut()
                    .zip(&frames.positions[vertices.clone()])
                    .zip(&frames.frames[vertices.clone()])
                {
                    let d = eye - *pos;
                    *p =
                        ViewPoint::of(Vec3::new(d.dot(t), d.dot(b), d.dot(nrm)) * d.length_recip());
                }
                for ((o, p), v) in out.iter_mut().zip(&points).zip(vertices) {
                    let factors = &outgoing[vertex_material[v] as usize];
                    *o = factors.reflect_at(p, |f| light[f * n + v]);
                }
            }
        });
    out
}

#[cfg(test)]
mod tests;
