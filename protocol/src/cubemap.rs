//! Cubemap layout: faces, texels, directions and solid angles.
//!
//! A cubemap of resolution `N` (a power of two, [`CubemapLayout::MIN_RESOLUTION`] to
//! [`CubemapLayout::MAX_RESOLUTION`]) has `6 N²` texels. Texel `(face, s, t)` has column `s` (left to
//! right) and row `t` (top to bottom) within its face, and linear index `face·N² + t·N + s`.
//!
//! Face order and orientation follow OpenGL/Vulkan cube textures. With face coordinates
//! `a = 2(s + ½)/N − 1` and `b = 2(t + ½)/N − 1`, both in (−1, 1), the (unnormalized) direction is
//!
//! | face | index | direction      |
//! |------|-------|----------------|
//! | +X   | 0     | ( 1, −b, −a)   |
//! | −X   | 1     | (−1, −b,  a)   |
//! | +Y   | 2     | ( a,  1,  b)   |
//! | −Y   | 3     | ( a, −1, −b)   |
//! | +Z   | 4     | ( a, −b,  1)   |
//! | −Z   | 5     | (−a, −b, −1)   |
//!
//! World +Y is up, so face +Y is the sky and its row `t = 0` lies towards −Z.

use glam::Vec3;

/// One face of the cube, in storage order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum CubeFace {
    PosX = 0,
    NegX = 1,
    PosY = 2,
    NegY = 3,
    PosZ = 4,
    NegZ = 5,
}

impl CubeFace {
    /// All faces in storage order.
    pub const ALL: [CubeFace; 6] = [
        CubeFace::PosX,
        CubeFace::NegX,
        CubeFace::PosY,
        CubeFace::NegY,
        CubeFace::PosZ,
        CubeFace::NegZ,
    ];

    /// The face with storage index `i` (0..6).
    pub fn from_index(i: usize) -> CubeFace {
        Self::ALL[i]
    }

    /// Unnormalized direction through face coordinates `(a, b)` in [−1, 1]² (see the module table).
    pub fn direction(self, a: f64, b: f64) -> [f64; 3] {
        match self {
            CubeFace::PosX => [1.0, -b, -a],
            CubeFace::NegX => [-1.0, -b, a],
            CubeFace::PosY => [a, 1.0, b],
            CubeFace::NegY => [a, -1.0, -b],
            CubeFace::PosZ => [a, -b, 1.0],
            CubeFace::NegZ => [-a, -b, -1.0],
        }
    }
}

/// The geometry of a cubemap of a given resolution. Cheap to copy.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CubemapLayout {
    resolution: u32,
}

/// Error for a cubemap resolution that is not a power of two in the supported range.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("cubemap resolution {0} is not a power of two in 8..=128")]
pub struct UnsupportedResolution(pub u32);

impl CubemapLayout {
    /// Smallest supported face resolution.
    pub const MIN_RESOLUTION: u32 = 8;
    /// Largest supported face resolution.
    pub const MAX_RESOLUTION: u32 = 128;

    /// A layout with `resolution × resolution` texels per face.
    pub fn new(resolution: u32) -> Result<Self, UnsupportedResolution> {
        if resolution.is_power_of_two()
            && (Self::MIN_RESOLUTION..=Self::MAX_RESOLUTION).contains(&resolution)
        {
            Ok(Self { resolution })
        } else {
            Err(UnsupportedResolution(resolution))
        }
    }

    /// Texels along one face edge (N).
    pub fn resolution(self) -> u32 {
        self.resolution
    }

    /// Texels per face (N²).
    pub fn face_texels(self) -> usize {
        (self.resolution * self.resolution) as usize
    }

    /// Texels (and Haar basis functions) over the whole cube (6 N²).
    pub fn texel_count(self) -> usize {
        6 * self.face_texels()
    }

    /// Linear texel index of `(face, s, t)`.
    pub fn texel_index(self, face: CubeFace, s: u32, t: u32) -> usize {
        face as usize * self.face_texels() + (t * self.resolution + s) as usize
    }

    /// `(face, s, t)` of a linear texel index.
    pub fn texel_coords(self, index: usize) -> (CubeFace, u32, u32) {
        let n = self.resolution as usize;
        let face = CubeFace::from_index(index / (n * n));
        let within = index % (n * n);
        (face, (within % n) as u32, (within / n) as u32)
    }

    /// Face coordinates `(a, b)` of the point `(s + u, t + v)` of a face, for `u, v` in [0, 1].
    pub fn face_coords(self, s: u32, t: u32, u: f64, v: f64) -> (f64, f64) {
        let n = self.resolution as f64;
        (
            2.0 * (s as f64 + u) / n - 1.0,
            2.0 * (t as f64 + v) / n - 1.0,
        )
    }

    /// Unit world direction through the point `(u, v)` ∈ [0, 1]² within texel `index`
    /// (`(0.5, 0.5)` is the texel centre).
    pub fn texel_direction_at(self, index: usize, u: f64, v: f64) -> Vec3 {
        let (face, s, t) = self.texel_coords(index);
        let (a, b) = self.face_coords(s, t, u, v);
        let d = face.direction(a, b);
        let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        Vec3::new(
            (d[0] / len) as f32,
            (d[1] / len) as f32,
            (d[2] / len) as f32,
        )
    }

    /// Unit world direction through the centre of texel `index`.
    pub fn texel_direction(self, index: usize) -> Vec3 {
        self.texel_direction_at(index, 0.5, 0.5)
    }

    /// Exact solid angle (sr) of texel `index`. Sums to 4π over the cube.
    pub fn texel_solid_angle(self, index: usize) -> f64 {
        let (_, s, t) = self.texel_coords(index);
        let (a0, b0) = self.face_coords(s, t, 0.0, 0.0);
        let (a1, b1) = self.face_coords(s, t, 1.0, 1.0);
        // Solid angle of the rectangle [0,x]×[0,y] on the plane at distance 1.
        let f = |x: f64, y: f64| (x * y).atan2((x * x + y * y + 1.0).sqrt());
        f(a1, b1) - f(a0, b1) - f(a1, b0) + f(a0, b0)
    }

    /// The differential solid angle per unit of face-coordinate area at `(a, b)`:
    /// `dω = (1 + a² + b²)^(−3/2) da db`.
    pub fn solid_angle_density(a: f64, b: f64) -> f64 {
        (1.0 + a * a + b * b).powf(-1.5)
    }

    /// The texel whose solid angle contains the unit-or-not direction `d` (any non-zero vector).
    pub fn texel_of_direction(self, d: Vec3) -> usize {
        self.texel_of_direction_f64([d.x as f64, d.y as f64, d.z as f64])
    }

    /// [`Self::texel_of_direction`] of a double-precision direction.
    pub fn texel_of_direction_f64(self, d: [f64; 3]) -> usize {
        let (face, a, b) = face_coords_of_direction(d);
        let n = self.resolution as f64;
        let to_texel =
            |c: f64| (((c + 1.0) * 0.5 * n).floor() as i64).clamp(0, n as i64 - 1) as u32;
        self.texel_index(face, to_texel(a), to_texel(b))
    }

    /// The four texels whose centres surround direction `d` on its face, with bilinear weights
    /// (summing to 1). At a face's border the lookup clamps to the border texels of the same face:
    /// it never crosses to a neighbouring face.
    pub fn bilinear_texels(self, d: Vec3) -> [(usize, f32); 4] {
        let (face, a, b) = face_coords_of_direction([d.x as f64, d.y as f64, d.z as f64]);
        let n = self.resolution as f64;
        let split = |c: f64| {
            let x = ((c + 1.0) * 0.5 * n - 0.5).clamp(0.0, n - 1.0);
            let i = (x.floor() as u32).min(self.resolution - 2);
            (i, (x - i as f64) as f32)
        };
        let ((s, fs), (t, ft)) = (split(a), split(b));
        [
            (self.texel_index(face, s, t), (1.0 - fs) * (1.0 - ft)),
            (self.texel_index(face, s + 1, t), fs * (1.0 - ft)),
            (self.texel_index(face, s, t + 1), (1.0 - fs) * ft),
            (self.texel_index(face, s + 1, t + 1), fs * ft),
        ]
    }

    /// Solid angles of every texel, in texel order.
    pub fn solid_angles(self) -> Vec<f64> {
        (0..self.texel_count())
            .map(|i| self.texel_solid_angle(i))
            .collect()
    }
}

/// The face of a non-zero direction and its face coordinates `(a, b)` in [−1, 1]² (the inverse of
/// [`CubeFace::direction`]).
pub fn face_coords_of_direction(d: [f64; 3]) -> (CubeFace, f64, f64) {
    let [x, y, z] = d;
    let (ax, ay, az) = (x.abs(), y.abs(), z.abs());
    if ax >= ay && ax >= az {
        if x > 0.0 {
            (CubeFace::PosX, -z / ax, -y / ax)
        } else {
            (CubeFace::NegX, z / ax, -y / ax)
        }
    } else if ay >= az {
        if y > 0.0 {
            (CubeFace::PosY, x / ay, z / ay)
        } else {
            (CubeFace::NegY, x / ay, -z / ay)
        }
    } else if z > 0.0 {
        (CubeFace::PosZ, x / az, -y / az)
    } else {
        (CubeFace::NegZ, -x / az, -y / az)
    }
}

/// An RGB cubemap in the texel domain: texel radiance in texel order, as the forward Haar transform
/// ([`crate::haar::forward_cubemap`]) expects it.
#[derive(Clone, Debug, PartialEq)]
pub struct HaarCubemap {
    /// Geometry.
    pub layout: CubemapLayout,
    /// Radiance per texel, RGB, `layout.texel_count()` entries.
    pub texels: Vec<[f32; 3]>,
}

impl HaarCubemap {
    /// A cubemap of constant radiance.
    pub fn constant(layout: CubemapLayout, rgb: [f32; 3]) -> Self {
        Self {
            layout,
            texels: vec![rgb; layout.texel_count()],
        }
    }

    /// ∫ L dω over the sphere per channel (W·m⁻² for radiance in W·sr⁻¹·m⁻²), with exact texel solid
    /// angles.
    pub fn power(&self) -> [f64; 3] {
        let mut p = [0.0; 3];
        for (i, t) in self.texels.iter().enumerate() {
            let w = self.layout.texel_solid_angle(i);
            for c in 0..3 {
                p[c] += t[c] as f64 * w;
            }
        }
        p
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resolutions() {
        for n in [8, 16, 32, 64, 128] {
            assert!(CubemapLayout::new(n).is_ok());
        }
        for n in [0, 4, 12, 256] {
            assert_eq!(CubemapLayout::new(n), Err(UnsupportedResolution(n)));
        }
    }

    #[test]
    fn solid_angles_sum_to_four_pi() {
        for n in [8, 32] {
            let l = CubemapLayout::new(n).unwrap();
            let total: f64 = l.solid_angles().iter().sum();
            assert!((total - 4.0 * std::f64::consts::PI).abs() < 1e-9, "{total}");
        }
    }

    #[test]
    fn solid_angle_matches_quadrature() {
        let l = CubemapLayout::new(8).unwrap();
        let i = l.texel_index(CubeFace::PosZ, 1, 6);
        let (_, s, t) = l.texel_coords(i);
        let m = 200;
        let mut q = 0.0;
        for u in 0..m {
            for v in 0..m {
                let (a, b) = l.face_coords(
                    s,
                    t,
                    (u as f64 + 0.5) / m as f64,
                    (v as f64 + 0.5) / m as f64,
                );
                q += CubemapLayout::solid_angle_density(a, b);
            }
        }
        q *= (2.0 / 8.0) * (2.0 / 8.0) / (m * m) as f64;
        assert!((q - l.texel_solid_angle(i)).abs() < 1e-7);
    }

    #[test]
    fn direction_round_trip() {
        let l = CubemapLayout::new(16).unwrap();
        for i in 0..l.texel_count() {
            assert_eq!(l.texel_of_direction(l.texel_direction(i)), i);
        }
    }

    #[test]
    fn face_orientation() {
        let l = CubemapLayout::new(8).unwrap();
        let centre = |f: CubeFace| l.texel_direction_at(l.texel_index(f, 4, 4), 0.0, 0.0);
        assert!(centre(CubeFace::PosX).x > 0.99);
        assert!(centre(CubeFace::NegX).x < -0.99);
        assert!(centre(CubeFace::PosY).y > 0.99);
        assert!(centre(CubeFace::NegY).y < -0.99);
        assert!(centre(CubeFace::PosZ).z > 0.99);
        assert!(centre(CubeFace::NegZ).z < -0.99);
        // Row 0 of +Y lies towards -Z; row 0 of the side faces lies towards +Y.
        assert!(l.texel_direction(l.texel_index(CubeFace::PosY, 4, 0)).z < -0.5);
        assert!(l.texel_direction(l.texel_index(CubeFace::PosZ, 4, 0)).y > 0.5);
    }

    #[test]
    fn bilinear_texels_hit_centres_and_interpolate_within_the_face() {
        let layout = CubemapLayout::new(16).unwrap();
        for index in [0usize, 17, 200, 1000, 1535] {
            let w = layout.bilinear_texels(layout.texel_direction(index));
            let at: f32 = w.iter().filter(|e| e.0 == index).map(|e| e.1).sum();
            assert!((at - 1.0).abs() < 1e-5, "texel {index}: {w:?}");
        }
        // Halfway between two centres of a face: half each.
        let a = layout.face_coords(3, 5, 1.0, 0.5);
        let d = CubeFace::PosZ.direction(a.0, a.1);
        let w = layout.bilinear_texels(Vec3::new(d[0] as f32, d[1] as f32, d[2] as f32));
        let left = layout.texel_index(CubeFace::PosZ, 3, 5);
        let right = layout.texel_index(CubeFace::PosZ, 4, 5);
        for (t, expect) in [(left, 0.5f32), (right, 0.5)] {
            let got: f32 = w.iter().filter(|e| e.0 == t).map(|e| e.1).sum();
            assert!((got - expect).abs() < 1e-5, "{w:?}");
        }
        // Beyond the outermost centre it clamps to the border texel of the same face.
        let d = CubeFace::PosZ.direction(0.999, 0.0);
        let w = layout.bilinear_texels(Vec3::new(d[0] as f32, d[1] as f32, d[2] as f32));
        assert!(w
            .iter()
            .all(|e| e.1 == 0.0 || layout.texel_coords(e.0).0 == CubeFace::PosZ));
        assert!((w.iter().map(|e| e.1).sum::<f32>() - 1.0).abs() < 1e-6);
    }
}
