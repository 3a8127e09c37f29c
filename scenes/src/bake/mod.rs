//! The precompute baker every mode shares: ray-traced light transport for vertex or pixel
//! receivers, as texel-domain rows that each mode's bake turns into its own data.
//!
//! For receiver `r` and cubemap texel `t` the baker estimates the texel-domain transport
//! `T_rt = ∫_texel f(ω, ω_o) V(x, ω) max(0, n·ω) dω` with `samples_per_texel` jittered (stratified
//! where the count is a square) directions in the texel. Visibility uses first-hit-and-stop shadow
//! rays; with `bounces > 0` closest-hit rays instead, whose hits gather the hit surface's own transport
//! (diffuse interreflection, Sloan 2002's gather, in the texel domain). The wavelet mode
//! ([`crate::wavelet::bake`]) then transforms each row to Haar, truncates and quantizes it into a
//! [`crate::transport::SparseTransport`].
//!
//! * **Vertex receivers** shade every material as Lambertian with its
//!   [`crate::brdf::Material::diffuse_albedo`] (view-independent).
//! * **Pixel receivers** average `pixel_samples` camera rays over the pixel square (a box filter) and
//!   include the full BRDF towards the camera, so glossy materials work for that fixed view.
//!
//! # Colour
//! The scalar transport holds the receiver material's mean albedo; the receiver's RGB tint is the
//! albedo's chromaticity (albedo / mean albedo), so direct light is exact in colour. Light that
//! bounced takes the colour of every surface it met: with `bounces > 0` in a scene with a non-grey
//! surface, channel `c` of the bounced light is propagated on its own,
//! `B_c(r) = tint_c(r) Σ_y g_ry (tint_c(y) D(y) + B_c(y))` (`g_ry` the gather weights, `D` the scalar
//! direct transport), and stored as the RGB [`crate::wavelet::WaveletTransportFile::indirect`]
//! matrix; in a grey scene the channels are equal and the bounced light is folded into the scalar
//! transport.
//!
//! Results are deterministic for a fixed seed, whatever the thread count.

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use glam::{Vec3, Vec3A};
use indicatif::ProgressBar;
use obvhs::cwbvh::builder::build_cwbvh_from_tris;
use obvhs::cwbvh::CwBvh;
use obvhs::ray::{Ray, RayHit};
use obvhs::triangle::Triangle;
use obvhs::BvhBuildParams;
use protocol::{haar, Camera, CubemapLayout};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::brdf::Brdf;
use crate::mesh::Scene;
use crate::transport::{Quantization, ReceiverGeometry, ReceiverKind, TransportMeta, Truncation};

/// Everything that controls a bake. Recorded in the transport file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BakeSettings {
    /// Cubemap face resolution N of the lighting basis.
    pub resolution: u32,
    /// Jittered directions per (receiver, texel).
    pub samples_per_texel: u32,
    /// Camera rays per pixel (pixel receivers only).
    pub pixel_samples: u32,
    /// Diffuse interreflection bounces (0: direct lighting only).
    pub bounces: u32,
    /// Random seed.
    pub seed: u64,
    /// Which Haar coefficients of each row are kept.
    pub truncation: Truncation,
    /// Which Haar coefficients of each channel's row of the RGB indirect matrix (bounced light off
    /// coloured surfaces) are kept; `None`: the same as `truncation`. Bounced light is smooth, so a
    /// coarser rule here costs little accuracy and saves frame time.
    #[serde(default)]
    pub indirect_truncation: Option<Truncation>,
    /// How kept values are stored.
    pub quantization: Quantization,
    /// Receivers per transport block (≤ 65,536).
    pub block_size: u32,
    /// Vertex receivers: refine the mesh where neighbouring vertices' transport differs, up to this
    /// many vertices in all (the wavelet mode's refinement); `None` bakes the scene's own vertices.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub adaptive_vertices: Option<u32>,
}

impl Default for BakeSettings {
    fn default() -> Self {
        Self {
            resolution: 32,
            samples_per_texel: 2,
            pixel_samples: 4,
            bounces: 0,
            seed: 1,
            truncation: Truncation::Threshold(1e-6),
            indirect_truncation: None,
            quantization: Quantization::I16,
            block_size: 4096,
            adaptive_vertices: None,
        }
    }
}

/// Which receivers to bake.
#[derive(Clone, Debug, PartialEq)]
pub enum ReceiverSpec {
    /// Every vertex of the scene mesh.
    Vertices,
    /// Every pixel of this camera.
    Pixels(Camera),
}

impl ReceiverSpec {
    /// How many receivers this spec has in `scene`.
    pub fn receiver_count(&self, scene: &Scene) -> usize {
        match self {
            ReceiverSpec::Vertices => scene.mesh.positions.len(),
            ReceiverSpec::Pixels(c) => (c.width * c.height) as usize,
        }
    }
}

/// Why a bake was refused.
#[derive(Debug, thiserror::Error)]
pub enum BakeError {
    /// A setting is out of range.
    #[error("invalid bake settings: {0}")]
    Settings(String),
    /// Interreflection would need more memory than the machine has available.
    #[error("interreflection needs {needed_mib} MiB of dense vertex rows ({vertices} vertices × {texels} texels), more than the {available_mib} MiB available; lower --resolution, the vertex count or --bounces")]
    TooLarge {
        needed_mib: u64,
        available_mib: u64,
        vertices: usize,
        texels: usize,
    },
}

/// Bytes of dense vertex rows interreflection holds at its peak: every vertex's direct row, and
/// the propagation's working rows (three per channel pass; the pixel kernel of a coloured scene
/// keeps each channel's vertex light, too). Zero without bounces.
pub fn interreflection_bytes(scene: &Scene, spec: &ReceiverSpec, settings: &BakeSettings) -> u64 {
    if settings.bounces == 0 {
        return 0;
    }
    let rows: u64 = match (spec, bakes_coloured_interreflection(scene, settings)) {
        (ReceiverSpec::Pixels(_), true) => 6,
        _ => 4,
    };
    let texels = 6 * (settings.resolution as u64).pow(2);
    rows * scene.mesh.positions.len() as u64 * texels * 4
}

/// `MemAvailable` of /proc/meminfo, bytes (`None` where there is no such file).
fn available_memory() -> Option<u64> {
    let info = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = info.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

impl BakeSettings {
    /// Checks every setting's range.
    pub fn validate(&self) -> Result<CubemapLayout, BakeError> {
        let layout =
            CubemapLayout::new(self.resolution).map_err(|e| BakeError::Settings(e.to_string()))?;
        let check = |ok: bool, msg: &str| {
            if ok {
                Ok(())
            } else {
                Err(BakeError::Settings(msg.into()))
            }
        };
        check(
            (1..=1024).contains(&self.samples_per_texel),
            "samples_per_texel must be 1..=1024",
        )?;
        check(
            (1..=256).contains(&self.pixel_samples),
            "pixel_samples must be 1..=256",
        )?;
        check(self.bounces <= 8, "bounces must be at most 8")?;
        check(
            (1..=crate::transport::MAX_BLOCK).contains(&self.block_size),
            "block_size must be 1..=65536",
        )?;
        check(
            self.adaptive_vertices.is_none() || self.bounces == 0,
            "adaptive vertices bake direct light only: drop bounces or adaptive_vertices",
        )?;
        check(
            self.adaptive_vertices.is_none_or(|n| n <= 16_000_000),
            "adaptive_vertices must be at most 16,000,000",
        )?;
        Ok(layout)
    }
}

/// Texel-domain transport rows before the Haar transform: the brute-force reference's input.
#[derive(Clone, Debug)]
pub struct TexelTransport {
    /// Basis layout.
    pub layout: CubemapLayout,
    /// `receivers × 6N²` values, row-major (`rows[r · 6N² + t]`), sr⁻¹·sr = unitless.
    pub rows: Vec<f32>,
    /// Per receiver RGB tint.
    pub tints: Vec<[f32; 3]>,
    /// Bounced light off coloured surfaces (see the module documentation), untinted:
    /// `receivers × 3 × 6N²` values (`indirect[(r · 3 + c) · 6N² + t]`); `None` when the bake folds
    /// all light into `rows`.
    pub indirect: Option<Vec<f32>>,
    /// Pixel receivers: per pixel, the fraction of its camera rays that hit a surface (its rows
    /// are premultiplied by it); `None` for vertex receivers.
    pub coverage: Option<Vec<f32>>,
}

impl TexelTransport {
    /// Number of receivers.
    pub fn receivers(&self) -> usize {
        self.tints.len()
    }
    /// Row of receiver `r`.
    pub fn row(&self, r: usize) -> &[f32] {
        let n = self.layout.texel_count();
        &self.rows[r * n..(r + 1) * n]
    }
}

/// Ray casting against the scene (obvhs CWBVH).
pub struct Tracer {
    bvh: CwBvh,
    tris: Vec<Triangle>,
    /// Ray origin offset, world units.
    pub epsilon: f32,
}

/// A closest hit.
#[derive(Clone, Copy, Debug)]
pub struct Hit {
    /// Triangle index in the scene mesh.
    pub triangle: u32,
    /// Distance along the (unit) ray.
    pub t: f32,
}

impl Tracer {
    /// Builds the BVH over the scene's triangles.
    pub fn new(scene: &Scene) -> Self {
        let m = &scene.mesh;
        let tris: Vec<Triangle> = m
            .triangles
            .iter()
            .map(|t| Triangle {
                v0: Vec3A::from(m.positions[t[0] as usize]),
                v1: Vec3A::from(m.positions[t[1] as usize]),
                v2: Vec3A::from(m.positions[t[2] as usize]),
            })
            .collect();
        let bvh = build_cwbvh_from_tris(
            &tris,
            BvhBuildParams::medium_build(),
            &mut std::time::Duration::default(),
        );
        let (lo, hi) = m.positions.iter().fold(
            (Vec3::splat(f32::MAX), Vec3::splat(f32::MIN)),
            |(a, b), &p| (a.min(p), b.max(p)),
        );
        let diag = (hi - lo).length().max(1e-3);
        Self {
            bvh,
            tris,
            epsilon: 1e-4 * diag,
        }
    }

    /// True when the ray from `origin` along `dir` (unit) hits nothing beyond `epsilon`.
    #[inline]
    pub fn unoccluded(&self, origin: Vec3, dir: Vec3) -> bool {
        let ray = Ray::new(
            Vec3A::from(origin),
            Vec3A::from(dir),
            self.epsilon,
            f32::INFINITY,
        );
        self.bvh.ray_traverse_miss(ray, |r, id| {
            self.tris[self.bvh.primitive_indices[id] as usize].intersect(r)
        })
    }

    /// The closest hit beyond `epsilon`, if any.
    #[inline]
    pub fn closest(&self, origin: Vec3, dir: Vec3) -> Option<Hit> {
        let ray = Ray::new(
            Vec3A::from(origin),
            Vec3A::from(dir),
            self.epsilon,
            f32::INFINITY,
        );
        let mut hit = RayHit::none();
        if self.bvh.ray_traverse(ray, &mut hit, |r, id| {
            self.tris[self.bvh.primitive_indices[id] as usize].intersect(r)
        }) {
            Some(Hit {
                triangle: self.bvh.primitive_indices[hit.primitive_id as usize],
                t: hit.t,
            })
        } else {
            None
        }
    }

    /// Triangles in the BVH.
    pub fn triangle_count(&self) -> usize {
        self.tris.len()
    }
}

/// A point a receiver is shaded at.
#[derive(Clone, Copy, Debug)]
pub(crate) struct ShadingPoint {
    pub(crate) position: Vec3,
    pub(crate) normal: Vec3,
    /// Geometric normal (ray offsets).
    pub(crate) offset_normal: Vec3,
    /// Towards the viewer (pixel receivers), or `None` for view-independent diffuse.
    pub(crate) wo: Option<Vec3>,
    pub(crate) material: u16,
}

/// Barycentric coordinates of `p` in triangle `tri`.
fn barycentric(scene: &Scene, tri: u32, p: Vec3) -> [f32; 3] {
    let t = scene.mesh.triangles[tri as usize];
    let [a, b, c] = t.map(|i| scene.mesh.positions[i as usize]);
    let (v0, v1, v2) = (b - a, c - a, p - a);
    let (d00, d01, d11, d20, d21) = (v0.dot(v0), v0.dot(v1), v1.dot(v1), v2.dot(v0), v2.dot(v1));
    let den = d00 * d11 - d01 * d01;
    if den.abs() < 1e-30 {
        return [1.0, 0.0, 0.0];
    }
    let v = ((d11 * d20 - d01 * d21) / den).clamp(0.0, 1.0);
    let w = ((d00 * d21 - d01 * d20) / den).clamp(0.0, 1.0 - v);
    [1.0 - v - w, v, w]
}

/// An RGB reflectance factor split into `(mean, chromaticity)`: the mean is folded into the scalar
/// transport, the chromaticity is the receiver's tint (`mean · tint = rgb`).
pub(crate) fn split_colour(rgb: [f32; 3]) -> (f32, [f32; 3]) {
    let mean = (rgb[0] + rgb[1] + rgb[2]) / 3.0;
    if mean > 0.0 {
        (mean, rgb.map(|a| a / mean))
    } else {
        (0.0, [1.0; 3])
    }
}

/// Whether an RGB tint changes the colour of light (its channels differ).
fn is_coloured(tint: [f32; 3]) -> bool {
    tint[0] != tint[1] || tint[1] != tint[2]
}

/// Per vertex: the tint of its material's diffuse albedo (vertex receivers, interreflection).
fn vertex_tints(scene: &Scene) -> Vec<[f32; 3]> {
    let per_material: Vec<[f32; 3]> = scene
        .materials
        .iter()
        .map(|(_, m)| split_colour(m.diffuse_albedo()).1)
        .collect();
    scene
        .mesh
        .vertex_material
        .iter()
        .map(|&m| per_material[m as usize])
        .collect()
}

/// Whether a bake with these settings stores the RGB indirect matrix: interreflection in a scene
/// with a coloured diffuse surface.
pub fn bakes_coloured_interreflection(scene: &Scene, settings: &BakeSettings) -> bool {
    settings.bounces > 0
        && scene
            .materials
            .iter()
            .any(|(_, m)| is_coloured(split_colour(m.diffuse_albedo()).1))
}

pub(crate) struct Context<'a> {
    scene: &'a Scene,
    pub(crate) tracer: &'a Tracer,
    layout: CubemapLayout,
    settings: &'a BakeSettings,
    /// A texel's area in face coordinates, `(2/N)²`.
    face_area: f64,
    /// Per material: BRDF for pixel receivers, and the scalar factors folded into the transport of
    /// vertex (diffuse albedo) and pixel receivers ([`crate::brdf::Material::tint`]).
    brdfs: Vec<Brdf>,
    pub(crate) vertex_factors: Vec<f32>,
    pixel_factors: Vec<f32>,
    /// `cos` below which a whole texel is below the horizon.
    horizon: f32,
    /// Rays traced so far (shadow, closest-hit and camera rays).
    pub(crate) rays: AtomicU64,
}

/// Sparse weights of hits on scene vertices, for the interreflection gather.
pub(crate) type GatherRow = Vec<(u32, f32)>;

impl Context<'_> {
    pub(crate) fn new<'a>(
        scene: &'a Scene,
        tracer: &'a Tracer,
        layout: CubemapLayout,
        settings: &'a BakeSettings,
    ) -> Context<'a> {
        Context {
            scene,
            tracer,
            layout,
            settings,
            face_area: (2.0 / layout.resolution() as f64).powi(2),
            brdfs: scene.materials.iter().map(|(_, m)| Brdf::new(m)).collect(),
            vertex_factors: scene
                .materials
                .iter()
                .map(|(_, m)| split_colour(m.diffuse_albedo()).0)
                .collect(),
            pixel_factors: scene
                .materials
                .iter()
                .map(|(_, m)| split_colour(m.tint()).0)
                .collect(),
            horizon: -2.0 / layout.resolution() as f32,
            rays: AtomicU64::new(0),
        }
    }

    /// The scalar BRDF of a shading point (the material's scalar factor included).
    #[inline]
    fn brdf(&self, p: &ShadingPoint, wi: Vec3) -> f32 {
        match p.wo {
            None => {
                if p.normal.dot(wi) <= 0.0 {
                    0.0
                } else {
                    self.vertex_factors[p.material as usize] * std::f32::consts::FRAC_1_PI
                }
            }
            Some(wo) => {
                self.pixel_factors[p.material as usize]
                    * self.brdfs[p.material as usize].eval(p.normal, wi, wo)
            }
        }
    }

    /// Visits every sample direction of a receiver's texel-domain row in the order, and with the
    /// random stream, of [`Self::trace_row`]: `(texel, shading point, direction, weight)`. Samples
    /// are stratified uniformly in the texel's face coordinates, and each weighs the solid-angle
    /// density there times the texel's face area over its samples (sr): the weights' expectation
    /// is the texel's solid angle, and the row an unbiased estimate of `∫_texel f V cos dω`.
    /// `points` are the receiver's shading points, used
    /// in turn (`None`, a camera ray that missed, skips its samples); texels wholly below every
    /// point's horizon are skipped without drawing samples.
    pub(crate) fn for_each_sample(
        &self,
        points: &[Option<ShadingPoint>],
        rng: &mut Pcg64Mcg,
        mut visit: impl FnMut(usize, &ShadingPoint, Vec3, f32),
    ) {
        let spt = self.settings.samples_per_texel;
        let np = points.len();
        let mut k = 0usize;
        for t in 0..self.layout.texel_count() {
            let centre = self.layout.texel_direction(t);
            if points
                .iter()
                .flatten()
                .all(|p| p.normal.dot(centre) < self.horizon)
            {
                continue;
            }
            let (face, fs, ft) = self.layout.texel_coords(t);
            for s in 0..spt {
                let (u, v) = stratified_sample(s, spt, rng);
                let p = points[k % np];
                k += 1;
                let Some(p) = p else { continue };
                // Uniform in face coordinates, so each sample weighs the solid angle its share
                // of the texel's face area covers there: the estimate of ∫_texel … dω is unbiased.
                let (a, b) = self.layout.face_coords(fs, ft, u as f64, v as f64);
                let w = CubemapLayout::solid_angle_density(a, b) * self.face_area / spt as f64;
                let d = face.direction(a, b);
                let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                let dir = Vec3::new(
                    (d[0] / len) as f32,
                    (d[1] / len) as f32,
                    (d[2] / len) as f32,
                );
                visit(t, &p, dir, w as f32);
            }
        }
    }

    /// The ray origin of a shading point (offset along its geometric normal).
    #[inline]
    pub(crate) fn ray_origin(&self, p: &ShadingPoint) -> Vec3 {
        p.position + p.offset_normal * self.tracer.epsilon
    }

    /// Direct texel-domain row of one receiver (`points`: its shading points; `None` for a camera ray
    /// that missed), plus the interreflection gather weights when `gather` is set.
    pub(crate) fn trace_row(
        &self,
        points: &[Option<ShadingPoint>],
        rng: &mut Pcg64Mcg,
        row: &mut [f32],
        gather: bool,
    ) -> GatherRow {
        row.fill(0.0);
        let mut hits: HashMap<u32, f32> = HashMap::new();
        let mut rays = 0u64;
        if points.iter().all(|p| p.is_none()) {
            return Vec::new();
        }
        self.for_each_sample(points, rng, |t, p, dir, w| {
            let f = self.brdf(p, dir);
            if f == 0.0 {
                return;
            }
            let weight = f * p.normal.dot(dir) * w;
            let origin = self.ray_origin(p);
            rays += 1;
            if gather {
                match self.tracer.closest(origin, dir) {
                    None => row[t] += weight,
                    // One-sided surfaces are black from behind: a back-face hit only occludes.
                    Some(hit) if self.back_facing(hit.triangle, dir) => {}
                    Some(hit) => {
                        let x = origin + dir * hit.t;
                        let bary = barycentric(self.scene, hit.triangle, x);
                        let tri = self.scene.mesh.triangles[hit.triangle as usize];
                        for (vi, b) in tri.iter().zip(bary) {
                            *hits.entry(*vi).or_default() += weight * b;
                        }
                    }
                }
            } else if self.tracer.unoccluded(origin, dir) {
                row[t] += weight;
            }
        });
        self.rays.fetch_add(rays, Ordering::Relaxed);
        let mut g: GatherRow = hits.into_iter().collect();
        g.sort_unstable_by_key(|e| e.0);
        g
    }

    /// Whether a ray along `dir` meets triangle `tri` from behind (against its winding normal).
    fn back_facing(&self, tri: u32, dir: Vec3) -> bool {
        let m = &self.scene.mesh;
        let [a, b, c] = m.triangles[tri as usize].map(|v| m.positions[v as usize]);
        (b - a).cross(c - a).dot(dir) > 0.0
    }

    pub(crate) fn vertex_point(&self, v: usize) -> ShadingPoint {
        let m = &self.scene.mesh;
        ShadingPoint {
            position: m.positions[v],
            normal: m.normals[v],
            offset_normal: m.normals[v],
            wo: None,
            material: m.vertex_material[v],
        }
    }

    /// Camera-ray shading points of pixel `(i, j)`, stratified over the pixel square.
    fn pixel_points(
        &self,
        camera: &Camera,
        frame: &protocol::camera::CameraFrame,
        i: u32,
        j: u32,
        rng: &mut Pcg64Mcg,
    ) -> Vec<Option<ShadingPoint>> {
        let n = self.settings.pixel_samples;
        self.rays.fetch_add(n as u64, Ordering::Relaxed);
        (0..n)
            .map(|s| {
                let (x, y) = stratified_sample(s, n, rng);
                let d = camera.ray_direction(frame, i as f32 + x, j as f32 + y);
                let hit = self.tracer.closest(frame.origin, d)?;
                let m = &self.scene.mesh;
                let p = frame.origin + d * hit.t;
                let tri = m.triangles[hit.triangle as usize];
                let bary = barycentric(self.scene, hit.triangle, p);
                let [a, b, c] = tri.map(|v| m.positions[v as usize]);
                let geo = (b - a).cross(c - a).normalize_or_zero();
                let shading = (m.normals[tri[0] as usize] * bary[0]
                    + m.normals[tri[1] as usize] * bary[1]
                    + m.normals[tri[2] as usize] * bary[2])
                    .normalize_or(geo);
                Some(ShadingPoint {
                    position: p,
                    normal: shading,
                    offset_normal: geo,
                    wo: Some(-d),
                    material: m.triangle_material[hit.triangle as usize],
                })
            })
            .collect()
    }
}

/// Sample `s` of `n` in the unit square: jittered in a √n × √n grid when `n` is a square, uniform
/// otherwise.
fn stratified_sample(s: u32, n: u32, rng: &mut Pcg64Mcg) -> (f32, f32) {
    let strata = (n as f32).sqrt().round() as u32;
    if strata * strata == n {
        let (jx, jy): (f32, f32) = (rng.gen(), rng.gen());
        (
            ((s % strata) as f32 + jx) / strata as f32,
            ((s / strata) as f32 + jy) / strata as f32,
        )
    } else {
        (rng.gen(), rng.gen())
    }
}

/// The checks every direct-light vertex bake of a mode makes (the triple-product and in–out
/// modes'): `vertices` within the scene's, no bounces (`light` says what the mode bakes), no
/// adaptive refinement; the basis on success.
pub(crate) fn check_direct_vertex_bake(
    scene: &Scene,
    settings: &BakeSettings,
    vertices: &std::ops::Range<usize>,
    mode: &str,
    light: &str,
) -> Result<CubemapLayout, BakeError> {
    let layout = settings.validate()?;
    let count = scene.mesh.positions.len();
    if vertices.start > vertices.end || vertices.end > count {
        return Err(BakeError::Settings(format!(
            "vertices {}..{} outside the scene's {count}",
            vertices.start, vertices.end
        )));
    }
    if settings.bounces > 0 {
        return Err(BakeError::Settings(format!(
            "the {mode} mode bakes {light} only: bounces must be 0"
        )));
    }
    if settings.adaptive_vertices.is_some() {
        return Err(BakeError::Settings(format!(
            "adaptive vertices are not available for the {mode} mode"
        )));
    }
    Ok(layout)
}

pub(crate) fn receiver_rng(seed: u64, stream: u64, r: usize) -> Pcg64Mcg {
    let mix = seed
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add(stream.wrapping_mul(0xD1B5_4A32_D192_ED03))
        .wrapping_add((r as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F));
    Pcg64Mcg::seed_from_u64(mix)
}

/// Where [`trace_rows`] hands finished texel-domain rows, in parallel and in no particular order.
pub(crate) struct RowSinks<'a> {
    /// `(receiver, row)`: the scalar transport (the receiver's tint applies at relighting).
    pub(crate) direct: &'a (dyn Fn(usize, &[f32]) + Sync),
    /// `(receiver, channel, row)`: one channel of the bounced light off coloured surfaces, untinted.
    pub(crate) indirect: &'a (dyn Fn(usize, usize, &[f32]) + Sync),
}

/// `out += Σ_y w_y · rows[y]` over a gather row (dense rows of `texels`).
fn add_gathered(out: &mut [f32], gather: &GatherRow, rows: &[f32]) {
    let texels = out.len();
    for &(y, w) in gather {
        for (o, &p) in out
            .iter_mut()
            .zip(&rows[y as usize * texels..(y as usize + 1) * texels])
        {
            *o += w * p;
        }
    }
}

/// One channel's light at every vertex after up to `bounces` bounces, dense rows: with
/// `P_0 = tint ⊙ direct` and `P_k+1 = tint ⊙ (G P_k)` (G the gather weights), the sum of `P_1` to
/// `P_bounces`, plus `P_0` when `with_direct`.
fn propagate(
    direct: &[f32],
    gathers: &[GatherRow],
    tint: &(dyn Fn(usize) -> f32 + Sync),
    bounces: u32,
    with_direct: bool,
) -> Vec<f32> {
    let texels = direct.len() / gathers.len().max(1);
    let mut previous: Vec<f32> = direct
        .par_chunks(texels)
        .enumerate()
        .flat_map_iter(|(v, row)| {
            let t = tint(v);
            row.iter().map(move |x| x * t)
        })
        .collect();
    let mut total = if with_direct {
        previous.clone()
    } else {
        vec![0f32; direct.len()]
    };
    for _ in 0..bounces {
        let mut next = vec![0f32; direct.len()];
        next.par_chunks_mut(texels)
            .zip(gathers)
            .enumerate()
            .for_each(|(v, (row, g))| {
                add_gathered(row, g, &previous);
                let t = tint(v);
                row.iter_mut().for_each(|x| *x *= t);
            });
        total.par_iter_mut().zip(&next).for_each(|(t, n)| *t += n);
        previous = next;
    }
    total
}

/// What [`trace_rows`] found besides the rows.
pub(crate) struct TracedRows {
    /// The receivers' tints.
    pub(crate) tints: Vec<[f32; 3]>,
    /// Rays traced.
    pub(crate) rays: u64,
    /// Of those, the rays of the vertex pre-pass that pixel receivers with interreflection need
    /// whatever their range (0 otherwise).
    pub(crate) shared_rays: u64,
    /// Whether indirect rows were emitted (see [`bakes_coloured_interreflection`]).
    pub(crate) coloured: bool,
    /// Pixel receivers: the fraction of each pixel's camera rays that hit a surface.
    pub(crate) coverage: Option<Vec<f32>>,
}

/// Computes the texel-domain rows (direct plus `bounces` of interreflection) of the receivers in
/// `receivers` and hands them to `sinks` (by global receiver index). Each receiver's rows depend
/// only on the seed and its index, so any range gives the rows a whole bake gives its receivers;
/// vertex receivers with interreflection need every vertex's direct rows and take the whole range
/// only ([`bake_range`] refuses others).
pub(crate) fn trace_rows(
    scene: &Scene,
    spec: &ReceiverSpec,
    settings: &BakeSettings,
    layout: CubemapLayout,
    receivers: std::ops::Range<usize>,
    progress: &ProgressBar,
    sinks: &RowSinks,
) -> TracedRows {
    let tracer = Tracer::new(scene);
    let ctx = Context::new(scene, &tracer, layout, settings);
    let texels = layout.texel_count();
    let mesh = &scene.mesh;
    let gather = settings.bounces > 0;
    let coloured = bakes_coloured_interreflection(scene, settings);
    let vertex_tints = vertex_tints(scene);
    let grey = |_: usize| 1.0;

    // Direct rows (dense) and gather weights of every vertex: interreflection needs both, for either
    // receiver kind.
    let vertex_direct = |progress: &ProgressBar| -> (Vec<f32>, Vec<GatherRow>) {
        let mut direct = vec![0f32; mesh.positions.len() * texels];
        let gathers = direct
            .par_chunks_mut(texels)
            .enumerate()
            .map(|(v, row)| {
                let mut rng = receiver_rng(settings.seed, 1, v);
                let g = ctx.trace_row(&[Some(ctx.vertex_point(v))], &mut rng, row, true);
                progress.inc(1);
                g
            })
            .collect();
        (direct, gathers)
    };

    match spec {
        ReceiverSpec::Vertices => {
            progress.set_length(receivers.len() as u64);
            if !gather {
                receivers.clone().into_par_iter().for_each_init(
                    || vec![0f32; texels],
                    |row, v| {
                        let mut rng = receiver_rng(settings.seed, 1, v);
                        ctx.trace_row(&[Some(ctx.vertex_point(v))], &mut rng, row, false);
                        (sinks.direct)(v, row);
                        progress.inc(1);
                    },
                );
            } else if !coloured {
                let (direct, gathers) = vertex_direct(progress);
                let total = propagate(&direct, &gathers, &grey, settings.bounces, true);
                total
                    .par_chunks(texels)
                    .enumerate()
                    .for_each(|(v, row)| (sinks.direct)(v, row));
            } else {
                let (direct, gathers) = vertex_direct(progress);
                direct
                    .par_chunks(texels)
                    .enumerate()
                    .for_each(|(v, row)| (sinks.direct)(v, row));
                for c in 0..3 {
                    let tint = |v: usize| vertex_tints[v][c];
                    let bounced = propagate(&direct, &gathers, &tint, settings.bounces, false);
                    bounced
                        .par_chunks(texels)
                        .enumerate()
                        .for_each(|(v, row)| (sinks.indirect)(v, c, row));
                }
            }
            TracedRows {
                tints: vertex_tints[receivers].to_vec(),
                rays: ctx.rays.load(Ordering::Relaxed),
                shared_rays: 0,
                coloured,
                coverage: None,
            }
        }
        ReceiverSpec::Pixels(camera) => {
            let frame = camera.frame();
            let n = receivers.len();
            // Per channel (one when grey): the light leaving every vertex, bounces − 1 deep.
            let vertex_light: Vec<Vec<f32>> = if gather {
                progress.set_length((n + mesh.positions.len()) as u64);
                let (direct, gathers) = vertex_direct(progress);
                let b = settings.bounces - 1;
                if coloured {
                    (0..3)
                        .map(|c| propagate(&direct, &gathers, &|v| vertex_tints[v][c], b, true))
                        .collect()
                } else {
                    vec![propagate(&direct, &gathers, &grey, b, true)]
                }
            } else {
                progress.set_length(n as u64);
                Vec::new()
            };
            let shared_rays = ctx.rays.load(Ordering::Relaxed);
            let tint_of = |mat: u16| split_colour(scene.materials[mat as usize].1.tint()).1;
            let per_pixel: Vec<([f32; 3], f32)> = receivers
                .into_par_iter()
                .map_init(
                    || (vec![0f32; texels], vec![0f32; texels]),
                    |(row, bounced), p| {
                        let mut rng = receiver_rng(settings.seed, 2, p);
                        let (i, j) = (p as u32 % camera.width, p as u32 / camera.width);
                        let points = ctx.pixel_points(camera, &frame, i, j, &mut rng);
                        let g = ctx.trace_row(&points, &mut rng, row, gather);
                        let tint = points
                            .iter()
                            .flatten()
                            .next()
                            .map(|s| tint_of(s.material))
                            .unwrap_or([1.0; 3]);
                        match &vertex_light[..] {
                            [] => {}
                            [grey] => add_gathered(row, &g, grey),
                            channels => {
                                for (c, light) in channels.iter().enumerate() {
                                    bounced.fill(0.0);
                                    add_gathered(bounced, &g, light);
                                    bounced.iter_mut().for_each(|x| *x *= tint[c]);
                                    (sinks.indirect)(p, c, bounced);
                                }
                            }
                        }
                        (sinks.direct)(p, row);
                        progress.inc(1);
                        let hits = points.iter().flatten().count();
                        (tint, hits as f32 / points.len() as f32)
                    },
                )
                .collect();
            let (tints, coverage) = per_pixel.into_iter().unzip();
            TracedRows {
                tints,
                rays: ctx.rays.load(Ordering::Relaxed),
                shared_rays,
                coloured,
                coverage: Some(coverage),
            }
        }
    }
}

/// Bakes texel-domain rows, untransformed and untruncated (memory: receivers × 6N² floats). The
/// brute-force reference evaluates these directly.
pub fn bake_texel_rows(
    scene: &Scene,
    spec: &ReceiverSpec,
    settings: &BakeSettings,
) -> Result<TexelTransport, BakeError> {
    let layout = settings.validate()?;
    let texels = layout.texel_count();
    let count = spec.receiver_count(scene);
    let rows: Vec<std::sync::Mutex<Vec<f32>>> = (0..count)
        .map(|_| std::sync::Mutex::new(Vec::new()))
        .collect();
    let indirect: Vec<std::sync::Mutex<Vec<f32>>> = (0..count * 3)
        .map(|_| std::sync::Mutex::new(Vec::new()))
        .collect();
    let TracedRows {
        tints,
        coloured,
        coverage,
        ..
    } = trace_rows(
        scene,
        spec,
        settings,
        layout,
        0..count,
        &ProgressBar::hidden(),
        &RowSinks {
            direct: &|r, row| *rows[r].lock().unwrap() = row.to_vec(),
            indirect: &|r, c, row| *indirect[r * 3 + c].lock().unwrap() = row.to_vec(),
        },
    );
    let flatten = |rows: Vec<std::sync::Mutex<Vec<f32>>>| -> Vec<f32> {
        let mut flat = Vec::with_capacity(rows.len() * texels);
        for r in rows {
            flat.extend(r.into_inner().unwrap());
        }
        flat
    };
    Ok(TexelTransport {
        layout,
        rows: flatten(rows),
        tints,
        indirect: coloured.then(|| flatten(indirect)),
        coverage,
    })
}

/// [`bake_texel_rows`] of the scene's vertices seen from `eye` (world space): each vertex's
/// row is `∫_texel f(ω_i, ω_o) V cos dω` with its material's full BRDF towards the fixed view
/// `ω_o` (read above the vertex's horizon, [`crate::brdf::view_above_horizon`]), as pixel
/// receivers bake a fixed view, so a glossy material's highlights are in the rows. Direct light
/// only (`settings.bounces` must be 0); tints are the materials' [`Material::tint`]'s colour.
///
/// [`Material::tint`]: crate::brdf::Material::tint
pub fn bake_texel_rows_viewed(
    scene: &Scene,
    settings: &BakeSettings,
    eye: Vec3,
) -> Result<TexelTransport, BakeError> {
    let layout = settings.validate()?;
    if settings.bounces > 0 {
        return Err(BakeError::Settings(
            "vertices seen from a fixed view are baked with direct light only".into(),
        ));
    }
    let tracer = Tracer::new(scene);
    let ctx = Context::new(scene, &tracer, layout, settings);
    let texels = layout.texel_count();
    let mesh = &scene.mesh;
    let mut rows = vec![0f32; mesh.positions.len() * texels];
    rows.par_chunks_mut(texels)
        .enumerate()
        .for_each(|(v, row)| {
            let mut rng = receiver_rng(settings.seed, 1, v);
            let mut point = ctx.vertex_point(v);
            let wo = (eye - point.position).normalize_or(point.normal);
            point.wo = Some(crate::brdf::view_above_horizon(point.normal, wo));
            ctx.trace_row(&[Some(point)], &mut rng, row, false);
        });
    let tints: Vec<[f32; 3]> = scene
        .materials
        .iter()
        .map(|(_, m)| split_colour(m.tint()).1)
        .collect();
    Ok(TexelTransport {
        layout,
        rows,
        tints: mesh
            .vertex_material
            .iter()
            .map(|&m| tints[m as usize])
            .collect(),
        indirect: None,
        coverage: None,
    })
}

/// Transforms one texel-domain row to Haar and truncates it.
pub fn compress_row(layout: CubemapLayout, row: &[f32], truncation: Truncation) -> Vec<(u32, f32)> {
    truncation.apply(&haar::forward_cubemap(layout, row))
}

/// Checks that a bake of `spec` with `settings` can run (settings in range, the camera valid, the
/// interreflection pre-pass within the memory available) and returns its basis.
pub fn check_bake(
    scene: &Scene,
    spec: &ReceiverSpec,
    settings: &BakeSettings,
) -> Result<CubemapLayout, BakeError> {
    let layout = settings.validate()?;
    if let ReceiverSpec::Pixels(c) = spec {
        c.validate(4096).map_err(BakeError::Settings)?;
    }
    let needed = interreflection_bytes(scene, spec, settings);
    if let Some(available) = available_memory().filter(|&a| needed > a) {
        return Err(BakeError::TooLarge {
            needed_mib: needed >> 20,
            available_mib: available >> 20,
            vertices: scene.mesh.positions.len(),
            texels: layout.texel_count(),
        });
    }
    Ok(layout)
}

/// The receivers' geometry: the scene's own vertices, or the camera (with its pixels' coverage
/// empty, to be filled by [`RangeRows::assemble`]).
pub(crate) fn receiver_geometry(scene: &Scene, spec: &ReceiverSpec) -> ReceiverGeometry {
    match spec {
        ReceiverSpec::Vertices => ReceiverGeometry::Vertices {
            positions: scene.mesh.positions.iter().map(|p| p.to_array()).collect(),
            normals: scene.mesh.normals.iter().map(|p| p.to_array()).collect(),
            triangles: scene.mesh.triangles.clone(),
        },
        ReceiverSpec::Pixels(camera) => ReceiverGeometry::Pixels {
            camera: *camera,
            coverage: Vec::new(),
        },
    }
}

/// A receiver's kept Haar coefficients of scalar transport, ascending by index.
pub type SparseRow = Vec<(u32, f32)>;

/// A receiver's kept Haar coefficients of RGB transport, ascending by index.
pub type SparseRgbRow = Vec<(u32, [f32; 3])>;

/// The truncated Haar rows of a range of receivers, before they are cut into blocks and quantized
/// (which depend on every receiver of a block): what a whole bake and a shard of one both produce.
#[derive(Clone, Debug, PartialEq)]
pub struct RangeRows {
    /// Per receiver: the scalar transport's kept coefficients, ascending.
    pub rows: Vec<SparseRow>,
    /// Per receiver: the RGB bounced light's kept coefficients, when the bake has an indirect
    /// matrix ([`bakes_coloured_interreflection`]).
    pub indirect: Option<Vec<SparseRgbRow>>,
    /// Per receiver: the tint.
    pub tints: Vec<[f32; 3]>,
    /// Pixel receivers: per pixel, the fraction of its camera rays that hit a surface.
    pub coverage: Option<Vec<f32>>,
    /// Rays traced for these receivers, and for the vertex pre-pass when there is one.
    pub rays: u64,
    /// Of `rays`, the vertex pre-pass's: pixel receivers with interreflection trace it whatever
    /// their range, so a merge counts it once.
    pub shared_rays: u64,
}

/// Whether a bake of `spec` with `settings` can be cut into receiver ranges baked apart: not with
/// adaptive refinement (whose new vertices depend on every neighbour's transport), and not for
/// vertex receivers with interreflection (whose gather needs every vertex's direct rows, so each
/// range would redo the whole bake). Pixel receivers with interreflection can: each range repeats
/// the vertex pre-pass (a vertex bake, small beside the pixels').
pub fn check_shardable(spec: &ReceiverSpec, settings: &BakeSettings) -> Result<(), BakeError> {
    if settings.adaptive_vertices.is_some() && *spec == ReceiverSpec::Vertices {
        return Err(BakeError::Settings(
            "a sharded bake cannot refine adaptively: refinement adds vertices where neighbouring \
             vertices' transport differs, across any cut; drop --adaptive-vertices"
                .into(),
        ));
    }
    if settings.bounces > 0 && *spec == ReceiverSpec::Vertices {
        return Err(BakeError::Settings(
            "a sharded bake of vertex receivers bakes direct light only (bounces 0): \
             interreflection gathers every vertex's transport, so each shard would redo the whole bake"
                .into(),
        ));
    }
    Ok(())
}

/// The header of a bake of `receivers` receivers that started at `start`.
pub(crate) fn meta(
    scene: &Scene,
    spec: &ReceiverSpec,
    settings: &BakeSettings,
    receivers: usize,
    start: Instant,
    rays: u64,
) -> TransportMeta {
    let m = &scene.manifest;
    TransportMeta {
        scene: m.name.clone(),
        scene_hash: scene.hash.clone(),
        resolution: settings.resolution,
        receiver_kind: match spec {
            ReceiverSpec::Vertices => ReceiverKind::Vertices,
            ReceiverSpec::Pixels(_) => ReceiverKind::Pixels,
        },
        receivers: receivers as u32,
        bake: settings.clone(),
        cameras: m.cameras.clone(),
        default_camera: m.default_camera.clone(),
        environments: m.environments.keys().cloned().collect(),
        default_environment: m.default_environment.clone(),
        bake_seconds: start.elapsed().as_secs_f64(),
        rays,
        materials: m.materials.clone(),
    }
}

#[cfg(test)]
mod tests;
