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
use scenes::brdf::{view_above_horizon, MIN_VIEW_COS};
use scenes::inout::InOutTransport;

use crate::evaluate::{relight_untinted, RelightError};

pub use scene::InOutScene;

/// Vertices in a parallel task of the per-vertex steps.
const CHUNK: usize = 4_096;

/// The vertices' positions and unit shading normals (world space), one plane per coordinate so
/// that the view step reads 24 bytes a vertex in wide loads. A vertex's local frame is
/// [`local_frame`] of its normal, made again by each view step (a dozen operations, cheaper than
/// reading two more vectors).
#[derive(Clone, Debug)]
pub struct VertexFrames {
    /// Positions: x, y and z planes.
    positions: [Vec<f32>; 3],
    /// Unit normals: x, y and z planes.
    normals: [Vec<f32>; 3],
}

impl VertexFrames {
    /// From positions and unit normals.
    pub fn new(positions: &[[f32; 3]], normals: &[[f32; 3]]) -> Self {
        assert_eq!(positions.len(), normals.len());
        let planes = |v: &[[f32; 3]]| std::array::from_fn(|c| v.iter().map(|p| p[c]).collect());
        Self {
            positions: planes(positions),
            normals: planes(normals),
        }
    }

    /// Vertices.
    pub fn len(&self) -> usize {
        self.positions[0].len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Vertex `v`'s position, tangent, bitangent and normal.
    pub fn frame(&self, v: usize) -> [Vec3; 4] {
        let p = Vec3::new(
            self.positions[0][v],
            self.positions[1][v],
            self.positions[2][v],
        );
        let n = Vec3::new(self.normals[0][v], self.normals[1][v], self.normals[2][v]);
        let (t, b) = local_frame(n);
        [p, t, b, n]
    }

    /// The view points of vertices `first..first + out.len()` (at most [`VIEW_BATCH`]) for a
    /// camera at `eye`: [`ViewPoint::of`] each vertex's unit view direction in its local frame,
    /// computed lane by lane without branches, so that the compiler makes vector code of it (the
    /// same arithmetic up to rounding; tested).
    #[inline(always)]
    fn view_points(&self, first: usize, eye: Vec3, out: &mut ViewPoints) {
        let len = out.len;
        let [px, py, pz] = &self.positions;
        let [nx, ny, nz] = &self.normals;
        let (px, py, pz) = (
            &px[first..first + len],
            &py[first..first + len],
            &pz[first..first + len],
        );
        let (nx, ny, nz) = (
            &nx[first..first + len],
            &ny[first..first + len],
            &nz[first..first + len],
        );
        let grazing = (1.0 - MIN_VIEW_COS * MIN_VIEW_COS).sqrt();
        let cells = RADIAL_CELLS as f32;
        for i in 0..len {
            let (dx, dy, dz) = (eye.x - px[i], eye.y - py[i], eye.z - pz[i]);
            let (nx, ny, nz) = (nx[i], ny[i], nz[i]);
            // local_frame(n)
            let sign = 1f32.copysign(nz);
            let a = -1.0 / (sign + nz);
            let b = nx * ny * a;
            let (tx, ty, tz) = (1.0 + sign * nx * nx * a, sign * b, -sign * nx);
            let (bx, by, bz) = (b, sign + ny * ny * a, -ny);
            let length2 = dx * dx + dy * dy + dz * dz;
            let inv = if length2 > 0.0 {
                1.0 / length2.sqrt()
            } else {
                0.0
            };
            let mut x = (dx * tx + dy * ty + dz * tz) * inv;
            let mut y = (dx * bx + dy * by + dz * bz) * inv;
            let mut z = (dx * nx + dy * ny + dz * nz) * inv;
            // view_above_horizon(+Z, ·)
            let r2 = x * x + y * y;
            let low = z < MIN_VIEW_COS;
            let flat = r2 <= 1e-10;
            let scale = grazing / r2.max(1e-30).sqrt();
            let (rx, ry) = if flat {
                (0.0, grazing)
            } else {
                (x * scale, y * scale)
            };
            if low {
                (x, y, z) = (rx, ry, MIN_VIEW_COS);
            }
            // radial_position(z)
            let u = (1.0 - z).max(0.0).sqrt();
            let t = (u * cells - 0.5).clamp(0.0, cells - 1.0);
            let cell = (t as u32).min(RADIAL_CELLS as u32 - 2);
            out.cell[i] = cell;
            out.weight[i] = t - cell as f32;
            // fill_azimuths' first step
            let r = (x * x + y * y).sqrt();
            let pole = r <= 1e-12;
            let inv_r = 1.0 / r.max(1e-30);
            out.cos[i] = if pole { 1.0 } else { x * inv_r };
            out.sin[i] = if pole { 0.0 } else { y * inv_r };
        }
    }
}

/// The view points of a batch of vertices, by lane ([`VertexFrames::view_points`]).
struct ViewPoints {
    len: usize,
    cell: [u32; VIEW_BATCH],
    weight: [f32; VIEW_BATCH],
    cos: [f32; VIEW_BATCH],
    sin: [f32; VIEW_BATCH],
}

impl ViewPoints {
    fn new() -> Self {
        Self {
            len: 0,
            cell: [0; VIEW_BATCH],
            weight: [0.0; VIEW_BATCH],
            cos: [0.0; VIEW_BATCH],
            sin: [0.0; VIEW_BATCH],
        }
    }

    fn get(&self, i: usize) -> ViewPoint {
        ViewPoint {
            cell: self.cell[i] as usize,
            weight: self.weight[i],
            cos: self.cos[i],
            sin: self.sin[i],
        }
    }
}

/// `C_k(v) = T_k(v) · L` (RGB, the lighting's units times sr⁻¹ of the factors) for every factor
/// and vertex, factor-major (`[k · V + v]`).
pub fn factor_light(
    transport: &InOutTransport,
    vertices: usize,
    lighting: &SparseLighting,
) -> Result<Vec<[f32; 3]>, RelightError> {
    let matrix = transport.matrix();
    match transport {
        InOutTransport::Plain { .. } => relight_untinted(matrix, lighting),
        InOutTransport::Clustered(c) => {
            let projected = relight_untinted(matrix, lighting)?;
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
    let n = frames.len();
    debug_assert!(light.len() >= k * n);
    let mut out = vec![[0f32; 3]; n];
    out.par_chunks_mut(CHUNK)
        .enumerate()
        .for_each(|(chunk, out)| {
            let mut points = ViewPoints::new();
            for (batch, out) in out.chunks_mut(VIEW_BATCH).enumerate() {
                let first = chunk * CHUNK + batch * VIEW_BATCH;
                points.len = out.len();
                frames.view_points(first, eye, &mut points);
                for (i, o) in out.iter_mut().enumerate() {
                    let v = first + i;
                    let factors = &outgoing[vertex_material[v] as usize];
                    *o = factors.reflect_at(&points.get(i), |f| light[f * n + v]);
                }
            }
        });
    out
}

/// [`exit`] one vertex at a time: each vertex's local frame and [`ViewPoint::of`] its view
/// direction, then its factor sum. The reference the batched view points are held to (tests), and
/// the bench's side-by-side baseline.
pub fn exit_per_vertex(
    frames: &VertexFrames,
    vertex_material: &[u16],
    outgoing: &[std::sync::Arc<ViewFactors>],
    light: &[[f32; 3]],
    k: usize,
    eye: Vec3,
) -> Vec<[f32; 3]> {
    let n = frames.len();
    debug_assert!(light.len() >= k * n);
    (0..n)
        .into_par_iter()
        .with_min_len(CHUNK)
        .map(|v| {
            let [p, t, b, nrm] = frames.frame(v);
            let d = (eye - p).normalize_or_zero();
            let point = ViewPoint::of(Vec3::new(d.dot(t), d.dot(b), d.dot(nrm)));
            outgoing[vertex_material[v] as usize].reflect_at(&point, |f| light[f * n + v])
        })
        .collect()
}

#[cfg(test)]
mod tests;
