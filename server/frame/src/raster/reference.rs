//! The rasterizer written plainly, the reference the fast one is tested against: every sample of
//! every triangle's pixel box, the fill rule evaluated directly, barycentric weights from the exact
//! edge functions and interpolation in double precision, one triangle at a time.

use protocol::Camera;

use super::setup::SUBPIXEL;
use super::{screen_triangles, Frame, RasterMesh, Samples};

/// A reference frame, and where its depth test was a near tie.
#[derive(Clone, Debug, PartialEq)]
pub struct ReferenceFrame {
    /// The frame.
    pub frame: Frame,
    /// Per pixel: whether one of its samples saw two surfaces within 1e-5 (relative) of the same
    /// depth, so that rounding may pick either (a silhouette where a front and a back face meet, or
    /// two surfaces touching). Elsewhere the fast rasterizer must agree.
    pub ties: Vec<bool>,
}

/// [`super::rasterize`] by brute force (same sample positions, same clipping and snapping).
pub fn rasterize_reference(
    mesh: RasterMesh,
    radiance: &[[f32; 3]],
    camera: &Camera,
    samples: Samples,
) -> ReferenceFrame {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let positions = samples.positions();
    let count = positions.len();
    let triangles = screen_triangles(mesh, camera);
    // Per sample: nearest and second-nearest 1 / view depth, and the nearest's radiance.
    let mut first = vec![0f64; w * h * count];
    let mut second = vec![0f64; w * h * count];
    let mut shade = vec![[0f64; 3]; w * h * count];
    for t in &triangles {
        let area = (t.a[0] * t.fixed[2][0] + t.b[0] * t.fixed[2][1] + t.c[0]) as f64;
        for j in t.rows.0..=t.rows.1 {
            for i in t.columns.0..=t.columns.1 {
                for (s, &[ox, oy]) in positions.iter().enumerate() {
                    let x = i * SUBPIXEL + (ox * SUBPIXEL as f32) as i64;
                    let y = j * SUBPIXEL + (oy * SUBPIXEL as f32) as i64;
                    if !t.covers(x, y) {
                        continue;
                    }
                    let e = |k: usize| (t.a[k] * x + t.b[k] * y + t.c[k]) as f64 / area;
                    // λ_0 = E_1 / area, λ_1 = E_2 / area, λ_2 = E_0 / area.
                    let l = [e(1), e(2), e(0)];
                    let p: [f64; 3] = std::array::from_fn(|k| l[k] * t.q[k] as f64);
                    let q = p[0] + p[1] + p[2];
                    let k = (j as usize * w + i as usize) * count + s;
                    if q > first[k] {
                        second[k] = first[k];
                        first[k] = q;
                        // Back faces are black; a front face's radiance is the source
                        // triangle's corners' radiance at the sample's weights in it.
                        let corners = mesh.triangles[t.source as usize];
                        shade[k] = std::array::from_fn(|c| {
                            if !t.front {
                                return 0.0;
                            }
                            (0..3)
                                .map(|v| {
                                    let at: f64 = (0..3)
                                        .map(|corner| {
                                            t.weights[v][corner] as f64
                                                * radiance[corners[corner] as usize][c] as f64
                                        })
                                        .sum();
                                    p[v] * at
                                })
                                .sum::<f64>()
                                / q
                        });
                    } else if q > second[k] {
                        second[k] = q;
                    }
                }
            }
        }
    }
    let mut rgb = vec![[0f32; 3]; w * h];
    let mut alpha = vec![0f32; w * h];
    let mut ties = vec![false; w * h];
    for p in 0..w * h {
        let mut acc = [0f64; 3];
        let mut covered = 0;
        for s in 0..count {
            let k = p * count + s;
            if first[k] > 0.0 {
                covered += 1;
                for c in 0..3 {
                    acc[c] += shade[k][c];
                }
                if second[k] > 0.0 && first[k] - second[k] <= 1e-5 * first[k] {
                    ties[p] = true;
                }
            }
        }
        rgb[p] = acc.map(|a| (a / count as f64) as f32);
        alpha[p] = covered as f32 / count as f32;
    }
    ReferenceFrame {
        frame: Frame {
            width: camera.width,
            height: camera.height,
            rgb,
            alpha,
        },
        ties,
    }
}
