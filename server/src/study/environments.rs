//! The study's environments: the scene's own, and two painted ones with small bright sources, each
//! projected onto the cubemap (area-correct, as served) and onto SH to order 30 from the same
//! texels.

use anyhow::{Context, Result};
use glam::Vec3;
use protocol::environment::{EnvironmentTransform, LatLongImage};
use protocol::sh::{CubemapSh, ShLighting};
use protocol::CubemapLayout;
use relight_server::lighting::ProjectedEnvironment;
use scenes::mesh::Scene;

/// One environment of the study.
pub struct StudyEnvironment {
    /// Its name.
    pub name: String,
    /// Where it came from.
    pub source: String,
    /// Texel radiance and every Haar coefficient.
    pub projected: ProjectedEnvironment,
    /// SH coefficients to order 30 of the same texels.
    pub sh: ShLighting,
    /// The fraction of the sphere that holds half the environment's power (texels brightest
    /// first, by luminance): small for a sun or a lamp, large for an overcast sky.
    pub half_power: f64,
}

/// Below this [`StudyEnvironment::half_power`] an environment counts as sharp.
pub const SHARP: f64 = 0.01;

/// A lat-long painting: a dim sky over a darker ground, and discs of constant radiance.
struct Painting {
    /// Disc centres (towards the light), angular radii in degrees, and the irradiance each
    /// delivers at normal incidence (RGB, radiance × solid angle).
    discs: Vec<(Vec3, f64, [f32; 3])>,
}

impl Painting {
    /// The painting at 1024×512, each pixel's disc coverage supersampled 4×4.
    fn image(&self) -> LatLongImage {
        let (w, h) = (1024u32, 512u32);
        let mut texels = Vec::with_capacity((w * h) as usize);
        let discs: Vec<(Vec3, f64, [f32; 3])> = self
            .discs
            .iter()
            .map(|&(d, radius, e)| {
                let cos = radius.to_radians().cos();
                let solid = 2.0 * std::f64::consts::PI * (1.0 - cos);
                (d.normalize(), cos, e.map(|v| (v as f64 / solid) as f32))
            })
            .collect();
        for y in 0..h {
            for x in 0..w {
                let centre = LatLongImage::uv_to_direction(
                    (x as f64 + 0.5) / w as f64,
                    (y as f64 + 0.5) / h as f64,
                    0.0,
                );
                let up = centre.y.max(0.0);
                let mut rgb = if centre.y >= 0.0 {
                    [0.10 + 0.10 * up, 0.13 + 0.15 * up, 0.18 + 0.25 * up]
                } else {
                    [0.05, 0.045, 0.04]
                };
                for &(d, cos, radiance) in &discs {
                    let mut inside = 0u32;
                    for sy in 0..4 {
                        for sx in 0..4 {
                            let s = LatLongImage::uv_to_direction(
                                (x as f64 + (sx as f64 + 0.5) / 4.0) / w as f64,
                                (y as f64 + (sy as f64 + 0.5) / 4.0) / h as f64,
                                0.0,
                            );
                            inside += (s.dot(d) as f64 >= cos) as u32;
                        }
                    }
                    let f = inside as f32 / 16.0;
                    for c in 0..3 {
                        rgb[c] += f * radiance[c];
                    }
                }
                texels.push(rgb);
            }
        }
        LatLongImage {
            width: w,
            height: h,
            texels,
        }
    }
}

/// The scene's environments (in name order), then a small lamp (1.5° radius) and two softboxes
/// (6° radius) over a dim sky.
pub fn all(
    scene: &Scene,
    layout: CubemapLayout,
    projection: &CubemapSh,
) -> Result<Vec<StudyEnvironment>> {
    let mut out = Vec::new();
    for (name, path) in &scene.manifest.environments {
        let path = scene.manifest.resolve(path);
        let image = scenes::load_environment(&path)
            .with_context(|| format!("loading {}", path.display()))?
            .image;
        let file = path.file_name().unwrap_or_default().to_string_lossy();
        out.push(environment(
            name,
            format!("the scene's `{file}`"),
            &image,
            layout,
            projection,
        ));
    }
    let lamp = Painting {
        discs: vec![(Vec3::new(0.5, 0.75, 0.45), 1.5, [3.0, 2.7, 2.3])],
    };
    out.push(environment(
        "painted-lamp",
        "painted: a warm 1.5° lamp high to one side over a dim sky".into(),
        &lamp.image(),
        layout,
        projection,
    ));
    let softboxes = Painting {
        discs: vec![
            (Vec3::new(-0.6, 0.6, 0.55), 6.0, [2.5, 2.4, 2.2]),
            (Vec3::new(0.8, 0.35, 0.3), 6.0, [0.6, 0.8, 1.2]),
        ],
    };
    out.push(environment(
        "painted-softboxes",
        "painted: a key and a cool fill softbox, 6° each, over a dim sky".into(),
        &softboxes.image(),
        layout,
        projection,
    ));
    Ok(out)
}

fn environment(
    name: &str,
    source: String,
    image: &LatLongImage,
    layout: CubemapLayout,
    projection: &CubemapSh,
) -> StudyEnvironment {
    let projected = ProjectedEnvironment::new(image, layout, EnvironmentTransform::default());
    let sh = projection.project(&projected.cubemap);
    let half_power = half_power(&projected);
    StudyEnvironment {
        name: name.into(),
        source,
        projected,
        sh,
        half_power,
    }
}

/// [`StudyEnvironment::half_power`] of a projected environment.
fn half_power(env: &ProjectedEnvironment) -> f64 {
    let layout = env.layout;
    let luminance =
        |c: &[f32; 3]| 0.2126 * c[0] as f64 + 0.7152 * c[1] as f64 + 0.0722 * c[2] as f64;
    let mut texels: Vec<(f64, f64)> = env
        .cubemap
        .texels
        .iter()
        .enumerate()
        .map(|(t, c)| (luminance(c), layout.texel_solid_angle(t)))
        .collect();
    texels.sort_by(|a, b| b.0.total_cmp(&a.0));
    let total: f64 = texels.iter().map(|(l, w)| l * w).sum();
    let (mut power, mut solid) = (0.0, 0.0);
    for (l, w) in texels {
        if power >= total / 2.0 {
            break;
        }
        power += l * w;
        solid += w;
    }
    solid / (4.0 * std::f64::consts::PI)
}

/// The indices of the sharpest and the broadest environment.
pub fn extremes(envs: &[StudyEnvironment]) -> (usize, usize) {
    let by = |better: fn(f64, f64) -> bool| {
        (0..envs.len())
            .reduce(|a, b| {
                if better(envs[b].half_power, envs[a].half_power) {
                    b
                } else {
                    a
                }
            })
            .expect("environments")
    };
    (by(|a, b| a < b), by(|a, b| a > b))
}
