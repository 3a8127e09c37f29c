//! The vertices a view may read, found without rasterizing it: for an evaluator that must run
//! before the view is rasterized and cannot ask [`super::RasterCache::read_vertices`] (a GPU
//! frame, whose rasterization is on the device after its radiance).
//!
//! A frame's rasterization reads the radiance of a vertex only through a front-facing triangle
//! with a sample in the image (back faces are drawn black; see [`super`]). So a vertex none of
//! whose triangles can be both in the image and facing the camera is never read, by either
//! rasterizer: its radiance may be anything, and the frame is the same bit for bit. The test here
//! is conservative in both places a rasterizer could disagree with exact arithmetic:
//!
//! * **In the image**: a triangle is left out only when all its corners lie beyond one of the
//!   camera's planes (near, or a side moved [`MARGIN_PIXELS`] out): the half-space beyond such a
//!   plane is convex, so the whole triangle is then out of the image, whatever any rasterizer
//!   clips.
//! * **Facing**: a triangle wholly in front of the near plane is left out as a back face only when
//!   its projected area is negative by more than any snapping of its corners could change, for a
//!   rasterizer with as few as 4 sub-pixel bits (the least Vulkan allows; the CPU rasterizer has
//!   8) and `f32` rounding of its projection ([`SNAP_PIXELS`] a coordinate). A triangle that
//!   reaches behind the near plane is kept.
//!
//! Occluded front faces are kept: only rasterizing finds them. From the demo's camera this keeps
//! half the vertices of the demo's mesh (7,699 of 15,523), where its rasterization reads 37%.

use glam::DVec3;
use protocol::Camera;

use super::setup::NEAR;
use super::RasterMesh;

/// How far outside the image (pixels) a triangle's corners must all lie to be left out: samples
/// are within the image, and any rasterizer's rounding of a corner is far below this.
pub const MARGIN_PIXELS: f64 = 2.0;

/// How far (pixels) a rasterizer may move a projected coordinate: half a step of a 4-bit
/// sub-pixel grid (1/32), doubled for truncation instead of rounding, and again for the
/// projection's `f32` rounding at the guard band's coordinates (about 0.015 pixels at 2¹⁸).
pub const SNAP_PIXELS: f64 = 1.0 / 8.0;

/// Per vertex of `mesh`, whether a frame from `camera` may read it: it is a corner of a triangle
/// that may face the camera with a sample in the image (see the module). Every vertex either
/// rasterizer reads is marked; others may be.
pub fn vertices_facing(mesh: RasterMesh, camera: &Camera) -> Vec<bool> {
    let frame = camera.frame();
    let (width, height) = (f64::from(camera.width), f64::from(camera.height));
    let t = f64::from(frame.tan_half_fov);
    let aspect = height / width;
    let origin = frame.origin.as_dvec3();
    // Clip space as the rasterizers' (setup::project_vertices): x/w and y/w in [−1, 1] over the
    // image, w the view depth.
    let right = frame.right.as_dvec3() / t;
    let up = frame.image_up.as_dvec3() / (t * aspect);
    let forward = frame.forward.as_dvec3();
    let clip: Vec<[f64; 3]> = mesh
        .positions
        .iter()
        .map(|&p| {
            let rel = DVec3::from(p.map(f64::from)) - origin;
            [rel.dot(right), rel.dot(up), rel.dot(forward)]
        })
        .collect();
    // The side planes moved out by the margin, in clip units: |x| ≤ (1 + mx) w.
    let (mx, my) = (2.0 * MARGIN_PIXELS / width, 2.0 * MARGIN_PIXELS / height);
    let near = f64::from(NEAR);
    let outside = |v: &[f64; 3]| -> u8 {
        let [x, y, w] = *v;
        u8::from(x > (1.0 + mx) * w)
            | u8::from(-x > (1.0 + mx) * w) << 1
            | u8::from(y > (1.0 + my) * w) << 2
            | u8::from(-y > (1.0 + my) * w) << 3
            | u8::from(w < near) << 4
    };
    let codes: Vec<u8> = clip.iter().map(outside).collect();
    let pixels = |v: &[f64; 3]| {
        [
            0.5 * width * (v[0] / v[2] + 1.0),
            0.5 * height * (1.0 - v[1] / v[2]),
        ]
    };
    let mut read = vec![false; mesh.positions.len()];
    for tri in mesh.triangles {
        let [a, b, c] = tri.map(|v| v as usize);
        if codes[a] & codes[b] & codes[c] != 0 {
            continue;
        }
        // Wholly in front of the near plane (by a hair more than the rasterizers' own): the
        // projection is a triangle whose winding is its facing.
        let ahead = [a, b, c].iter().all(|&v| clip[v][2] > near * (1.0 + 1e-3));
        if ahead {
            let [p, q, r] = [a, b, c].map(|v| pixels(&clip[v]));
            let (e1, e2) = ([q[0] - p[0], q[1] - p[1]], [r[0] - p[0], r[1] - p[1]]);
            // Twice the signed area, image y down: negative for a world-counter-clockwise front
            // face (setup::setup_snapped). Moving each coordinate by at most d changes each edge
            // component by at most 2d.
            let area = e1[0] * e2[1] - e1[1] * e2[0];
            let d = 2.0 * SNAP_PIXELS;
            let slack = d * (e1[0].abs() + e1[1].abs() + e2[0].abs() + e2[1].abs()) + 2.0 * d * d;
            if area > slack {
                continue;
            }
        }
        for v in [a, b, c] {
            read[v] = true;
        }
    }
    read
}
