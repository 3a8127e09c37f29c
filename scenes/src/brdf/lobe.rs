//! BRDFs parameterized by the reflection direction, as the triple-product mode needs them.
//!
//! The triple-product mode tabulates a BRDF in the **global frame** as a function of the incident
//! direction for each of a grid of reflection directions `r` (the view mirrored about the normal),
//! as Ng et al. 2004 do for Phong. That is exact for lobes symmetric about `r` and costs a 2D table
//! instead of a 4D one (normal × view). Every material here is written as
//!
//! ```text
//! f(ω_i, ω_o) ≈ s(μ_o) · lobe(ω_i · a) + d(μ_o)        (μ_o = n · ω_o, RGB s and d)
//! ```
//!
//! * `lobe` is a lobe in the configuration where the normal, the view and `r` coincide (normal
//!   incidence), a function of the angle to its axis `a` only, so one table row per axis
//!   direction serves every normal. It is the material's own, or for GGX that of a narrower member
//!   of its family (down to a third of its α, on a reflection grid no finer than its own, so a
//!   frame reads and makes as many rows): away from normal incidence the true lobe narrows across
//!   the plane of incidence while its peak rises, and an isotropic lobe of the material's own α is
//!   too broad there. The narrower member is taken where it errs least over view elevations
//!   (each weighted by its cosine, the share of a convex object's projected area seen at that
//!   elevation) and nowhere more than [`NARROWING_SLACK`] above the own lobe, which is exact at
//!   normal incidence. A rough conductor's narrower members err too much at normal incidence, so
//!   conductors keep their own lobe up to α 0.8 (α 1 reads α 0.8); the rough plastic's diffuse
//!   base hides its coat's error near the normal, and with a base of 0.5 every member from α 0.1
//!   reads a narrower one (α 0.2 reads α 0.15, α 0.5 reads α 0.25, α 1 reads α 0.4);
//! * `a` is `r` leaned away from the normal by `t(μ_o)` radians in the plane of the normal and the
//!   view ([`ReflectionBrdf::axis`]). For lobes symmetric about `r` (Phong) `t = 0`. A GGX lobe's
//!   bulk sits beyond the mirror direction as the view tilts (the off-specular peak), so for GGX
//!   `t(μ_o)` is fitted per view elevation to the true lobe (least squares over incident
//!   directions, weighted by the cosine); the table is the same, only the row a vertex reads
//!   moves. Measured with `relight bench triple-error` (docs/BENCHMARKS.md): leaning took the
//!   parameterization error of GGX α 0.1 / 0.2 / 0.5 from 0.270 / 0.357 / 0.450 to 0.244 /
//!   0.344 / 0.329; the narrower member and the lean took the rough plastic's from 0.142 to
//!   0.111. Leaning the plastic's own lobe alone made it worse (0.146-0.151): its flat diffuse
//!   weight (below) and its too-broad lobe err in opposite directions;
//! * `s(μ_o)` (RGB) scales it so that the lobe's directional albedo `∫ s · lobe · max(n · ω_i, 0) dω_i`
//!   equals the true specular part's `∫ f_spec cos θ_i dω_i` at every view elevation: under uniform
//!   light the approximation is exact, and the Fresnel, shadowing-masking and normalization changes
//!   with elevation (and a conductor's colour shift) are kept;
//! * `d(μ_o)` (RGB) is the view-dependent weight of a diffuse part constant in `ω_i`, which the
//!   triple product turns into the wavelet mode's dot product of lighting and visibility.
//!
//! The cosine `max(n · ω_i, 0)` and the texel's solid angle are **not** here: they live with the
//! visibility (the triple-product mode's per-vertex rows are `∫_texel V cos dω`, the wavelet mode's
//! diffuse transport without its BRDF), because the BRDF table is indexed by `r` alone and the
//! cosine depends on the normal; the visibility row is per vertex and knows it. The one-sidedness of
//! every BRDF (zero below the normal's horizon) comes from that cosine too.
//!
//! What this costs: Phong is exact (its lobe is symmetric about `r`). GGX lobes (the rough
//! conductor and the rough plastic's coat) are not: at grazing views the true lobe narrows across
//! the plane of incidence, stretches along it and leans off the mirror direction; the leaned axis
//! follows the lean, and the plastic's narrower member the narrowing on average, but a lobe
//! isotropic about one axis cannot be anisotropic. (A lobe whose width followed the view
//! elevation, fitted per elevation, lowered the error a further 30-60% in a brute-force test of
//! `bench triple-error`'s set-up, exact at normal incidence: GGX α 0.1 / 0.2 / 0.5 to 0.17 / 0.22
//! / 0.14, the plastic to 0.059. It would read two members' rows at every vertex and make the
//! products of both.) The rough plastic's
//! diffuse base has the coat's transmittance `T(μ_i)` in it, which is replaced by its
//! cosine-weighted mean (exact albedo, flat in `ω_i`); with the plastic's own lobe, keeping
//! `T(μ_i)` exact raised the error (0.142 → 0.154), the lobe's and the flat weight's errors
//! partly cancelling. [`parameterization_error`] measures what is left.

use super::family::{FamilyKind, FamilySpec};
use super::{Brdf, Material};
use glam::Vec3;

/// View elevations tabulated for `s` and `d`: `μ_o = i / (VIEW_BINS − 1)`.
pub const VIEW_BINS: usize = 32;

/// The coarsest reflection grid the service tabulates lobes on (faces of 16²,
/// [`LobeShape::reflection_grid`]'s `min`).
pub const MIN_REFLECTION_GRID: u32 = 16;

/// The lobe's shape, a function of the cosine to the reflection direction.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LobeShape {
    /// No specular lobe (Lambertian).
    None,
    /// `(s + 2) / (2π) · c^s`.
    Phong {
        /// Exponent `s`.
        exponent: f32,
    },
    /// GGX at normal incidence: `F(h · ω_i) D(h) G₁(c) / (4c)`, `h` halfway between `ω_i` and `r`;
    /// `F` the dielectric Fresnel term of `eta` (the rough plastic's coat), or 1 (a conductor's
    /// Fresnel term, coloured, is in `s`).
    Ggx {
        /// GGX α.
        alpha: f32,
        /// Dielectric coat's relative index of refraction, if any.
        coat_eta: Option<f32>,
    },
}

impl LobeShape {
    /// The lobe (sr⁻¹) at cosine `c = ω_i · r`; zero for `c ≤ 0`.
    #[inline]
    pub fn value(self, c: f32) -> f32 {
        if c <= 0.0 {
            return 0.0;
        }
        match self {
            LobeShape::None => 0.0,
            LobeShape::Phong { exponent } => {
                (exponent + 2.0) / (2.0 * std::f32::consts::PI) * c.powf(exponent)
            }
            LobeShape::Ggx { alpha, coat_eta } => {
                let ch = (0.5 * (1.0 + c)).sqrt();
                let f = coat_eta.map_or(1.0, |eta| super::fresnel_dielectric(ch, eta));
                f * super::ggx_d(ch, alpha) * super::smith_g1(c, alpha) / (4.0 * c)
            }
        }
    }
}

impl LobeShape {
    /// The angle (radians) from the axis at which the lobe falls to half its peak; `π/2` for no
    /// lobe or one that never falls that far above the horizon.
    pub fn half_width(self) -> f32 {
        let peak = self.value(1.0);
        if peak <= 0.0 || self.value(1e-3) >= 0.5 * peak {
            return std::f32::consts::FRAC_PI_2;
        }
        let (mut lo, mut hi) = (0.0f32, std::f32::consts::FRAC_PI_2);
        for _ in 0..40 {
            let mid = 0.5 * (lo + hi);
            if self.value(mid.cos()) >= 0.5 * peak {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        lo
    }

    /// The angle (radians) from the axis beyond which the lobe stays below `fraction` of its peak
    /// (it falls monotonically away from the axis); `π` when it never falls that low above the
    /// horizon.
    pub fn reach(self, fraction: f32) -> f32 {
        let peak = self.value(1.0);
        if peak <= 0.0 {
            return 0.0;
        }
        if self.value(1e-4) >= fraction * peak {
            return std::f32::consts::PI;
        }
        let (mut lo, mut hi) = (0.0f32, std::f32::consts::FRAC_PI_2);
        for _ in 0..40 {
            let mid = 0.5 * (lo + hi);
            if self.value(mid.cos()) >= fraction * peak {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        hi
    }

    /// The face resolution of the reflection grid this lobe is tabulated on, the coarsest power of
    /// two from `min` that is fine enough (docs/BENCHMARKS.md, `bench triple-error`). Bilinear
    /// blending of rows spaced more widely than a quarter of a Phong lobe's half width smears it
    /// (Phong 200 on 6×16²: 22% off, on 6×64²: 0.9%), so Phong grids go that fine, up to 64. The
    /// GGX lobes' error is their parameterization's (26-45%), which a finer grid leaves as it is
    /// while it multiplies the rows a frame multiplies with the lighting: their texels may be half
    /// the half width, up to 32.
    pub fn reflection_grid(self, min: u32) -> u32 {
        let (per_half_width, max) = match self {
            LobeShape::Ggx { .. } => (2.0, 32),
            LobeShape::None | LobeShape::Phong { .. } => (4.0, 64),
        };
        let wanted = per_half_width * std::f32::consts::FRAC_PI_2 / self.half_width();
        let mut r = min.max(8);
        while (r as f32) < wanted && r < max {
            r *= 2;
        }
        r
    }
}

/// A material in the reflection parameterization: lobe, lobe axis, lobe scale and diffuse weight.
#[derive(Clone, Debug, PartialEq)]
pub struct ReflectionBrdf {
    /// The lobe.
    pub shape: LobeShape,
    /// `t(μ_o)` at the [`VIEW_BINS`] elevations: radians the lobe's axis leans from the mirror
    /// direction away from the normal ([`Self::axis`]); zero for lobes symmetric about it.
    pub lobe_tilt: Vec<f32>,
    /// `s(μ_o)` at the [`VIEW_BINS`] elevations.
    pub lobe_scale: Vec<[f32; 3]>,
    /// `d(μ_o)` (sr⁻¹) at the [`VIEW_BINS`] elevations.
    pub diffuse: Vec<[f32; 3]>,
}

/// The mirror direction of `wo` about `n` leaned away from `n` by `tilt` radians, in their plane
/// (unit vectors; `mu = n · wo`). At normal incidence, where that plane is not defined, `r` itself.
pub fn leaned_mirror(n: Vec3, wo: Vec3, mu: f32, tilt: f32) -> Vec3 {
    let r = 2.0 * mu * n - wo;
    if tilt == 0.0 {
        return r;
    }
    // r = cos θ n + sin θ u, u the unit tangent towards r; the axis is at θ + tilt.
    let tangent = r - mu * n;
    let sin_theta = tangent.length();
    if sin_theta < 1e-6 {
        return r;
    }
    let u = tangent / sin_theta;
    let (sin_t, cos_t) = tilt.sin_cos();
    // cos(θ + t) and sin(θ + t) from cos θ = μ.
    n * (mu * cos_t - sin_theta * sin_t) + u * (sin_theta * cos_t + mu * sin_t)
}

/// Each candidate lobe's fit to `brdf`'s specular part at view elevation `mu`: the lean of its
/// axis (radians away from the normal) that minimizes `∫ (s·lobe(ω_i · a) − f)² cos θ_i dω_i`,
/// `f` the true BRDF's specular part (green) and `s` matching its albedo for that axis and lobe,
/// and that error relative to the whole BRDF's `∫ (f + d)² cos θ_i dω_i`, `d` the flat diffuse
/// weight `diffuse` (sr⁻¹, green): what a lobe's error is worth beside the diffuse part. The lean comes from a scan of [−0.3, 0.45] rad in 0.05 rad
/// steps and a golden-section search between the best step's neighbours (the error need not be
/// unimodal over the whole range); a lean that does not beat the mirror direction is zero. The
/// true BRDF is sampled once on a polar grid about the mirror direction that covers `reach` (rad)
/// and the farthest lean; outside it the lobe is negligible.
fn fitted_axes(
    brdf: &Brdf,
    candidates: &[LobeShape],
    reach: f32,
    diffuse: f32,
    mu: f32,
) -> Vec<(f32, f64)> {
    let (wo, r) = view_and_mirror(mu);
    let reach = (reach + 0.5).min(std::f32::consts::PI);
    let (nt, np) = (96u32, 96u32);
    let (t, b) = r.any_orthonormal_pair();
    // (direction, cos θ_i · dω, true BRDF (green)), over the cap about r.
    let mut samples = Vec::with_capacity((nt * np) as usize);
    let dt = reach / nt as f32;
    let dp = 2.0 * std::f32::consts::PI / np as f32;
    for it in 0..nt {
        let theta = (it as f32 + 0.5) * dt;
        let (st, ct) = theta.sin_cos();
        for ip in 0..np {
            let phi = (ip as f32 + 0.5) * dp;
            let w = r * ct + t * (st * phi.cos()) + b * (st * phi.sin());
            if w.z <= 0.0 {
                continue;
            }
            samples.push((w, w.z * st * dt * dp, true_specular(brdf, w, wo)[1]));
        }
    }
    let truth_albedo: f64 = samples.iter().map(|s| (s.1 * s.2) as f64).sum();
    // The whole BRDF's: the specular part with the flat diffuse weight over the cap, and the
    // diffuse weight alone over the rest of the hemisphere (`∫ cos dω = π`).
    let cap: f64 = samples.iter().map(|s| s.1 as f64).sum();
    let truth_energy: f64 = samples
        .iter()
        .map(|s| (s.1 * (s.2 + diffuse).powi(2)) as f64)
        .sum::<f64>()
        + (diffuse as f64).powi(2) * (std::f64::consts::PI - cap).max(0.0);
    if truth_albedo <= 0.0 {
        return vec![(0.0, 0.0); candidates.len()];
    }
    candidates
        .iter()
        .map(|&shape| {
            let error = |tilt: f32| {
                let axis = leaned_mirror(Vec3::Z, wo, mu, tilt);
                let lobe: Vec<f32> = samples.iter().map(|s| shape.value(s.0.dot(axis))).collect();
                let albedo: f64 = samples
                    .iter()
                    .zip(&lobe)
                    .map(|(s, l)| (s.1 * l) as f64)
                    .sum();
                if albedo <= 0.0 {
                    return f64::INFINITY;
                }
                let scale = (truth_albedo / albedo) as f32;
                samples
                    .iter()
                    .zip(&lobe)
                    .map(|(s, l)| (s.1 * (scale * l - s.2).powi(2)) as f64)
                    .sum::<f64>()
            };
            let (from, to, steps) = (-0.3f32, 0.45f32, 15);
            let step = (to - from) / steps as f32;
            let coarse = (0..=steps)
                .map(|k| from + k as f32 * step)
                .min_by(|a, b| error(*a).total_cmp(&error(*b)))
                .expect("steps");
            let (mut lo, mut hi) = (coarse - step, coarse + step);
            let g = 0.5 * (5f32.sqrt() - 1.0);
            let (mut x1, mut x2) = (hi - g * (hi - lo), lo + g * (hi - lo));
            let (mut e1, mut e2) = (error(x1), error(x2));
            for _ in 0..18 {
                if e1 <= e2 {
                    hi = x2;
                    (x2, e2) = (x1, e1);
                    x1 = hi - g * (hi - lo);
                    e1 = error(x1);
                } else {
                    lo = x1;
                    (x1, e1) = (x2, e2);
                    x2 = lo + g * (hi - lo);
                    e2 = error(x2);
                }
            }
            let best = 0.5 * (lo + hi);
            // Keep the mirror direction where leaning does not beat it.
            let (e_best, e_mirror) = (error(best), error(0.0));
            if e_best < e_mirror {
                (best, e_best / truth_energy)
            } else {
                (0.0, e_mirror / truth_energy)
            }
        })
        .collect()
}

/// How much more relative error than the material's own lobe a narrower table lobe may have at any
/// view elevation (L2 under a point light, relative to the whole BRDF). At normal incidence the own
/// lobe is exact and a narrower one is not: a conductor's narrower members err by 0.18-0.41 there
/// (GGX α 0.5 reading α 0.4, α 0.1 reading α 0.075), so up to α 0.8 they keep their own; the rough
/// plastic's diffuse base hides most of its coat's (α 0.2 reading α 0.15: 0.054 with a base of
/// 0.5).
const NARROWING_SLACK: f64 = 0.1;

/// The lobes the table of a GGX material of family `kind` may be: its own and the narrower members
/// of its family ([`FamilySpec::default_for`], whose tables the service holds) down to a third of
/// its α whose reflection grid is no finer than its own at [`MIN_REFLECTION_GRID`] (a table of as
/// many rows, so a frame makes as many products); other lobes, and GGX lobes of another coat than
/// their family's, only their own.
fn table_candidates(kind: Option<FamilyKind>, own: LobeShape) -> Vec<LobeShape> {
    // A lobe its family's members are not of (a coat of another index) has only its own.
    let (Some(kind), LobeShape::Ggx { alpha, .. }) = (kind, own) else {
        return vec![own];
    };
    if kind.shape(alpha) != own {
        return vec![own];
    }
    let grid = own.reflection_grid(MIN_REFLECTION_GRID);
    let mut shapes: Vec<LobeShape> = FamilySpec::default_for(kind)
        .grid
        .into_iter()
        .filter(|&a| a < alpha && 3.0 * a >= alpha)
        .map(|a| kind.shape(a))
        .filter(|s| s.reflection_grid(MIN_REFLECTION_GRID) <= grid)
        .collect();
    shapes.push(own);
    shapes
}

/// The bin below `mu_o` and the weight of the one above, for linear interpolation.
fn view_bin(mu_o: f32) -> (usize, f32) {
    let x = mu_o.clamp(0.0, 1.0) * (VIEW_BINS - 1) as f32;
    let i = (x as usize).min(VIEW_BINS - 2);
    (i, x - i as f32)
}

fn bin_cosine(i: usize) -> f32 {
    (i as f32 / (VIEW_BINS - 1) as f32).max(1e-3)
}

/// A view at cosine `mu` to +Z in the xz-plane, and its mirror direction.
fn view_and_mirror(mu: f32) -> (Vec3, Vec3) {
    let s = (1.0 - mu * mu).max(0.0).sqrt();
    (Vec3::new(s, 0.0, mu), Vec3::new(-s, 0.0, mu))
}

/// `∫ g(ω) dω` over the sphere, midpoint rule in a frame whose pole is `axis` (`nt` steps in the
/// angle to `axis`, `np` around it): fine where lobes about `axis` are peaked.
fn sphere_integral_about(axis: Vec3, nt: u32, np: u32, g: impl Fn(Vec3) -> [f32; 3]) -> [f64; 3] {
    let (t, b) = axis.any_orthonormal_pair();
    let dt = std::f64::consts::PI / nt as f64;
    let dp = 2.0 * std::f64::consts::PI / np as f64;
    let mut sum = [0.0f64; 3];
    for it in 0..nt {
        let theta = (it as f64 + 0.5) * dt;
        let (st, ct) = theta.sin_cos();
        let mut ring = [0.0f64; 3];
        for ip in 0..np {
            let phi = (ip as f64 + 0.5) * dp;
            let w =
                (axis * ct as f32) + (t * (st * phi.cos()) as f32) + (b * (st * phi.sin()) as f32);
            let v = g(w);
            for c in 0..3 {
                ring[c] += v[c] as f64;
            }
        }
        for c in 0..3 {
            sum[c] += ring[c] * st * dt * dp;
        }
    }
    sum
}

/// The true RGB BRDF's specular part (sr⁻¹) in the local frame (normal +Z), for the lobe scale.
fn true_specular(brdf: &Brdf, wi: Vec3, wo: Vec3) -> [f32; 3] {
    let (ci, co) = (wi.z, wo.z);
    if ci <= 0.0 || co <= 0.0 {
        return [0.0; 3];
    }
    match brdf {
        Brdf::Lambertian => [0.0; 3],
        Brdf::Phong(p) => {
            let lobe = p.lobe((2.0 * co * Vec3::Z - wo).dot(wi));
            p.rgb[1].map(|k| k * lobe)
        }
        Brdf::RoughConductor(c) => c.eval_rgb(Vec3::Z, wi, wo, ci, co),
        Brdf::RoughPlastic(p) => [p.specular_part(Vec3::Z, wi, wo, ci, co); 3],
    }
}

impl ReflectionBrdf {
    /// `material` with its specular colour set to white (and a Phong's diffuse colour to black):
    /// the part of its parameterization that takes numerical integration. The lobe scale is linear
    /// in each channel of the specular colour, and the Phong and Lambertian diffuse weights are
    /// the colour over π, so [`Self::recoloured`] makes any colour from it at once; what is not
    /// linear (a conductor's complex index, a rough plastic's diffuse base through its coat) stays.
    pub fn neutral(material: &Material) -> Material {
        match material.clone() {
            Material::Lambertian { .. } => Material::Lambertian { albedo: [1.0; 3] },
            Material::Phong { exponent, .. } => Material::Phong {
                exponent,
                specular_reflectance: [1.0; 3],
                diffuse_reflectance: [0.0; 3],
            },
            Material::RoughConductor { alpha, eta, k, .. } => Material::RoughConductor {
                alpha,
                specular_reflectance: [1.0; 3],
                eta,
                k,
            },
            Material::RoughPlastic {
                alpha,
                int_ior,
                diffuse_reflectance,
                ..
            } => Material::RoughPlastic {
                alpha,
                int_ior,
                diffuse_reflectance,
                specular_reflectance: 1.0,
            },
        }
    }

    /// The parameterization of `material` from `neutral`, the one of [`Self::neutral`]`(material)`.
    pub fn recoloured(neutral: &Self, material: &Material) -> Self {
        let (specular, diffuse): ([f32; 3], Option<[f32; 3]>) = match material {
            Material::Lambertian { albedo } => ([0.0; 3], Some(*albedo)),
            Material::Phong {
                specular_reflectance,
                diffuse_reflectance,
                ..
            } => (*specular_reflectance, Some(*diffuse_reflectance)),
            Material::RoughConductor {
                specular_reflectance,
                ..
            } => (*specular_reflectance, None),
            Material::RoughPlastic {
                specular_reflectance,
                ..
            } => ([*specular_reflectance; 3], None),
        };
        Self {
            shape: neutral.shape,
            lobe_tilt: neutral.lobe_tilt.clone(),
            lobe_scale: neutral
                .lobe_scale
                .iter()
                .map(|s| std::array::from_fn(|c| s[c] * specular[c]))
                .collect(),
            diffuse: match diffuse {
                Some(kd) => vec![kd.map(|k| k * std::f32::consts::FRAC_1_PI); VIEW_BINS],
                None => neutral.diffuse.clone(),
            },
        }
    }

    /// The reflection parameterization of `material` (lobe scales by numerical integration).
    pub fn new(material: &Material) -> Self {
        Self::fitted(material, true)
    }

    /// [`Self::new`] (`fit`), or with the material's own lobe about the mirror direction.
    fn fitted(material: &Material, fit: bool) -> Self {
        let brdf = Brdf::new(material);
        let own = match &brdf {
            Brdf::Lambertian => LobeShape::None,
            Brdf::Phong(p) => LobeShape::Phong {
                exponent: p.exponent,
            },
            Brdf::RoughConductor(c) => LobeShape::Ggx {
                alpha: c.alpha,
                coat_eta: None,
            },
            Brdf::RoughPlastic(p) => LobeShape::Ggx {
                alpha: p.alpha,
                coat_eta: Some(p.eta),
            },
        };
        let diffuse: Vec<[f32; 3]> = (0..VIEW_BINS)
            .map(|i| {
                let mu = bin_cosine(i);
                match (&brdf, material) {
                    (Brdf::Lambertian, Material::Lambertian { albedo }) => {
                        albedo.map(|a| a * std::f32::consts::FRAC_1_PI)
                    }
                    (Brdf::Phong(p), _) => p.rgb[0].map(|k| k * std::f32::consts::FRAC_1_PI),
                    (Brdf::RoughPlastic(p), _) => [p.diffuse_part_flat(mu); 3],
                    _ => [0.0; 3],
                }
            })
            .collect();
        // GGX lobes: the table lobe and the leans that fit the true lobe best over view
        // elevations, each elevation's relative squared error weighted by its cosine (the share
        // of a convex object's projected area seen at that elevation).
        let (shape, lobe_tilt) = match own {
            LobeShape::Ggx { .. } if fit => {
                let candidates = table_candidates(FamilyKind::of(material), own);
                let reach = own.reach(1e-4);
                let fits: Vec<Vec<(f32, f64)>> = (0..VIEW_BINS)
                    .map(|i| fitted_axes(&brdf, &candidates, reach, diffuse[i][1], bin_cosine(i)))
                    .collect();
                let score = |c: usize| -> f64 {
                    (0..VIEW_BINS)
                        .map(|i| bin_cosine(i) as f64 * fits[i][c].1)
                        .sum()
                };
                // A narrower lobe must not err visibly more than the own lobe at any elevation.
                let own_index = candidates.len() - 1;
                let admissible = |c: usize| {
                    fits.iter()
                        .all(|f| f[c].1.sqrt() <= f[own_index].1.sqrt() + NARROWING_SLACK)
                };
                let best = (0..candidates.len())
                    .filter(|&c| admissible(c))
                    .min_by(|&a, &b| score(a).total_cmp(&score(b)))
                    .expect("the own lobe is a candidate");
                (candidates[best], fits.iter().map(|f| f[best].0).collect())
            }
            _ => (own, vec![0.0; VIEW_BINS]),
        };
        let lobe_scale = (0..VIEW_BINS)
            .map(|i| {
                if shape == LobeShape::None {
                    return [0.0; 3];
                }
                let mu = bin_cosine(i);
                let (wo, r) = view_and_mirror(mu);
                let axis = leaned_mirror(Vec3::Z, wo, mu, lobe_tilt[i]);
                let (nt, np) = (768, 256);
                let truth = sphere_integral_about(r, nt, np, |wi| {
                    true_specular(&brdf, wi, wo).map(|f| f * wi.z.max(0.0))
                });
                let lobe = sphere_integral_about(axis, nt, np, |wi| {
                    [shape.value(wi.dot(axis)) * wi.z.max(0.0); 3]
                });
                truth.map(|t| {
                    if lobe[0] > 0.0 {
                        (t / lobe[0]) as f32
                    } else {
                        0.0
                    }
                })
            })
            .collect();
        Self {
            shape,
            lobe_tilt,
            lobe_scale,
            diffuse,
        }
    }

    /// `(s(μ_o), d(μ_o))`, linearly interpolated between the tabulated elevations.
    pub fn weights(&self, mu_o: f32) -> ([f32; 3], [f32; 3]) {
        let (i, t) = view_bin(mu_o);
        let lerp = |v: &[[f32; 3]]| std::array::from_fn(|c| v[i][c] * (1.0 - t) + v[i + 1][c] * t);
        (lerp(&self.lobe_scale), lerp(&self.diffuse))
    }

    /// The lobe's axis for unit normal `n` and view `wo` (`mu = n · wo`, the view above the
    /// horizon): the mirror direction leaned by `t(μ_o)`, linearly interpolated between the
    /// tabulated elevations. The table row a vertex reads is the one about this direction.
    pub fn axis(&self, n: Vec3, wo: Vec3, mu: f32) -> Vec3 {
        let (i, t) = view_bin(mu);
        let tilt = self.lobe_tilt[i] * (1.0 - t) + self.lobe_tilt[i + 1] * t;
        leaned_mirror(n, wo, mu, tilt)
    }

    /// The approximate BRDF (sr⁻¹, RGB) this parameterization stands for, for unit `n`, `wi`, `wo`;
    /// zero below the hemisphere, as the true one.
    pub fn eval_rgb(&self, n: Vec3, wi: Vec3, wo: Vec3) -> [f32; 3] {
        let (ci, co) = (n.dot(wi), n.dot(wo));
        if ci <= 0.0 || co <= 0.0 {
            return [0.0; 3];
        }
        let axis = self.axis(n, wo, co);
        let (s, d) = self.weights(co);
        let lobe = self.shape.value(axis.dot(wi));
        std::array::from_fn(|c| s[c] * lobe + d[c])
    }
}

/// The true BRDF of `material` as RGB (sr⁻¹), for comparisons with [`ReflectionBrdf::eval_rgb`].
pub fn true_brdf_rgb(material: &Material, brdf: &Brdf, n: Vec3, wi: Vec3, wo: Vec3) -> [f32; 3] {
    let (ci, co) = (n.dot(wi), n.dot(wo));
    if ci <= 0.0 || co <= 0.0 {
        return [0.0; 3];
    }
    match (brdf, material) {
        (Brdf::Lambertian, Material::Lambertian { albedo }) => {
            albedo.map(|a| a * std::f32::consts::FRAC_1_PI)
        }
        (Brdf::Phong(p), _) => p.eval_rgb(n, wi, wo),
        (Brdf::RoughConductor(c), _) => c.eval_rgb(n, wi, wo, ci, co),
        (Brdf::RoughPlastic(p), _) => [p.eval(n, wi, wo, ci, co); 3],
        _ => unreachable!("Brdf::new of the same material"),
    }
}

/// Relative error of the reflection parameterization at view elevation `mu_o`: the reflected
/// radiance under a single small light (a cone of half-angle `light_radius` rad), over the directions
/// `ω_i` of the light's centre, as an L2 norm weighted by `cos θ_i`:
/// `√(∫ (f̃ − f)² cos dω / ∫ f² cos dω)` for the BRDFs blurred by the light, channel-summed. A
/// point light (radius 0) compares the BRDFs themselves, which for sharp lobes counts what no
/// texel-resolution map can show; the light of one texel of the lighting cubemap is the fair scale.
pub fn parameterization_error(material: &Material, mu_o: f32, light_radius: f32) -> f64 {
    error_of(&ReflectionBrdf::new(material), material, mu_o, light_radius)
}

/// [`parameterization_error`] of the parameterization `approx` of `material`.
fn error_of(approx: &ReflectionBrdf, material: &Material, mu_o: f32, light_radius: f32) -> f64 {
    let brdf = Brdf::new(material);
    let (wo, r) = view_and_mirror(mu_o);
    // Blur by averaging over a fixed set of offsets within the cone.
    let offsets: Vec<Vec3> = if light_radius > 0.0 {
        let rings = 4;
        let mut v = vec![Vec3::ZERO];
        for ring in 1..=rings {
            let rad = light_radius * ring as f32 / rings as f32;
            let count = 6 * ring;
            for k in 0..count {
                let phi = 2.0 * std::f32::consts::PI * k as f32 / count as f32;
                v.push(Vec3::new(rad * phi.cos(), rad * phi.sin(), 0.0));
            }
        }
        v
    } else {
        vec![Vec3::ZERO]
    };
    let sums = sphere_integral_about(r, 512, 256, |wi| {
        if wi.z <= 0.0 {
            return [0.0; 3];
        }
        let (t, b) = wi.any_orthonormal_pair();
        let mut fa = [0.0f32; 3];
        let mut ft = [0.0f32; 3];
        for o in &offsets {
            let w = (wi + t * o.x + b * o.y).normalize();
            let a = approx.eval_rgb(Vec3::Z, w, wo);
            let f = true_brdf_rgb(material, &brdf, Vec3::Z, w, wo);
            for c in 0..3 {
                fa[c] += a[c];
                ft[c] += f[c];
            }
        }
        let d2: f32 = (0..3).map(|c| (fa[c] - ft[c]).powi(2)).sum();
        let t2: f32 = ft.iter().map(|v| v * v).sum();
        [d2 * wi.z, t2 * wi.z, 0.0]
    });
    (sums[0] / sums[1].max(1e-30)).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ggx(alpha: f32) -> Material {
        Material::RoughConductor {
            alpha,
            specular_reflectance: [0.9, 0.7, 0.5],
            eta: Some([0.143, 0.374, 1.442]),
            k: Some([3.983, 2.385, 1.603]),
        }
    }

    fn plastic(alpha: f32) -> Material {
        Material::RoughPlastic {
            alpha,
            int_ior: 1.49,
            diffuse_reflectance: 0.5,
            specular_reflectance: 1.0,
        }
    }

    fn phong(exponent: f32) -> Material {
        Material::Phong {
            exponent,
            specular_reflectance: [0.6, 0.5, 0.4],
            diffuse_reflectance: [0.2, 0.3, 0.4],
        }
    }

    /// `∫ f cos dω_i` of the true and of the approximate BRDF.
    fn albedos(m: &Material, mu: f32) -> ([f64; 3], [f64; 3]) {
        let brdf = Brdf::new(m);
        let approx = ReflectionBrdf::new(m);
        let (wo, r) = view_and_mirror(mu);
        let t = sphere_integral_about(r, 768, 256, |wi| {
            true_brdf_rgb(m, &brdf, Vec3::Z, wi, wo).map(|f| f * wi.z.max(0.0))
        });
        let a = sphere_integral_about(r, 768, 256, |wi| {
            approx.eval_rgb(Vec3::Z, wi, wo).map(|f| f * wi.z.max(0.0))
        });
        (t, a)
    }

    #[test]
    fn uniform_light_is_reflected_exactly() {
        // At the tabulated elevations the lobe scale makes the albedo exact; between them it is
        // interpolated (checked at a bin's middle to 1%).
        for m in [ggx(0.05), ggx(0.3), plastic(0.2), phong(50.0)] {
            for (mu, tol) in [
                (1.0f32, 2e-3),
                (0.5 + 0.5 / 31.0, 1e-2),
                (19.0 / 31.0, 2e-3),
            ] {
                let (t, a) = albedos(&m, mu);
                for c in 0..3 {
                    assert!(
                        (a[c] / t[c] - 1.0).abs() < tol,
                        "{m:?} mu {mu} channel {c}: approx {} true {}",
                        a[c],
                        t[c]
                    );
                }
            }
        }
    }

    #[test]
    fn phong_is_exact_and_ggx_is_exact_at_normal_incidence() {
        for mu in [1.0f32, 0.6, 0.2] {
            let e = parameterization_error(&phong(100.0), mu, 0.0);
            assert!(e < 1e-3, "phong at mu {mu}: {e}");
        }
        // At normal incidence the canonical GGX lobe is the true one up to the Fresnel term's
        // angle (a conductor's Fresnel moves little near the mirror direction).
        for alpha in [0.05f32, 0.2, 0.8] {
            let e = parameterization_error(&ggx(alpha), 1.0, 0.0);
            assert!(e < 0.02, "ggx {alpha} at normal incidence: {e}");
        }
    }

    /// A GGX lobe's axis leans off the mirror direction, away from the normal, and the rough
    /// plastic's lobe is a narrower member's (a table of no more rows), the conductors' their
    /// own: together this lowers their error against the true BRDF at every view elevation off
    /// normal incidence, by 4% or more at 0.7. Phong's lobe is its own about the mirror direction.
    /// The leaned axis stays in the plane of the normal and the view, at the mirror direction's
    /// angle to the normal plus the lean.
    #[test]
    fn ggx_lobes_lean_and_the_plastics_narrows_and_they_fit_better_for_it() {
        let texel = 0.5 * std::f32::consts::FRAC_PI_2 / 32.0;
        for (m, table_alpha) in [
            (ggx(0.1), 0.1),
            (ggx(0.2), 0.2),
            (ggx(0.5), 0.5),
            (plastic(0.2), 0.15),
        ] {
            let fitted = ReflectionBrdf::new(&m);
            let own = ReflectionBrdf::fitted(&m, false);
            assert!(own.lobe_tilt.iter().all(|&t| t == 0.0));
            let LobeShape::Ggx { alpha, coat_eta } = fitted.shape else {
                panic!("{m:?}: {:?}", fitted.shape)
            };
            assert_eq!(alpha, table_alpha, "{m:?}");
            assert!(matches!(own.shape, LobeShape::Ggx { coat_eta: c, .. } if c == coat_eta));
            assert!(
                fitted.shape.reflection_grid(MIN_REFLECTION_GRID)
                    <= own.shape.reflection_grid(MIN_REFLECTION_GRID)
            );
            let narrowed = fitted.shape != own.shape;
            for mu in [1.0f32, 0.85, 0.7, 0.5] {
                let (i, _) = view_bin(mu);
                if mu < 1.0 {
                    assert!(
                        (0.01..0.45).contains(&fitted.lobe_tilt[i]),
                        "{m:?} at {mu}: {}",
                        fitted.lobe_tilt[i]
                    );
                }
                let (e_fitted, e_own) = (
                    error_of(&fitted, &m, mu, texel),
                    error_of(&own, &m, mu, texel),
                );
                if mu >= 0.85 && narrowed {
                    // Near the normal, where the own lobe is (nearly) exact, the narrower one
                    // stays close (the plastic at 0.85: 0.066 against 0.060).
                    assert!(
                        e_fitted <= e_own + 0.02,
                        "{m:?} at {mu}: fitted {e_fitted:.4}, own lobe {e_own:.4}"
                    );
                    continue;
                }
                // Broad lobes gain little at middle elevations (GGX α 0.5 at 0.5: under 1%).
                let gain = if mu == 0.7 { 0.96 } else { 1.0 };
                assert!(
                    e_fitted < gain * e_own || (mu == 1.0 && e_fitted <= e_own),
                    "{m:?} at {mu}: fitted {e_fitted:.4}, own lobe {e_own:.4}"
                );
            }
        }
        let phong = ReflectionBrdf::new(&phong(30.0));
        assert_eq!(phong.shape, LobeShape::Phong { exponent: 30.0 });
        assert!(phong.lobe_tilt.iter().all(|&t| t == 0.0));
        let n = Vec3::new(0.3, 0.9, 0.1).normalize();
        let wo = Vec3::new(0.8, 0.4, -0.3).normalize();
        let mu = n.dot(wo);
        assert_eq!(leaned_mirror(n, wo, mu, 0.0), 2.0 * mu * n - wo);
        let a = leaned_mirror(n, wo, mu, 0.2);
        assert!((a.length() - 1.0).abs() < 1e-5);
        assert!(a.dot(n.cross(wo)).abs() < 1e-5, "in the plane of n and wo");
        assert!((a.dot(n).acos() - (mu.acos() + 0.2)).abs() < 1e-4);
        assert_eq!(leaned_mirror(n, n, 1.0, 0.2), n, "normal incidence keeps r");
    }

    /// The table the docs quote: the reflection parameterization's error against the true BRDF
    /// under a light one 6×32×32 texel across, by view elevation; bounded where it is small.
    #[test]
    fn parameterization_error_by_view_elevation() {
        let texel = 0.5 * std::f32::consts::FRAC_PI_2 / 32.0;
        let mut table = String::new();
        for (name, m) in [
            ("ggx 0.05", ggx(0.05)),
            ("ggx 0.1", ggx(0.1)),
            ("ggx 0.2", ggx(0.2)),
            ("ggx 0.4", ggx(0.4)),
            ("ggx 0.8", ggx(0.8)),
            ("rough_plastic 0.2", plastic(0.2)),
            ("phong 30", phong(30.0)),
        ] {
            let errors: Vec<f64> = [1.0f32, 0.7, 0.4, 0.15]
                .iter()
                .map(|&mu| parameterization_error(&m, mu, texel))
                .collect();
            table += &format!(
                "{name:18} {:?}\n",
                errors.iter().map(|e| format!("{e:.4}")).collect::<Vec<_>>()
            );
            assert!(errors[0] < 0.1, "{name} at normal incidence: {errors:?}");
            assert!(
                errors.iter().all(|e| e.is_finite() && *e < 1.0),
                "{name}: {errors:?}"
            );
        }
        eprintln!("{table}");
    }
}

#[cfg(test)]
mod grid_tests {
    use super::*;

    /// Recolouring the neutral parameterization gives what integrating the coloured material
    /// gives.
    #[test]
    fn recoloured_parameterizations_equal_integrated_ones() {
        let materials = [
            Material::Lambertian {
                albedo: [0.7, 0.2, 0.1],
            },
            Material::Phong {
                exponent: 40.0,
                specular_reflectance: [0.3, 0.5, 0.2],
                diffuse_reflectance: [0.4, 0.1, 0.6],
            },
            Material::RoughConductor {
                alpha: 0.3,
                specular_reflectance: [0.9, 0.6, 0.4],
                eta: Some([0.2, 0.9, 1.1]),
                k: Some([3.9, 2.4, 2.2]),
            },
            Material::RoughPlastic {
                alpha: 0.2,
                int_ior: 1.49,
                diffuse_reflectance: 0.6,
                specular_reflectance: 0.7,
            },
        ];
        for m in &materials {
            let direct = ReflectionBrdf::new(m);
            let recoloured =
                ReflectionBrdf::recoloured(&ReflectionBrdf::new(&ReflectionBrdf::neutral(m)), m);
            assert_eq!(direct.shape, recoloured.shape);
            for (a, b) in direct
                .lobe_scale
                .iter()
                .chain(&direct.diffuse)
                .zip(recoloured.lobe_scale.iter().chain(&recoloured.diffuse))
            {
                for c in 0..3 {
                    assert!(
                        (a[c] - b[c]).abs() <= 1e-5 * a[c].abs().max(1e-3),
                        "{m:?}: {a:?} vs {b:?}"
                    );
                }
            }
        }
    }

    /// Half widths match the closed forms, and narrower lobes get finer grids.
    #[test]
    fn reflection_grids_follow_the_lobe_width() {
        // cos^s θ = 1/2 at θ = acos(2^(-1/s)).
        for s in [10.0f32, 30.0, 200.0] {
            let expected = 0.5f32.powf(1.0 / s).acos();
            let got = LobeShape::Phong { exponent: s }.half_width();
            assert!(
                (got - expected).abs() < 1e-4,
                "phong {s}: {got} vs {expected}"
            );
        }
        let grid = |shape: LobeShape| shape.reflection_grid(16);
        assert_eq!(grid(LobeShape::Phong { exponent: 1.0 }), 16);
        assert_eq!(grid(LobeShape::Phong { exponent: 30.0 }), 32);
        assert_eq!(grid(LobeShape::Phong { exponent: 200.0 }), 64);
        let ggx = |alpha| LobeShape::Ggx {
            alpha,
            coat_eta: None,
        };
        assert!(grid(ggx(0.05)) > grid(ggx(0.5)));
        assert_eq!(grid(ggx(1.0)), 16);
        assert_eq!(
            [0.05, 0.1, 0.2, 0.4].map(|a| grid(ggx(a))),
            [32, 32, 16, 16]
        );
    }
}
