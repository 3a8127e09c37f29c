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
pub fn rasterize(mesh: RasterMesh, radiance: &[[f32; 3]], camera: &Camera) -> Frame {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let frame = camera.frame();
    let projected: Vec<Option<(f32, f32, f32)>> = mesh
        .positions
        .iter()
        .map(|&p| camera.project(&frame, Vec3::from(p)))
        .collect();
    // Bin triangles by tile rows so that bands rasterize in parallel without sharing pixels.
    const BAND: usize = 16;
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
    let mut rgb = vec![[0f32; 3]; w * h];
    rgb.par_chunks_mut(w * BAND)
        .zip(binned.par_iter())
        .enumerate()
        .for_each(|(band, (pixels, tris))| {
            let y0 = band * BAND;
            let rows = pixels.len() / w;
            let mut depth = vec![f32::INFINITY; pixels.len()];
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
                let i0 = (xmin - 0.5).ceil().max(0.0) as usize;
                let i1 = ((xmax - 0.5).floor() as i64).min(w as i64 - 1);
                let j0 = ((ymin - 0.5).ceil().max(y0 as f32) as usize).max(y0);
                let j1 = ((ymax - 0.5).floor() as i64).min((y0 + rows) as i64 - 1);
                if i1 < i0 as i64 || j1 < j0 as i64 {
                    continue;
                }
                let (ra, rb, rc) = (
                    radiance[t[0] as usize],
                    radiance[t[1] as usize],
                    radiance[t[2] as usize],
                );
                for j in j0..=j1 as usize {
                    let py = j as f32 + 0.5;
                    for i in i0..=i1 as usize {
                        let px = i as f32 + 0.5;
                        let wa = ((b.0 - px) * (c.1 - py) - (b.1 - py) * (c.0 - px)) / area;
                        let wb = ((c.0 - px) * (a.1 - py) - (c.1 - py) * (a.0 - px)) / area;
                        let wc = 1.0 - wa - wb;
                        if wa < 0.0 || wb < 0.0 || wc < 0.0 {
                            continue;
                        }
                        // Perspective-correct weights: screen weights divided by view depth; `inv` is the
                        // interpolated view depth itself.
                        let (pa, pb, pc) = (wa / a.2, wb / b.2, wc / c.2);
                        let inv = 1.0 / (pa + pb + pc);
                        let k = (j - y0) * w + i;
                        if inv >= depth[k] {
                            continue;
                        }
                        depth[k] = inv;
                        pixels[k] = if front {
                            std::array::from_fn(|ch| {
                                (pa * ra[ch] + pb * rb[ch] + pc * rc[ch]) * inv
                            })
                        } else {
                            [0.0; 3]
                        };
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
