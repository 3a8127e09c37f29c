//! CPU rasterization of per-vertex radiance, and frames.
//!
//! Triangles are projected with [`protocol::Camera::project`] (the exact inverse of the camera's
//! pixel-to-ray convention) and sampled at pixel centres `(i + ½, j + ½)` with a z-buffer and
//! perspective-correct interpolation of vertex radiance. Back faces (one-sided surfaces seen from
//! behind) are drawn black but still occlude. Pixels that no triangle covers are 0, as in the
//! reference renders.

use glam::Vec3;
use protocol::Camera;
use rayon::prelude::*;

/// A linear-radiance RGB image, rows top to bottom.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// `width · height` RGB radiance values, row-major.
    pub rgb: Vec<[f32; 3]>,
}

/// A world-space triangle mesh to rasterize.
#[derive(Clone, Copy, Debug)]
pub struct RasterMesh<'a> {
    /// Vertex positions.
    pub positions: &'a [[f32; 3]],
    /// Triangles (counter-clockwise seen from the front).
    pub triangles: &'a [[u32; 3]],
}

impl<'a> RasterMesh<'a> {
    /// The mesh of vertex receivers; `None` for pixel receivers, which have no mesh.
    pub fn of(geometry: &'a scenes::transport::ReceiverGeometry) -> Option<Self> {
        match geometry {
            scenes::transport::ReceiverGeometry::Vertices {
                positions,
                triangles,
                ..
            } => Some(Self {
                positions,
                triangles,
            }),
            scenes::transport::ReceiverGeometry::Pixels { .. } => None,
        }
    }
}

/// Rasterizes `mesh` with per-vertex `radiance` from `camera` (whose size sets the frame's).
///
/// Each triangle's barycentric weights are affine in the pixel centre, so they are evaluated from
/// precomputed plane coefficients; each row is clipped to the span the three weights allow before
/// its pixels are tested, branch-free; the depth test compares interpolated reciprocal view depth.
/// [`rasterize_reference`] is the same sampling written plainly, and a test holds the two together.
pub fn rasterize(mesh: RasterMesh, radiance: &[[f32; 3]], camera: &Camera) -> Frame {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let projected = project(mesh, camera);
    let binned = bin_by_band(mesh, &projected, h);
    // 1 / view depth per vertex, the perspective-correct weights' factor.
    let inverse_depth: Vec<f32> = projected
        .iter()
        .map(|p| p.map_or(0.0, |p| 1.0 / p.2))
        .collect();
    let mut rgb = vec![[0f32; 3]; w * h];
    rgb.par_chunks_mut(w * BAND)
        .zip(binned.par_iter())
        .enumerate()
        .for_each(|(band, (pixels, tris))| {
            let y0 = band * BAND;
            let rows = pixels.len() / w;
            // Interpolated 1 / view depth of the nearest surface so far (0: none).
            let mut nearest = vec![0f32; pixels.len()];
            for &ti in tris {
                let t = mesh.triangles[ti as usize];
                let [a, b, c] = t.map(|i| projected[i as usize].unwrap());
                let area = (b.0 - a.0) * (c.1 - a.1) - (b.1 - a.1) * (c.0 - a.0);
                if area == 0.0 {
                    continue;
                }
                // Image y points down, so a counter-clockwise front face has negative signed area here.
                let front = area < 0.0;
                let (xmin, xmax) = (a.0.min(b.0).min(c.0), a.0.max(b.0).max(c.0));
                let (ymin, ymax) = (a.1.min(b.1).min(c.1), a.1.max(b.1).max(c.1));
                let i0 = ceil(xmin - 0.5).max(0);
                let i1 = floor(xmax - 0.5).min(w as i64 - 1);
                let j0 = ceil(ymin - 0.5).max(y0 as i64) as usize;
                let j1 = floor(ymax - 0.5).min((y0 + rows) as i64 - 1);
                if i1 < i0 || j1 < j0 as i64 {
                    continue;
                }
                // w_a = ((b − p) × (c − p)) / area and w_b = ((c − p) × (a − p)) / area, expanded:
                // k + x·p.x + y·p.y.
                let plane = |u: (f32, f32, f32), v: (f32, f32, f32)| {
                    let s = 1.0 / area;
                    (
                        (u.0 * v.1 - u.1 * v.0) * s,
                        (u.1 - v.1) * s,
                        (v.0 - u.0) * s,
                    )
                };
                let (ka, xa, ya) = plane(b, c);
                let (kb, xb, yb) = plane(c, a);
                let [za, zb, zc] = t.map(|i| inverse_depth[i as usize]);
                // Each weight's x coefficient, and its reciprocal for the row spans.
                let slopes = [xa, xb, -xa - xb].map(|x| (x, 1.0 / x));
                let (ra, rb, rc) = (
                    radiance[t[0] as usize],
                    radiance[t[1] as usize],
                    radiance[t[2] as usize],
                );
                for j in j0..=j1 as usize {
                    let py = j as f32 + 0.5;
                    let (ea, eb) = (ka + ya * py, kb + yb * py);
                    // The row's span: where each weight, affine in x, is ≥ 0, widened by a pixel
                    // on each side so that rounding never drops a pixel the test below takes.
                    let (mut lo, mut hi) = (i0 as f32 + 0.5, i1 as f32 + 0.5);
                    for (e, (x, inv_x)) in [ea, eb, 1.0 - ea - eb].into_iter().zip(slopes) {
                        if x > 0.0 {
                            lo = lo.max(-e * inv_x - 1.0);
                        } else if x < 0.0 {
                            hi = hi.min(-e * inv_x + 1.0);
                        } else if e < 0.0 {
                            hi = lo - 1.0;
                        }
                    }
                    if hi < lo || lo.is_nan() || hi.is_nan() {
                        continue;
                    }
                    let first = ceil(lo - 0.5).max(i0);
                    let last = floor(hi - 0.5).min(i1);
                    if last < first {
                        continue;
                    }
                    let row = &mut pixels[(j - y0) * w..][..w];
                    let near = &mut nearest[(j - y0) * w..][..w];
                    // Branch-free: whether a pixel is taken is data (half the pixels of a small
                    // triangle's rows are not), so it selects instead of jumping.
                    let (first, last) = (first as usize, last as usize);
                    let colours = if front { [ra, rb, rc] } else { [[0.0; 3]; 3] };
                    for (i, (near, out)) in near[first..=last]
                        .iter_mut()
                        .zip(&mut row[first..=last])
                        .enumerate()
                    {
                        let px = (first + i) as f32 + 0.5;
                        let wa = ea + xa * px;
                        let wb = eb + xb * px;
                        let wc = 1.0 - wa - wb;
                        // Perspective-correct weights: screen weights divided by view depth; their
                        // sum is 1 / the interpolated view depth.
                        let (pa, pb, pc) = (wa * za, wb * zb, wc * zc);
                        let q = pa + pb + pc;
                        let take = (wa >= 0.0) & (wb >= 0.0) & (wc >= 0.0) & (q > *near);
                        let inv = 1.0 / q;
                        let [ca, cb, cc] = colours;
                        let c: [f32; 3] = std::array::from_fn(|ch| {
                            (pa * ca[ch] + pb * cb[ch] + pc * cc[ch]) * inv
                        });
                        *near = if take { q } else { *near };
                        *out = if take { c } else { *out };
                    }
                }
            }
        });
    Frame {
        width: camera.width,
        height: camera.height,
        rgb,
    }
}

/// `⌊x⌋` for pixel coordinates (|x| well below 2⁶³; without SSE4.1 `f32::floor` is a call).
#[inline(always)]
fn floor(x: f32) -> i64 {
    let t = x as i64;
    t - ((t as f32) > x) as i64
}

/// `⌈x⌉`, as [`floor`].
#[inline(always)]
fn ceil(x: f32) -> i64 {
    -floor(-x)
}

/// Every vertex in pixel coordinates and view depth ([`Camera::project`]); `None` behind the camera.
fn project(mesh: RasterMesh, camera: &Camera) -> Vec<Option<(f32, f32, f32)>> {
    let frame = camera.frame();
    mesh.positions
        .par_iter()
        .map(|&p| camera.project(&frame, Vec3::from(p)))
        .collect()
}

/// Rows per band: bands rasterize in parallel without sharing pixels.
const BAND: usize = 16;

/// Each band's triangles (those of `mesh` wholly in front of the camera whose rows reach the band).
fn bin_by_band(mesh: RasterMesh, projected: &[Option<(f32, f32, f32)>], h: usize) -> Vec<Vec<u32>> {
    let bands = h.div_ceil(BAND);
    let mut binned: Vec<Vec<u32>> = vec![Vec::new(); bands];
    for (ti, t) in mesh.triangles.iter().enumerate() {
        let [Some(a), Some(b), Some(c)] = t.map(|i| projected[i as usize]) else {
            continue;
        };
        let (ymin, ymax) = (a.1.min(b.1).min(c.1), a.1.max(b.1).max(c.1));
        if ymax < 0.0 || ymin > h as f32 {
            continue;
        }
        let lo = ((ymin.max(0.0) as usize) / BAND).min(bands - 1);
        let hi = ((ymax.min(h as f32 - 1.0).max(0.0) as usize) / BAND).min(bands - 1);
        for band in binned.iter_mut().take(hi + 1).skip(lo) {
            band.push(ti as u32);
        }
    }
    binned
}

/// [`rasterize`] written plainly: every pixel of each triangle's bounding box, barycentric weights
/// from the edge cross products, a z-buffer of view depth. The reference the fast one is tested
/// against.
pub fn rasterize_reference(mesh: RasterMesh, radiance: &[[f32; 3]], camera: &Camera) -> Frame {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let projected = project(mesh, camera);
    let mut rgb = vec![[0f32; 3]; w * h];
    let mut depth = vec![f32::INFINITY; w * h];
    for t in mesh.triangles {
        let [Some(a), Some(b), Some(c)] = t.map(|i| projected[i as usize]) else {
            continue;
        };
        let area = (b.0 - a.0) * (c.1 - a.1) - (b.1 - a.1) * (c.0 - a.0);
        if area == 0.0 {
            continue;
        }
        let front = area < 0.0;
        let (xmin, xmax) = (a.0.min(b.0).min(c.0), a.0.max(b.0).max(c.0));
        let (ymin, ymax) = (a.1.min(b.1).min(c.1), a.1.max(b.1).max(c.1));
        let i0 = (xmin - 0.5).ceil().max(0.0) as i64;
        let i1 = ((xmax - 0.5).floor() as i64).min(w as i64 - 1);
        let j0 = (ymin - 0.5).ceil().max(0.0) as i64;
        let j1 = ((ymax - 0.5).floor() as i64).min(h as i64 - 1);
        let (ra, rb, rc) = (
            radiance[t[0] as usize],
            radiance[t[1] as usize],
            radiance[t[2] as usize],
        );
        for j in j0..=j1 {
            let py = j as f32 + 0.5;
            for i in i0..=i1 {
                let px = i as f32 + 0.5;
                let wa = ((b.0 - px) * (c.1 - py) - (b.1 - py) * (c.0 - px)) / area;
                let wb = ((c.0 - px) * (a.1 - py) - (c.1 - py) * (a.0 - px)) / area;
                let wc = 1.0 - wa - wb;
                if wa < 0.0 || wb < 0.0 || wc < 0.0 {
                    continue;
                }
                let (pa, pb, pc) = (wa / a.2, wb / b.2, wc / c.2);
                let inv = 1.0 / (pa + pb + pc);
                let k = j as usize * w + i as usize;
                if inv >= depth[k] {
                    continue;
                }
                depth[k] = inv;
                rgb[k] = if front {
                    std::array::from_fn(|ch| (pa * ra[ch] + pb * rb[ch] + pc * rc[ch]) * inv)
                } else {
                    [0.0; 3]
                };
            }
        }
    }
    Frame {
        width: camera.width,
        height: camera.height,
        rgb,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearer_triangle_wins_and_back_faces_are_black() {
        let cam = Camera {
            origin: [0.0, 0.0, 3.0],
            target: [0.0, 0.0, 0.0],
            up: [0.0, 1.0, 0.0],
            fov_x_deg: 60.0,
            width: 32,
            height: 32,
        };
        // Two big triangles facing the camera (+Z), the nearer one at z = 1.
        let positions = [
            [-5.0, -5.0, 0.0],
            [5.0, -5.0, 0.0],
            [0.0, 5.0, 0.0],
            [-5.0, -5.0, 1.0],
            [5.0, -5.0, 1.0],
            [0.0, 5.0, 1.0],
        ];
        let radiance = [[1.0; 3], [1.0; 3], [1.0; 3], [2.0; 3], [2.0; 3], [2.0; 3]];
        let tris = [[0, 1, 2], [3, 4, 5]];
        let f = rasterize(
            RasterMesh {
                positions: &positions,
                triangles: &tris,
            },
            &radiance,
            &cam,
        );
        assert_eq!(f.rgb[16 * 32 + 16], [2.0; 3]);
        let flipped = [[0, 1, 2], [3, 5, 4]];
        let f = rasterize(
            RasterMesh {
                positions: &positions,
                triangles: &flipped,
            },
            &radiance,
            &cam,
        );
        assert_eq!(f.rgb[16 * 32 + 16], [0.0; 3]);
    }

    #[test]
    fn fast_rasterizer_matches_the_reference_on_a_real_scene() {
        // The bundled bunny on the demo's ground, radiance varying smoothly over the vertices, seen
        // by the demo camera and from a grazing angle (slivers, long spans, clipping).
        let scene = scenes::Scene::load(&std::path::PathBuf::from(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../scenes/demo/scene.toml"
        )))
        .unwrap();
        let m = &scene.mesh;
        let positions: Vec<[f32; 3]> = m.positions.iter().map(|p| p.to_array()).collect();
        let radiance: Vec<[f32; 3]> = m
            .positions
            .iter()
            .map(|p| [1.0 + p.x, 2.0 + p.y.sin(), 1.5 + 0.5 * p.z])
            .collect();
        let mesh = RasterMesh {
            positions: &positions,
            triangles: &m.triangles,
        };
        let mut grazing = *scene.manifest.cameras.values().next().unwrap();
        let front = grazing;
        grazing.origin = [3.0, 0.05, 0.4];
        grazing.width = 200;
        grazing.height = 150;
        for camera in [front, grazing] {
            let (fast, slow) = (
                rasterize(mesh, &radiance, &camera),
                rasterize_reference(mesh, &radiance, &camera),
            );
            let covered = slow.rgb.iter().filter(|p| **p != [0.0; 3]).count();
            assert!(covered > slow.rgb.len() / 10, "{covered} pixels covered");
            // Both take the same samples, but the weights and depths round differently: a pixel
            // centre on a shared edge, or on a silhouette where a front and a back face meet at
            // the same depth, may go to the other triangle (21 and 1 pixels here); every other
            // pixel agrees to f32 rounding.
            let flipped = fast
                .rgb
                .iter()
                .zip(&slow.rgb)
                .filter(|(a, b)| {
                    let d = (0..3).map(|c| (a[c] - b[c]).abs()).fold(0f32, f32::max);
                    d > 1e-4 * b.iter().fold(1f32, |m, &x| m.max(x.abs()))
                })
                .count();
            assert!(
                flipped <= covered / 1000,
                "{flipped} of {covered} pixels differ"
            );
        }
    }

    #[test]
    fn floor_and_ceil_match_the_float_ones() {
        for x in [
            -3.5f32,
            -3.0,
            -0.25,
            -0.0,
            0.0,
            0.25,
            1.0,
            1.5,
            1023.999,
            1e6 + 0.5,
        ] {
            assert_eq!(floor(x), x.floor() as i64, "{x}");
            assert_eq!(ceil(x), x.ceil() as i64, "{x}");
        }
    }

    #[test]
    fn interpolation_is_perspective_correct() {
        // A floor plane receding from the camera with radiance equal to world z: the pixel whose ray
        // hits the floor at z must show z.
        let cam = Camera {
            origin: [0.0, 1.0, 0.0],
            target: [0.0, 0.0, -3.0],
            up: [0.0, 1.0, 0.0],
            fov_x_deg: 60.0,
            width: 64,
            height: 64,
        };
        let positions = [[-10.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 0.0, -20.0]];
        let radiance: Vec<[f32; 3]> = positions.iter().map(|p| [-p[2]; 3]).collect();
        let f = rasterize(
            RasterMesh {
                positions: &positions,
                triangles: &[[0, 1, 2]],
            },
            &radiance,
            &cam,
        );
        let frame = cam.frame();
        let (i, j) = (32u32, 40u32);
        let d = cam.ray_direction(&frame, i as f32 + 0.5, j as f32 + 0.5);
        let t = -frame.origin.y / d.y;
        let z = -(frame.origin + d * t).z;
        let got = f.rgb[(j * 64 + i) as usize][0];
        assert!((got - z).abs() < 1e-3 * z, "{got} vs {z}");
    }
}
