//! Projection onto spherical harmonics: environments and transport rows from the cubemap the Haar
//! basis uses, and functions by an exact quadrature.

use super::{evaluate, terms, ShLighting};
use crate::cubemap::{CubemapLayout, HaarCubemap};

/// The SH functions of an order averaged over each texel of a cubemap: the matrix that takes the
/// cubemap's texel values (radiance, or a transport row's `∫_texel f V cos dω`) to SH coefficients.
///
/// Texel `t`'s mean `Ȳᵢ(t) = ∫_t Yᵢ dω / Ω_t` is a `k × k` Gauss–Legendre rule in the face
/// coordinates, weighted by the solid-angle density (`k` = 128/N within 2..=16), so a cubemap of
/// constant texels projects as the function it stands for. Memory: `6N² · (L+1)²` floats (23.6 MB at N = 32, order 30).
#[derive(Clone, Debug)]
pub struct CubemapSh {
    layout: CubemapLayout,
    order: u32,
    /// `means[t · terms + i]`: Ȳᵢ(t).
    means: Vec<f32>,
    /// Exact texel solid angles (sr).
    solid_angles: Vec<f64>,
}

impl CubemapSh {
    /// The texel means of every function of `order` over `layout`'s texels.
    ///
    /// # Panics
    /// If `order` is above [`super::MAX_ORDER`].
    pub fn new(layout: CubemapLayout, order: u32) -> Self {
        let n = terms(order);
        let k = (128 / layout.resolution()).clamp(2, 16) as usize;
        // Gauss–Legendre points on [0, 1] in each face coordinate.
        let rule: Vec<(f64, f64)> = gauss_legendre(k)
            .into_iter()
            .map(|(x, w)| (0.5 * (x + 1.0), 0.5 * w))
            .collect();
        let mut means = vec![0f32; layout.texel_count() * n];
        let mut y = vec![0f64; n];
        let mut sum = vec![0f64; n];
        for (t, mean) in means.chunks_exact_mut(n).enumerate() {
            let (face, s, tt) = layout.texel_coords(t);
            sum.iter_mut().for_each(|v| *v = 0.0);
            let mut weight = 0.0;
            for &(v, wv) in &rule {
                for &(u, wu) in &rule {
                    let (a, b) = layout.face_coords(s, tt, u, v);
                    let w = wu * wv * CubemapLayout::solid_angle_density(a, b);
                    evaluate(order, face.direction(a, b), &mut y);
                    for (s, y) in sum.iter_mut().zip(&y) {
                        *s += w * y;
                    }
                    weight += w;
                }
            }
            for (m, s) in mean.iter_mut().zip(&sum) {
                *m = (s / weight) as f32;
            }
        }
        Self {
            layout,
            order,
            means,
            solid_angles: layout.solid_angles(),
        }
    }

    /// The cubemap.
    pub fn layout(&self) -> CubemapLayout {
        self.layout
    }

    /// The order.
    pub fn order(&self) -> u32 {
        self.order
    }

    /// Texel `t`'s means of every function.
    pub fn texel(&self, t: usize) -> &[f32] {
        let n = terms(self.order);
        &self.means[t * n..(t + 1) * n]
    }

    /// SH coefficients of a radiance cubemap (each texel the mean radiance over its solid angle):
    /// `L_lm = Σ_t Ω_t c_t Ȳ_lm(t)`, summed in double precision.
    ///
    /// # Panics
    /// If the cubemap's layout is not this one's.
    pub fn project(&self, cubemap: &HaarCubemap) -> ShLighting {
        assert_eq!(cubemap.layout, self.layout, "cubemap of another layout");
        let n = terms(self.order);
        let mut sum = vec![[0f64; 3]; n];
        for (t, c) in cubemap.texels.iter().enumerate() {
            let w = self.solid_angles[t];
            let c = c.map(|v| v as f64 * w);
            if c == [0.0; 3] {
                continue;
            }
            for (s, &y) in sum.iter_mut().zip(self.texel(t)) {
                for k in 0..3 {
                    s[k] += c[k] * y as f64;
                }
            }
        }
        ShLighting {
            order: self.order,
            coefficients: sum.into_iter().map(|s| s.map(|v| v as f32)).collect(),
        }
    }

    /// SH transfer coefficients of a texel-domain transport row (`row[t] = ∫_t f V cos dω`, the
    /// texel's solid angle already in it): `T_lm = Σ_t row[t] Ȳ_lm(t)`, into `out[..terms]`.
    ///
    /// # Panics
    /// If `row` is not one value per texel or `out` is shorter than the order's terms.
    pub fn transfer(&self, row: &[f32], out: &mut [f32]) {
        assert_eq!(
            row.len(),
            self.layout.texel_count(),
            "row of another layout"
        );
        let n = terms(self.order);
        let out = &mut out[..n];
        out.iter_mut().for_each(|v| *v = 0.0);
        for (t, &r) in row.iter().enumerate() {
            if r == 0.0 {
                continue;
            }
            for (o, &y) in out.iter_mut().zip(self.texel(t)) {
                *o += r * y;
            }
        }
    }
}

/// Gauss–Legendre nodes and weights on [−1, 1] (`count` points: exact for polynomials of degree
/// below `2 · count`), by Newton's iteration on the Legendre polynomial.
pub fn gauss_legendre(count: usize) -> Vec<(f64, f64)> {
    use std::f64::consts::PI;
    (0..count)
        .map(|i| {
            let n = count as f64;
            let mut x = (PI * (i as f64 + 0.75) / (n + 0.5)).cos();
            let mut derivative = 1.0;
            for _ in 0..100 {
                // P_n(x) and P_{n−1}(x) by the three-term recurrence.
                let (mut p0, mut p1) = (1.0, x);
                for k in 2..=count {
                    let k = k as f64;
                    let p2 = ((2.0 * k - 1.0) * x * p1 - (k - 1.0) * p0) / k;
                    p0 = p1;
                    p1 = p2;
                }
                let (pn, pn1) = if count == 1 { (x, 1.0) } else { (p1, p0) };
                derivative = n * (x * pn - pn1) / (x * x - 1.0);
                let step = pn / derivative;
                x -= step;
                if step.abs() < 1e-15 {
                    break;
                }
            }
            (x, 2.0 / ((1.0 - x * x) * derivative * derivative))
        })
        .collect()
}

/// SH coefficients of order `order` of `f` (RGB of a unit world direction) by a product quadrature,
/// Gauss–Legendre in `z` and uniform in the azimuth, with `order + 2` and `2 · order + 3` points:
/// exact (to rounding) for any `f` band-limited to `order`, since `f · Y_lm` is then a polynomial
/// of degree at most `2 · order` in each.
pub fn project_function(order: u32, f: impl Fn([f64; 3]) -> [f64; 3]) -> Vec<[f64; 3]> {
    let n = terms(order);
    let nodes = gauss_legendre(order as usize + 2);
    let azimuths = 2 * order as usize + 3;
    let mut y = vec![0.0; n];
    let mut out = vec![[0.0; 3]; n];
    for &(z, wz) in &nodes {
        let s = (1.0 - z * z).max(0.0).sqrt();
        for j in 0..azimuths {
            let phi = 2.0 * std::f64::consts::PI * (j as f64 + 0.5) / azimuths as f64;
            let d = [s * phi.cos(), s * phi.sin(), z];
            let w = wz * 2.0 * std::f64::consts::PI / azimuths as f64;
            let v = f(d);
            evaluate(order, d, &mut y);
            for (o, y) in out.iter_mut().zip(&y) {
                for k in 0..3 {
                    o[k] += w * v[k] * y;
                }
            }
        }
    }
    out
}
