//! The study's measurements. A receiver set's transport is held in two dense forms of the same
//! rays, the orthonormal Haar rows (`6N²` a receiver) and the SH rows to order 30 (961 a
//! receiver), and relit under an environment by every approximation at every size in one pass per
//! receiver: the non-linear Haar approximations grow by nesting (the top `n` coefficients under a
//! weighting are among the top `n'` for `n' > n`), and SH grows band by band.

use protocol::lighting::approximate;
use protocol::sh::{terms, CubemapSh, ShLighting, MAX_ORDER};
use protocol::{haar, CubemapLayout, Weighting};
use rayon::prelude::*;
use scenes::bake::TexelTransport;

/// The pixel grid of a set of pixel receivers.
#[derive(Clone, Debug)]
pub struct PixelGrid {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// Per pixel, the fraction of its camera rays that hit a surface.
    pub coverage: Vec<f32>,
}

/// One receiver set's transport, ready to relight.
pub struct ReceiverSet {
    /// Basis.
    pub layout: CubemapLayout,
    /// Receivers.
    pub receivers: usize,
    /// `receivers × 6N²` Haar coefficients of each receiver's transport row, row-major.
    pub haar: Vec<f32>,
    /// `receivers × 961` SH coefficients (order 30, index `l² + l + m`) of each row, row-major.
    pub sh: Vec<f32>,
    /// Per receiver, its RGB tint.
    pub tints: Vec<[f32; 3]>,
    /// Per Haar index, the mean absolute transport coefficient over the receivers (the
    /// transport weighting's weights).
    pub transport_weights: Vec<f32>,
    /// Pairs of neighbouring receivers (mesh edges, or pixels side by side that both cover the
    /// surface), over which the gradient error is summed.
    pub neighbours: Vec<[u32; 2]>,
}

/// SH terms of the study's highest order.
pub const SH_TERMS: usize = terms(MAX_ORDER);

impl ReceiverSet {
    /// The set of `texel`'s receivers (direct light only: a bake with an RGB indirect matrix is
    /// refused), with the SH texel means `projection` (order 30, `texel`'s layout).
    pub fn new(texel: &TexelTransport, projection: &CubemapSh, neighbours: Vec<[u32; 2]>) -> Self {
        assert!(
            texel.indirect.is_none(),
            "the study relights direct light (a scalar matrix)"
        );
        assert_eq!(projection.layout(), texel.layout);
        assert_eq!(projection.order(), MAX_ORDER);
        let layout = texel.layout;
        let t = layout.texel_count();
        let receivers = texel.receivers();
        let mut haar = vec![0f32; receivers * t];
        let mut sh = vec![0f32; receivers * SH_TERMS];
        haar.par_chunks_mut(t)
            .zip(sh.par_chunks_mut(SH_TERMS))
            .enumerate()
            .for_each(|(r, (h, s))| {
                let row = texel.row(r);
                if row.iter().any(|&v| v != 0.0) {
                    h.copy_from_slice(&haar::forward_cubemap(layout, row));
                    projection.transfer(row, s);
                }
            });
        let mut transport_weights = vec![0f64; t];
        for row in haar.chunks(t) {
            for (w, &v) in transport_weights.iter_mut().zip(row) {
                *w += v.abs() as f64;
            }
        }
        let transport_weights = transport_weights
            .into_iter()
            .map(|w| (w / receivers.max(1) as f64) as f32)
            .collect();
        Self {
            layout,
            receivers,
            haar,
            sh,
            tints: texel.tints.clone(),
            transport_weights,
            neighbours,
        }
    }

    /// Receiver `r`'s Haar row.
    pub fn haar_row(&self, r: usize) -> &[f32] {
        let t = self.layout.texel_count();
        &self.haar[r * t..(r + 1) * t]
    }

    /// Receiver `r`'s SH row.
    pub fn sh_row(&self, r: usize) -> &[f32] {
        &self.sh[r * SH_TERMS..(r + 1) * SH_TERMS]
    }

    /// Radiance under the non-linear Haar approximation of `coefficients` (all `6N²`, dense)
    /// that keeps `sizes[k]` terms under `weighting`, for every `k`: `result[k][r]`. `sizes` must
    /// ascend.
    pub fn haar_curve(
        &self,
        coefficients: &[[f32; 3]],
        weighting: Weighting,
        sizes: &[usize],
    ) -> Vec<Vec<[f32; 3]>> {
        assert!(sizes.windows(2).all(|w| w[0] < w[1]), "sizes ascend");
        // The terms each size adds to the one before it.
        let mut kept: Vec<u32> = Vec::new();
        let added: Vec<Vec<(u32, [f32; 3])>> = sizes
            .iter()
            .map(|&n| {
                let now = approximate(
                    self.layout,
                    coefficients,
                    n,
                    weighting,
                    Some(&self.transport_weights),
                )
                .expect("one weight per coefficient");
                let indices: Vec<u32> = now.terms.iter().map(|t| t.index).collect();
                let new: Vec<(u32, [f32; 3])> = now
                    .terms
                    .iter()
                    .filter(|t| kept.binary_search(&t.index).is_err())
                    .map(|t| (t.index, t.rgb))
                    .collect();
                assert_eq!(
                    indices.len(),
                    kept.len() + new.len(),
                    "the non-linear approximations nest"
                );
                kept = indices;
                new
            })
            .collect();
        let per_receiver: Vec<Vec<[f32; 3]>> = (0..self.receivers)
            .into_par_iter()
            .map(|r| {
                let row = self.haar_row(r);
                let tint = self.tints[r];
                let mut acc = [0f64; 3];
                added
                    .iter()
                    .map(|terms| {
                        for &(i, rgb) in terms {
                            let v = row[i as usize] as f64;
                            for c in 0..3 {
                                acc[c] += v * rgb[c] as f64;
                            }
                        }
                        std::array::from_fn(|c| (acc[c] * tint[c] as f64) as f32)
                    })
                    .collect()
            })
            .collect();
        transpose(per_receiver, sizes.len())
    }

    /// Radiance under `lighting` (order 30) cut to every order `0..=30`: `result[L][r]`.
    pub fn sh_curve(&self, lighting: &ShLighting) -> Vec<Vec<[f32; 3]>> {
        assert_eq!(lighting.order, MAX_ORDER);
        let per_receiver: Vec<Vec<[f32; 3]>> = (0..self.receivers)
            .into_par_iter()
            .map(|r| {
                let row = self.sh_row(r);
                let tint = self.tints[r];
                let mut acc = [0f64; 3];
                (0..=MAX_ORDER)
                    .map(|l| {
                        let band = terms(l) - (2 * l as usize + 1)..terms(l);
                        for i in band {
                            let v = row[i] as f64;
                            let rgb = lighting.coefficients[i];
                            for c in 0..3 {
                                acc[c] += v * rgb[c] as f64;
                            }
                        }
                        std::array::from_fn(|c| (acc[c] * tint[c] as f64) as f32)
                    })
                    .collect()
            })
            .collect();
        transpose(per_receiver, MAX_ORDER as usize + 1)
    }
}

/// `per_receiver[r][k]` as `[k][r]`.
fn transpose(per_receiver: Vec<Vec<[f32; 3]>>, sizes: usize) -> Vec<Vec<[f32; 3]>> {
    (0..sizes)
        .map(|k| per_receiver.iter().map(|v| v[k]).collect())
        .collect()
}

/// Relative gradient (H1 seminorm) error: `‖∇(a − b)‖ / ‖∇b‖`, the gradient being the
/// differences across `neighbours`, over RGB. It weighs what the eye sees at shadow edges and
/// highlights, where a low-pass basis rings or blurs.
pub fn relative_h1(a: &[[f32; 3]], b: &[[f32; 3]], neighbours: &[[u32; 2]]) -> f64 {
    let (mut num, mut den) = (0f64, 0f64);
    for &[i, j] in neighbours {
        let (i, j) = (i as usize, j as usize);
        for c in 0..3 {
            let db = b[i][c] as f64 - b[j][c] as f64;
            let da = a[i][c] as f64 - a[j][c] as f64;
            num += (da - db).powi(2);
            den += db * db;
        }
    }
    if den == 0.0 {
        num.sqrt()
    } else {
        (num / den).sqrt()
    }
}

/// The edges of `triangles`, each once, as ascending vertex pairs.
pub fn mesh_edges(triangles: &[[u32; 3]]) -> Vec<[u32; 2]> {
    let mut edges: Vec<[u32; 2]> = triangles
        .iter()
        .flat_map(|t| [[t[0], t[1]], [t[1], t[2]], [t[2], t[0]]])
        .map(|[a, b]| [a.min(b), a.max(b)])
        .collect();
    edges.sort_unstable();
    edges.dedup();
    edges
}

/// Pairs of pixels side by side (right and below) that both cover the surface fully.
pub fn pixel_neighbours(grid: &PixelGrid) -> Vec<[u32; 2]> {
    let (w, h) = (grid.width as usize, grid.height as usize);
    let full = |i: usize| grid.coverage[i] >= 0.999;
    let mut pairs = Vec::new();
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if !full(i) {
                continue;
            }
            if x + 1 < w && full(i + 1) {
                pairs.push([i as u32, i as u32 + 1]);
            }
            if y + 1 < h && full(i + w) {
                pairs.push([i as u32, (i + w) as u32]);
            }
        }
    }
    pairs
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::sh::ShLighting;
    use rand::{Rng, SeedableRng};
    use relight_server::reference::relative_l2;
    use scenes::sh::ShTransfer;
    use scenes::transport::{Quantization, SparseTransport};

    /// A small set of random shadowed rows (some texels zero, one receiver all zero) on 6×8².
    fn texel_rows() -> TexelTransport {
        let layout = CubemapLayout::new(8).unwrap();
        let t = layout.texel_count();
        let mut rng = rand_pcg::Pcg64::seed_from_u64(7);
        let receivers = 37;
        let rows = (0..receivers * t)
            .map(|i| {
                if i / t == 5 || rng.gen::<f32>() < 0.3 {
                    0.0
                } else {
                    rng.gen::<f32>() * 1e-3
                }
            })
            .collect();
        TexelTransport {
            layout,
            rows,
            tints: (0..receivers)
                .map(|r| [0.9, 0.5 + r as f32 * 0.01, 0.2])
                .collect(),
            indirect: None,
            coverage: None,
        }
    }

    fn lighting(layout: CubemapLayout) -> Vec<[f32; 3]> {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(3);
        (0..layout.texel_count())
            .map(|t| {
                let sun = if t == 100 { 40.0 } else { 0.0 };
                [rng.gen::<f32>() + sun, rng.gen::<f32>(), 0.5 + sun * 0.5]
            })
            .collect()
    }

    fn set(texel: &TexelTransport) -> ReceiverSet {
        let projection = CubemapSh::new(texel.layout, MAX_ORDER);
        ReceiverSet::new(texel, &projection, vec![[0, 1], [1, 2], [3, 9]])
    }

    #[test]
    fn every_haar_term_is_the_texel_sum() {
        let texel = texel_rows();
        let set = set(&texel);
        let light = lighting(texel.layout);
        let coefficients = haar::forward_cubemap(texel.layout, &light);
        let truth = relight_server::reference::brute_force(
            &texel,
            &protocol::HaarCubemap {
                layout: texel.layout,
                texels: light.clone(),
            },
        );
        let all = texel.layout.texel_count();
        for w in Weighting::ALL {
            let curve = set.haar_curve(&coefficients, w, &[all]);
            let e = relative_l2(&curve[0], &truth);
            assert!(e < 1e-6, "{w:?}: {e}");
        }
    }

    /// The study's nested evaluation is the server's kernel on the same kept terms.
    #[test]
    fn each_haar_size_is_the_served_kernel_on_its_terms() {
        let texel = texel_rows();
        let set = set(&texel);
        let light = lighting(texel.layout);
        let coefficients = haar::forward_cubemap(texel.layout, &light);
        let rows: Vec<Vec<(u32, f32)>> = (0..set.receivers)
            .map(|r| {
                set.haar_row(r)
                    .iter()
                    .enumerate()
                    .filter(|(_, &v)| v != 0.0)
                    .map(|(i, &v)| (i as u32, v))
                    .collect()
            })
            .collect();
        let transport = SparseTransport::from_rows(texel.layout, &rows, 16, Quantization::F32);
        let sizes = [1, 3, 10, 50, 200];
        for w in Weighting::ALL {
            let curve = set.haar_curve(&coefficients, w, &sizes);
            for (k, &n) in sizes.iter().enumerate() {
                let lighting = approximate(
                    texel.layout,
                    &coefficients,
                    n,
                    w,
                    Some(&set.transport_weights),
                )
                .unwrap();
                let served = relight_server::evaluate::relight_transport(
                    &transport, &set.tints, None, &lighting,
                )
                .unwrap();
                let e = relative_l2(&curve[k], &served);
                assert!(e < 1e-5, "{w:?} at {n}: {e}");
            }
        }
    }

    /// The band-by-band SH evaluation is the SH mode's kernel at each order.
    #[test]
    fn each_sh_order_is_the_sh_kernel_at_that_order() {
        let texel = texel_rows();
        let set = set(&texel);
        let light = lighting(texel.layout);
        let projection = CubemapSh::new(texel.layout, MAX_ORDER);
        let full = projection.project(&protocol::HaarCubemap {
            layout: texel.layout,
            texels: light,
        });
        let curve = set.sh_curve(&full);
        for order in [0, 1, 2, 5, 13, 30] {
            let rows: Vec<Vec<f32>> = (0..set.receivers)
                .map(|r| set.sh_row(r)[..terms(order)].to_vec())
                .collect();
            let transfer = ShTransfer::from_rows(order, 1, 16, &rows);
            let served =
                relight_server::sh::relight(&transfer, &set.tints, None, &full.to_order(order));
            let e = relative_l2(&curve[order as usize], &served);
            assert!(e < 1e-5, "order {order}: {e}");
        }
        let _: &ShLighting = &full;
    }

    #[test]
    fn the_gradient_error_ignores_an_offset_and_sees_a_step() {
        let b: Vec<[f32; 3]> = (0..4).map(|i| [i as f32; 3]).collect();
        let pairs = [[0, 1], [1, 2], [2, 3]];
        let offset: Vec<[f32; 3]> = b.iter().map(|v| v.map(|x| x + 5.0)).collect();
        assert_eq!(relative_h1(&offset, &b, &pairs), 0.0);
        assert!(relative_l2(&offset, &b) > 1.0);
        // Flattening the ramp loses all of its gradient.
        let flat = vec![[1.5f32; 3]; 4];
        assert!((relative_h1(&flat, &b, &pairs) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn neighbours_are_each_pair_once() {
        assert_eq!(
            mesh_edges(&[[0, 1, 2], [2, 1, 3]]),
            vec![[0, 1], [0, 2], [1, 2], [1, 3], [2, 3]]
        );
        let grid = PixelGrid {
            width: 3,
            height: 2,
            coverage: vec![1.0, 1.0, 0.5, 1.0, 1.0, 1.0],
        };
        assert_eq!(
            pixel_neighbours(&grid),
            vec![[0, 1], [0, 3], [1, 4], [3, 4], [4, 5]]
        );
    }
}
