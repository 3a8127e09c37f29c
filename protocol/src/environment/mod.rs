//! Latitude-longitude environments and their area-correct projection onto the cubemap.
//!
//! # Mapping (Mitsuba's `envmap`)
//! For a world direction `d` (from the scene towards the environment) and a rotation `rot` about +Y,
//! `dl = R_y(rot)ᵀ d`, `u = atan2(dl.x, −dl.z) / 2π` (mod 1) and `v = acos(dl.y) / π`. `u = 0` is the
//! left image edge and `v = 0` the top row (+Y). The image centre is world +Z at `rot = 0`; `u = ¼` is
//! +X. `R_y(a) = [[cos a, 0, sin a], [0, 1, 0], [−sin a, 0, cos a]]`: a positive angle turns +Z towards
//! +X. Texel (column `i`, row `j`) sits at `u = (i + ½)/W` and `v = j/(H − 1)` (rows 0 and H − 1 lie on
//! the poles); lookups are bilinear, wrapping in `u` and clamped in `v`.
//!
//! A rotation only shifts the image horizontally: `u(d, rot) = u(d, 0) + rot / 360` (mod 1), which is
//! what makes re-projecting a rotated environment cheap ([`projection`]).

mod projection;

use glam::Vec3;

pub use projection::{samples_per_side, CubemapSampling, PaddedImage};

use crate::cubemap::{CubemapLayout, HaarCubemap};

/// A lat-long RGB radiance image (linear, W·sr⁻¹·m⁻²), rows top (+Y) to bottom.
#[derive(Clone, Debug, PartialEq)]
pub struct LatLongImage {
    /// Columns.
    pub width: u32,
    /// Rows (at least 2).
    pub height: u32,
    /// Row-major RGB radiance, `width · height` texels, all finite and non-negative.
    pub texels: Vec<[f32; 3]>,
}

/// How an environment is placed and scaled before projection.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EnvironmentTransform {
    /// Rotation about world +Y, degrees (positive turns +Z towards +X).
    pub rotation_deg: f32,
    /// Exposure in stops: radiance is multiplied by `2^exposure_ev`.
    pub exposure_ev: f32,
}

impl Default for EnvironmentTransform {
    fn default() -> Self {
        Self {
            rotation_deg: 0.0,
            exposure_ev: 0.0,
        }
    }
}

impl LatLongImage {
    /// Bilinear radiance at `(u, v)` in [0, 1]² (see the module docs for where texels sit).
    pub fn sample_uv(&self, u: f64, v: f64) -> [f32; 3] {
        let (w, h) = (self.width as usize, self.height as usize);
        let x = u * w as f64 - 0.5;
        let y = (v * (h - 1) as f64).clamp(0.0, (h - 1) as f64);
        let x0 = x.floor();
        let fx = (x - x0) as f32;
        let y0 = y.floor().min((h - 2) as f64);
        let fy = (y - y0) as f32;
        let xi0 = (x0 as i64).rem_euclid(w as i64) as usize;
        let xi1 = (xi0 + 1) % w;
        let yi0 = y0 as usize;
        let yi1 = yi0 + 1;
        let t = |xi: usize, yi: usize| self.texels[yi * w + xi];
        let (a, b, c, d) = (t(xi0, yi0), t(xi1, yi0), t(xi0, yi1), t(xi1, yi1));
        std::array::from_fn(|k| {
            let top = a[k] + (b[k] - a[k]) * fx;
            let bottom = c[k] + (d[k] - c[k]) * fx;
            top + (bottom - top) * fy
        })
    }

    /// The image at half the size, each texel the mean of a 2×2 block (`None` unless both sides are
    /// even and the result is at least 2 rows). Row `j` of the result covers rows `2j` and `2j + 1`,
    /// so the rows shift by up to a quarter of the new row spacing against the `v = j/(H − 1)`
    /// placement: a preview, for a client whose own projection need not equal the full image's.
    pub fn halved(&self) -> Option<LatLongImage> {
        let (w, h) = (self.width as usize, self.height as usize);
        if w % 2 != 0 || h % 2 != 0 || h < 4 {
            return None;
        }
        let (hw, hh) = (w / 2, h / 2);
        let texels = (0..hw * hh)
            .map(|k| {
                let (x, y) = (2 * (k % hw), 2 * (k / hw));
                let t = |dx: usize, dy: usize| self.texels[(y + dy) * w + x + dx];
                let (a, b, c, d) = (t(0, 0), t(1, 0), t(0, 1), t(1, 1));
                std::array::from_fn(|ch| 0.25 * (a[ch] + b[ch] + c[ch] + d[ch]))
            })
            .collect();
        Some(LatLongImage {
            width: hw as u32,
            height: hh as u32,
            texels,
        })
    }

    /// `(u, v)` of world direction `d` (unit) under a rotation of `rotation_deg` about +Y.
    pub fn direction_to_uv(d: Vec3, rotation_deg: f32) -> (f64, f64) {
        let (s, c) = (rotation_deg as f64).to_radians().sin_cos();
        let (x, y, z) = (d.x as f64, d.y as f64, d.z as f64);
        // dl = R_y(rot)^T d
        let dl = [c * x - s * z, y, s * x + c * z];
        let u = (dl[0].atan2(-dl[2]) / (2.0 * std::f64::consts::PI)).rem_euclid(1.0);
        let v = dl[1].clamp(-1.0, 1.0).acos() / std::f64::consts::PI;
        (u, v)
    }

    /// World direction of `(u, v)` under a rotation of `rotation_deg` about +Y.
    pub fn uv_to_direction(u: f64, v: f64, rotation_deg: f32) -> Vec3 {
        let (phi, theta) = (2.0 * std::f64::consts::PI * u, std::f64::consts::PI * v);
        let dl = [
            theta.sin() * phi.sin(),
            theta.cos(),
            -theta.sin() * phi.cos(),
        ];
        let (s, c) = (rotation_deg as f64).to_radians().sin_cos();
        Vec3::new(
            (c * dl[0] + s * dl[2]) as f32,
            dl[1] as f32,
            (-s * dl[0] + c * dl[2]) as f32,
        )
    }

    /// Radiance arriving from world direction `d`.
    pub fn radiance(&self, d: Vec3, rotation_deg: f32) -> [f32; 3] {
        let (u, v) = Self::direction_to_uv(d, rotation_deg);
        self.sample_uv(u, v)
    }

    /// ∫ L dω of the bilinear image over the sphere per channel, by a midpoint rule at `oversample`
    /// times the image resolution (the reference figure for power preservation).
    pub fn power(&self, oversample: u32) -> [f64; 3] {
        let (nu, nv) = (self.width * oversample, self.height * oversample * 2);
        let mut p = [0.0f64; 3];
        for j in 0..nv {
            let v = (j as f64 + 0.5) / nv as f64;
            let weight = (std::f64::consts::PI * v).sin()
                * (2.0 * std::f64::consts::PI / nu as f64)
                * (std::f64::consts::PI / nv as f64);
            for i in 0..nu {
                let l = self.sample_uv((i as f64 + 0.5) / nu as f64, v);
                for c in 0..3 {
                    p[c] += l[c] as f64 * weight;
                }
            }
        }
        p
    }

    /// Area-correct projection onto a cubemap: each texel's radiance is the solid-angle-weighted mean of
    /// the environment over the texel, from `k × k` stratified samples ([`samples_per_side`]: every
    /// environment texel sampled about twice along each axis), with `transform` applied. To project one
    /// image under many rotations, keep its [`PaddedImage`] and a [`CubemapSampling`] and call
    /// [`CubemapSampling::project`].
    pub fn to_cubemap(
        &self,
        layout: CubemapLayout,
        transform: EnvironmentTransform,
    ) -> HaarCubemap {
        CubemapSampling::new(layout, self.width, self.height, 0)
            .project(&PaddedImage::new(self), transform)
    }

    /// The same mean computed directly, one sample direction at a time (`k` samples per texel side,
    /// 0 for [`samples_per_side`]): the reference [`CubemapSampling`] is tested against.
    pub fn to_cubemap_supersampled(
        &self,
        layout: CubemapLayout,
        transform: EnvironmentTransform,
        k: u32,
    ) -> HaarCubemap {
        let k = if k == 0 {
            samples_per_side(layout, self.width)
        } else {
            k
        };
        let scale = 2f32.powf(transform.exposure_ev);
        let texels = (0..layout.texel_count())
            .map(|t| {
                let (face, s, tt) = layout.texel_coords(t);
                let mut acc = [0.0f64; 3];
                let mut wsum = 0.0f64;
                for sy in 0..k {
                    for sx in 0..k {
                        let (a, b) = layout.face_coords(
                            s,
                            tt,
                            (sx as f64 + 0.5) / k as f64,
                            (sy as f64 + 0.5) / k as f64,
                        );
                        let w = CubemapLayout::solid_angle_density(a, b);
                        let d = face.direction(a, b);
                        let d = Vec3::new(d[0] as f32, d[1] as f32, d[2] as f32).normalize();
                        let l = self.radiance(d, transform.rotation_deg);
                        for c in 0..3 {
                            acc[c] += w * l[c] as f64;
                        }
                        wsum += w;
                    }
                }
                std::array::from_fn(|c| (acc[c] / wsum) as f32 * scale)
            })
            .collect();
        HaarCubemap { layout, texels }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gradient(width: u32, height: u32) -> LatLongImage {
        let texels = (0..width * height)
            .map(|i| {
                let (x, y) = (i % width, i / width);
                [x as f32 / width as f32, y as f32 / height as f32, 1.0]
            })
            .collect();
        LatLongImage {
            width,
            height,
            texels,
        }
    }

    #[test]
    fn mapping_matches_mitsuba_convention() {
        let uv = |d: Vec3, r: f32| LatLongImage::direction_to_uv(d, r);
        let close =
            |a: (f64, f64), b: (f64, f64)| (a.0 - b.0).abs() < 1e-6 && (a.1 - b.1).abs() < 1e-6;
        assert!(close(uv(Vec3::Z, 0.0), (0.5, 0.5)));
        assert!(close(uv(Vec3::X, 0.0), (0.25, 0.5)));
        assert!(close(uv(Vec3::NEG_X, 0.0), (0.75, 0.5)));
        assert!(uv(Vec3::Y, 0.0).1.abs() < 1e-6);
        // At rot = 90 the image centre lights the scene from +X.
        assert!(close(uv(Vec3::X, 90.0), (0.5, 0.5)));
        for (u, v) in [(0.1, 0.3), (0.7, 0.9), (0.5, 0.5)] {
            for r in [0.0, 37.0] {
                let back = uv(LatLongImage::uv_to_direction(u, v, r), r);
                assert!(close(back, (u, v)), "{u} {v} {r}: {back:?}");
            }
        }
    }

    #[test]
    fn rotation_shifts_u() {
        for (x, y, z) in [(0.3, 0.2, -0.9), (-0.7, -0.1, 0.2), (0.01, 0.99, 0.05)] {
            let d = Vec3::new(x, y, z).normalize();
            let (u0, v0) = LatLongImage::direction_to_uv(d, 0.0);
            for rot in [0.0f32, 37.5, 90.0, -200.0, 719.0] {
                let (u, v) = LatLongImage::direction_to_uv(d, rot);
                let want = (u0 + rot as f64 / 360.0).rem_euclid(1.0);
                let du = (u - want).abs();
                assert!(
                    du.min(1.0 - du) < 1e-6 && (v - v0).abs() < 1e-9,
                    "{d} {rot}"
                );
            }
        }
    }

    /// A test image with detail at every scale: a gradient, per-texel noise and a small bright sun.
    fn detailed(width: u32, height: u32) -> LatLongImage {
        let mut img = gradient(width, height);
        let mut state = 12345u64;
        for (i, t) in img.texels.iter_mut().enumerate() {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let noise = (state >> 40) as f32 / (1u64 << 24) as f32;
            let (x, y) = (i as u32 % width, i as u32 / width);
            let sun = if (x as i32 - 40).abs() <= 1 && (y as i32 - 20).abs() <= 1 {
                500.0
            } else {
                0.0
            };
            *t = [t[0] + noise + sun, t[1] + 0.5 * noise, t[2] + sun * 0.5];
        }
        img
    }

    #[test]
    fn precomputed_sampling_matches_direct_sampling() {
        let env = detailed(128, 64);
        for n in [8, 32] {
            let layout = CubemapLayout::new(n).unwrap();
            for rotation_deg in [0.0, 37.5, -100.0, 1e4 + 0.25] {
                let transform = EnvironmentTransform {
                    rotation_deg,
                    exposure_ev: 0.5,
                };
                let fast = env.to_cubemap(layout, transform);
                let slow = env.to_cubemap_supersampled(layout, transform, 0);
                for (i, (a, b)) in fast.texels.iter().zip(&slow.texels).enumerate() {
                    for c in 0..3 {
                        assert!(
                            (a[c] - b[c]).abs() <= 2e-5 * b[c].abs().max(1.0),
                            "n={n} rot={rotation_deg} texel {i}: {a:?} vs {b:?}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn constant_environment_projects_exactly() {
        let env = LatLongImage {
            width: 64,
            height: 32,
            texels: vec![[2.0, 1.0, 0.5]; 64 * 32],
        };
        let cube = env.to_cubemap(
            CubemapLayout::new(8).unwrap(),
            EnvironmentTransform {
                rotation_deg: 10.0,
                exposure_ev: 1.0,
            },
        );
        assert!(cube
            .texels
            .iter()
            .all(|t| (t[0] - 4.0).abs() < 1e-5 && (t[2] - 1.0).abs() < 1e-5));
    }

    #[test]
    fn projection_preserves_power() {
        let env = gradient(128, 64);
        let reference = env.power(4);
        for n in [8, 32] {
            let cube = env.to_cubemap(
                CubemapLayout::new(n).unwrap(),
                EnvironmentTransform::default(),
            );
            let p = cube.power();
            for c in 0..3 {
                assert!(
                    (p[c] / reference[c] - 1.0).abs() < 5e-3,
                    "n={n} c={c}: {} vs {}",
                    p[c],
                    reference[c]
                );
            }
        }
    }
}
