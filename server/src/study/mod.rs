//! `relight study SCENE`: non-linear Haar wavelets against spherical harmonics on one scene, with
//! plots and crops, written as a Markdown report (docs/study by default).
//!
//! Four receiver sets are baked as untruncated f32 texel rows: the scene's vertices and the pixels
//! of its default camera, each with the scene's own materials and with every material a rough
//! plastic (GGX; the glossy vertices seen from that camera's eye, a fixed view). Each set is relit under the scene's
//! environments and two painted ones with small bright sources, by the Haar approximation with
//! plain (magnitude), area and transport weighting at term counts from 1 to all `6N²`, and by SH
//! at every order from 0 to 30 (1 to 961 terms); each is measured against the texel sum by
//! relative L2 and relative gradient (H1) error. Cubemap texels are the quadrature of both bases,
//! so what is measured is the lighting's approximation, not the bake's noise.

mod environments;
mod measure;
mod plot;
mod report;

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use protocol::camera::Camera;
use protocol::sh::{terms, CubemapSh, MAX_ORDER};
use protocol::{CubemapLayout, Weighting};
use relight_server::raster::{rasterize, Frame, RasterMesh, Samples};
use relight_server::reference::{brute_force, relative_l2};
use scenes::bake::{bake_texel_rows, bake_texel_rows_viewed, BakeSettings, ReceiverSpec};
use scenes::brdf::Material;
use scenes::manifest::SceneManifest;
use scenes::mesh::Scene;
use scenes::sh::ShTransfer;
use scenes::transport::{Quantization, SparseTransport, Truncation};

use environments::StudyEnvironment;
use measure::{PixelGrid, ReceiverSet};

/// `relight study`'s arguments.
#[derive(clap::Args)]
pub struct StudyArgs {
    /// Scene manifest (TOML); the demo scene when left out.
    scene: Option<PathBuf>,
    /// Folder the report (README.md), its plots and crops are written to.
    #[arg(long, default_value = "docs/study")]
    out: PathBuf,
    /// Cubemap face resolution N of both bases' quadrature.
    #[arg(long, default_value_t = 32)]
    resolution: u32,
    /// Width of the pixel receivers' image (the default camera, its aspect kept).
    #[arg(long, default_value_t = 128)]
    pixels: u32,
    /// GGX α of the glossy pixel set's rough plastic.
    #[arg(long, default_value_t = 0.1)]
    alpha: f32,
    /// Jittered directions per receiver and texel.
    #[arg(long, default_value_t = 1)]
    samples: u32,
}

/// Haar term counts measured (all `6N²` are added).
const HAAR_SIZES: [usize; 15] = [
    1, 2, 4, 8, 9, 16, 32, 64, 100, 128, 256, 512, 1024, 2048, 4096,
];
/// The term count of the crops and the equal-error table: 100, an SH order's (9) exactly.
const EQUAL_TERMS: usize = 100;

/// Which basis and weighting a curve measures.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Basis {
    /// The non-linear Haar approximation under a weighting.
    Haar(Weighting),
    /// SH cut at each order.
    Sh,
}

impl Basis {
    /// The curves of a set under one environment, in this order.
    pub const ALL: [Basis; 4] = [
        Basis::Haar(Weighting::Magnitude),
        Basis::Haar(Weighting::Area),
        Basis::Haar(Weighting::Transport),
        Basis::Sh,
    ];

    /// A label for tables and legends.
    pub fn label(self) -> String {
        match self {
            Basis::Haar(w) => format!("Haar, {} weighting", w.name()),
            Basis::Sh => "SH".into(),
        }
    }
}

/// Errors against the reference by number of terms.
#[derive(Clone, Debug)]
pub struct Curve {
    /// The basis.
    pub basis: Basis,
    /// Terms kept, ascending.
    pub terms: Vec<usize>,
    /// Relative L2 error of the receivers' radiance.
    pub l2: Vec<f64>,
    /// Relative gradient (H1) error.
    pub h1: Vec<f64>,
}

impl Curve {
    /// The error (L2, H1) at exactly `n` terms, if measured.
    pub fn at(&self, n: usize) -> Option<(f64, f64)> {
        self.terms
            .iter()
            .position(|&t| t == n)
            .map(|k| (self.l2[k], self.h1[k]))
    }
}

/// The images of a crop: the reference and three approximations, one frame each.
pub struct CropCase {
    /// Environment index.
    pub env: usize,
    /// What the crop looks for: a shadow edge (the largest gradient) or a highlight (the
    /// brightest pixel).
    pub highlight: bool,
    /// Reference, Haar (transport weighting) and SH at [`EQUAL_TERMS`], SH at 961 terms.
    pub frames: [Frame; 4],
}

/// A served wavelet file at equal error (vertex receivers) against the SH order that first
/// matches it.
pub struct EqualError {
    /// Environment index.
    pub env: usize,
    /// The served file's truncation of the Haar rows.
    pub truncation: Truncation,
    /// Haar's error (transport weighting, [`EQUAL_TERMS`] terms) on the untruncated rows, and on
    /// the served file (truncated, 16-bit).
    pub haar_l2: (f64, f64),
    /// Bytes a receiver of the served file, and its CPU frame time (ms, evaluation only).
    pub haar_cost: (f64, f64),
    /// The lowest SH order with an L2 error at most the served file's, its error, bytes a
    /// receiver (f32) and CPU frame time; `None` when order 30 does not reach it.
    pub sh: Option<(u32, f64, f64, f64)>,
}

/// One receiver set's results.
pub struct SetResult {
    /// Short name for files.
    pub slug: &'static str,
    /// Description for the report.
    pub title: String,
    /// Receivers.
    pub receivers: usize,
    /// Bake seconds (texel rows), and seconds to transform and project them.
    pub seconds: (f64, f64),
    /// Per environment, a curve per [`Basis::ALL`].
    pub curves: Vec<Vec<Curve>>,
    /// Crops.
    pub crops: Vec<CropCase>,
    /// Bytes and time at equal error (vertex receivers only).
    pub equal_error: Vec<EqualError>,
}

/// The study's inputs and results, for the report.
pub struct Study {
    /// The manifest's path as given (`None`: the demo's).
    pub scene_arg: Option<PathBuf>,
    /// The scene's name.
    pub scene_name: String,
    /// Basis.
    pub layout: CubemapLayout,
    /// The settings.
    pub samples: u32,
    /// Environments.
    pub environments: Vec<StudyEnvironment>,
    /// Sets.
    pub sets: Vec<SetResult>,
}

/// Runs the study and writes the report.
pub fn run(args: StudyArgs) -> Result<()> {
    let scene_path = args.scene.clone().unwrap_or_else(crate::demo_manifest);
    let manifest = SceneManifest::load(&scene_path)
        .with_context(|| format!("loading {}", scene_path.display()))?;
    if !(0.01..=1.0).contains(&args.alpha) {
        bail!("--alpha must be within [0.01, 1], got {}", args.alpha);
    }
    let camera = study_camera(&manifest, args.pixels)?;
    let settings = BakeSettings {
        resolution: args.resolution,
        samples_per_texel: args.samples,
        truncation: Truncation::None,
        quantization: Quantization::F32,
        ..BakeSettings::default()
    };
    let layout = settings.validate()?;
    let scene = Scene::from_manifest(manifest.clone())?;
    let glossy = Scene::from_manifest(glossy_manifest(&manifest, args.alpha)?)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;

    let start = Instant::now();
    let projection = CubemapSh::new(layout, MAX_ORDER);
    eprintln!(
        "SH texel means of order {MAX_ORDER} on 6×{}²: {:.1} s",
        layout.resolution(),
        start.elapsed().as_secs_f64()
    );
    let environments = environments::all(&scene, layout, &projection)?;
    let grid_camera = Camera {
        width: camera.width * 3,
        height: camera.height * 3,
        ..camera
    };
    let glossy_title = format!("every material a rough plastic (GGX α {})", args.alpha);
    let pixels = format!("pixel receivers ({}×{})", camera.width, camera.height);
    let eye = glam::Vec3::from(camera.origin);
    // (file name, title, scene, receivers, the fixed eye of glossy vertices)
    let kinds: [(
        &'static str,
        String,
        &Scene,
        ReceiverSpec,
        Option<glam::Vec3>,
    ); 4] = [
        (
            "vertices-diffuse",
            "vertex receivers, the scene's materials".into(),
            &scene,
            ReceiverSpec::Vertices,
            None,
        ),
        (
            "vertices-glossy",
            format!("vertex receivers seen from the camera, {glossy_title}"),
            &glossy,
            ReceiverSpec::Vertices,
            Some(eye),
        ),
        (
            "pixels-diffuse",
            format!("{pixels}, the scene's materials"),
            &scene,
            ReceiverSpec::Pixels(camera),
            None,
        ),
        (
            "pixels-glossy",
            format!("{pixels}, {glossy_title}"),
            &glossy,
            ReceiverSpec::Pixels(camera),
            None,
        ),
    ];
    let mut sets = Vec::new();
    for (slug, title, scene, spec, eye) in kinds {
        eprintln!("{slug}: baking");
        let start = Instant::now();
        let texel = match eye {
            Some(eye) => bake_texel_rows_viewed(scene, &settings, eye)?,
            None => bake_texel_rows(scene, &spec, &settings)?,
        };
        let bake_s = start.elapsed().as_secs_f64();
        let grid = match &spec {
            ReceiverSpec::Pixels(c) => Some(PixelGrid {
                width: c.width,
                height: c.height,
                coverage: texel.coverage.clone().expect("pixel receivers"),
            }),
            ReceiverSpec::Vertices => None,
        };
        let neighbours = match &grid {
            Some(g) => measure::pixel_neighbours(g),
            None => measure::mesh_edges(&scene.mesh.triangles),
        };
        let references: Vec<Vec<[f32; 3]>> = environments
            .iter()
            .map(|e| brute_force(&texel, &e.projected.cubemap))
            .collect();
        let start = Instant::now();
        let set = ReceiverSet::new(&texel, &projection, neighbours);
        drop(texel);
        let project_s = start.elapsed().as_secs_f64();
        eprintln!(
            "{slug}: {} receivers, bake {bake_s:.1} s, Haar and SH rows {project_s:.1} s",
            set.receivers
        );
        let image = |radiance: &[[f32; 3]]| -> Frame {
            match &grid {
                Some(g) => Frame {
                    width: g.width,
                    height: g.height,
                    rgb: radiance.to_vec(),
                    alpha: g.coverage.clone(),
                },
                None => {
                    let positions: Vec<[f32; 3]> =
                        scene.mesh.positions.iter().map(|p| p.to_array()).collect();
                    rasterize(
                        RasterMesh {
                            positions: &positions,
                            triangles: &scene.mesh.triangles,
                        },
                        radiance,
                        &grid_camera,
                        Samples::Four,
                    )
                }
            }
        };
        let (sharpest, broadest) = environments::extremes(&environments);
        let sizes: Vec<usize> = HAAR_SIZES
            .iter()
            .copied()
            .filter(|&n| n < layout.texel_count())
            .chain([layout.texel_count()])
            .collect();
        let mut curves = Vec::new();
        let mut crops = Vec::new();
        for (e, env) in environments.iter().enumerate() {
            let truth = &references[e];
            let mut env_curves = Vec::new();
            let mut at_equal = Vec::new();
            for basis in Basis::ALL {
                let (terms_kept, radiance) = match basis {
                    Basis::Haar(w) => (
                        sizes.clone(),
                        set.haar_curve(&env.projected.coefficients, w, &sizes),
                    ),
                    Basis::Sh => ((0..=MAX_ORDER).map(terms).collect(), set.sh_curve(&env.sh)),
                };
                let l2 = radiance.iter().map(|r| relative_l2(r, truth)).collect();
                let h1 = radiance
                    .iter()
                    .map(|r| measure::relative_h1(r, truth, &set.neighbours))
                    .collect();
                if e == sharpest || e == broadest {
                    if basis == Basis::Haar(Weighting::Transport) {
                        let k = terms_kept.iter().position(|&n| n == EQUAL_TERMS).unwrap();
                        at_equal.push(radiance[k].clone());
                    }
                    if basis == Basis::Sh {
                        at_equal.push(radiance[9].clone());
                        at_equal.push(radiance[MAX_ORDER as usize].clone());
                    }
                }
                env_curves.push(Curve {
                    basis,
                    terms: terms_kept,
                    l2,
                    h1,
                });
            }
            if let [haar, sh, sh_all] = &at_equal[..] {
                crops.push(CropCase {
                    env: e,
                    highlight: slug.ends_with("glossy"),
                    frames: [image(truth), image(haar), image(sh), image(sh_all)],
                });
            }
            curves.push(env_curves);
        }
        let equal_error = if slug == "vertices-diffuse" {
            equal_error(&set, &environments, &references, &curves)
        } else {
            Vec::new()
        };
        sets.push(SetResult {
            slug,
            title,
            receivers: set.receivers,
            seconds: (bake_s, project_s),
            curves,
            crops,
            equal_error,
        });
    }
    let study = Study {
        scene_arg: args.scene.clone(),
        scene_name: manifest.name.clone(),
        layout,
        samples: args.samples,
        environments,
        sets,
    };
    for set in &study.sets {
        for metric in plot::Metric::ALL {
            plot::write(&args.out, &study, set, metric)?;
        }
    }
    report::write(&args.out, &study)?;
    eprintln!("wrote {}", args.out.join("README.md").display());
    Ok(())
}

/// The manifest's default camera (or its first), `width` pixels wide at its aspect.
fn study_camera(manifest: &SceneManifest, width: u32) -> Result<Camera> {
    let name = manifest
        .default_camera
        .clone()
        .or_else(|| manifest.cameras.keys().next().cloned())
        .context("the study's pixel receivers need a camera in the manifest")?;
    let c = manifest.cameras[&name];
    if !(8..=512).contains(&width) {
        bail!("--pixels must be within [8, 512], got {width}");
    }
    let height = ((c.height as f64 * width as f64 / c.width as f64).round() as u32).max(1);
    Ok(Camera { width, height, ..c })
}

/// `manifest` with every material a rough plastic of GGX `alpha` (Mitsuba's defaults otherwise).
fn glossy_manifest(manifest: &SceneManifest, alpha: f32) -> Result<SceneManifest> {
    let mut m = manifest.clone();
    let plastic: Material = toml::from_str(&format!("type = \"rough_plastic\"\nalpha = {alpha}"))?;
    for material in m.materials.values_mut() {
        *material = plastic.clone();
    }
    Ok(m)
}

/// Truncations of the served files at equal error: the bake's default, and a row budget.
const SERVED_TRUNCATIONS: [Truncation; 2] = [Truncation::Threshold(1e-6), Truncation::TopK(256)];

/// Bytes and frame time at equal error on the vertex set: served wavelet files (each of
/// [`SERVED_TRUNCATIONS`], 16-bit) at [`EQUAL_TERMS`] transport-weighted terms, against the lowest
/// SH order whose error is at most the served file's, per environment.
fn equal_error(
    set: &ReceiverSet,
    environments: &[StudyEnvironment],
    references: &[Vec<[f32; 3]>],
    curves: &[Vec<Curve>],
) -> Vec<EqualError> {
    let per_receiver = |bytes: usize| bytes as f64 / set.receivers as f64;
    let mut out = Vec::new();
    for truncation in SERVED_TRUNCATIONS {
        let rows: Vec<Vec<(u32, f32)>> = (0..set.receivers)
            .map(|r| truncation.apply(set.haar_row(r)))
            .collect();
        let served = SparseTransport::from_rows(set.layout, &rows, 4096, Quantization::I16);
        drop(rows);
        for (e, env) in environments.iter().enumerate() {
            let sh_curve = &curves[e][3];
            let (haar_l2, _) = curves[e][2].at(EQUAL_TERMS).expect("measured");
            let lighting = env
                .projected
                .approximate(
                    EQUAL_TERMS,
                    Weighting::Transport,
                    Some(&set.transport_weights),
                )
                .expect("weights");
            let mut radiance = Vec::new();
            let haar_ms = best_ms(|| {
                radiance = relight_server::evaluate::relight_transport(
                    &served, &set.tints, None, &lighting,
                )
                .expect("the basis")
            });
            let served_l2 = relative_l2(&radiance, &references[e]);
            let sh = sh_curve
                .l2
                .iter()
                .position(|&v| v <= served_l2)
                .map(|order| {
                    let order = order as u32;
                    let rows: Vec<Vec<f32>> = (0..set.receivers)
                        .map(|r| set.sh_row(r)[..terms(order)].to_vec())
                        .collect();
                    let transfer = ShTransfer::from_rows(order, 1, 4096, &rows);
                    let lighting = env.sh.to_order(order);
                    let ms = best_ms(|| {
                        std::hint::black_box(relight_server::sh::relight(
                            &transfer, &set.tints, None, &lighting,
                        ));
                    });
                    (
                        order,
                        sh_curve.l2[order as usize],
                        (terms(order) * 4) as f64,
                        ms,
                    )
                });
            out.push(EqualError {
                env: e,
                truncation,
                haar_l2: (haar_l2, served_l2),
                haar_cost: (per_receiver(served.bytes()), haar_ms),
                sh,
            });
        }
    }
    out
}

/// The best of seven timings of `f`, milliseconds.
fn best_ms(mut f: impl FnMut()) -> f64 {
    (0..7)
        .map(|_| {
            let start = Instant::now();
            f();
            start.elapsed().as_secs_f64() * 1e3
        })
        .fold(f64::INFINITY, f64::min)
}
