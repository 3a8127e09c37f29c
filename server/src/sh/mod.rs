//! The SH mode on the CPU (Sloan, Kautz and Snyder 2002): exit radiance as the dot product of a
//! receiver's dense transfer vector with the lighting's SH coefficients,
//!
//! ```text
//! B_r = tint_r ⊙ Σ_i L_i T_ri  +  Σ_i L_i ⊙ I_ri        (i < (L+1)², RGB lighting L_i)
//! ```
//!
//! with `T` the scalar transfer and `I` the RGB transfer of light bounced off coloured surfaces
//! ([`scenes::sh`]). Two evaluations sit side by side and the tests hold them together: [`relight`],
//! the fast one (blocks in parallel; per block, each coefficient's contiguous run of receivers
//! streamed once into three channel accumulators), and [`relight_reference`], one receiver at a time
//! in double precision.
//!
//! The lighting comes from any of the service's forms ([`ShScene::lighting`]): SH coefficients as
//! given; a named environment projected in full from its cubemap and turned by the SH rotation (a
//! new angle costs `Σ (2l+1)²` multiply-adds, no re-projection); Haar coefficients (a session's
//! `update_lighting`, a coefficient request) projected as given, through the precomputed
//! Haar-to-SH matrix ([`HaarToSh`]).

pub mod glossy;
pub mod glossy_gpu;
pub mod gpu;
pub mod scene;

#[cfg(test)]
mod tests;

use protocol::sh::{terms, CubemapSh, ShLighting};
use protocol::{haar, CubemapLayout, SparseLighting};
use rayon::prelude::*;
use scenes::sh::ShTransfer;

pub use scene::ShScene;

/// The SH projection of Haar lighting: `SH_i = Σ_j L̂_j M_ji` with `M_ji` the Haar coefficient `j`
/// of the texel function `Ω_t Ȳ_i(t)` ([`CubemapSh`]). Equal to projecting the lighting's texel
/// reconstruction (the Haar transform is orthonormal), at a cost proportional to its terms.
/// Memory: `6N² · (L+1)²` floats.
#[derive(Clone, Debug)]
pub struct HaarToSh {
    layout: CubemapLayout,
    order: u32,
    /// `matrix[j · terms + i]`.
    matrix: Vec<f32>,
}

impl HaarToSh {
    /// The matrix of `projection`'s layout and order.
    pub fn new(projection: &CubemapSh) -> Self {
        let layout = projection.layout();
        let order = projection.order();
        let n = terms(order);
        let texels = layout.texel_count();
        let solid = layout.solid_angles();
        let columns: Vec<Vec<f32>> = (0..n)
            .into_par_iter()
            .map(|i| {
                let weighted: Vec<f32> = (0..texels)
                    .map(|t| (solid[t] * projection.texel(t)[i] as f64) as f32)
                    .collect();
                haar::forward_cubemap(layout, &weighted)
            })
            .collect();
        let mut matrix = vec![0f32; texels * n];
        for (i, col) in columns.iter().enumerate() {
            for (j, &v) in col.iter().enumerate() {
                matrix[j * n + i] = v;
            }
        }
        Self {
            layout,
            order,
            matrix,
        }
    }

    /// The layout of the Haar coefficients it takes.
    pub fn layout(&self) -> CubemapLayout {
        self.layout
    }

    /// SH coefficients of sparse Haar lighting (validated against the layout by the caller).
    pub fn convert(&self, lighting: &SparseLighting) -> ShLighting {
        let n = terms(self.order);
        let mut sum = vec![[0f64; 3]; n];
        for t in &lighting.terms {
            let row = &self.matrix[t.index as usize * n..(t.index as usize + 1) * n];
            for (s, &m) in sum.iter_mut().zip(row) {
                for k in 0..3 {
                    s[k] += t.rgb[k] as f64 * m as f64;
                }
            }
        }
        ShLighting {
            order: self.order,
            coefficients: sum.into_iter().map(|s| s.map(|v| v as f32)).collect(),
        }
    }
}

/// Radiance of every receiver (RGB, the lighting's units) under `lighting`, whose order must be the
/// transfer's (see [`ShLighting::to_order`]).
///
/// # Panics
/// If the orders, the tints or the indirect transfer do not fit the scalar transfer.
pub fn relight(
    direct: &ShTransfer,
    tints: &[[f32; 3]],
    indirect: Option<&ShTransfer>,
    lighting: &ShLighting,
) -> Vec<[f32; 3]> {
    check(direct, tints, indirect, lighting);
    let n = direct.receivers as usize;
    let mut out = vec![[0f32; 3]; n];
    let indirect_blocks: Vec<Option<&[f32]>> = match indirect {
        Some(t) => t.blocks().map(|(_, _, v)| Some(v)).collect(),
        None => vec![None; n.div_ceil(direct.block_size as usize)],
    };
    let block = direct.block_size as usize;
    out.par_chunks_mut(block)
        .zip(direct.blocks().collect::<Vec<_>>())
        .zip(indirect_blocks)
        .for_each(|((out, (first, count, values)), bounced)| {
            let t = direct.terms();
            let mut acc = [vec![0f32; count], vec![0f32; count], vec![0f32; count]];
            accumulate(&mut acc, values, count, t, &lighting.coefficients, None);
            for (r, o) in out.iter_mut().enumerate() {
                let tint = tints[first + r];
                *o = std::array::from_fn(|c| tint[c] * acc[c][r]);
            }
            if let Some(values) = bounced {
                acc.iter_mut().for_each(|a| a.fill(0.0));
                for c in 0..3 {
                    let plane = &values[c * t * count..(c + 1) * t * count];
                    accumulate(&mut acc, plane, count, t, &lighting.coefficients, Some(c));
                }
                for (r, o) in out.iter_mut().enumerate() {
                    for c in 0..3 {
                        o[c] += acc[c][r];
                    }
                }
            }
        });
    out
}

/// `acc[c][r] += Σ_i L_i[c] · values[i · count + r]` for every channel, or for channel `only`.
fn accumulate(
    acc: &mut [Vec<f32>; 3],
    values: &[f32],
    count: usize,
    terms: usize,
    lighting: &[[f32; 3]],
    only: Option<usize>,
) {
    for (i, l) in lighting.iter().enumerate().take(terms) {
        let column = &values[i * count..(i + 1) * count];
        for c in 0..3 {
            if only.is_some_and(|o| o != c) || l[c] == 0.0 {
                continue;
            }
            let w = l[c];
            for (a, &v) in acc[c].iter_mut().zip(column) {
                *a += w * v;
            }
        }
    }
}

fn check(
    direct: &ShTransfer,
    tints: &[[f32; 3]],
    indirect: Option<&ShTransfer>,
    lighting: &ShLighting,
) {
    assert_eq!(direct.channels, 1, "the direct transfer is scalar");
    assert_eq!(lighting.order, direct.order, "lighting of another order");
    assert_eq!(
        tints.len(),
        direct.receivers as usize,
        "one tint per receiver"
    );
    if let Some(i) = indirect {
        assert!(
            i.channels == 3
                && i.order == direct.order
                && i.receivers == direct.receivers
                && i.block_size == direct.block_size,
            "indirect transfer of another shape"
        );
    }
}

/// [`relight`] one receiver at a time, summed in double precision: the reference.
pub fn relight_reference(
    direct: &ShTransfer,
    tints: &[[f32; 3]],
    indirect: Option<&ShTransfer>,
    lighting: &ShLighting,
) -> Vec<[f32; 3]> {
    check(direct, tints, indirect, lighting);
    (0..direct.receivers as usize)
        .map(|r| {
            let row = direct.row(r, 0);
            std::array::from_fn(|c| {
                let dot = |row: &[f32]| -> f64 {
                    row.iter()
                        .zip(&lighting.coefficients)
                        .map(|(t, l)| *t as f64 * l[c] as f64)
                        .sum()
                };
                let mut v = tints[r][c] as f64 * dot(&row);
                if let Some(i) = indirect {
                    v += dot(&i.row(r, c));
                }
                v as f32
            })
        })
        .collect()
}
