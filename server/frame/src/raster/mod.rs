//! CPU rasterization of per-vertex radiance into antialiased frames.
//!
//! Each pixel is sampled at [`Samples::positions`] (one at the centre, or Vulkan's four standard
//! positions), and each sample is shaded on its own: perspective-correct interpolation of the
//! vertex radiance, a depth test on interpolated 1/view depth. The pixel is the mean of its samples,
//! with uncovered samples contributing nothing: [`Frame::rgb`] is premultiplied by the coverage
//! [`Frame::alpha`], which is what the background is composited under. Coverage is exact and
//! watertight (`setup`: fixed-point vertices, integer edge functions, a top-left fill rule), so a
//! closed mesh leaves no sample uncovered inside its silhouette. Back faces (one-sided surfaces seen
//! from behind) are drawn black but still occlude and cover.
//!
//! [`rasterize`] walks each triangle's sample rows over exact spans, bands of rows in parallel;
//! [`reference::rasterize_reference`] tests every sample of every bounding box in double precision,
//! and tests hold the two together.

pub mod reference;
pub mod setup;

use protocol::Camera;
use rayon::prelude::*;

pub use reference::rasterize_reference;
use setup::{ScreenTriangle, SUBPIXEL};

/// A linear-radiance RGB image with coverage, rows top to bottom.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// `width · height` RGB radiance values, row-major, premultiplied by `alpha`.
    pub rgb: Vec<[f32; 3]>,
    /// Per pixel, the fraction of its samples that a surface covers (0 to 1).
    pub alpha: Vec<f32>,
}

impl Frame {
    /// An opaque frame (coverage 1 everywhere) of radiance `rgb`.
    pub fn opaque(width: u32, height: u32, rgb: Vec<[f32; 3]>) -> Self {
        let alpha = vec![1.0; rgb.len()];
        Self {
            width,
            height,
            rgb,
            alpha,
        }
    }
}

impl Frame {
    /// Holes: pixels not fully covered although their four neighbours are (a surface that is
    /// closed there leaves none; see the tests of both rasterizers).
    pub fn holes(&self) -> Vec<(u32, u32)> {
        let (w, h) = (self.width, self.height);
        let mut out = Vec::new();
        for j in 1..h.saturating_sub(1) {
            for i in 1..w.saturating_sub(1) {
                let a = |i: u32, j: u32| self.alpha[(j * w + i) as usize];
                if a(i, j) < 1.0 && [a(i - 1, j), a(i + 1, j), a(i, j - 1), a(i, j + 1)] == [1.0; 4]
                {
                    out.push((i, j));
                }
            }
        }
        out
    }
}

/// Samples per pixel.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Samples {
    /// One, at the pixel centre (no antialiasing).
    One,
    /// Four, at Vulkan's standard 4× positions (a rotated grid), box-filtered.
    #[default]
    Four,
}

impl Samples {
    /// Sample positions within a pixel, in pixels from its top-left corner (multiples of 1/16, so
    /// exact on the fixed-point grid).
    pub fn positions(self) -> &'static [[f32; 2]] {
        match self {
            Samples::One => &[[0.5, 0.5]],
            Samples::Four => &[
                [0.375, 0.125],
                [0.875, 0.375],
                [0.125, 0.625],
                [0.625, 0.875],
            ],
        }
    }

    /// How many.
    pub fn count(self) -> usize {
        self.positions().len()
    }
}

/// A world-space triangle mesh to rasterize.
#[derive(Clone, Copy, Debug)]
pub struct RasterMesh<'a> {
    /// Vertex positions.
    pub positions: &'a [[f32; 3]],
    /// Triangles (counter-clockwise seen from the front).
    pub triangles: &'a [[u32; 3]],
}

/// Rows per band: bands rasterize in parallel without sharing pixels.
const BAND: usize = 16;

/// Every visible triangle of `mesh`, clipped and set up, in mesh order.
pub(crate) fn screen_triangles(
    mesh: RasterMesh,
    radiance: &[[f32; 3]],
    camera: &Camera,
) -> Vec<ScreenTriangle> {
    let vertices = setup::clip_vertices(mesh.positions, radiance, camera);
    let chunks: Vec<Vec<ScreenTriangle>> = mesh
        .triangles
        .par_chunks(2048)
        .map(|chunk| {
            let mut out = Vec::with_capacity(chunk.len());
            for t in chunk {
                let v = t.map(|i| vertices[i as usize]);
                setup::screen_triangles(v, camera.width, camera.height, &mut out);
            }
            out
        })
        .collect();
    chunks.concat()
}

/// The columns `i` of triangle `t` covered by its samples at fixed-point `(SUBPIXEL·i + ox, y)`:
/// for each edge, `E(i) = step·i + at0 ≥ 1` with `step = a·SUBPIXEL`, solved exactly. Within the
/// triangle's columns, or [`EMPTY_SPAN`].
#[inline(always)]
fn span(t: &ScreenTriangle, ox: i64, y: i64) -> (i64, i64) {
    let (mut lo, mut hi) = t.columns;
    for e in 0..3 {
        let step = t.a[e] * SUBPIXEL;
        let at0 = t.a[e] * ox + t.b[e] * y + t.c[e];
        if step > 0 {
            // ⌈(1 − at0) / step⌉
            lo = lo.max(-(at0 - 1).div_euclid(step));
        } else if step < 0 {
            // ⌊(at0 − 1) / −step⌋
            hi = hi.min((at0 - 1).div_euclid(-step));
        } else if at0 < 1 {
            return EMPTY_SPAN;
        }
    }
    if hi < lo {
        EMPTY_SPAN
    } else {
        (lo, hi)
    }
}

/// [`span`]'s answer for no sample: outside every column.
const EMPTY_SPAN: (i64, i64) = (i64::MAX / 2, i64::MIN / 2);

/// Rasterizes `mesh` with per-vertex `radiance` from `camera` (whose size sets the frame's), with
/// `samples` per pixel.
pub fn rasterize(
    mesh: RasterMesh,
    radiance: &[[f32; 3]],
    camera: &Camera,
    samples: Samples,
) -> Frame {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let triangles = screen_triangles(mesh, radiance, camera);
    let bands = h.div_ceil(BAND);
    let mut binned: Vec<Vec<u32>> = vec![Vec::new(); bands];
    for (k, t) in triangles.iter().enumerate() {
        for band in binned
            .iter_mut()
            .take(t.rows.1 as usize / BAND + 1)
            .skip(t.rows.0 as usize / BAND)
        {
            band.push(k as u32);
        }
    }
    let mut rgb = vec![[0f32; 3]; w * h];
    let mut alpha = vec![0f32; w * h];
    match samples {
        Samples::One => rasterize_bands::<1>(&triangles, &binned, w, &mut rgb, &mut alpha),
        Samples::Four => rasterize_bands::<4>(&triangles, &binned, w, &mut rgb, &mut alpha),
    }
    Frame {
        width: camera.width,
        height: camera.height,
        rgb,
        alpha,
    }
}

/// Rasterizes every band in parallel with `N` samples a pixel. Each worker keeps one band's sample
/// buffer for all the bands it takes: the resolve leaves it cleared for the next (a fresh buffer per
/// band cost a megabyte of page faults and zeroing each at 1024²).
fn rasterize_bands<const N: usize>(
    triangles: &[ScreenTriangle],
    binned: &[Vec<u32>],
    w: usize,
    rgb: &mut [[f32; 3]],
    alpha: &mut [f32],
) {
    rgb.par_chunks_mut(w * BAND)
        .zip(alpha.par_chunks_mut(w * BAND))
        .zip(binned.par_iter())
        .enumerate()
        .for_each_init(Vec::new, |scratch, (band, ((rgb, alpha), tris))| {
            let band = Band {
                triangles,
                tris,
                y0: (band * BAND) as i64,
                width: w,
            };
            band.rasterize::<N>(rgb, alpha, scratch);
        });
}

/// The `N` samples of one pixel, each with the nearest surface's 1 / view depth so far (0: none)
/// and its radiance, channel-planar so that the samples of a pixel are processed as one vector.
#[derive(Clone, Copy)]
#[repr(C, align(16))]
struct PixelSamples<const N: usize> {
    q: [f32; N],
    rgb: [[f32; N]; 3],
}

/// A triangle's per-sample constants on one row: the weights of vertices 1 and 2 at the row's
/// pixel 0 and the covered span, in pixels from the triangle's origin.
#[derive(Clone, Copy)]
#[repr(C, align(16))]
struct RowLanes<const N: usize> {
    l1: [f32; N],
    l2: [f32; N],
    first: [f32; N],
    last: [f32; N],
}

/// Shades the samples of the pixel `x` pixels right of the triangle's origin, where covered and
/// nearer: the portable kernel.
#[inline(always)]
fn shade_pixel<const N: usize>(
    px: &mut PixelSamples<N>,
    lanes: &RowLanes<N>,
    t: &Interpolation,
    x: f32,
) {
    let [p1, p2] = t.planes;
    let l1: [f32; N] = std::array::from_fn(|s| (lanes.l1[s] + p1[1] * x).max(0.0));
    let l2: [f32; N] = std::array::from_fn(|s| (lanes.l2[s] + p2[1] * x).max(0.0));
    let l0: [f32; N] = std::array::from_fn(|s| (1.0 - l1[s] - l2[s]).max(0.0));
    let q: [f32; N] = std::array::from_fn(|s| l0[s] * t.q[0] + l1[s] * t.q[1] + l2[s] * t.q[2]);
    for s in 0..N {
        if (x >= lanes.first[s]) & (x <= lanes.last[s]) & (q[s] > px.q[s]) {
            let inverse = 1.0 / q[s];
            for c in 0..3 {
                px.rgb[c][s] =
                    (l0[s] * t.qc[0][c] + l1[s] * t.qc[1][c] + l2[s] * t.qc[2][c]) * inverse;
            }
            px.q[s] = q[s];
        }
    }
}

/// The four-sample kernel in SSE2 (every x86-64 CPU has it): the samples of a pixel are one
/// vector, and whether a sample is taken is a lane mask, never a branch.
#[cfg(target_arch = "x86_64")]
mod sse {
    use std::arch::x86_64::*;

    use super::{Interpolation, PixelSamples, RowLanes};

    /// [`super::shade_pixel`] for four samples; the same arithmetic in the same order.
    #[inline(always)]
    pub(super) fn shade_pixel(
        px: &mut PixelSamples<4>,
        lanes: &RowLanes<4>,
        t: &Interpolation,
        x: f32,
    ) {
        // SAFETY: SSE2 is part of x86-64; the loads and stores are of 16-byte-aligned [f32; 4]s.
        unsafe {
            let xv = _mm_set1_ps(x);
            let zero = _mm_setzero_ps();
            let [p1, p2] = t.planes;
            let l1 = _mm_max_ps(
                _mm_add_ps(
                    _mm_load_ps(lanes.l1.as_ptr()),
                    _mm_mul_ps(_mm_set1_ps(p1[1]), xv),
                ),
                zero,
            );
            let l2 = _mm_max_ps(
                _mm_add_ps(
                    _mm_load_ps(lanes.l2.as_ptr()),
                    _mm_mul_ps(_mm_set1_ps(p2[1]), xv),
                ),
                zero,
            );
            let l0 = _mm_max_ps(_mm_sub_ps(_mm_sub_ps(_mm_set1_ps(1.0), l1), l2), zero);
            let weigh = |a: f32, b: f32, c: f32| {
                _mm_add_ps(
                    _mm_add_ps(
                        _mm_mul_ps(l0, _mm_set1_ps(a)),
                        _mm_mul_ps(l1, _mm_set1_ps(b)),
                    ),
                    _mm_mul_ps(l2, _mm_set1_ps(c)),
                )
            };
            let q = weigh(t.q[0], t.q[1], t.q[2]);
            let old_q = _mm_load_ps(px.q.as_ptr());
            let take = _mm_and_ps(
                _mm_and_ps(
                    _mm_cmpge_ps(xv, _mm_load_ps(lanes.first.as_ptr())),
                    _mm_cmple_ps(xv, _mm_load_ps(lanes.last.as_ptr())),
                ),
                _mm_cmpgt_ps(q, old_q),
            );
            if _mm_movemask_ps(take) == 0 {
                return;
            }
            let select = |new: __m128, old: __m128| {
                _mm_or_ps(_mm_and_ps(take, new), _mm_andnot_ps(take, old))
            };
            let inverse = _mm_div_ps(_mm_set1_ps(1.0), q);
            for c in 0..3 {
                let value = _mm_mul_ps(weigh(t.qc[0][c], t.qc[1][c], t.qc[2][c]), inverse);
                let old = _mm_load_ps(px.rgb[c].as_ptr());
                _mm_store_ps(px.rgb[c].as_mut_ptr(), select(value, old));
            }
            _mm_store_ps(px.q.as_mut_ptr(), select(q, old_q));
        }
    }
}

/// One band of rows and the triangles that reach it.
struct Band<'a> {
    triangles: &'a [ScreenTriangle],
    tris: &'a [u32],
    y0: i64,
    width: usize,
}

impl Band<'_> {
    /// Rasterizes the band with the `N`-sample pattern into its rows of `rgb` and `alpha`, with
    /// `scratch` as the sample buffer (cleared on entry, left cleared).
    fn rasterize<const N: usize>(
        &self,
        rgb: &mut [[f32; 3]],
        alpha: &mut [f32],
        scratch: &mut Vec<PixelSamples<N>>,
    ) {
        let positions: [[f32; 2]; N] = match N {
            1 => std::array::from_fn(|s| Samples::One.positions()[s]),
            _ => std::array::from_fn(|s| Samples::Four.positions()[s]),
        };
        let fixed =
            positions.map(|[x, y]| ((x * SUBPIXEL as f32) as i64, (y * SUBPIXEL as f32) as i64));
        let w = self.width;
        let rows = rgb.len() / w;
        let y1 = self.y0 + rows as i64 - 1;
        let empty = PixelSamples::<N> {
            q: [0.0; N],
            rgb: [[0.0; N]; 3],
        };
        if scratch.len() < rows * w {
            scratch.resize(rows * w, empty);
        }
        let pixels = &mut scratch[..rows * w];
        for &k in self.tris {
            let t = &self.triangles[k as usize];
            let interp = Interpolation::of(t);
            let [p1, p2] = interp.planes;
            for j in t.rows.0.max(self.y0)..=t.rows.1.min(y1) {
                // Each sample's exact span on this row, and their union.
                let spans: [(i64, i64); N] =
                    std::array::from_fn(|s| span(t, fixed[s].0, j * SUBPIXEL + fixed[s].1));
                let lo = spans.iter().map(|s| s.0).min().unwrap();
                let hi = spans.iter().map(|s| s.1).max().unwrap();
                if hi < lo {
                    continue;
                }
                // Per sample: the weights at the row's pixel 0 (relative to the triangle's origin)
                // and the span relative to it.
                let y = (j - interp.origin.1) as f32;
                let lanes = RowLanes::<N> {
                    l1: std::array::from_fn(|s| {
                        p1[0] + p1[1] * positions[s][0] + p1[2] * (y + positions[s][1])
                    }),
                    l2: std::array::from_fn(|s| {
                        p2[0] + p2[1] * positions[s][0] + p2[2] * (y + positions[s][1])
                    }),
                    first: spans.map(|s| (s.0 - interp.origin.0) as f32),
                    last: spans.map(|s| (s.1 - interp.origin.0) as f32),
                };
                let row = &mut pixels[(j - self.y0) as usize * w..][..w];
                for (i, px) in (lo..=hi).zip(&mut row[lo as usize..=hi as usize]) {
                    let x = (i - interp.origin.0) as f32;
                    #[cfg(target_arch = "x86_64")]
                    if N == 4 {
                        // SAFETY: with N = 4 the types are the same.
                        let (px, lanes) = unsafe {
                            (
                                &mut *(px as *mut PixelSamples<N>).cast::<PixelSamples<4>>(),
                                &*(&lanes as *const RowLanes<N>).cast::<RowLanes<4>>(),
                            )
                        };
                        sse::shade_pixel(px, lanes, &interp, x);
                        continue;
                    }
                    shade_pixel(px, &lanes, &interp, x);
                }
            }
        }
        // Resolve: the mean of the samples, uncovered ones counting as zero (their radiance is
        // still the zero it started as).
        let scale = 1.0 / N as f32;
        for ((out, a), px) in rgb.iter_mut().zip(alpha.iter_mut()).zip(pixels.iter_mut()) {
            *out = px.rgb.map(|c| c.iter().sum::<f32>() * scale);
            *a = px.q.iter().filter(|&&q| q > 0.0).count() as f32 * scale;
            *px = empty;
        }
    }
}

/// A triangle's screen-space interpolation: barycentric weights are affine in the sample position,
/// `λ_k = g_k + gx_k·x + gy_k·y` for vertices 1 and 2 (vertex 0 takes the rest, and weights are
/// clamped at 0 against rounding), in pixels from the corner of the triangle's pixel box (small
/// numbers, so single precision keeps them exact enough); perspective-correct radiance is
/// `Σ λ_k q_k c_k / Σ λ_k q_k`, and `Σ λ_k q_k` is the interpolated 1 / view depth that the depth
/// test compares.
pub(crate) struct Interpolation {
    /// The pixel box's corner `(column, row)`.
    pub origin: (i64, i64),
    /// Per weight (vertices 1 and 2): value at the origin, x and y slopes per pixel.
    planes: [[f32; 3]; 2],
    q: [f32; 3],
    qc: [[f32; 3]; 3],
}

impl Interpolation {
    pub fn of(t: &ScreenTriangle) -> Self {
        // λ_1 = E_2 / area (edge 2 runs v2 → v0, opposite v1) and λ_2 = E_0 / area, both zero at v0.
        let area = (t.a[0] * t.fixed[2][0] + t.b[0] * t.fixed[2][1] + t.c[0]) as f64;
        let origin = (t.columns.0, t.rows.0);
        let unit = SUBPIXEL as f64;
        let (dx, dy) = (
            origin.0 as f64 - t.fixed[0][0] as f64 / unit,
            origin.1 as f64 - t.fixed[0][1] as f64 / unit,
        );
        let plane = |e: usize| {
            let gx = t.a[e] as f64 * unit / area;
            let gy = t.b[e] as f64 * unit / area;
            [(gx * dx + gy * dy) as f32, gx as f32, gy as f32]
        };
        Self {
            origin,
            planes: [plane(2), plane(0)],
            q: t.q,
            qc: std::array::from_fn(|k| t.rgb[k].map(|c| c * t.q[k])),
        }
    }
}

#[cfg(test)]
mod tests;
