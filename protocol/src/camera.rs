//! The pinhole camera and its pixel-to-ray convention.
//!
//! Pixel `(i, j)`: column `i` from the left, row `j` from the top; `(0, 0)` is the top-left pixel. The
//! ray through film point `(i + x, j + y)` (`x, y ∈ [0, 1)`, `½, ½` the pixel centre) starts at the
//! camera origin with direction `normalize(forward + sx·t·right + sy·t·(H/W)·image_up)`, where
//! `sx = 2(i + x)/W − 1`, `sy = 1 − 2(j + y)/H`, `t = tan(fov_x / 2)`,
//! `forward = normalize(target − origin)`, `right = normalize(forward × up)` and
//! `image_up = right × forward`. This is Mitsuba's perspective sensor with a horizontal field of view.

use glam::Vec3;
use serde::{Deserialize, Serialize};

/// A pinhole camera in world space (+Y up), with its image size.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Camera {
    /// Eye position, world units.
    pub origin: [f32; 3],
    /// A point the camera looks at.
    pub target: [f32; 3],
    /// Approximate up direction (need not be orthogonal to the view direction).
    pub up: [f32; 3],
    /// Full horizontal field of view between the left and right image edges, degrees.
    pub fov_x_deg: f32,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
}

/// Orthonormal camera frame: forward, right and image-up unit vectors.
#[derive(Clone, Copy, Debug)]
pub struct CameraFrame {
    /// Eye position.
    pub origin: Vec3,
    /// View direction.
    pub forward: Vec3,
    /// Towards increasing column.
    pub right: Vec3,
    /// Towards decreasing row.
    pub image_up: Vec3,
    /// `tan(fov_x / 2)`.
    pub tan_half_fov: f32,
}

impl Camera {
    /// The camera's frame.
    pub fn frame(&self) -> CameraFrame {
        let origin = Vec3::from(self.origin);
        let forward = (Vec3::from(self.target) - origin).normalize();
        let right = forward.cross(Vec3::from(self.up)).normalize();
        let image_up = right.cross(forward);
        CameraFrame {
            origin,
            forward,
            right,
            image_up,
            tan_half_fov: (self.fov_x_deg.to_radians() * 0.5).tan(),
        }
    }

    /// Unit direction of the ray through film point `(px, py)` in pixels (`(i + ½, j + ½)` is the
    /// centre of pixel `(i, j)`).
    pub fn ray_direction(&self, frame: &CameraFrame, px: f32, py: f32) -> Vec3 {
        let (w, h) = (self.width as f32, self.height as f32);
        let sx = 2.0 * px / w - 1.0;
        let sy = 1.0 - 2.0 * py / h;
        let t = frame.tan_half_fov;
        (frame.forward + sx * t * frame.right + sy * t * (h / w) * frame.image_up).normalize()
    }

    /// Projects world point `p` to film coordinates `(px, py)` in pixels and its view depth (distance
    /// along `forward`); the exact inverse of [`Camera::ray_direction`]. `None` behind the eye.
    pub fn project(&self, frame: &CameraFrame, p: Vec3) -> Option<(f32, f32, f32)> {
        let rel = p - frame.origin;
        let depth = rel.dot(frame.forward);
        if depth <= 0.0 {
            return None;
        }
        let (w, h) = (self.width as f32, self.height as f32);
        let t = frame.tan_half_fov;
        let sx = rel.dot(frame.right) / (depth * t);
        let sy = rel.dot(frame.image_up) / (depth * t * (h / w));
        Some((0.5 * w * (sx + 1.0), 0.5 * h * (1.0 - sy), depth))
    }

    /// Checks the camera describes a usable image of at most `max_side` pixels a side.
    pub fn validate(&self, max_side: u32) -> Result<(), String> {
        let finite = self
            .origin
            .iter()
            .chain(&self.target)
            .chain(&self.up)
            .all(|v| v.is_finite());
        if !finite || !self.fov_x_deg.is_finite() {
            return Err("camera has a non-finite value".into());
        }
        if !(0.1..179.0).contains(&self.fov_x_deg) {
            return Err(format!("fov_x_deg {} outside 0.1..179", self.fov_x_deg));
        }
        if self.width == 0 || self.height == 0 || self.width > max_side || self.height > max_side {
            return Err(format!(
                "image size {}x{} outside 1..={max_side} a side",
                self.width, self.height
            ));
        }
        let f = Vec3::from(self.target) - Vec3::from(self.origin);
        if f.length() < 1e-6 || f.normalize().cross(Vec3::from(self.up)).length() < 1e-6 {
            return Err(
                "camera target coincides with the origin or the view is parallel to up".into(),
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The Mitsuba reference camera and the example rays in its `camera.json`.
    #[test]
    fn matches_reference_sensor_rays() {
        let cam = Camera {
            origin: [0.0, 0.6, 2.6],
            target: [0.0, 0.0, 0.0],
            up: [0.0, 1.0, 0.0],
            fov_x_deg: 35.0,
            width: 256,
            height: 256,
        };
        let frame = cam.frame();
        let cases = [
            ((0, 0), [-0.2870287, 0.0741772, -0.9550457]),
            ((255, 255), [0.2870287, -0.4851793, -0.8259634]),
            ((200, 37), [0.1717193, -0.0073484, -0.9851185]),
        ];
        for ((i, j), expected) in cases {
            let d = cam.ray_direction(&frame, i as f32 + 0.5, j as f32 + 0.5);
            assert!((d - Vec3::from(expected)).length() < 1e-5, "{i},{j}: {d}");
        }
    }

    #[test]
    fn projection_inverts_rays() {
        let cam = Camera {
            origin: [1.0, 2.0, 3.0],
            target: [0.0, 0.5, 0.0],
            up: [0.0, 1.0, 0.0],
            fov_x_deg: 50.0,
            width: 320,
            height: 200,
        };
        let frame = cam.frame();
        for (px, py) in [(10.5f32, 20.5f32), (160.0, 100.0), (300.0, 190.0)] {
            let p = frame.origin + 2.5 * cam.ray_direction(&frame, px, py);
            let (x, y, depth) = cam.project(&frame, p).unwrap();
            assert!((x - px).abs() < 1e-3 && (y - py).abs() < 1e-3 && depth > 0.0);
        }
        assert!(cam.project(&frame, frame.origin - frame.forward).is_none());
    }
}
