//! Real spherical harmonics: the SH mode's lighting basis (Sloan, Kautz and Snyder 2002), defined
//! once for the baker, the evaluators and the wire.
//!
//! # Conventions
//! * **Frame.** The functions are of a unit world direction `d = (x, y, z)` (from the scene towards
//!   the light, +Y up as everywhere in Relight), written in world coordinates with the **polar axis
//!   world +Z** and the azimuth `φ` from +X towards +Y: `z = cos θ`, `x + i y = sin θ e^{iφ}`. This is
//!   the frame three.js, Filament and most of the PRT literature write their 9-term formulas in, so
//!   `Y₁₋₁ ∝ y`, `Y₁₀ ∝ z`, `Y₁₁ ∝ x`. An environment's rotation about +Y is then a general
//!   rotation of the coefficients ([`rotation`]), which costs no re-projection.
//! * **Functions.** Orthonormal over the sphere (`∫ Yᵢ Yⱼ dω = δᵢⱼ`), real, **without the
//!   Condon–Shortley phase**: `Y_lm = √2 K_lm P_l^m(cos θ) cos(mφ)` for `m > 0`,
//!   `√2 K_l|m| P_l^|m|(cos θ) sin(|m|φ)` for `m < 0`, `K_l0 P_l(cos θ)` for `m = 0`, with
//!   `K_lm = √((2l+1)/(4π) · (l−m)!/(l+m)!)` and `P_l^m` positive near the pole. Band 1 is
//!   `√(3/4π) (y, z, x)`.
//! * **Order and index.** Order `L` keeps the bands `l = 0..=L`: `(L + 1)²` coefficients, the
//!   coefficient of `(l, m)` at index `l² + l + m` ([`index`]). Order 2 is the classic 9 terms,
//!   order [`MAX_ORDER`] = 30 has 961.
//! * **Lighting coefficients** are `L_lm = ∫ L(ω) Y_lm(ω) dω` of radiance (W·sr⁻¹·m⁻²), RGB; the
//!   solid angle is in the projection, so a constant environment of radiance `c` has
//!   `L₀₀ = c √(4π)`. **Transfer coefficients** are `T_lm = ∫ f V cos θ Y_lm dω` (the same
//!   integrand as a Haar transport row; see the crate docs), so that exit radiance is
//!   `Σ L_lm T_lm`.
//!
//! Evaluation uses the normalized associated Legendre recurrence in double precision, with the
//! azimuthal factors from `(x + i y)^m` rather than angles: stable to order 30 and exact at the poles.

pub mod projection;
pub mod rotation;

pub use projection::{gauss_legendre, project_function, CubemapSh};
pub use rotation::ShRotation;

use serde::{Deserialize, Serialize};

/// Highest supported order (bands 0 to 30, 961 coefficients).
pub const MAX_ORDER: u32 = 30;

/// The order of the classic irradiance environment map (Ramamoorthi and Hanrahan 2001): 9 terms.
pub const IRRADIANCE_ORDER: u32 = 2;

/// Coefficients of order `order`: `(order + 1)²`.
pub const fn terms(order: u32) -> usize {
    ((order + 1) * (order + 1)) as usize
}

/// Index of the coefficient of band `l`, `−l ≤ m ≤ l`: `l² + l + m`.
pub const fn index(l: u32, m: i32) -> usize {
    ((l * l + l) as i32 + m) as usize
}

/// The band of coefficient `i`.
pub fn band(i: usize) -> u32 {
    (i as f64).sqrt().floor() as u32
}

/// Why SH coefficients or an order were refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ShError {
    /// The order is above [`MAX_ORDER`].
    #[error("spherical-harmonic order {0} is above the maximum of {MAX_ORDER}")]
    UnsupportedOrder(u32),
    /// The coefficient count is not the order's.
    #[error("order {order} has {expected} coefficients, {got} given")]
    WrongLength {
        order: u32,
        expected: usize,
        got: usize,
    },
    /// The order is not the scene's.
    #[error("spherical-harmonic order {got} does not match the scene's {expected}")]
    OrderMismatch { expected: u32, got: u32 },
    /// A NaN or infinite value.
    #[error("coefficient {index} (l = {l}): value is not finite")]
    NotFinite { index: usize, l: u32 },
}

/// Checks an order against [`MAX_ORDER`].
pub fn check_order(order: u32) -> Result<(), ShError> {
    if order > MAX_ORDER {
        return Err(ShError::UnsupportedOrder(order));
    }
    Ok(())
}

/// Lighting as RGB spherical-harmonic coefficients of radiance (see the module docs).
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShLighting {
    /// Order `L` (bands `0..=L`).
    pub order: u32,
    /// `(L + 1)²` RGB coefficients, index `l² + l + m`.
    pub coefficients: Vec<[f32; 3]>,
}

impl ShLighting {
    /// All-zero lighting of `order`.
    pub fn zero(order: u32) -> Self {
        Self {
            order,
            coefficients: vec![[0.0; 3]; terms(order)],
        }
    }

    /// Checks the order, the length and that every value is finite.
    pub fn validate(&self) -> Result<(), ShError> {
        check_order(self.order)?;
        let expected = terms(self.order);
        if self.coefficients.len() != expected {
            return Err(ShError::WrongLength {
                order: self.order,
                expected,
                got: self.coefficients.len(),
            });
        }
        if let Some(i) = self
            .coefficients
            .iter()
            .position(|c| c.iter().any(|v| !v.is_finite()))
        {
            return Err(ShError::NotFinite {
                index: i,
                l: band(i),
            });
        }
        Ok(())
    }

    /// [`Self::validate`], and the order must be the scene's.
    pub fn validate_for(&self, order: u32) -> Result<(), ShError> {
        self.validate()?;
        if self.order != order {
            return Err(ShError::OrderMismatch {
                expected: order,
                got: self.order,
            });
        }
        Ok(())
    }

    /// The first `terms(order)` coefficients (a lower order), or these padded with zeros.
    pub fn to_order(&self, order: u32) -> ShLighting {
        let mut coefficients = self.coefficients.clone();
        coefficients.resize(terms(order), [0.0; 3]);
        ShLighting {
            order,
            coefficients,
        }
    }

    /// Every coefficient times `scale`.
    pub fn scaled(&self, scale: f32) -> ShLighting {
        ShLighting {
            order: self.order,
            coefficients: self
                .coefficients
                .iter()
                .map(|c| c.map(|v| v * scale))
                .collect(),
        }
    }

    /// Radiance of the reconstruction `Σ L_lm Y_lm(d)` towards `d` (any non-zero vector).
    pub fn radiance(&self, d: [f64; 3]) -> [f32; 3] {
        let mut y = vec![0.0; terms(self.order)];
        evaluate(self.order, d, &mut y);
        let mut out = [0.0f64; 3];
        for (c, y) in self.coefficients.iter().zip(&y) {
            for k in 0..3 {
                out[k] += c[k] as f64 * y;
            }
        }
        out.map(|v| v as f32)
    }
}

/// Evaluates every function of order `order` at direction `d` (any non-zero vector; normalized
/// here) into `out[..terms(order)]`.
///
/// # Panics
/// If `order > MAX_ORDER` or `out` is shorter than `terms(order)`.
pub fn evaluate(order: u32, d: [f64; 3], out: &mut [f64]) {
    assert!(order <= MAX_ORDER, "order {order} above {MAX_ORDER}");
    let lmax = order as usize;
    let out = &mut out[..terms(order)];
    let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    let [x, y, z] = d.map(|v| v / len);
    // cos(mφ) sinᵐθ and sin(mφ) sinᵐθ: the real and imaginary parts of (x + i y)^m.
    let mut cm = [0.0f64; MAX_ORDER as usize + 1];
    let mut sm = [0.0f64; MAX_ORDER as usize + 1];
    cm[0] = 1.0;
    for m in 1..=lmax {
        cm[m] = x * cm[m - 1] - y * sm[m - 1];
        sm[m] = x * sm[m - 1] + y * cm[m - 1];
    }
    let mut put = |l: usize, m: usize, q: f64| {
        let at = l * l + l;
        if m == 0 {
            out[at] = q;
        } else {
            out[at + m] = std::f64::consts::SQRT_2 * q * cm[m];
            out[at - m] = std::f64::consts::SQRT_2 * q * sm[m];
        }
    };
    // q(l, m) = K_lm P_l^m(z) / sinᵐθ, upward in l for each m.
    let mut qmm = (0.25 / std::f64::consts::PI).sqrt();
    for m in 0..=lmax {
        if m > 0 {
            qmm *= ((2 * m + 1) as f64 / (2 * m) as f64).sqrt();
        }
        put(m, m, qmm);
        if m == lmax {
            break;
        }
        let mut prev = qmm;
        let mut cur = z * ((2 * m + 3) as f64).sqrt() * qmm;
        put(m + 1, m, cur);
        for l in m + 2..=lmax {
            let (lf, mf) = (l as f64, m as f64);
            let a = ((4.0 * lf * lf - 1.0) / (lf * lf - mf * mf)).sqrt();
            let b = (((lf - 1.0) * (lf - 1.0) - mf * mf) / (4.0 * (lf - 1.0) * (lf - 1.0) - 1.0))
                .sqrt();
            let next = a * (z * cur - b * prev);
            put(l, m, next);
            prev = cur;
            cur = next;
        }
    }
}

/// The zonal coefficients `Â_l` of the clamped cosine `max(cos θ, 0)` as a convolution kernel:
/// irradiance is `E(n) = Σ Â_l L_lm Y_lm(n)` (Ramamoorthi and Hanrahan 2001). `Â₀ = π`,
/// `Â₁ = 2π/3`, zero for odd `l > 1`, and for even `l`
/// `2π (−1)^{l/2−1} / ((l+2)(l−1)) · l! / (2^l ((l/2)!)²)`.
pub fn cosine_lobe(l: u32) -> f64 {
    use std::f64::consts::PI;
    match l {
        0 => PI,
        1 => 2.0 * PI / 3.0,
        l if l % 2 == 1 => 0.0,
        l => {
            // l! / (2^l ((l/2)!)²) = C(l, l/2) / 2^l, built as a product to stay in range.
            let half = l / 2;
            let mut binom_over = 1.0f64;
            for k in 1..=half {
                binom_over *= (half + k) as f64 / k as f64 / 4.0;
            }
            let sign = if (half - 1) % 2 == 0 { 1.0 } else { -1.0 };
            2.0 * PI * sign / ((l + 2) as f64 * (l - 1) as f64) * binom_over
        }
    }
}

/// The Funk–Hecke coefficients of a function `h(ω · a)` symmetric about an axis `a`, bands 0 to
/// `order`: `∫ Y_lm(ω) h(ω · a) dω = λ_l Y_lm(a)` with `λ_l = 2π ∫₋₁¹ h(z) P_l(z) dz`, by
/// `nodes`-point Gauss–Legendre rules on [−1, 0] and [0, 1] (so a kink at the horizon, as in the
/// clamped cosine, is integrated exactly). A lobe about the reflection direction then reflects
/// `Σ_lm λ_l F_lm Y_lm(r)` of a function `F`. `cosine_lobe(l)` is `λ_l` of `max(z, 0)`.
pub fn zonal_coefficients(order: u32, nodes: usize, h: impl Fn(f64) -> f64) -> Vec<f64> {
    let rule = projection::gauss_legendre(nodes);
    let mut out = vec![0.0; order as usize + 1];
    for (lo, hi) in [(-1.0, 0.0), (0.0, 1.0)] {
        for &(x, w) in &rule {
            let z = lo + (hi - lo) * 0.5 * (x + 1.0);
            let w = w * 0.5 * (hi - lo) * h(z);
            let (mut p0, mut p1) = (1.0, z);
            for (l, o) in out.iter_mut().enumerate() {
                let p = match l {
                    0 => 1.0,
                    1 => z,
                    _ => {
                        let k = l as f64;
                        let p2 = ((2.0 * k - 1.0) * z * p1 - (k - 1.0) * p0) / k;
                        p0 = p1;
                        p1 = p2;
                        p2
                    }
                };
                *o += 2.0 * std::f64::consts::PI * w * p;
            }
        }
    }
    out
}

/// Irradiance (W·m⁻²) at a surface of unit normal `n`, unshadowed, from the lighting's bands up to
/// `order` (at most the lighting's): `Σ Â_l L_lm Y_lm(n)`. At order 2 this is the 9-term irradiance
/// environment map; a Lambertian surface of albedo ρ reflects `ρ/π · E`.
pub fn irradiance(lighting: &ShLighting, order: u32, n: [f64; 3]) -> [f32; 3] {
    let order = order.min(lighting.order);
    let mut y = vec![0.0; terms(order)];
    evaluate(order, n, &mut y);
    let mut out = [0.0f64; 3];
    for (i, (c, y)) in lighting.coefficients.iter().zip(&y).enumerate() {
        let a = cosine_lobe(band(i));
        for k in 0..3 {
            out[k] += a * c[k] as f64 * y;
        }
    }
    out.map(|v| v as f32)
}

/// The unshadowed diffuse transfer of a surface of unit normal `n`: `T_lm = Â_l Y_lm(n) / π`, so that
/// `Σ L_lm T_lm` is the exit radiance of a white Lambertian surface (the same integrand as a baked
/// row, `f = 1/π`, with no visibility). Writes `terms(order)` values.
pub fn unshadowed_transfer(order: u32, n: [f64; 3], out: &mut [f32]) {
    let mut y = vec![0.0; terms(order)];
    evaluate(order, n, &mut y);
    for (i, (o, y)) in out.iter_mut().zip(&y).enumerate() {
        *o = (cosine_lobe(band(i)) * y / std::f64::consts::PI) as f32;
    }
}

#[cfg(test)]
mod tests;
