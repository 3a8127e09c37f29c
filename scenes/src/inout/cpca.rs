//! Clustered PCA of the in–out mode's transport across vertices (Sloan, Hall, Hart and Snyder
//! 2003; survey §5.3).
//!
//! A vertex's transport is one vector `x_v` of `K · 6N²` Haar coefficients (its `K` factor rows
//! side by side). Vertices are clustered, and each cluster keeps a mean `μ_c` and `M` principal
//! vectors `e_cj`, so `x_v ≈ μ_c + Σ_j w_vj e_cj`. A lighting change then costs one dot product
//! of the lighting with each cluster's `(M + 1) · K` rows and `K · M` multiply-adds per vertex,
//! instead of `K` sparse rows per vertex.
//!
//! * **Clusters** never mix materials (their factors differ), and each material gets clusters in
//!   proportion to its vertices (one at least). Within a material, k-means runs on a
//!   32-dimensional random projection of the vectors (Johnson–Lindenstrauss: distances kept to a
//!   few percent, at a fraction of the cost of the full dimension), seeded with runs of
//!   consecutive vertices (neighbours in space) and moving each vertex only among nearby clusters,
//!   so that it stays linear in the vertex count. Sloan et al. iterate clustering and PCA; one
//!   pass is what is done here.
//! * **Principal vectors** by randomized subspace iteration on the centred sparse vectors (two
//!   power steps, oversampled by 4): the exact top-`M` subspace to well within the truncation
//!   below, without a dense covariance of `K · 6N²` squared.
//! * **Storage**: the means and the vectors scaled by their weights' RMS (so their entries are in
//!   transport units, as rows are) are truncated and quantized by the bake's settings, as rows of one
//!   scalar [`SparseTransport`] whose receivers are `(cluster, j, factor)`, `r = (c · (M + 1) + j)
//!   · K + k` (`j = 0` the mean); the weights are f32 per vertex, of unit RMS per vector.

use nalgebra::DMatrix;
use protocol::CubemapLayout;
use rayon::prelude::*;

use crate::bake::{BakeError, BakeSettings};
use crate::transport::SparseTransport;

/// How the transport is clustered.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ClusterSettings {
    /// Clusters over the whole scene (shared among materials by vertex count).
    pub clusters: usize,
    /// Principal vectors per cluster, `M`.
    pub vectors: usize,
}

/// The most clusters a file may hold.
pub const MAX_CLUSTERS: usize = 65_536;
/// The most principal vectors per cluster.
pub const MAX_VECTORS: usize = 64;

/// Dimensions of the random projection k-means runs on.
const PROJECTED: usize = 32;
/// Lloyd iterations.
const LLOYD: usize = 10;
/// Extra vectors of the randomized subspace iteration.
const OVERSAMPLE: usize = 4;
/// Its power steps.
const POWER_STEPS: usize = 2;

/// A clustered transport.
#[derive(Clone, Debug, PartialEq)]
pub struct Clustered {
    /// Factors per vertex, `K`.
    pub factors: u32,
    /// Principal vectors per cluster, `M`.
    pub vectors: u32,
    /// Per vertex: its cluster.
    pub cluster_of: Vec<u32>,
    /// Per vertex and vector: the weight `w_vj`, `[v · M + j]`.
    pub weights: Vec<f32>,
    /// Rows of the means and scaled vectors (see the module's documentation).
    pub matrix: SparseTransport,
    /// Relative L2 error of the clustered approximation before truncation,
    /// `√(Σ_v |x_v − x̂_v|² / Σ_v |x_v|²)`.
    pub error: f64,
}

impl Clustered {
    /// Number of clusters.
    pub fn clusters(&self) -> usize {
        self.matrix.receivers as usize
            / ((self.vectors as usize + 1) * self.factors as usize).max(1)
    }
}

/// Deterministic ±1 of coefficient `i` and projected dimension `d`.
#[inline]
fn sign(i: u64, d: u64) -> f32 {
    let mut x = i.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ d.wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
    x ^= x >> 31;
    x = x.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x ^= x >> 29;
    if x & 1 == 0 {
        1.0
    } else {
        -1.0
    }
}

/// A vertex's vector as `(global coefficient, value)` over its `K` rows.
fn entries<'a>(
    rows: &'a [Vec<(u32, f32)>],
    v: usize,
    k: usize,
    texels: usize,
) -> impl Iterator<Item = (usize, f32)> + 'a {
    (0..k).flat_map(move |j| {
        rows[v * k + j]
            .iter()
            .map(move |&(i, x)| (j * texels + i as usize, x))
    })
}

fn squared_distance(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// Clusters a point may move to: those this many places either side of its own, in the order
/// the clusters start in (the points' order).
const NEIGHBOURS: usize = 8;

/// k-means of `points` (`PROJECTED` values each, in the vertices' Hilbert order) into at most
/// `clusters`; returns each point's cluster, numbered from 0 (empty clusters are dropped).
///
/// The clusters start as equal runs of consecutive points (neighbours in space, as the vertex
/// order is), and a Lloyd iteration moves a point only among its cluster's [`NEIGHBOURS`] on
/// either side: `O(points · NEIGHBOURS)` an iteration instead of `O(points · clusters)`, which at
/// a cluster per 64 vertices made plain k-means quadratic in the vertex count.
fn kmeans(points: &[[f32; PROJECTED]], clusters: usize) -> Vec<u32> {
    let n = points.len();
    let clusters = clusters.clamp(1, n.max(1));
    let mut assignment: Vec<u32> = (0..n).map(|i| (i * clusters / n.max(1)) as u32).collect();
    let mut centres = vec![[0f32; PROJECTED]; clusters];
    let update = |assignment: &[u32], centres: &mut [[f32; PROJECTED]]| {
        let mut sums = vec![[0f64; PROJECTED]; centres.len()];
        let mut counts = vec![0usize; centres.len()];
        for (a, p) in assignment.iter().zip(points) {
            counts[*a as usize] += 1;
            for (s, x) in sums[*a as usize].iter_mut().zip(p) {
                *s += *x as f64;
            }
        }
        for ((c, s), &m) in centres.iter_mut().zip(&sums).zip(&counts) {
            if m > 0 {
                *c = std::array::from_fn(|d| (s[d] / m as f64) as f32);
            } else {
                // An emptied cluster takes no points back.
                *c = [f32::INFINITY; PROJECTED];
            }
        }
    };
    update(&assignment, &mut centres);
    for _ in 0..LLOYD {
        assignment.par_iter_mut().zip(points).for_each(|(a, p)| {
            let own = *a as usize;
            let (lo, hi) = (
                own.saturating_sub(NEIGHBOURS),
                (own + NEIGHBOURS + 1).min(clusters),
            );
            *a = (lo..hi)
                .map(|c| (c, squared_distance(p, &centres[c])))
                .min_by(|x, y| x.1.total_cmp(&y.1))
                .map_or(own as u32, |x| x.0 as u32);
        });
        update(&assignment, &mut centres);
    }
    // Renumber the clusters in use, in order of first appearance.
    let mut map = vec![u32::MAX; centres.len()];
    let mut next = 0;
    for a in assignment.iter_mut() {
        if map[*a as usize] == u32::MAX {
            map[*a as usize] = next;
            next += 1;
        }
        *a = map[*a as usize];
    }
    assignment
}

/// One cluster's mean, scaled vectors (dense, `K · 6N²`), member weights and squared residual.
struct ClusterFit {
    mean: Vec<f32>,
    vectors: Vec<Vec<f32>>,
    /// `[member · M + j]`.
    weights: Vec<f32>,
    residual: f64,
    norm: f64,
}

/// Orthonormalizes the columns of `y` (modified Gram–Schmidt; columns that vanish become zero).
fn orthonormalize(y: &mut DMatrix<f64>) {
    for j in 0..y.ncols() {
        for i in 0..j {
            let d = y.column(i).dot(&y.column(j));
            let ci = y.column(i).clone_owned();
            let mut cj = y.column_mut(j);
            cj.axpy(-d, &ci, 1.0);
        }
        let norm = y.column(j).norm();
        let mut cj = y.column_mut(j);
        if norm > 1e-12 {
            cj /= norm;
        } else {
            cj.fill(0.0);
        }
    }
}

fn fit_cluster(
    rows: &[Vec<(u32, f32)>],
    members: &[usize],
    k: usize,
    texels: usize,
    m: usize,
    seed: u64,
) -> ClusterFit {
    let dim = k * texels;
    let n = members.len();
    let mut mean = vec![0f64; dim];
    let mut norm = 0.0f64;
    for &v in members {
        for (i, x) in entries(rows, v, k, texels) {
            mean[i] += x as f64;
            norm += (x as f64).powi(2);
        }
    }
    mean.iter_mut().for_each(|x| *x /= n as f64);
    let p = (m + OVERSAMPLE).min(n);
    if m == 0 || p == 0 {
        let residual = norm - n as f64 * mean.iter().map(|x| x * x).sum::<f64>();
        return ClusterFit {
            mean: mean.iter().map(|&x| x as f32).collect(),
            vectors: Vec::new(),
            weights: Vec::new(),
            residual: residual.max(0.0),
            norm,
        };
    }
    // Y = (X − 1μᵀ) Z for a dense D × p matrix Z, and Z ← (X − 1μᵀ)ᵀ Q. Z is held transposed,
    // `zt[i · p + j]`, so that an entry of a vertex's sparse vector meets one contiguous run.
    let apply = |zt: &[f64]| -> DMatrix<f64> {
        let mut mz = vec![0f64; p];
        for (i, &mu) in mean.iter().enumerate() {
            if mu != 0.0 {
                for (a, z) in mz.iter_mut().zip(&zt[i * p..(i + 1) * p]) {
                    *a += mu * z;
                }
            }
        }
        let mut y = DMatrix::<f64>::zeros(n, p);
        let mut acc = vec![0f64; p];
        for (r, &v) in members.iter().enumerate() {
            acc.copy_from_slice(&mz);
            acc.iter_mut().for_each(|a| *a = -*a);
            for (i, x) in entries(rows, v, k, texels) {
                let x = x as f64;
                for (a, z) in acc.iter_mut().zip(&zt[i * p..(i + 1) * p]) {
                    *a += x * z;
                }
            }
            for (j, a) in acc.iter().enumerate() {
                y[(r, j)] = *a;
            }
        }
        y
    };
    let apply_t = |q: &DMatrix<f64>| -> Vec<f64> {
        let mut zt = vec![0f64; dim * p];
        let sums: Vec<f64> = (0..p).map(|j| q.column(j).sum()).collect();
        for (r, &v) in members.iter().enumerate() {
            let qr: Vec<f64> = (0..p).map(|j| q[(r, j)]).collect();
            for (i, x) in entries(rows, v, k, texels) {
                let x = x as f64;
                for (z, q) in zt[i * p..(i + 1) * p].iter_mut().zip(&qr) {
                    *z += x * q;
                }
            }
        }
        for (i, &mu) in mean.iter().enumerate() {
            if mu != 0.0 {
                for (z, s) in zt[i * p..(i + 1) * p].iter_mut().zip(&sums) {
                    *z -= mu * s;
                }
            }
        }
        zt
    };
    // A random ±1 start (the hash of the cluster's seed, coefficient and column).
    let omega: Vec<f64> = (0..dim * p)
        .map(|ij| {
            let (i, j) = (ij / p, ij % p);
            sign(i as u64 ^ seed.rotate_left(17), j as u64 + (seed << 8)) as f64
        })
        .collect();
    let mut q = apply(&omega);
    orthonormalize(&mut q);
    for _ in 0..POWER_STEPS {
        let zt = apply_t(&q);
        q = apply(&zt);
        orthonormalize(&mut q);
    }
    // (X − 1μᵀ)ᵀ Q = Z; its top singular directions are the principal vectors.
    let zt = apply_t(&q);
    let mut gram = DMatrix::<f64>::zeros(p, p);
    for i in 0..dim {
        let row = &zt[i * p..(i + 1) * p];
        for a in 0..p {
            if row[a] != 0.0 {
                for b in 0..p {
                    gram[(a, b)] += row[a] * row[b];
                }
            }
        }
    }
    let eig = gram.symmetric_eigen();
    let mut order: Vec<usize> = (0..p).collect();
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let mut vectors = Vec::with_capacity(m);
    let mut units: Vec<Vec<f64>> = Vec::with_capacity(m);
    for &o in order.iter().take(m) {
        let s2 = eig.eigenvalues[o].max(0.0);
        let e: Vec<f64> = if s2 > 1e-30 {
            let v = eig.eigenvectors.column(o);
            let s = s2.sqrt();
            (0..dim)
                .map(|i| {
                    zt[i * p..(i + 1) * p]
                        .iter()
                        .zip(v.iter())
                        .map(|(z, v)| z * v)
                        .sum::<f64>()
                        / s
                })
                .collect()
        } else {
            vec![0.0; dim]
        };
        units.push(e);
    }
    // Weights on the unit vectors, then scale each vector by its weights' RMS.
    let mut weights = vec![0f32; n * m];
    let mut residual = 0.0f64;
    // μ · e_j and |μ|², once per cluster.
    let mean_dot: Vec<f64> = units
        .iter()
        .map(|e| mean.iter().zip(e).map(|(a, b)| a * b).sum())
        .collect();
    let mean2: f64 = mean.iter().map(|x| x * x).sum();
    let raw: Vec<Vec<f64>> = members
        .iter()
        .map(|&v| {
            let mut w = vec![0f64; m];
            let mut centred = 0.0f64;
            let mut x_dot_mean = 0.0f64;
            for (i, x) in entries(rows, v, k, texels) {
                let x = x as f64;
                centred += x * x;
                x_dot_mean += x * mean[i];
                for (j, e) in units.iter().enumerate() {
                    w[j] += x * e[i];
                }
            }
            for (w, me) in w.iter_mut().zip(&mean_dot) {
                *w -= me;
            }
            let c2 = centred - 2.0 * x_dot_mean + mean2;
            residual += (c2 - w.iter().map(|x| x * x).sum::<f64>()).max(0.0);
            w
        })
        .collect();
    for (j, e) in units.iter().enumerate() {
        let rms = (raw.iter().map(|w| w[j] * w[j]).sum::<f64>() / n as f64).sqrt();
        let scale = if rms > 0.0 { rms } else { 1.0 };
        vectors.push(e.iter().map(|&x| (x * scale) as f32).collect());
        for (r, w) in raw.iter().enumerate() {
            weights[r * m + j] = (w[j] / scale) as f32;
        }
    }
    ClusterFit {
        mean: mean.iter().map(|&x| x as f32).collect(),
        vectors,
        weights,
        residual,
        norm,
    }
}

/// Clusters and compresses vertex-major factor rows (`k` a vertex) of vertices with materials
/// `vertex_material`.
pub fn compress(
    layout: CubemapLayout,
    rows: &[Vec<(u32, f32)>],
    k: usize,
    vertex_material: &[u16],
    settings: &ClusterSettings,
    bake: &BakeSettings,
) -> Result<Clustered, BakeError> {
    if !(1..=MAX_CLUSTERS).contains(&settings.clusters) {
        return Err(BakeError::Settings(format!(
            "clusters must lie in 1..={MAX_CLUSTERS}"
        )));
    }
    if settings.vectors > MAX_VECTORS {
        return Err(BakeError::Settings(format!(
            "principal vectors per cluster must be at most {MAX_VECTORS}"
        )));
    }
    let n = vertex_material.len();
    assert_eq!(rows.len(), n * k, "K rows a vertex");
    let texels = layout.texel_count();
    let m = settings.vectors;
    // Projected features.
    let features: Vec<[f32; PROJECTED]> = (0..n)
        .into_par_iter()
        .map(|v| {
            let mut f = [0f32; PROJECTED];
            for (i, x) in entries(rows, v, k, texels) {
                for (d, o) in f.iter_mut().enumerate() {
                    *o += x * sign(i as u64, d as u64);
                }
            }
            f
        })
        .collect();
    // Clusters per material.
    let materials = vertex_material
        .iter()
        .map(|&m| m as usize + 1)
        .max()
        .unwrap_or(0);
    let mut cluster_of = vec![0u32; n];
    let mut members: Vec<Vec<usize>> = Vec::new();
    for mat in 0..materials {
        let of: Vec<usize> = (0..n)
            .filter(|&v| vertex_material[v] as usize == mat)
            .collect();
        if of.is_empty() {
            continue;
        }
        let share = ((settings.clusters as f64 * of.len() as f64 / n as f64).round() as usize)
            .clamp(1, of.len());
        let points: Vec<[f32; PROJECTED]> = of.iter().map(|&v| features[v]).collect();
        let assignment = kmeans(&points, share);
        let base = members.len();
        let used = assignment.iter().max().map_or(0, |&a| a as usize + 1);
        members.extend((0..used).map(|_| Vec::new()));
        for (&v, &a) in of.iter().zip(&assignment) {
            cluster_of[v] = (base + a as usize) as u32;
            members[base + a as usize].push(v);
        }
    }
    let fits: Vec<ClusterFit> = members
        .par_iter()
        .enumerate()
        .map(|(c, mem)| fit_cluster(rows, mem, k, texels, m, bake.seed ^ ((c as u64) << 20)))
        .collect();
    let (residual, norm) = fits
        .iter()
        .fold((0.0, 0.0), |(r, s), f| (r + f.residual, s + f.norm));
    let mut weights = vec![0f32; n * m];
    for (fit, mem) in fits.iter().zip(&members) {
        for (r, &v) in mem.iter().enumerate() {
            weights[v * m..(v + 1) * m].copy_from_slice(&fit.weights[r * m..(r + 1) * m]);
        }
    }
    let stored: Vec<Vec<(u32, f32)>> = fits
        .par_iter()
        .flat_map_iter(|fit| {
            std::iter::once(&fit.mean)
                .chain(&fit.vectors)
                .chain(std::iter::repeat_n(&fit.mean, m - fit.vectors.len()))
                .enumerate()
                .flat_map(move |(j, dense)| {
                    (0..k).map(move |f| match j > fit.vectors.len() {
                        // A cluster with fewer members than vectors: zero rows.
                        true => Vec::new(),
                        false => bake.truncation.apply(&dense[f * texels..(f + 1) * texels]),
                    })
                })
        })
        .collect();
    Ok(Clustered {
        factors: k as u32,
        vectors: m as u32,
        cluster_of,
        weights,
        matrix: SparseTransport::from_rows(layout, &stored, bake.block_size, bake.quantization),
        error: if norm > 0.0 {
            (residual / norm).sqrt()
        } else {
            0.0
        },
    })
}
