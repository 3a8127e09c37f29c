//! Materials and their BRDFs, in the local shading frame (normal = +Z) or given the shading normal.
//!
//! Every BRDF here is **one-sided**: it is zero when the light or the view direction lies below the
//! shading-normal hemisphere. Values are in sr⁻¹ (a Lambertian surface of albedo ρ has BRDF ρ/π).

pub mod factor;
pub mod family;
pub mod lobe;
pub mod table;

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
    /// Normalized (energy-conserving) Phong: `k_d / π + k_s (s + 2) / (2π) · max(r · ω_i, 0)^s`,
    /// `r` the mirror direction of the view about the normal. The lobe is symmetric about `r`.
    Phong {
        /// Exponent `s`, in [1, 10000].
        exponent: f32,
        /// Specular reflectance `k_s`, linear RGB in [0, 1].
        #[serde(default = "default_phong_specular")]
        specular_reflectance: [f32; 3],
        /// Diffuse reflectance `k_d`, linear RGB in [0, 1] (`k_d + k_s ≤ 1` per channel).
        #[serde(default)]
        diffuse_reflectance: [f32; 3],
    },
    /// A rough conductor as Mitsuba's `roughconductor` defines it: GGX distribution, separable Smith
    /// shadowing-masking, `f = F(ω_i · h) D(h) G₁(ω_i) G₁(ω_o) / (4 cos θ_i cos θ_o)`, with the
    /// conductor Fresnel term of a complex index of refraction `eta + i k` (per channel), times
    /// `specular_reflectance`; without `eta` and `k`, `F = 1` (Mitsuba's `material = "none"`).
    RoughConductor {
        /// GGX α (not a perceptual roughness), in [0.01, 1].
        alpha: f32,
        /// Linear RGB factor on the Fresnel term, in [0, 1].
        #[serde(default = "default_rgb_one")]
        specular_reflectance: [f32; 3],
        /// Real part of the index of refraction, per channel (needs `k`).
        #[serde(default)]
        eta: Option<[f32; 3]>,
        /// Imaginary part (absorption), per channel (needs `eta`).
        #[serde(default)]
        k: Option<[f32; 3]>,
    },
}

fn default_phong_specular() -> [f32; 3] {
    [0.5; 3]
}
fn default_rgb_one() -> [f32; 3] {
    [1.0; 3]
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
            Material::Phong {
                exponent,
                specular_reflectance,
                diffuse_reflectance,
            } => {
                if !(exponent.is_finite() && (1.0..=10_000.0).contains(&exponent)) {
                    return Err("exponent must lie in [1, 10000]".into());
                }
                if !specular_reflectance
                    .iter()
                    .chain(&diffuse_reflectance)
                    .all(|&v| unit(v))
                {
                    return Err("reflectances must lie in [0, 1]".into());
                }
                if (0..3).any(|c| specular_reflectance[c] + diffuse_reflectance[c] > 1.0) {
                    return Err("diffuse + specular reflectance must not exceed 1".into());
                }
            }
            Material::RoughConductor {
                alpha,
                specular_reflectance,
                eta,
                k,
            } => {
                if !(alpha.is_finite() && (0.01..=1.0).contains(&alpha)) {
                    return Err("alpha must lie in [0.01, 1]".into());
                }
                if !specular_reflectance.iter().all(|&v| unit(v)) {
                    return Err("specular_reflectance must lie in [0, 1]".into());
                }
                match (eta, k) {
                    (None, None) => {}
                    (Some(eta), Some(k)) => {
                        let ok = |v: &f32| v.is_finite() && (0.0..=100.0).contains(v);
                        if !eta.iter().all(ok) || !k.iter().all(ok) || eta.iter().any(|&e| e <= 0.0)
                        {
                            return Err("eta must lie in (0, 100] and k in [0, 100]".into());
                        }
                    }
                    _ => {
                        return Err("eta and k come together (a complex index of refraction)".into())
                    }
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
            Material::Phong { .. } => [1.0; 3],
            Material::RoughConductor { .. } => RoughConductor::from_material(self).tint,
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
            Material::Phong {
                diffuse_reflectance,
                ..
            } => diffuse_reflectance,
            Material::RoughConductor { .. } => [0.0; 3],
        }
    }
}

/// The least view cosine at which a vertex's BRDF is read ([`view_above_horizon`]).
pub const MIN_VIEW_COS: f32 = 1e-3;

/// The view direction at which a **vertex** receiver's BRDF is read, for a unit view direction
/// `wo` (from the vertex towards the eye) and unit shading normal `n`, both in one frame (world, or
/// local with `n = +Z`): `wo` itself when `n · wo ≥ MIN_VIEW_COS`; otherwise `wo` raised, at its
/// azimuth about `n`, to the elevation whose cosine is `MIN_VIEW_COS` (about 0.06° above the
/// horizon). A view straight behind the normal takes the azimuth of `n`'s first orthonormal
/// tangent (`Vec3::any_orthonormal_vector`).
///
/// Why: vertex normals are interpolated shading normals, so near a silhouette a triangle the
/// camera sees has vertices whose normal already faces away. A one-sided BRDF read there gives
/// zero, and the rasterizer's interpolation spreads that zero over the whole visible triangle: a
/// dark rim that per-pixel renderers (Mitsuba, which shades each pixel's own interpolated normal)
/// do not have. Read at the grazing direction instead, such a vertex carries on the radiance of
/// the visible side. Every view-dependent mode (triple, in–out, SH glossy), on the CPU and the
/// GPU, and their brute-force references read the BRDF here. Pixel receivers do not need it: a
/// pixel's own normal faces the camera wherever the camera sees it, up to the geometric normal.
pub fn view_above_horizon(n: glam::Vec3, wo: glam::Vec3) -> glam::Vec3 {
    let mu = n.dot(wo);
    if mu >= MIN_VIEW_COS {
        return wo;
    }
    let along = wo - mu * n;
    let tangent = if along.length_squared() > 1e-10 {
        along.normalize()
    } else {
        n.any_orthonormal_vector()
    };
    tangent * (1.0 - MIN_VIEW_COS * MIN_VIEW_COS).sqrt() + n * MIN_VIEW_COS
}

/// A BRDF ready to evaluate, with its tables. Built once per material.
#[derive(Clone, Debug)]
pub enum Brdf {
    /// `1/π` (the albedo is the receiver's tint).
    Lambertian,
    /// See [`Material::RoughPlastic`].
    RoughPlastic(RoughPlastic),
    /// See [`Material::Phong`]; the specular and diffuse parts are grey here (the pixel bake's
    /// scalar transport), their colour in [`Phong::rgb`].
    Phong(Phong),
    /// See [`Material::RoughConductor`].
    RoughConductor(RoughConductor),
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
            Material::Phong {
                exponent,
                specular_reflectance,
                diffuse_reflectance,
            } => Brdf::Phong(Phong {
                exponent,
                rgb: [diffuse_reflectance, specular_reflectance],
            }),
            Material::RoughConductor { .. } => {
                Brdf::RoughConductor(RoughConductor::from_material(m))
            }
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
            Brdf::Phong(p) => p.eval_grey(n, wi, wo),
            Brdf::RoughConductor(c) => c.eval_grey(n, wi, wo, ci, co),
        }
    }
}

/// Normalized Phong, see [`Material::Phong`].
#[derive(Clone, Debug)]
pub struct Phong {
    /// Exponent `s`.
    pub exponent: f32,
    /// Diffuse and specular reflectance, linear RGB.
    pub rgb: [[f32; 3]; 2],
}

impl Phong {
    /// The lobe `(s + 2) / (2π) · max(r · ω_i, 0)^s` for the cosine `c = r · ω_i`.
    #[inline]
    pub fn lobe(&self, c: f32) -> f32 {
        if c <= 0.0 {
            return 0.0;
        }
        (self.exponent + 2.0) / (2.0 * std::f32::consts::PI) * c.powf(self.exponent)
    }

    /// RGB BRDF (sr⁻¹) above the hemisphere.
    pub fn eval_rgb(&self, n: glam::Vec3, wi: glam::Vec3, wo: glam::Vec3) -> [f32; 3] {
        let r = 2.0 * n.dot(wo) * n - wo;
        let lobe = self.lobe(r.dot(wi));
        std::array::from_fn(|c| {
            self.rgb[0][c] * std::f32::consts::FRAC_1_PI + self.rgb[1][c] * lobe
        })
    }

    /// The channel mean of [`Self::eval_rgb`], for the pixel bake's grey transport.
    fn eval_grey(&self, n: glam::Vec3, wi: glam::Vec3, wo: glam::Vec3) -> f32 {
        self.eval_rgb(n, wi, wo).iter().sum::<f32>() / 3.0
    }
}

/// Mitsuba's `roughconductor`, see [`Material::RoughConductor`].
#[derive(Clone, Debug)]
pub struct RoughConductor {
    /// GGX α.
    pub alpha: f32,
    /// Specular reflectance factor, linear RGB.
    pub specular_reflectance: [f32; 3],
    /// Complex index of refraction per channel, `None` for `F = 1`.
    pub ior: Option<([f32; 3], [f32; 3])>,
    /// The colour a scalar pixel bake leaves to its tint: the Fresnel term at normal incidence over
    /// its channel mean, times `specular_reflectance` (exact without `eta`, `k`; with them the
    /// colour's change with angle is lost in pixel bakes, not in the triple-product mode).
    pub tint: [f32; 3],
}

impl RoughConductor {
    /// From a [`Material::RoughConductor`].
    ///
    /// # Panics
    /// For another material.
    pub fn from_material(m: &Material) -> Self {
        let Material::RoughConductor {
            alpha,
            specular_reflectance,
            eta,
            k,
        } = *m
        else {
            panic!("not a rough conductor");
        };
        let ior = eta.zip(k);
        let mut c = Self {
            alpha,
            specular_reflectance,
            ior,
            tint: specular_reflectance,
        };
        if ior.is_some() {
            let f0 = c.fresnel(1.0);
            let mean = (f0.iter().sum::<f32>() / 3.0).max(1e-6);
            c.tint = std::array::from_fn(|i| specular_reflectance[i] * f0[i] / mean);
        }
        c
    }

    /// Per channel, the conductor Fresnel reflectance at cosine `cos` (without the reflectance factor).
    pub fn fresnel(&self, cos: f32) -> [f32; 3] {
        match self.ior {
            None => [1.0; 3],
            Some((eta, k)) => std::array::from_fn(|i| fresnel_conductor(cos, eta[i], k[i])),
        }
    }

    /// RGB BRDF (sr⁻¹) above the hemisphere (`ci`, `co` the cosines to the normal, positive).
    pub fn eval_rgb(
        &self,
        n: glam::Vec3,
        wi: glam::Vec3,
        wo: glam::Vec3,
        ci: f32,
        co: f32,
    ) -> [f32; 3] {
        let (g, f) = self.microfacet(n, wi, wo, ci, co);
        std::array::from_fn(|i| self.specular_reflectance[i] * f[i] * g)
    }

    /// `D G₁ G₁ / (4 cos θ_i cos θ_o)` and the Fresnel term at the half vector.
    #[inline]
    fn microfacet(
        &self,
        n: glam::Vec3,
        wi: glam::Vec3,
        wo: glam::Vec3,
        ci: f32,
        co: f32,
    ) -> (f32, [f32; 3]) {
        let h = (wi + wo).normalize();
        let g = ggx_d(n.dot(h), self.alpha) * smith_g1(ci, self.alpha) * smith_g1(co, self.alpha)
            / (4.0 * ci * co);
        let f = self.fresnel(wi.dot(h));
        (g, f)
    }

    /// The grey BRDF of a pixel bake: [`Self::eval_rgb`] over [`Self::tint`], channel mean.
    fn eval_grey(&self, n: glam::Vec3, wi: glam::Vec3, wo: glam::Vec3, ci: f32, co: f32) -> f32 {
        let (g, f) = self.microfacet(n, wi, wo, ci, co);
        let grey = match self.ior {
            None => 1.0,
            Some(_) => {
                let f0 = self.fresnel(1.0);
                f.iter().sum::<f32>() / f0.iter().sum::<f32>().max(1e-6)
            }
        };
        g * grey
    }
}

/// Unpolarized Fresnel reflectance of a conductor with complex index of refraction `eta + i k`
/// (relative to the outside) at incident cosine `cos_i` in [0, 1] (Mitsuba's `fresnel_conductor`).
pub fn fresnel_conductor(cos_i: f32, eta: f32, k: f32) -> f32 {
    let c2 = cos_i * cos_i;
    let s2 = 1.0 - c2;
    let s4 = s2 * s2;
    let t1 = eta * eta - k * k - s2;
    let a2pb2 = (t1 * t1 + 4.0 * k * k * eta * eta).max(0.0).sqrt();
    let a = (0.5 * (a2pb2 + t1)).max(0.0).sqrt();
    let term1 = a2pb2 + c2;
    let term2 = 2.0 * cos_i * a;
    let rs = (term1 - term2) / (term1 + term2);
    let term3 = a2pb2 * c2 + s4;
    let term4 = term2 * s2;
    let rp = rs * (term3 - term4) / (term3 + term4);
    0.5 * (rs + rp)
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
        self.specular_part(n, wi, wo, ci, co) + self.diffuse_part(ci, co)
    }

    /// The coat's reflection (sr⁻¹), for positive cosines `ci`, `co` to the normal.
    #[inline]
    fn specular_part(
        &self,
        n: glam::Vec3,
        wi: glam::Vec3,
        wo: glam::Vec3,
        ci: f32,
        co: f32,
    ) -> f32 {
        let h = (wi + wo).normalize();
        self.specular
            * fresnel_dielectric(wi.dot(h), self.eta)
            * ggx_d(n.dot(h), self.alpha)
            * smith_g1(ci, self.alpha)
            * smith_g1(co, self.alpha)
            / (4.0 * ci * co)
    }

    /// The diffuse base seen through the coat (sr⁻¹).
    #[inline]
    fn diffuse_part(&self, ci: f32, co: f32) -> f32 {
        self.diffuse_scale() * self.transmittance_at(ci) * self.transmittance_at(co)
    }

    fn diffuse_scale(&self) -> f32 {
        self.diffuse / (1.0 - self.internal_reflectance) * std::f32::consts::FRAC_1_PI
            / (self.eta * self.eta)
    }

    /// The diffuse base with the coat's transmittance towards the light replaced by its
    /// cosine-weighted mean `2 ∫ T(μ) μ dμ` (same albedo, flat in `ω_i`), for view cosine `co`.
    fn diffuse_part_flat(&self, co: f32) -> f32 {
        let steps = 256;
        let mean: f32 = (0..steps)
            .map(|i| {
                let mu = (i as f32 + 0.5) / steps as f32;
                2.0 * self.transmittance_at(mu) * mu / steps as f32
            })
            .sum();
        self.diffuse_scale() * self.transmittance_at(co) * mean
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

    #[test]
    fn conductor_fresnel_matches_the_closed_form_and_the_dielectric() {
        let (eta, k) = (0.143f32, 3.983f32);
        let r0 = ((eta - 1.0).powi(2) + k * k) / ((eta + 1.0).powi(2) + k * k);
        assert!((fresnel_conductor(1.0, eta, k) - r0).abs() < 1e-5);
        for c in [1.0f32, 0.8, 0.5, 0.2, 0.05] {
            let d = fresnel_dielectric(c, 1.5);
            assert!((fresnel_conductor(c, 1.5, 0.0) - d).abs() < 1e-5, "cos {c}");
        }
        assert!((fresnel_conductor(0.0, eta, k) - 1.0).abs() < 1e-5);
    }

    #[test]
    fn rough_conductor_conserves_energy_and_is_reciprocal() {
        let m = Material::RoughConductor {
            alpha: 0.05,
            specular_reflectance: [1.0; 3],
            eta: None,
            k: None,
        };
        assert!(m.validate().is_ok());
        let b = Brdf::new(&m);
        let a = albedo(&b, Vec3::Z);
        assert!(a > 0.97 && a <= 1.001, "albedo {a}");
        let rough = Brdf::new(&Material::RoughConductor {
            alpha: 0.6,
            specular_reflectance: [1.0; 3],
            eta: None,
            k: None,
        });
        for mu in [1.0f32, 0.5, 0.2] {
            let wo = Vec3::new((1.0 - mu * mu).sqrt(), 0.0, mu);
            let a = albedo(&rough, wo);
            assert!(a > 0.5 && a < 1.0, "albedo {a} at mu {mu}");
        }
        let wi = Vec3::new(0.3, 0.2, 0.9).normalize();
        let wo = Vec3::new(-0.5, 0.1, 0.6).normalize();
        assert!((rough.eval(Vec3::Z, wi, wo) - rough.eval(Vec3::Z, wo, wi)).abs() < 1e-5);
        let bad = Material::RoughConductor {
            alpha: 0.2,
            specular_reflectance: [1.0; 3],
            eta: Some([1.0; 3]),
            k: None,
        };
        assert!(bad.validate().unwrap_err().contains("together"));
    }

    #[test]
    fn phong_is_normalized() {
        let b = Brdf::new(&Material::Phong {
            exponent: 40.0,
            specular_reflectance: [1.0; 3],
            diffuse_reflectance: [0.0; 3],
        });
        // At normal incidence the whole lobe is above the horizon: albedo (s + 2)/(s + 1) · ... ≈ 1.
        let a = albedo(&b, Vec3::Z);
        assert!((a - 1.0).abs() < 0.03, "albedo {a}");
    }

    #[test]
    fn views_below_the_horizon_are_raised_to_it_at_their_azimuth() {
        // exit.wgsl takes +Y for a view straight behind +Z.
        assert_eq!(view_above_horizon(Vec3::Z, -Vec3::Z).normalize(), {
            let y = Vec3::Z.any_orthonormal_vector();
            (y * (1.0 - MIN_VIEW_COS * MIN_VIEW_COS).sqrt() + Vec3::Z * MIN_VIEW_COS).normalize()
        });
        assert_eq!(Vec3::Z.any_orthonormal_vector(), Vec3::Y);
        let n = Vec3::new(0.2, 0.9, -0.3).normalize();
        let above = Vec3::new(0.1, 0.8, 0.4).normalize();
        assert_eq!(view_above_horizon(n, above), above);
        let (t, b) = n.any_orthonormal_pair();
        for wo in [
            (t * 0.8 - n * 0.6).normalize(),
            (t + b * 0.3).normalize(),
            (b - n * 0.999).normalize(),
            -n,
        ] {
            let raised = view_above_horizon(n, wo);
            assert!((raised.length() - 1.0).abs() < 1e-6, "{raised}");
            assert!((n.dot(raised) - MIN_VIEW_COS).abs() < 1e-6, "{raised}");
            // The azimuth is kept: the tangent parts point the same way.
            let (a, r) = (wo - n * n.dot(wo), raised - n * n.dot(raised));
            if a.length() > 1e-4 {
                assert!(
                    a.normalize().dot(r.normalize()) > 1.0 - 1e-5,
                    "{wo} -> {raised}"
                );
            }
        }
    }
}
