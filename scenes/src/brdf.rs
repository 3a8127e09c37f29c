//! Materials and their BRDFs, in the local shading frame (normal = +Z) or given the shading normal.
//!
//! Every BRDF here is **one-sided**: it is zero when the light or the view direction lies below the
//! shading-normal hemisphere. Values are in sr⁻¹ (a Lambertian surface of albedo ρ has BRDF ρ/π).

use serde::{Deserialize, Serialize};

/// A surface material as written in a manifest. New BRDFs are new variants.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum Material {
    /// Lambertian: BRDF `albedo / π`.
    Lambertian {
        /// Linear RGB albedo in [0, 1].
        albedo: [f32; 3],
    },
    /// A rough dielectric coat (GGX) over a Lambertian base: Mitsuba's `roughplastic` with
    /// `nonlinear = false`.
    RoughPlastic {
        /// GGX α (not a perceptual roughness), in [0.01, 1].
        alpha: f32,
        /// Interior index of refraction.
        #[serde(default = "default_ior")]
        int_ior: f32,
        /// Grey diffuse reflectance of the base, in [0, 1].
        #[serde(default = "default_diffuse")]
        diffuse_reflectance: f32,
        /// Specular reflectance scale of the coat, in [0, 1].
        #[serde(default = "default_specular")]
        specular_reflectance: f32,
    },
}

fn default_ior() -> f32 {
    1.49
}
fn default_diffuse() -> f32 {
    0.5
}
fn default_specular() -> f32 {
    1.0
}

impl Material {
    /// Checks every parameter's range.
    pub fn validate(&self) -> Result<(), String> {
        let unit = |v: f32| v.is_finite() && (0.0..=1.0).contains(&v);
        match *self {
            Material::Lambertian { albedo } => {
                if !albedo.iter().all(|&v| unit(v)) {
                    return Err("albedo channels must lie in [0, 1]".into());
                }
            }
            Material::RoughPlastic {
                alpha,
                int_ior,
                diffuse_reflectance,
                specular_reflectance,
            } => {
                if !(alpha.is_finite() && (0.01..=1.0).contains(&alpha)) {
                    return Err("alpha must lie in [0.01, 1]".into());
                }
                if !(int_ior.is_finite() && (1.0..=3.0).contains(&int_ior)) {
                    return Err("int_ior must lie in [1, 3]".into());
                }
                if !unit(diffuse_reflectance) || !unit(specular_reflectance) {
                    return Err("reflectances must lie in [0, 1]".into());
                }
            }
        }
        Ok(())
    }

    /// The RGB reflectance a pixel receiver's transport leaves to its tint: the albedo of a
    /// Lambertian surface (the BRDF is `albedo / π`), one for materials whose BRDF the transport holds
    /// whole.
    pub fn tint(&self) -> [f32; 3] {
        match *self {
            Material::Lambertian { albedo } => albedo,
            Material::RoughPlastic { .. } => [1.0; 3],
        }
    }

    /// Whether the BRDF depends on the view direction (and so needs pixel receivers).
    pub fn is_view_dependent(&self) -> bool {
        !matches!(self, Material::Lambertian { .. })
    }

    /// RGB albedo of the Lambertian stand-in for this material: how vertex receivers (which are
    /// view-independent) shade it, and what diffuse interreflection off it carries. A rough
    /// plastic's is its grey diffuse base (its specular coat does not bounce diffusely).
    pub fn diffuse_albedo(&self) -> [f32; 3] {
        match *self {
            Material::Lambertian { albedo } => albedo,
            Material::RoughPlastic {
                diffuse_reflectance,
                ..
            } => [diffuse_reflectance; 3],
        }
    }
}

/// A BRDF ready to evaluate, with its tables. Built once per material.
#[derive(Clone, Debug)]
pub enum Brdf {
    /// `1/π` (the albedo is the receiver's tint).
    Lambertian,
    /// See [`Material::RoughPlastic`].
    RoughPlastic(RoughPlastic),
}

impl Brdf {
    /// Prepares a material.
    pub fn new(m: &Material) -> Self {
        match *m {
            Material::Lambertian { .. } => Brdf::Lambertian,
            Material::RoughPlastic {
                alpha,
                int_ior,
                diffuse_reflectance,
                specular_reflectance,
            } => Brdf::RoughPlastic(RoughPlastic::new(
                alpha,
                int_ior,
                diffuse_reflectance,
                specular_reflectance,
            )),
        }
    }

    /// BRDF value (sr⁻¹, divided by the material's tint) for light direction `wi` and view direction
    /// `wo` (both unit, pointing away from the surface) and unit shading normal `n`. Zero below the
    /// hemisphere.
    #[inline]
    pub fn eval(&self, n: glam::Vec3, wi: glam::Vec3, wo: glam::Vec3) -> f32 {
        let (ci, co) = (n.dot(wi), n.dot(wo));
        if ci <= 0.0 || co <= 0.0 {
            return 0.0;
        }
        match self {
            Brdf::Lambertian => std::f32::consts::FRAC_1_PI,
            Brdf::RoughPlastic(p) => p.eval(n, wi, wo, ci, co),
        }
    }
}

/// Mitsuba's `roughplastic` (GGX, separable Smith shadowing, dielectric Fresnel) with tabulated
/// interface transmittance and internal reflectance, computed as Mitsuba computes them.
#[derive(Clone, Debug)]
pub struct RoughPlastic {
    alpha: f32,
    eta: f32,
    diffuse: f32,
    specular: f32,
    /// Coat transmittance ([`coat_transmittance`]) at `cos = i / (len − 1)`.
    transmittance: Vec<f32>,
    /// Internal diffuse reflectance of the coat, seen from inside.
    internal_reflectance: f32,
}

const TABLE: usize = 64;

impl RoughPlastic {
    /// Builds the tables by numerical integration of the coat.
    pub fn new(alpha: f32, int_ior: f32, diffuse: f32, specular: f32) -> Self {
        let eta = int_ior;
        let transmittance = (0..TABLE)
            .map(|i| {
                let mu = (i as f32 / (TABLE - 1) as f32).max(1e-4);
                coat_transmittance(alpha, eta, mu)
            })
            .collect();
        // R_int ≈ 2 ∫₀¹ R_{1/η}(μ) μ dμ, the coat's hemispherical reflectance from inside, discretized
        // exactly as Mitsuba does: twice the plain mean over the same 64 equally spaced cosines as the
        // transmittance table (endpoints included). The mean is about 1.5% below the integral, and
        // 1/(1 − R_int) scales the whole diffuse base, so matching the reference needs the same sum.
        let internal_reflectance = 2.0
            * (0..TABLE)
                .map(|i| {
                    let mu = (i as f32 / (TABLE - 1) as f32).max(1e-6);
                    coat_albedo(alpha, 1.0 / eta, mu) * mu
                })
                .sum::<f32>()
            / TABLE as f32;
        Self {
            alpha,
            eta,
            diffuse,
            specular,
            transmittance,
            internal_reflectance,
        }
    }

    fn transmittance_at(&self, cos: f32) -> f32 {
        let x = cos.clamp(0.0, 1.0) * (TABLE - 1) as f32;
        let i = (x as usize).min(TABLE - 2);
        let f = x - i as f32;
        self.transmittance[i] * (1.0 - f) + self.transmittance[i + 1] * f
    }

    #[inline]
    fn eval(&self, n: glam::Vec3, wi: glam::Vec3, wo: glam::Vec3, ci: f32, co: f32) -> f32 {
        let h = (wi + wo).normalize();
        let ch = n.dot(h);
        let spec = self.specular
            * fresnel_dielectric(wi.dot(h), self.eta)
            * ggx_d(ch, self.alpha)
            * smith_g1(ci, self.alpha)
            * smith_g1(co, self.alpha)
            / (4.0 * ci * co);
        let diff = self.diffuse / (1.0 - self.internal_reflectance)
            * std::f32::consts::FRAC_1_PI
            * self.transmittance_at(ci)
            * self.transmittance_at(co)
            / (self.eta * self.eta);
        spec + diff
    }
}

/// GGX normal distribution for the cosine between the half vector and the normal.
#[inline]
pub fn ggx_d(cos_h: f32, alpha: f32) -> f32 {
    if cos_h <= 0.0 {
        return 0.0;
    }
    let a2 = alpha * alpha;
    let c2 = cos_h * cos_h;
    let d = c2 * (a2 - 1.0) + 1.0;
    a2 / (std::f32::consts::PI * d * d)
}

/// Smith's GGX masking for one direction at cosine `cos` to the normal.
#[inline]
pub fn smith_g1(cos: f32, alpha: f32) -> f32 {
    if cos <= 0.0 {
        return 0.0;
    }
    let c2 = cos * cos;
    let tan2 = (1.0 - c2).max(0.0) / c2;
    2.0 / (1.0 + (1.0 + alpha * alpha * tan2).sqrt())
}

/// Unpolarized Fresnel reflectance of a dielectric interface with relative IOR `eta` (inside over
/// outside) for the incident cosine `cos_i` (positive: arriving from outside).
pub fn fresnel_dielectric(cos_i: f32, eta: f32) -> f32 {
    let (cos_i, eta) = if cos_i < 0.0 {
        (-cos_i, 1.0 / eta)
    } else {
        (cos_i, eta)
    };
    let sin2_t = (1.0 - cos_i * cos_i).max(0.0) / (eta * eta);
    if sin2_t >= 1.0 {
        return 1.0;
    }
    let cos_t = (1.0 - sin2_t).sqrt();
    let rs = (cos_i - eta * cos_t) / (cos_i + eta * cos_t);
    let rp = (eta * cos_i - cos_t) / (eta * cos_i + cos_t);
    0.5 * (rs * rs + rp * rp)
}

/// `∫ f(ω) dω` over the hemisphere around +Z, by a midpoint rule with `nt` steps in θ (fine enough
/// near the pole for peaked microfacet lobes) and `np` in φ.
pub fn hemisphere_integral(nt: u32, np: u32, f: impl Fn(glam::Vec3) -> f32) -> f32 {
    let dt = std::f64::consts::FRAC_PI_2 / nt as f64;
    let dp = 2.0 * std::f64::consts::PI / np as f64;
    let mut sum = 0.0f64;
    for it in 0..nt {
        let theta = (it as f64 + 0.5) * dt;
        let (st, ct) = theta.sin_cos();
        let mut ring = 0.0f64;
        for ip in 0..np {
            let phi = (ip as f64 + 0.5) * dp;
            let w = glam::Vec3::new((st * phi.cos()) as f32, (st * phi.sin()) as f32, ct as f32);
            ring += f(w) as f64;
        }
        sum += ring * st;
    }
    (sum * dt * dp) as f32
}

/// Fraction of light arriving at cosine `mu` that the rough coat transmits into the base, as Mitsuba
/// tabulates it: `∫ (1 − F(ω·m)) G1(ω_t) D_ω(m) dm` over microfacet normals `m` distributed as the
/// normals visible from `ω` (`D_ω(m) = G1(ω) (ω·m) D(m) / cos θ`), `ω_t` the refracted direction.
fn coat_transmittance(alpha: f32, eta: f32, mu: f32) -> f32 {
    let wi = glam::Vec3::new((1.0 - mu * mu).max(0.0).sqrt(), 0.0, mu);
    let g1_i = smith_g1(mu, alpha);
    hemisphere_integral(192, 192, |m| {
        let c = wi.dot(m);
        if c <= 0.0 {
            return 0.0;
        }
        let sin2_t = (1.0 - c * c).max(0.0) / (eta * eta);
        let cos_t = (1.0 - sin2_t).sqrt();
        let wt = -wi / eta + (c / eta - cos_t) * m;
        (1.0 - fresnel_dielectric(c, eta)) * smith_g1(-wt.z, alpha) * g1_i * c * ggx_d(m.z, alpha)
            / mu
    })
}

/// Directional albedo `∫ F D G1 G1 / (4 cos_i cos_o) cos_i dω_i` of a rough dielectric reflection
/// lobe, for the view at cosine `mu`.
fn coat_albedo(alpha: f32, eta: f32, mu: f32) -> f32 {
    let wo = glam::Vec3::new((1.0 - mu * mu).max(0.0).sqrt(), 0.0, mu);
    hemisphere_integral(96, 192, |wi| {
        let ci = wi.z;
        let h = (wi + wo).normalize();
        fresnel_dielectric(wi.dot(h), eta)
            * ggx_d(h.z, alpha)
            * smith_g1(ci, alpha)
            * smith_g1(mu, alpha)
            / (4.0 * mu)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

    /// `∫ f cos dω` over the hemisphere.
    fn albedo(b: &Brdf, wo: Vec3) -> f32 {
        hemisphere_integral(256, 256, |wi| b.eval(Vec3::Z, wi, wo) * wi.z)
    }

    #[test]
    fn lambertian_integrates_to_one_and_is_one_sided() {
        let b = Brdf::Lambertian;
        assert!((albedo(&b, Vec3::Z) - 1.0).abs() < 1e-3);
        assert_eq!(b.eval(Vec3::Z, -Vec3::Z, Vec3::Z), 0.0);
        assert_eq!(b.eval(Vec3::Z, Vec3::Z, -Vec3::Z), 0.0);
    }

    #[test]
    fn rough_plastic_conserves_energy_and_is_reciprocal() {
        let b = Brdf::new(&Material::RoughPlastic {
            alpha: 0.2,
            int_ior: 1.49,
            diffuse_reflectance: 0.8,
            specular_reflectance: 1.0,
        });
        for mu in [1.0f32, 0.7, 0.3] {
            let wo = Vec3::new((1.0 - mu * mu).sqrt(), 0.0, mu);
            let a = albedo(&b, wo);
            assert!(a > 0.5 && a < 1.0, "albedo {a} at mu {mu}");
        }
        let wi = Vec3::new(0.3, 0.2, 0.9).normalize();
        let wo = Vec3::new(-0.5, 0.1, 0.6).normalize();
        assert!((b.eval(Vec3::Z, wi, wo) - b.eval(Vec3::Z, wo, wi)).abs() < 1e-5);
        assert!((fresnel_dielectric(1.0, 1.5) - 0.04).abs() < 1e-4);
    }
}
