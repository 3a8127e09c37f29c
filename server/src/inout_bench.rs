//! `relight bench inout`: the in–out mode. The BRDF factorization's error against the number of
//! factors `K` for the materials the issue names (and Mahajan et al.'s `2.5 s` for Phong); the
//! clustered PCA's error and bytes against clusters and vectors on the demo scene; and frame
//! times at 50K to 300K vertices for `K` = 1, 4, 8, split into a lighting change and a view
//! change, evaluation alone and the whole frame (evaluate, rasterize, encode at 512²), with the
//! transport's bytes per vertex beside the triple mode's, in one run.

use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result};
use glam::Vec3;
use indicatif::ProgressBar;
use protocol::api::{ImageFormat, OutputSpec, ViewSpec};
use protocol::environment::EnvironmentTransform;
use protocol::{Camera, CubemapLayout, SparseLighting, Weighting};
use relight_server::background::Backdrop;
use relight_server::gpu::{GpuContext, GpuScene};
use relight_server::inout::gpu::{GpuInOut, InOutInputs};
use relight_server::inout::{exit, exit_per_vertex, factor_light, InOutScene};
use relight_server::lighting::ProjectedEnvironment;
use relight_server::reference::relative_l2;
use relight_server::render::{render_pixels, FrameLimits, FrameMode, LoadedScene, Timings};
use scenes::bake::BakeSettings;
use scenes::brdf::factor::Factorization;
use scenes::brdf::Material;
use scenes::inout::bake::{factor_materials, factor_rows};
use scenes::inout::cpca::{self, ClusterSettings};
use scenes::inout::{InOutSettings, InOutTransport, InOutTransportFile, MaterialFactors};
use scenes::load_environment;
use scenes::transport::{SparseTransport, Truncation};

use crate::INOUT_TRUNCATION;

/// The glossy material of the scene-based parts: a Phong lobe with a coloured diffuse base.
fn glossy() -> Material {
    Material::Phong {
        exponent: 10.0,
        specular_reflectance: [0.5, 0.5, 0.5],
        diffuse_reflectance: [0.3, 0.15, 0.1],
    }
}

fn best_ms(runs: usize, mut f: impl FnMut()) -> f64 {
    (0..runs)
        .map(|_| {
            let start = Instant::now();
            f();
            start.elapsed().as_secs_f64() * 1e3
        })
        .fold(f64::INFINITY, f64::min)
}

/// Runs the `parts` named (factors, cpca, frames, mitsuba), the frames' evaluation also on `gpu`
/// where one is given.
pub fn run(vertex_counts: &[u32], parts: &[String], gpu: Option<Arc<GpuContext>>) -> Result<()> {
    if let Some(p) = parts
        .iter()
        .find(|p| !["factors", "cpca", "frames", "mitsuba"].contains(&p.as_str()))
    {
        anyhow::bail!("no part {p:?}: expected factors, cpca, frames or mitsuba");
    }
    let wants = |p: &str| parts.iter().any(|q| q == p);
    if wants("factors") {
        factorization_table();
    }
    let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let env = load_environment(&root.join("scenes/assets/envs/sunset.exr"))?;
    if wants("cpca") {
        cpca_table(&env.image)?;
    }
    if wants("frames") {
        frame_times(vertex_counts, &env.image, gpu.as_ref())?;
    }
    if wants("mitsuba") {
        mitsuba()?;
    }
    Ok(())
}

/// The factorization's relative L2 error against `K`.
fn factorization_table() {
    println!("## in–out: BRDF factorization error by factors K (relative L2, projected solid angle on both sides)");
    println!();
    let ks = [1usize, 2, 4, 8, 16, 32, 64, 128];
    print!("| material |");
    for k in ks {
        print!(" K = {k} |");
    }
    println!(" K for 20% | K for 10% | K for 5% |");
    println!("|---|{}---|---|---|", "---|".repeat(ks.len()));
    let phong = |s: f32| Material::Phong {
        exponent: s,
        specular_reflectance: [0.5; 3],
        diffuse_reflectance: [0.0; 3],
    };
    let ggx = |a: f32| Material::RoughConductor {
        alpha: a,
        specular_reflectance: [1.0; 3],
        eta: None,
        k: None,
    };
    let plastic = |a: f32| Material::RoughPlastic {
        alpha: a,
        int_ior: 1.49,
        diffuse_reflectance: 0.5,
        specular_reflectance: 1.0,
    };
    let mut rows: Vec<(String, Material)> = vec![];
    for s in [10.0, 30.0, 100.0] {
        rows.push((format!("Phong s = {s} (2.5 s = {})", 2.5 * s), phong(s)));
    }
    for a in [0.1, 0.2, 0.4, 0.6, 0.8] {
        rows.push((format!("GGX conductor α = {a}"), ggx(a)));
    }
    for a in [0.1, 0.2, 0.4] {
        rows.push((format!("rough_plastic α = {a}"), plastic(a)));
    }
    for (name, m) in rows {
        let f = Factorization::of(&m, 128);
        print!("| {name} |");
        for k in ks {
            print!(" {:.3} |", f.relative_error(k));
        }
        for bound in [0.2, 0.1, 0.05] {
            match f.terms_within(bound, 128) {
                Ok(k) => print!(" {k} |"),
                Err(_) => print!(" > 128 |"),
            }
        }
        println!();
    }
    println!();
}

/// A plain factor transport of the first `k` factors of vertex-major rows of `kk` a vertex.
fn plain(layout: CubemapLayout, rows: &[Vec<(u32, f32)>], kk: usize, k: usize) -> InOutTransport {
    let n = rows.len() / kk;
    let by_factor: Vec<Vec<(u32, f32)>> = (0..k)
        .flat_map(|j| (0..n).map(move |v| rows[v * kk + j].clone()))
        .collect();
    InOutTransport::Plain {
        factors: k as u32,
        matrix: SparseTransport::from_rows(
            layout,
            &by_factor,
            BakeSettings::default().block_size,
            BakeSettings::default().quantization,
        ),
    }
}

/// `factors` cut to `k` (the first `k` of each material's, pairs kept whole when they fit).
fn first_factors(factors: &[MaterialFactors], k: usize) -> Vec<MaterialFactors> {
    factors
        .iter()
        .map(|m| {
            let t = &m.tables;
            let k = k.min(t.len());
            let r = scenes::brdf::factor::RADIAL_CELLS;
            MaterialFactors {
                tables: scenes::brdf::factor::FactorTables {
                    modes: t.modes[..k].to_vec(),
                    incoming: t.incoming[..k * r].to_vec(),
                    outgoing: t.outgoing[..k * 3 * r].to_vec(),
                },
                error: m.error,
            }
        })
        .collect()
}

fn lighting(
    image: &protocol::environment::LatLongImage,
    layout: CubemapLayout,
    rotation: f32,
    terms: usize,
) -> SparseLighting {
    ProjectedEnvironment::new(
        image,
        layout,
        EnvironmentTransform {
            rotation_deg: rotation,
            exposure_ev: 0.0,
        },
    )
    .approximate(terms, Weighting::Area, None)
    .expect("an environment's approximation")
}

/// Clustered PCA against the plain transport on the demo scene with a glossy bunny.
fn cpca_table(image: &protocol::environment::LatLongImage) -> Result<()> {
    let mut scene = crate::bench::demo_scene(None)?;
    for (name, m) in scene.materials.iter_mut() {
        if name == "clay" {
            *m = glossy();
        }
    }
    let settings = BakeSettings {
        samples_per_texel: 1,
        truncation: INOUT_TRUNCATION,
        ..BakeSettings::default()
    };
    let layout = settings.validate()?;
    let inout = InOutSettings {
        max_terms: 8,
        bound: 0.5,
        clustering: None,
    };
    let factors = factor_materials(&scene, &inout)?;
    let n = scene.mesh.positions.len();
    let start = Instant::now();
    let (rows, _) = factor_rows(&scene, &settings, &factors, 0..n, &ProgressBar::hidden())?;
    let bake_s = start.elapsed().as_secs_f64();
    let k = factors.iter().map(|f| f.tables.len()).max().unwrap_or(0);
    println!("## in–out: clustered PCA on the demo scene ({n} vertices, Phong 10 bunny with K = {k}, 6×32², rows topk:256, sunset 200 terms)");
    println!();
    println!("Plain rows baked in {bake_s:.1} s. Rendered error: relative L2 of the vertices' radiance from six views against the plain transport's.");
    println!();
    println!("| clusters | vectors | CPCA error (transport) | rendered error | MB | B/vertex | lighting change ms | compress s |");
    println!("|---|---|---|---|---|---|---|---|");
    let base = file_of(&scene, &settings, &factors, plain(layout, &rows, k, k));
    let base_scene = InOutScene::new(base);
    let light = lighting(image, layout, 0.0, 200);
    let eyes: Vec<Vec3> = (0..6)
        .map(|i| {
            let a = i as f32 * 1.05;
            Vec3::new(2.6 * a.sin(), 0.7, 2.6 * a.cos())
        })
        .collect();
    let materials = base_scene.materials(&Default::default())?;
    let reference: Vec<Vec<[f32; 3]>> = eyes
        .iter()
        .map(|&e| base_scene.radiance(&materials, &light, e))
        .collect::<Result<_, _>>()?;
    let plain_ms = best_ms(3, || {
        factor_light(&base_scene.file.transport, n, &light).unwrap();
    });
    println!(
        "| plain | – | 0 | 0 | {:.1} | {:.0} | {plain_ms:.2} | – |",
        base_scene.file.transport.bytes() as f64 / 1e6,
        base_scene.file.transport.bytes() as f64 / n as f64
    );
    for clusters in [64usize, 256, 1024] {
        for vectors in [2usize, 4, 8, 16] {
            let start = Instant::now();
            let c = cpca::compress(
                layout,
                &rows,
                k,
                &scene.mesh.vertex_material,
                &ClusterSettings { clusters, vectors },
                &settings,
            )?;
            let secs = start.elapsed().as_secs_f64();
            let transport_error = c.error;
            let t = InOutTransport::Clustered(c);
            let bytes = t.bytes();
            let q = InOutScene::new(file_of(&scene, &settings, &factors, t));
            let ms = best_ms(3, || {
                factor_light(&q.file.transport, n, &light).unwrap();
            });
            let (mut num, mut den) = (0.0, 0.0);
            for (e, r) in eyes.iter().zip(&reference) {
                let got = q.radiance(&materials, &light, *e)?;
                let d = relative_l2(&got, r);
                let norm: f64 = r.iter().flatten().map(|&x| (x as f64).powi(2)).sum();
                num += d * d * norm;
                den += norm;
            }
            println!(
                "| {clusters} | {vectors} | {transport_error:.4} | {:.4} | {:.1} | {:.0} | {ms:.2} | {secs:.1} |",
                (num / den).sqrt(),
                bytes as f64 / 1e6,
                bytes as f64 / n as f64
            );
        }
    }
    println!();
    Ok(())
}

/// A file around a transport (the bench's scenes are built in memory).
fn file_of(
    scene: &scenes::Scene,
    settings: &BakeSettings,
    factors: &[MaterialFactors],
    transport: InOutTransport,
) -> InOutTransportFile {
    let n = scene.mesh.positions.len();
    let meta = crate::bench::empty_wavelet(scene, settings.validate().unwrap()).meta;
    InOutTransportFile {
        meta: scenes::transport::TransportMeta {
            receivers: n as u32,
            materials: scene.materials.iter().cloned().collect(),
            ..meta
        },
        bound: 0.5,
        positions: scene.mesh.positions.iter().map(|p| p.to_array()).collect(),
        normals: scene.mesh.normals.iter().map(|p| p.to_array()).collect(),
        triangles: scene.mesh.triangles.clone(),
        vertex_material: scene.mesh.vertex_material.clone(),
        materials: factors.to_vec(),
        transport,
    }
}

/// Frame times by vertex count and `K`.
fn frame_times(
    vertex_counts: &[u32],
    image: &protocol::environment::LatLongImage,
    gpu: Option<&Arc<GpuContext>>,
) -> Result<()> {
    println!(
        "## in–out: frame time by change (6×32², rows topk:256, 200 terms, 512² JPEG, both cores; GPU: {})",
        gpu.map_or("none".to_string(), |g| g.adapter().name.clone())
    );
    println!();
    println!("Every material Phong 10 with a coloured base (its 8 leading factors baked, the first K used: error 0.84, 0.57 and 0.36 of the bare lobe's, less with the base); CPCA as `bake` makes it by default (a cluster per 64 vertices, 8 vectors). A lighting change evaluates the factor light and the view step; a view change the view step only, beside the same step one vertex at a time (`exit_per_vertex`, the reference of the batched view points) and the speed-up of the batched step over it. The GPU columns are the evaluation on the device, wall time from the call to its completion (uploads, dispatches and the wait), best of 4 or 8.");
    println!();
    println!("| vertices | K | transport | B/vertex | lighting: evaluate ms | view: evaluate ms | view: per vertex ms | batched speed-up | lighting: frame ms | view: frame ms | view: rasterize + encode ms | GPU lighting: evaluate ms | GPU view: evaluate ms |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    let settings = BakeSettings {
        samples_per_texel: 1,
        truncation: INOUT_TRUNCATION,
        ..BakeSettings::default()
    };
    let layout = settings.validate()?;
    let camera = |eye: Vec3| Camera {
        origin: eye.to_array(),
        target: [0.0, 0.0, 0.0],
        up: [0.0, 1.0, 0.0],
        fov_x_deg: 35.0,
        width: 512,
        height: 512,
    };
    let output = OutputSpec {
        format: ImageFormat::Jpeg,
        ..OutputSpec::default()
    };
    for &count in vertex_counts {
        let mut scene = crate::bench::demo_scene(Some(count))?;
        for (_, m) in scene.materials.iter_mut() {
            *m = glossy();
        }
        let n = scene.mesh.positions.len();
        // Eight factors of every material whatever their error (a pair cut by eight is dropped).
        let factors: Vec<MaterialFactors> = scene
            .materials
            .iter()
            .map(|(_, m)| {
                let f = Factorization::of(m, 8);
                MaterialFactors {
                    error: f.relative_error(f.factors.len()),
                    tables: f.tables(f.factors.len()),
                }
            })
            .collect();
        let kk = factors.iter().map(|f| f.tables.len()).max().unwrap_or(0);
        let start = Instant::now();
        let (rows, _) = factor_rows(&scene, &settings, &factors, 0..n, &ProgressBar::hidden())?;
        eprintln!(
            "{n} vertices: K = {kk} rows baked in {:.1} s",
            start.elapsed().as_secs_f64()
        );
        // The triple mode's visibility bytes per vertex hardly change with the count: measured
        // at the first.
        let triple_bytes = if count != vertex_counts[0] {
            None
        } else {
            let vis = scenes::triple::bake::bake_visibility(
                &scene,
                &BakeSettings {
                    truncation: Truncation::TopK(512),
                    ..settings.clone()
                },
                &ProgressBar::hidden(),
            )?;
            Some(vis.bytes())
        };
        for k in [1usize, 4, 8].into_iter().filter(|&k| k <= kk) {
            let cut = first_factors(&factors, k);
            // One transport at a time, and the rows of all `kk` factors borrowed rather than
            // copied: at 300K vertices and K = 8 the rows alone are about 5 GB, and holding them,
            // a copy and both transports at once did not fit in 24 GiB (2026-12-24).
            for label in ["plain", "CPCA"] {
                let transport = if label == "plain" {
                    plain(layout, &rows, kk, k)
                } else {
                    let sub: std::borrow::Cow<[Vec<(u32, f32)>]> = if k == kk {
                        std::borrow::Cow::Borrowed(&rows)
                    } else {
                        (0..n)
                            .flat_map(|v| (0..k).map(move |j| (v, j)))
                            .map(|(v, j)| rows[v * kk + j].clone())
                            .collect()
                    };
                    InOutTransport::Clustered(cpca::compress(
                        layout,
                        &sub,
                        k,
                        &scene.mesh.vertex_material,
                        &ClusterSettings {
                            clusters: n.div_ceil(crate::VERTICES_PER_CLUSTER),
                            vectors: 8,
                        },
                        &settings,
                    )?)
                };
                let bytes = transport.bytes();
                let mut loaded = LoadedScene::cpu(crate::bench::empty_wavelet(&scene, layout));
                let file = file_of(&scene, &settings, &cut, transport);
                loaded.inout = Some(InOutScene::new(file));
                let inout = loaded.inout.as_ref().unwrap();
                let materials = inout.materials(&Default::default())?;
                let mode = FrameMode::InOut {
                    materials: materials.clone(),
                };
                let lights: Vec<SparseLighting> = (0..4)
                    .map(|i| lighting(image, layout, 30.0 * i as f32, 200))
                    .collect();
                let eyes: Vec<Vec3> = (0..4)
                    .map(|i| {
                        let a = i as f32 * 0.4;
                        Vec3::new(2.6 * a.sin(), 0.7, 2.6 * a.cos())
                    })
                    .collect();
                // Evaluation alone.
                let mut i = 0;
                let light_ms = best_ms(4, || {
                    let l = factor_light(&inout.file.transport, n, &lights[i % 4]).unwrap();
                    exit(
                        &inout.frames,
                        &inout.file.vertex_material,
                        &materials,
                        &l,
                        k,
                        eyes[0],
                    );
                    i += 1;
                });
                let lit = factor_light(&inout.file.transport, n, &lights[0])?;
                // The view step, batched and one vertex at a time, over the same four views.
                type ViewStep = fn(
                    &relight_server::inout::VertexFrames,
                    &[u16],
                    &[Arc<relight_server::inout::ViewFactors>],
                    &[[f32; 3]],
                    usize,
                    Vec3,
                ) -> Vec<[f32; 3]>;
                let [view_ms, view_per_vertex_ms] =
                    [exit as ViewStep, exit_per_vertex].map(|step| {
                        let mut i = 0;
                        best_ms(8, || {
                            step(
                                &inout.frames,
                                &inout.file.vertex_material,
                                &materials,
                                &lit,
                                k,
                                eyes[i % 4],
                            );
                            i += 1;
                        })
                    });
                // Whole frames: a new lighting each (its cache misses), then new views of one.
                let frame = |light: &SparseLighting, eye: Vec3, timings: &mut Timings| {
                    let pixels = render_pixels(
                        &loaded,
                        &mode,
                        light,
                        Some(&ViewSpec::Camera {
                            camera: camera(eye),
                        }),
                        &output,
                        &Backdrop::Black,
                        &FrameLimits::default(),
                        None,
                        timings,
                    )
                    .unwrap();
                    pixels.encode(&output).unwrap()
                };
                // Four lightings the scene has not seen, one a frame: the factor light is made.
                let fresh: Vec<SparseLighting> = (0..4)
                    .map(|i| lighting(image, layout, 7.0 + 11.0 * i as f32, 200))
                    .collect();
                let mut i = 0;
                let lighting_frame_ms = best_ms(4, || {
                    frame(&fresh[i], eyes[0], &mut Timings::default());
                    i += 1;
                });
                frame(&lights[0], eyes[0], &mut Timings::default());
                let mut i = 0;
                let mut raster_encode = f64::INFINITY;
                let view_frame_ms = best_ms(8, || {
                    let mut t = Timings::default();
                    let start = Instant::now();
                    frame(&lights[0], eyes[i % 4], &mut t);
                    let total = start.elapsed().as_secs_f64() * 1e3;
                    raster_encode = raster_encode.min(total - t.evaluate.as_secs_f64() * 1e3);
                    i += 1;
                });
                let on_gpu = match gpu {
                    Some(ctx) => {
                        let (light, view) =
                            gpu_evaluation(ctx, &scene, layout, inout, &materials, &lights, &eyes)?;
                        format!("{light:.2} | {view:.2}")
                    }
                    None => "– | –".to_string(),
                };
                println!(
                    "| {n} | {k} | {label} | {:.0} | {light_ms:.2} | {view_ms:.2} | {view_per_vertex_ms:.2} | {:.2}x | {lighting_frame_ms:.1} | {view_frame_ms:.1} | {raster_encode:.1} | {on_gpu} |",
                    bytes as f64 / n as f64,
                    view_per_vertex_ms / view_ms
                );
            }
        }
        if let Some(bytes) = triple_bytes {
            println!(
                "| {n} | – | triple (topk:512) | {:.0} | | | | | | | | | |",
                bytes as f64 / n as f64
            );
        }
    }
    println!();
    Ok(())
}

/// The in–out evaluation on `ctx`, best wall times in ms: a lighting change (a new lighting each
/// frame: the factor light and the view step) and a view change (the view step alone).
fn gpu_evaluation(
    ctx: &Arc<GpuContext>,
    scene: &scenes::Scene,
    layout: CubemapLayout,
    inout: &InOutScene,
    materials: &Arc<Vec<Arc<relight_server::inout::ViewFactors>>>,
    lights: &[SparseLighting],
    eyes: &[Vec3],
) -> Result<(f64, f64)> {
    let gpu_scene = GpuScene::upload(ctx, &crate::bench::empty_wavelet(scene, layout))?;
    let gpu_inout = GpuInOut::upload(ctx, &inout.file)?;
    let run = |lighting: &SparseLighting, eye: Vec3| {
        let inputs = InOutInputs {
            lighting,
            materials,
            eye,
        };
        gpu_scene.evaluate_inout(&gpu_inout, &inputs).map(|_| ())
    };
    // The first frame pays for first use of the buffers.
    run(&lights[0], eyes[0])?;
    let mut i = 1;
    let mut failed = None;
    let light_ms = best_ms(4, || {
        if let Err(e) = run(&lights[i % lights.len()], eyes[0]) {
            failed = Some(e);
        }
        i += 1;
    });
    let last = &lights[(i - 1) % lights.len()];
    let view_ms = best_ms(8, || {
        if let Err(e) = run(last, eyes[i % eyes.len()]) {
            failed = Some(e);
        }
        i += 1;
    });
    match failed {
        Some(e) => Err(e.into()),
        None => Ok((light_ms, view_ms)),
    }
}

/// The first channel of a single-channel EXR (the Mitsuba references' masks).
fn read_mask(path: &std::path::Path) -> Result<Vec<f32>> {
    let img = exr::prelude::read_first_flat_layer_from_file(path)?;
    Ok(img.layer_data.channel_data.list[0]
        .sample_data
        .values_as_f32()
        .collect())
}

/// Relative L2 over RGB of the pixels where `mask ≥ 0.999`.
fn masked_relative_l2(test: &[[f32; 3]], reference: &[[f32; 3]], mask: &[f32]) -> f64 {
    let (mut num, mut den) = (0f64, 0f64);
    for ((t, r), &m) in test.iter().zip(reference).zip(mask) {
        if m >= 0.999 {
            for c in 0..3 {
                num += (t[c] as f64 - r[c] as f64).powi(2);
                den += (r[c] as f64).powi(2);
            }
        }
    }
    (num / den).sqrt()
}

/// The glossy bunny against Mitsuba (`tests/data/mitsuba`, the rough plastic α 0.2 under sunset
/// from the reference camera): the demo's bunny subdivided to 185K vertices as the triple mode's
/// test has it, the rough plastic's leading 16 factors baked once (rows `topk:128`), and frames
/// with the first 1, 4 and 16, plain and clustered as `bake` clusters by default, with every
/// lighting term. The pixel and triple modes' figures for the same view are tests/tests/mitsuba.rs'.
fn mitsuba() -> Result<()> {
    use relight_server::raster::{rasterize, RasterMesh, Samples};
    let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let data = root.join("tests/data/mitsuba");
    let text = std::fs::read_to_string(root.join("scenes/demo/scene.toml"))?
        .replace("subdivide_to = 11000", "subdivide_to = 100000");
    let manifest = scenes::manifest::SceneManifest::parse(&text, root.join("scenes/demo"), "demo")?;
    let mut scene = scenes::Scene::from_manifest(manifest)?;
    let reference_scene = scenes::Scene::load(&data.join("scene.toml"))?;
    let plastic = Material::RoughPlastic {
        alpha: 0.2,
        int_ior: 1.49,
        diffuse_reflectance: 0.8,
        specular_reflectance: 1.0,
    };
    for (name, m) in scene.materials.iter_mut() {
        if name == "clay" {
            *m = plastic.clone();
        }
    }
    let camera = *reference_scene
        .manifest
        .camera(None)
        .context("the reference camera")?
        .1;
    let env = load_environment(
        &reference_scene
            .manifest
            .resolve(&reference_scene.manifest.environments["sunset"]),
    )?;
    let image = &env.image;
    let reference = relight_server::encode::read_exr(
        &data.join("renders/bunny_roughplastic_a0.2_sunset_rot0.exr"),
    )?
    .rgb;
    let bunny = read_mask(&data.join("renders/mask_bunny.exr"))?;
    let ground = read_mask(&data.join("renders/mask_ground.exr"))?;
    let n = scene.mesh.positions.len();
    let settings = BakeSettings {
        samples_per_texel: 1,
        truncation: Truncation::TopK(128),
        ..BakeSettings::default()
    };
    let layout = settings.validate()?;
    let factors: Vec<MaterialFactors> = scene
        .materials
        .iter()
        .map(|(_, m)| {
            let f = Factorization::of(m, 16);
            let k = f
                .factors
                .len()
                .min(if matches!(m, Material::Lambertian { .. }) {
                    1
                } else {
                    16
                });
            MaterialFactors {
                error: f.relative_error(k),
                tables: f.tables(k),
            }
        })
        .collect();
    let kk = factors.iter().map(|f| f.tables.len()).max().unwrap_or(0);
    let start = Instant::now();
    let (rows, _) = factor_rows(&scene, &settings, &factors, 0..n, &ProgressBar::hidden())?;
    let bake_s = start.elapsed().as_secs_f64();
    let lighting =
        ProjectedEnvironment::new(image, layout, EnvironmentTransform::default()).exact();
    println!("## in–out: the glossy bunny against Mitsuba ({n} vertices, rough plastic α 0.2, sunset, reference camera, every term)");
    println!();
    println!("Rows of the {kk} leading factors baked in {bake_s:.0} s (6×32², one ray per texel, topk:128); the first K of them used.");
    println!();
    println!("| K | BRDF error | transport | B/vertex | bunny | ground | bunny mean ratio |");
    println!("|---|---|---|---|---|---|---|");
    for k in [1usize, 4, 16].into_iter().filter(|&k| k <= kk) {
        let cut = first_factors(&factors, k);
        let sub: Vec<Vec<(u32, f32)>> = (0..n)
            .flat_map(|v| (0..k).map(move |j| (v, j)))
            .map(|(v, j)| rows[v * kk + j].clone())
            .collect();
        let clustered = cpca::compress(
            layout,
            &sub,
            k,
            &scene.mesh.vertex_material,
            &ClusterSettings {
                clusters: n.div_ceil(crate::VERTICES_PER_CLUSTER),
                vectors: 8,
            },
            &settings,
        )?;
        let error = {
            let f = Factorization::of(&plastic, 128);
            f.relative_error(cut.iter().map(|m| m.tables.len()).max().unwrap_or(0))
        };
        for (label, transport) in [
            ("plain", plain(layout, &rows, kk, k)),
            ("CPCA", InOutTransport::Clustered(clustered.clone())),
        ] {
            let bytes = transport.bytes();
            let loaded = InOutScene::new(file_of(&scene, &settings, &cut, transport));
            let materials = loaded.materials(&Default::default())?;
            let radiance = loaded.radiance(&materials, &lighting, camera.frame().origin)?;
            let frame = rasterize(
                RasterMesh {
                    positions: &loaded.file.positions,
                    triangles: &loaded.file.triangles,
                },
                &radiance,
                &camera,
                Samples::Four,
            );
            let green = |v: &[[f32; 3]]| -> f64 {
                v.iter()
                    .zip(&bunny)
                    .filter(|(_, &m)| m >= 0.999)
                    .map(|(p, _)| p[1] as f64)
                    .sum()
            };
            println!(
                "| {k} | {error:.3} | {label} | {:.0} | {:.4} | {:.4} | {:.4} |",
                bytes as f64 / n as f64,
                masked_relative_l2(&frame.rgb, &reference, &bunny),
                masked_relative_l2(&frame.rgb, &reference, &ground),
                green(&frame.rgb) / green(&reference)
            );
        }
    }
    println!();
    Ok(())
}
