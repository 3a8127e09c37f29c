//! Rotation of SH coefficients (Ivanic and Ruedenberg 1996, with their 1998 errata): the matrix of
//! each band built by recurrence from band 1, which is the 3×3 rotation itself. Turning an
//! environment costs `Σ (2l+1)²` multiply-adds per channel (36,000 at order 30), no re-projection.

use super::{terms, ShLighting};

/// The SH rotation of one 3×3 rotation, every band to an order.
#[derive(Clone, Debug, PartialEq)]
pub struct ShRotation {
    order: u32,
    /// Band `l`'s `(2l+1)²` matrix, row-major, row `m + l`, column `n + l`.
    bands: Vec<Vec<f64>>,
}

impl ShRotation {
    /// The rotation that takes a function `f` to `f ∘ Rᵀ` (the function turned by `r`, a proper
    /// rotation matrix, row-major, acting on world column vectors): coefficients `c` become
    /// `M(r) c`.
    pub fn new(order: u32, r: [[f64; 3]; 3]) -> Self {
        // Band 1 is ordered (y, z, x): Y₁₋₁ ∝ y, Y₁₀ ∝ z, Y₁₁ ∝ x.
        const AXIS: [usize; 3] = [1, 2, 0];
        let mut bands = vec![vec![1.0]];
        if order >= 1 {
            let mut b1 = vec![0.0; 9];
            for i in 0..3 {
                for j in 0..3 {
                    b1[i * 3 + j] = r[AXIS[i]][AXIS[j]];
                }
            }
            bands.push(b1);
        }
        for l in 2..=order as i32 {
            let band = {
                let r1 = &bands[1];
                let prev = &bands[l as usize - 1];
                let get1 = |i: i32, j: i32| r1[((i + 1) * 3 + j + 1) as usize];
                let width_prev = 2 * l - 1;
                let getp = |a: i32, b: i32| prev[((a + l - 1) * width_prev + b + l - 1) as usize];
                // P(i, a, b) of the recurrence.
                let p = |i: i32, a: i32, b: i32| -> f64 {
                    if b == l {
                        get1(i, 1) * getp(a, l - 1) - get1(i, -1) * getp(a, -l + 1)
                    } else if b == -l {
                        get1(i, 1) * getp(a, -l + 1) + get1(i, -1) * getp(a, l - 1)
                    } else {
                        get1(i, 0) * getp(a, b)
                    }
                };
                let width = 2 * l + 1;
                let mut band = vec![0.0; (width * width) as usize];
                for m in -l..=l {
                    for n in -l..=l {
                        let d = (m == 0) as i32 as f64;
                        let denom = if n.abs() < l {
                            ((l + n) * (l - n)) as f64
                        } else {
                            (2 * l * (2 * l - 1)) as f64
                        };
                        let am = m.abs();
                        let u = (((l + m) * (l - m)) as f64 / denom).sqrt();
                        let v = 0.5
                            * ((1.0 + d) * ((l + am - 1) * (l + am)) as f64 / denom).sqrt()
                            * (1.0 - 2.0 * d);
                        let w =
                            -0.5 * (((l - am - 1) * (l - am)) as f64 / denom).sqrt() * (1.0 - d);
                        let mut value = 0.0;
                        if u != 0.0 {
                            value += u * p(0, m, n);
                        }
                        if v != 0.0 {
                            let big_v = if m == 0 {
                                p(1, 1, n) + p(-1, -1, n)
                            } else if m > 0 {
                                let d1 = (m == 1) as i32 as f64;
                                p(1, m - 1, n) * (1.0 + d1).sqrt() - p(-1, -m + 1, n) * (1.0 - d1)
                            } else {
                                let d1 = (m == -1) as i32 as f64;
                                p(1, m + 1, n) * (1.0 - d1) + p(-1, -m - 1, n) * (1.0 + d1).sqrt()
                            };
                            value += v * big_v;
                        }
                        if w != 0.0 {
                            let big_w = if m > 0 {
                                p(1, m + 1, n) + p(-1, -m - 1, n)
                            } else {
                                p(1, m - 1, n) - p(-1, -m + 1, n)
                            };
                            value += w * big_w;
                        }
                        band[((m + l) * width + n + l) as usize] = value;
                    }
                }
                band
            };
            bands.push(band);
        }
        Self { order, bands }
    }

    /// The rotation of an environment turned by `degrees` about world +Y, as
    /// [`crate::environment::EnvironmentTransform::rotation_deg`] turns a lat-long map (positive
    /// turns +Z towards +X): the coefficients of the turned environment from the unturned one's.
    pub fn about_y(order: u32, degrees: f32) -> Self {
        let (s, c) = (degrees as f64).to_radians().sin_cos();
        Self::new(order, [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    }

    /// The order.
    pub fn order(&self) -> u32 {
        self.order
    }

    /// Band `l`'s matrix, row-major `(2l+1)²`.
    pub fn band(&self, l: u32) -> &[f64] {
        &self.bands[l as usize]
    }

    /// Rotates RGB coefficients (at most this rotation's order; summed in double precision).
    ///
    /// # Panics
    /// If the lighting's order is above the rotation's.
    pub fn apply(&self, lighting: &ShLighting) -> ShLighting {
        assert!(
            lighting.order <= self.order,
            "lighting above the rotation's order"
        );
        let mut out = vec![[0f32; 3]; terms(lighting.order)];
        for l in 0..=lighting.order as usize {
            let width = 2 * l + 1;
            let base = l * l;
            let band = &self.bands[l];
            for row in 0..width {
                let mut sum = [0f64; 3];
                for col in 0..width {
                    let m = band[row * width + col];
                    let c = lighting.coefficients[base + col];
                    for k in 0..3 {
                        sum[k] += m * c[k] as f64;
                    }
                }
                out[base + row] = sum.map(|v| v as f32);
            }
        }
        ShLighting {
            order: lighting.order,
            coefficients: out,
        }
    }
}
