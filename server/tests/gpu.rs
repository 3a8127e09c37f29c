//! The wgpu backend against the CPU evaluator and rasterizer, on whatever Vulkan adapter the machine
//! has (lavapipe in CI: Debian's mesa-vulkan-drivers, which `.ci/run` installs).
//!
//! Without an adapter these tests fail when `CI` or `RELIGHT_REQUIRE_GPU` is set, and otherwise skip
//! with a notice on stderr.

mod common;

use std::path::PathBuf;
use std::sync::Arc;

use indicatif::ProgressBar;
use protocol::api::{Background, ImageFormat, OutputSpec, ToneCurve};
use protocol::{Camera, LightingTerm, SparseLighting};
use rand::{Rng, SeedableRng};
use relight_server::background::Backdrop;
use relight_server::gpu::layout::TiledTransport;
use relight_server::gpu::{GpuContext, GpuError, GpuPixels, GpuScene};
use relight_server::raster::{rasterize, Frame, Samples};
use relight_server::reference::relative_l2;
use relight_server::relight;
use relight_server::render::{resolve_camera, ModeFiles};
use relight_server::tonemap::{exposure_scale, Display};
use scenes::bake::{BakeSettings, ReceiverSpec};
use scenes::transport::{Quantization, SparseTransport};
use scenes::wavelet::{bake_wavelet, WaveletTransportFile};

/// A device, or `None` (with a notice) where none exists and none is required.
fn device(budget: u64) -> Option<GpuContext> {
    match GpuContext::new(true, budget) {
        Ok(c) => Some(c),
        Err(e) => {
            let required = std::env::var_os("CI").is_some()
                || std::env::var_os("RELIGHT_REQUIRE_GPU").is_some();
            if required {
                panic!("GPU tests need a Vulkan adapter (apt-get install mesa-vulkan-drivers gives lavapipe): {e}");
            }
            eprintln!("NOTICE: skipping GPU test, no Vulkan adapter: {e}");
            None
        }
    }
}

const BUDGET: u64 = 4 << 30;

/// Largest relative difference per receiver, against the receiver's own magnitude (floored at
/// `floor` of the largest value, so that near-black receivers are compared absolutely).
fn max_relative(a: &[[f32; 3]], b: &[[f32; 3]], floor: f32) -> f32 {
    let peak = b.iter().flatten().fold(0f32, |m, v| m.max(v.abs()));
    a.iter()
        .zip(b)
        .flat_map(|(x, y)| (0..3).map(move |c| (x[c] - y[c]).abs() / y[c].abs().max(floor * peak)))
        .fold(0.0, f32::max)
}

/// Largest difference per receiver against the receiver's magnitude (its largest channel, floored
/// at `floor` of the largest value): for lightings with negative lobes, where one channel of a
/// receiver may sum to nearly zero and its rounding is that of the others.
fn max_relative_to_receiver(a: &[[f32; 3]], b: &[[f32; 3]], floor: f32) -> f32 {
    let peak = b.iter().flatten().fold(0f32, |m, v| m.max(v.abs()));
    a.iter()
        .zip(b)
        .map(|(x, y)| {
            let size = y.iter().fold(0f32, |m, v| m.max(v.abs())).max(floor * peak);
            (0..3)
                .map(|c| (x[c] - y[c]).abs() / size)
                .fold(0.0, f32::max)
        })
        .fold(0.0, f32::max)
}

/// One frame of `scene` in `mode` through the whole pipeline (`render_encoded`) as a linear EXR
/// over black, decoded, and its timings.
fn exr_frame(
    state: &relight_server::http::AppState,
    scene: &relight_server::render::LoadedScene,
    mode: &str,
    material: Option<&serde_json::Value>,
    lighting: &protocol::api::LightingSpec,
    view: Option<&protocol::api::ViewSpec>,
) -> (Frame, relight_server::render::Timings) {
    let output = OutputSpec {
        format: ImageFormat::Exr,
        background: Background::Black,
        ..OutputSpec::default()
    };
    let mode = scene
        .frame_mode(Some(mode), material, &state.families, None)
        .unwrap();
    let encoded = relight_server::render::render_encoded(
        scene,
        &mode,
        lighting,
        view,
        &output,
        &state.environments,
        &state.limits.frame(),
    )
    .unwrap();
    let frame = relight_server::encode::decode_exr(&encoded.bytes).unwrap();
    (frame, encoded.timings)
}

/// A server state on `ctx`.
fn gpu_state(ctx: Arc<GpuContext>) -> relight_server::http::AppState {
    let mut state = relight_server::http::AppState::new(
        common::bundled_environments(),
        relight_server::http::Limits::default(),
    );
    state.gpu = Some(ctx);
    state
}

fn random_lighting(columns: usize, resolution: u32, terms: usize, seed: u64) -> SparseLighting {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
    let mut idx: Vec<u32> = (0..columns as u32).collect();
    for k in 0..terms {
        let j = rng.gen_range(k..idx.len());
        idx.swap(k, j);
    }
    SparseLighting {
        resolution,
        terms: idx[..terms]
            .iter()
            .map(|&index| LightingTerm {
                index,
                rgb: [rng.gen_range(-1.0..2.0), rng.gen(), rng.gen()],
            })
            .collect(),
    }
}

/// A file around a random transport (vertex receivers with no triangles).
fn random_file(receivers: usize, block: u32, q: Quantization) -> WaveletTransportFile {
    let mut file = common::plane_transport();
    let layout = file.transport.layout;
    let mut rng = rand_pcg::Pcg64::seed_from_u64(3);
    let rows: Vec<Vec<(u32, f32)>> = (0..receivers)
        .map(|_| {
            let mut row = Vec::new();
            for i in 0..layout.texel_count() as u32 {
                if rng.gen_bool(0.3) {
                    row.push((i, rng.gen_range(-1.0..1.0)));
                }
            }
            row
        })
        .collect();
    file.transport = SparseTransport::from_rows(layout, &rows, block, q);
    file.tints = (0..receivers)
        .map(|r| [0.9, 0.5, 0.1 + (r % 7) as f32 * 0.1])
        .collect();
    if let scenes::transport::ReceiverGeometry::Vertices {
        positions,
        normals,
        triangles,
    } = &mut file.geometry
    {
        *positions = vec![[0.0; 3]; receivers];
        *normals = vec![[0.0, 1.0, 0.0]; receivers];
        triangles.clear();
    }
    file.meta.receivers = receivers as u32;
    file
}

/// `file` with a random RGB indirect matrix in the same blocks as its scalar one.
fn with_indirect(
    mut file: WaveletTransportFile,
    block: u32,
    q: Quantization,
) -> WaveletTransportFile {
    let layout = file.transport.layout;
    let mut rng = rand_pcg::Pcg64::seed_from_u64(5);
    let rows: Vec<Vec<(u32, [f32; 3])>> = (0..file.meta.receivers)
        .map(|_| {
            let mut row = Vec::new();
            for i in 0..layout.texel_count() as u32 {
                if rng.gen_bool(0.2) {
                    row.push((
                        i,
                        [
                            rng.gen_range(-1.0..1.0),
                            rng.gen(),
                            rng.gen_range(-0.5..0.5),
                        ],
                    ));
                }
            }
            row
        })
        .collect();
    file.indirect = Some(SparseTransport::from_rows(layout, &rows, block, q));
    file
}

#[test]
fn relight_kernel_matches_the_cpu_evaluator() {
    let Some(mut ctx) = device(BUDGET) else {
        return;
    };
    // Small bindings: the transport spans several chunks (dispatches), as large scenes do anywhere.
    ctx.limit_binding_size(1 << 20);
    let ctx = Arc::new(ctx);
    for (q, rgb) in [
        (Quantization::I16, false),
        (Quantization::F32, false),
        (Quantization::I16, true),
        (Quantization::F32, true),
    ] {
        // Blocks of 3,000 receivers: tiles straddle no block, and the last tile of each is partial.
        // With `rgb`, an RGB indirect matrix adds its own chunks and dispatches.
        let mut file = random_file(7_000, 3_000, q);
        if rgb {
            file = with_indirect(file, 3_000, q);
            let tiled = TiledTransport::new(file.indirect.as_ref().unwrap(), 1 << 20).unwrap();
            assert!(tiled.chunks.len() > 1);
        }
        let tiled = TiledTransport::new(&file.transport, 1 << 20).unwrap();
        assert!(tiled.chunks.len() > 1);
        let scene = GpuScene::upload(&ctx, &file).unwrap();
        for terms in [1, 37, 200, 384] {
            let lighting = random_lighting(384, 8, terms, terms as u64);
            let cpu = relight(&file, &lighting).unwrap();
            let gpu = scene.radiance(&lighting).unwrap();
            // Random ± values and lighting: up to 384 terms cancel, and both sides round in f32
            // in their own order (each is within 2e-4 of an f64 sum where a receiver is judged
            // against 0.1% of the peak), so values near zero are judged against 1% of the peak.
            let err = max_relative(&gpu, &cpu, 1e-2);
            assert!(
                err < 1e-4,
                "{q:?}, rgb {rgb}, {terms} terms: max relative difference {err}"
            );
        }
    }
}

#[test]
fn bounced_colour_is_relit_on_the_gpu_like_the_cpu() {
    // A real bake with interreflection in a coloured scene: a scalar and an RGB matrix, both
    // evaluated on the GPU into one radiance buffer, then rasterized.
    let Some(ctx) = device(BUDGET) else { return };
    let ctx = Arc::new(ctx);
    let file = common::bounced_corner_transport();
    assert!(file.indirect.is_some());
    let scene = GpuScene::upload(&ctx, &file).unwrap();
    let lighting = sunset(&file);
    let cpu = relight(&file, &lighting).unwrap();
    // The bounced light is a visible part of the result, not a rounding error.
    let direct =
        relight_server::evaluate::relight_transport(&file.transport, &file.tints, None, &lighting)
            .unwrap();
    assert!(max_relative(&direct, &cpu, 1e-3) > 0.05);
    let gpu = scene.radiance(&lighting).unwrap();
    let err = max_relative(&gpu, &cpu, 1e-3);
    assert!(err < 1e-4, "max relative difference {err}");
    let camera = resolve_camera(&file, None, 4096).unwrap();
    let image = gpu_linear(
        &scene,
        &lighting,
        &camera,
        &coverage_output(true),
        &Backdrop::Transparent,
    );
    let reference = rasterize(
        relight_server::render::raster_mesh(&file.geometry).unwrap(),
        &cpu,
        &camera,
        Samples::Four,
    );
    let l2 = relative_l2(&image.rgb, &reference.rgb);
    assert!(l2 < 0.01, "image relative L2 {l2}");
}

#[test]
fn delta_uploads_write_only_the_changed_coefficients() {
    let Some(ctx) = device(BUDGET) else { return };
    let ctx = Arc::new(ctx);
    let file = random_file(1_500, 65_536, Quantization::I16);
    let scene = GpuScene::upload(&ctx, &file).unwrap();
    let a = random_lighting(384, 8, 100, 1);
    let first = scene.evaluate(&a).unwrap();
    assert_eq!(first.coefficients_uploaded, 100);
    assert_eq!(scene.evaluate(&a).unwrap().coefficients_uploaded, 0);
    // Change 3 values, drop 2 terms, add 1.
    let mut b = a.clone();
    for t in &mut b.terms[..3] {
        t.rgb[1] += 0.5;
    }
    b.terms.truncate(98);
    let unused = (0..384u32)
        .find(|i| !a.terms.iter().any(|t| t.index == *i))
        .unwrap();
    b.terms.push(LightingTerm {
        index: unused,
        rgb: [0.3, 0.2, 0.1],
    });
    assert_eq!(scene.evaluate(&b).unwrap().coefficients_uploaded, 3 + 2 + 1);
    let cpu = relight(&file, &b).unwrap();
    let gpu = scene.radiance(&b).unwrap();
    assert!(max_relative(&gpu, &cpu, 1e-3) < 1e-4);
}

/// `scene` baked small: 8² per face, one ray per texel and pixel.
fn small_bake(scene: &scenes::Scene, receivers: &ReceiverSpec) -> WaveletTransportFile {
    let settings = BakeSettings {
        resolution: 8,
        samples_per_texel: 1,
        pixel_samples: 1,
        ..BakeSettings::default()
    };
    bake_wavelet(scene, receivers, &settings, &ProgressBar::hidden()).unwrap()
}

/// The largest difference between two 8-bit images, in codes.
fn max_code_difference(a: &[u8], b: &[u8]) -> u8 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| x.abs_diff(*y))
        .max()
        .unwrap_or(0)
}

/// Linear output with coverage kept (the rasterizer's own result, before any background), four
/// samples or one.
fn coverage_output(antialias: bool) -> OutputSpec {
    OutputSpec {
        format: ImageFormat::Exr,
        background: Background::Transparent,
        antialias,
        ..OutputSpec::default()
    }
}

/// The GPU's linear frame for `output`.
fn gpu_linear(
    scene: &GpuScene,
    lighting: &SparseLighting,
    camera: &Camera,
    output: &OutputSpec,
    backdrop: &Backdrop,
) -> Frame {
    match scene
        .render(lighting, camera, output, backdrop)
        .unwrap()
        .pixels
    {
        GpuPixels::Linear(f) => f,
        GpuPixels::Srgb8(_) => panic!("linear output asked for"),
    }
}

/// The largest difference, in 8-bit codes, between the GPU's displayed frame for `output` (an
/// 8-bit format) over `backdrop` and the CPU's display of the GPU's own coverage frame (its exposure
/// measured, the background composited, the curve applied): every pixel counts, since both start
/// from the same samples.
fn display_difference(
    scene: &GpuScene,
    lighting: &SparseLighting,
    camera: &Camera,
    view_camera: &Camera,
    output: &OutputSpec,
    backdrop: &Backdrop,
) -> u8 {
    let mut frame = gpu_linear(
        scene,
        lighting,
        camera,
        &coverage_output(output.antialias),
        &Backdrop::Transparent,
    );
    let scale = exposure_scale(&frame, output.auto_exposure(), output.exposure_ev);
    backdrop.composite(&mut frame, view_camera);
    let alpha = output.background == Background::Transparent;
    let expected = Display {
        curve: output.tonemap,
        scale,
    }
    .to_srgb8(&frame, alpha);
    let GpuPixels::Srgb8(rgba) = scene
        .render(lighting, camera, output, backdrop)
        .unwrap()
        .pixels
    else {
        panic!("8-bit output asked for")
    };
    let got: Vec<u8> = if alpha {
        rgba
    } else {
        rgba.chunks_exact(4)
            .flat_map(|p| [p[0], p[1], p[2]])
            .collect()
    };
    max_code_difference(&got, &expected)
}

/// The display settings and backgrounds the display tests cover, for `lighting`.
fn displays(lighting: &SparseLighting) -> Vec<(OutputSpec, Backdrop)> {
    let envs = common::bundled_environments();
    let png = OutputSpec::default();
    vec![
        (
            png,
            Backdrop::Environment {
                image: envs.get("sunset").unwrap(),
                rotation_deg: 30.0,
                scale: 1.5,
            },
        ),
        (
            OutputSpec {
                tonemap: ToneCurve::Clamp,
                exposure_ev: 0.5,
                background: Background::Approximation,
                ..png
            },
            Backdrop::approximation(lighting),
        ),
        (
            OutputSpec {
                background: Background::Transparent,
                exposure_ev: -1.0,
                ..png
            },
            Backdrop::Transparent,
        ),
        (
            OutputSpec {
                format: ImageFormat::Jpeg,
                background: Background::Black,
                auto_exposure: Some(false),
                antialias: false,
                ..png
            },
            Backdrop::Black,
        ),
    ]
}

/// The demo scene baked small.
fn demo(receivers: ReceiverSpec) -> WaveletTransportFile {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let manifest =
        scenes::manifest::SceneManifest::load(&root.join("scenes/demo/scene.toml")).unwrap();
    small_bake(&scenes::Scene::from_manifest(manifest).unwrap(), &receivers)
}

fn sunset(file: &WaveletTransportFile) -> SparseLighting {
    let envs = common::bundled_environments();
    relight_server::render::resolve_lighting(
        file,
        &protocol::api::LightingSpec::Environment {
            name: "sunset".into(),
            rotation_deg: 30.0,
            exposure_ev: 0.0,
            terms: 150,
            weighting: protocol::Weighting::Area,
        },
        &envs,
    )
    .unwrap()
}

#[test]
fn gpu_rasterized_images_match_the_cpu_rasterizer() {
    let Some(ctx) = device(BUDGET) else { return };
    let ctx = Arc::new(ctx);
    let file = demo(ReceiverSpec::Vertices);
    let lighting = sunset(&file);
    let scene = GpuScene::upload(&ctx, &file).unwrap();
    let mut camera = resolve_camera(&file, None, 4096).unwrap();
    for (w, h) in [(256, 192), (333, 250)] {
        camera.width = w;
        camera.height = h;
        let radiance = relight(&file, &lighting).unwrap();
        for (antialias, samples) in [(true, Samples::Four), (false, Samples::One)] {
            let cpu = rasterize(
                relight_server::render::raster_mesh(&file.geometry).unwrap(),
                &radiance,
                &camera,
                samples,
            );
            let gpu = gpu_linear(
                &scene,
                &lighting,
                &camera,
                &coverage_output(antialias),
                &Backdrop::Transparent,
            );
            // The same sample positions and fill rule, but the GPU projects and snaps vertices in
            // its own arithmetic: a sample within rounding of an edge may go to the neighbour
            // (the same radiance to float precision inside the mesh) or, on a silhouette, change the
            // coverage. Tolerance: 99% of pixels within 1e-3 relative, the image's relative L2
            // difference under 1%, 99.5% of pixels with the same coverage.
            let peak = cpu.rgb.iter().flatten().fold(0f32, |m, v| m.max(*v));
            let close = gpu
                .rgb
                .iter()
                .zip(&cpu.rgb)
                .filter(|(g, c)| {
                    (0..3).all(|k| (g[k] - c[k]).abs() <= 1e-3 * c[k].abs().max(1e-3 * peak))
                })
                .count();
            let frac = close as f64 / gpu.rgb.len() as f64;
            let same_coverage = gpu
                .alpha
                .iter()
                .zip(&cpu.alpha)
                .filter(|(a, b)| a == b)
                .count() as f64
                / gpu.alpha.len() as f64;
            let l2 = relative_l2(&gpu.rgb, &cpu.rgb);
            eprintln!("{w}x{h} {samples:?}: {frac:.4} of pixels within 1e-3, relative L2 {l2:.2e}, coverage equal on {same_coverage:.4}");
            assert!(
                frac > 0.99 && l2 < 0.01 && same_coverage > 0.995,
                "{w}x{h} {samples:?}: {frac:.4} of pixels close, relative L2 {l2:.5}, coverage {same_coverage:.4}"
            );
        }
        // The display stages on the GPU: within one 8-bit code of the CPU's on the GPU's own
        // samples, for every curve, exposure and background.
        for (output, backdrop) in displays(&lighting) {
            let worst = display_difference(&scene, &lighting, &camera, &camera, &output, &backdrop);
            assert!(
                worst <= 1,
                "{output:?}: the display differs by {worst} codes"
            );
        }
    }
}

#[test]
fn the_gpu_leaves_no_holes_in_the_demo_frames() {
    let Some(ctx) = device(BUDGET) else { return };
    let ctx = Arc::new(ctx);
    let file = demo(ReceiverSpec::Vertices);
    let lighting = sunset(&file);
    let scene = GpuScene::upload(&ctx, &file).unwrap();
    let front = resolve_camera(&file, None, 4096).unwrap();
    let mut side = front;
    side.origin = [2.4, 0.9, 1.2];
    for base in [front, side] {
        for size in [512, 1024] {
            let mut camera = base;
            camera.width = size;
            camera.height = size;
            let f = gpu_linear(
                &scene,
                &lighting,
                &camera,
                &coverage_output(true),
                &Backdrop::Transparent,
            );
            let covered = f.alpha.iter().filter(|&&a| a == 1.0).count();
            assert!(covered > f.alpha.len() / 4, "{covered} covered");
            assert_eq!(f.holes(), [], "{size}²");
        }
    }
}

#[test]
fn pixel_receivers_are_the_image() {
    let Some(ctx) = device(BUDGET) else { return };
    let ctx = Arc::new(ctx);
    let plane = common::plane_transport();
    let camera = *plane.meta.cameras.get("top").unwrap();
    let scene_file = {
        let root = PathBuf::from(".");
        let scene = scenes::Scene::from_manifest(
            scenes::manifest::SceneManifest::parse(common::PLANE_SCENE, root, "inline").unwrap(),
        )
        .unwrap();
        small_bake(&scene, &ReceiverSpec::Pixels(camera))
    };
    let lighting = random_lighting(384, 8, 120, 5);
    let scene = GpuScene::upload(&ctx, &scene_file).unwrap();
    let cpu = relight(&scene_file, &lighting).unwrap();
    let frame = gpu_linear(
        &scene,
        &lighting,
        &camera,
        &coverage_output(true),
        &Backdrop::Transparent,
    );
    assert_eq!((frame.width, frame.height), (64, 48));
    assert!(max_relative(&frame.rgb, &cpu, 1e-3) < 1e-4);
    // The bake's coverage is the frame's alpha (the plane fills part of the view).
    let scenes::transport::ReceiverGeometry::Pixels { coverage, .. } = &scene_file.geometry else {
        panic!("pixel receivers")
    };
    assert_eq!(&frame.alpha, coverage);
    assert!(coverage.contains(&0.0) && coverage.contains(&1.0));
    // Displayed on the device straight from the radiance buffer, over each background.
    for (output, backdrop) in displays(&lighting) {
        let worst = display_difference(&scene, &lighting, &camera, &camera, &output, &backdrop);
        assert!(
            worst <= 1,
            "{output:?}: the display differs by {worst} codes"
        );
    }
}

#[test]
fn scenes_beyond_the_memory_budget_are_refused() {
    let Some(ctx) = device(4 << 20) else { return };
    let ctx = Arc::new(ctx);
    let file = random_file(20_000, 65_536, Quantization::I16);
    match GpuScene::upload(&ctx, &file) {
        Err(GpuError::OutOfMemory { needed, budget, .. }) => {
            assert!(needed > budget);
            assert_eq!(ctx.allocated(), 0, "a refused scene holds no budget");
        }
        other => panic!("expected OutOfMemory, got {other:?}"),
    }
    let small = random_file(50, 65_536, Quantization::I16);
    let scene = GpuScene::upload(&ctx, &small).unwrap();
    assert_eq!(ctx.allocated(), scene.reserved_bytes());
    drop(scene);
    assert_eq!(ctx.allocated(), 0);
}

#[test]
fn a_lost_device_is_reported() {
    let Some(ctx) = device(BUDGET) else { return };
    let ctx = Arc::new(ctx);
    let file = random_file(500, 65_536, Quantization::I16);
    let scene = GpuScene::upload(&ctx, &file).unwrap();
    let lighting = random_lighting(384, 8, 20, 2);
    scene.evaluate(&lighting).unwrap();
    ctx.destroy_device();
    assert!(matches!(
        scene.evaluate(&lighting),
        Err(GpuError::DeviceLost(_))
    ));
    assert!(matches!(
        GpuScene::upload(&ctx, &file),
        Err(GpuError::DeviceLost(_))
    ));
}

/// Decodes a PNG to RGB bytes.
fn png_rgb(bytes: &[u8]) -> Vec<u8> {
    image::load_from_memory(bytes).unwrap().to_rgb8().into_raw()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_server_renders_on_the_gpu_and_falls_back_to_the_cpu() {
    use relight_server::http::{AppState, Limits};
    let Some(ctx) = device(BUDGET) else { return };
    let ctx = Arc::new(ctx);
    let mut state = AppState::new(common::bundled_environments(), Limits::default());
    state.gpu = Some(ctx.clone());
    let state = Arc::new(state);
    let scene = state
        .insert_scene("plane", common::plane_transport(), Default::default())
        .unwrap();
    assert_eq!(scene.backend(), "gpu");
    let addr = common::spawn(state.clone()).await;
    let client = reqwest::Client::new();
    let scene_info = || async {
        let r = client
            .get(format!("http://{addr}/v1/scenes/plane"))
            .send()
            .await
            .unwrap();
        r.json::<protocol::api::SceneInfo>().await.unwrap()
    };
    let info = scene_info().await;
    assert_eq!(info.backend, "gpu");
    assert!(info.gpu_bytes > 0);
    assert_eq!(
        info.backend_note.as_deref(),
        Some(ctx.adapter().name.as_str())
    );
    let body = serde_json::json!({
        "lighting": {"kind": "environment", "name": "sunset", "terms": 100},
        "output": {"format": "png"}
    });
    // One request through the server (on the GPU), and the same request on the CPU path.
    let post = async |body: &serde_json::Value| {
        let r = client
            .post(format!("http://{addr}/v1/scenes/plane/render"))
            .json(body)
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 200);
        r.bytes().await.unwrap().to_vec()
    };
    let cpu_scene = relight_server::render::LoadedScene::cpu(scene.file.clone());
    let on_cpu = |body: &serde_json::Value| {
        let req: protocol::api::RenderRequest = serde_json::from_value(body.clone()).unwrap();
        relight_server::render::render_encoded(
            &cpu_scene,
            &relight_server::render::FrameMode::Wavelet,
            &req.lighting,
            None,
            &req.output,
            &state.environments,
            &state.limits.frame(),
        )
        .unwrap()
        .bytes
    };
    let gpu = png_rgb(&post(&body).await);
    let cpu = png_rgb(&on_cpu(&body));
    // Same tolerance as the image test: edge pixels may differ, interiors within one code.
    let close = common::pixels_within_one_code(&gpu, &cpu);
    assert!(
        close as f64 >= 0.99 * (gpu.len() / 3) as f64,
        "{close} of {} pixels within one code",
        gpu.len() / 3
    );
    // Linear EXR through the GPU (linear readback, no tone mapping) against the CPU's EXR.
    let exr_body = serde_json::json!({
        "lighting": {"kind": "environment", "name": "sunset", "terms": 100},
        "output": {"format": "exr"}
    });
    let dir = std::env::temp_dir().join(format!("relight-gpu-exr-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("gpu.exr"), post(&exr_body).await).unwrap();
    let gpu_exr = relight_server::encode::read_exr(&dir.join("gpu.exr")).unwrap();
    std::fs::write(dir.join("cpu.exr"), on_cpu(&exr_body)).unwrap();
    let cpu_exr = relight_server::encode::read_exr(&dir.join("cpu.exr")).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    let close = gpu_exr
        .rgb
        .iter()
        .zip(&cpu_exr.rgb)
        .filter(|(g, c)| (0..3).all(|k| (g[k] - c[k]).abs() <= 1e-3 * c[k].abs().max(1e-3)))
        .count();
    assert!(
        close * 100 >= 99 * cpu_exr.rgb.len(),
        "{close} of {} EXR pixels close",
        cpu_exr.rgb.len()
    );
    // A lost device: the next frames come from the CPU, byte-identical to the CPU path.
    ctx.destroy_device();
    assert_eq!(png_rgb(&post(&body).await), cpu);
    let info = scene_info().await;
    assert_eq!(info.backend, "cpu");
    assert!(info.backend_note.unwrap().contains("lost"));
    let metrics = client
        .get(format!("http://{addr}/metrics"))
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    assert!(
        metrics.contains("relight_gpu_frames_total 2\n"),
        "{metrics}"
    );
    assert!(metrics.contains("relight_gpu_device_lost 1\n"), "{metrics}");
}

#[test]
fn a_scene_over_the_budget_is_served_from_the_cpu() {
    use relight_server::http::{AppState, Limits};
    let Some(ctx) = device(64 << 10) else { return };
    let mut state = AppState::new(common::bundled_environments(), Limits::default());
    state.gpu = Some(Arc::new(ctx));
    let scene = state
        .insert_scene("plane", common::plane_transport(), Default::default())
        .unwrap();
    assert_eq!(scene.backend(), "cpu");
    let note = scene.backend_note().unwrap();
    assert!(note.contains("GPU memory"), "{note}");
    assert_eq!(state.gpu.as_ref().unwrap().allocated(), 0);
}

#[test]
fn concurrent_frames_share_the_two_slots_correctly() {
    let Some(ctx) = device(BUDGET) else { return };
    let ctx = Arc::new(ctx);
    let file = random_file(3_000, 65_536, Quantization::I16);
    let scene = GpuScene::upload(&ctx, &file).unwrap();
    let camera = Camera {
        origin: [0.0, 1.0, 3.0],
        target: [0.0, 0.0, 0.0],
        up: [0.0, 1.0, 0.0],
        fov_x_deg: 40.0,
        width: 40,
        height: 30,
    };
    // Four threads, different lighting each frame: every readback must be its own frame's, and
    // each slot's delta state must stay consistent with what it last uploaded.
    std::thread::scope(|s| {
        for thread in 0..4u64 {
            let (scene, file, camera) = (&scene, &file, &camera);
            s.spawn(move || {
                for frame in 0..6u64 {
                    let lighting =
                        random_lighting(384, 8, 20 + 30 * frame as usize, thread * 100 + frame);
                    let cpu = relight(file, &lighting).unwrap();
                    let gpu = scene.radiance(&lighting).unwrap();
                    assert!(
                        max_relative(&gpu, &cpu, 1e-3) < 1e-4,
                        "thread {thread} frame {frame}"
                    );
                    // A full frame through the same slots (no triangles: the image is black).
                    let f = scene
                        .render(&lighting, camera, &coverage_output(true), &Backdrop::Black)
                        .unwrap();
                    assert_eq!((f.width, f.height), (40, 30));
                }
            });
        }
    });
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_websocket_session_uploads_only_its_lighting_deltas() {
    use futures_util::{SinkExt, StreamExt};
    use relight_server::http::{AppState, Limits};
    use tokio_tungstenite::tungstenite::Message;
    let Some(ctx) = device(BUDGET) else { return };
    let mut state = AppState::new(common::bundled_environments(), Limits::default());
    state.gpu = Some(Arc::new(ctx));
    let state = Arc::new(state);
    state
        .insert_scene("plane", common::plane_transport(), Default::default())
        .unwrap();
    let addr = common::spawn(state.clone()).await;
    let (mut ws, _) =
        tokio_tungstenite::connect_async(format!("ws://{addr}/v1/scenes/plane/stream"))
            .await
            .unwrap();
    let mut frames = 0;
    let next_frame = async |ws: &mut tokio_tungstenite::WebSocketStream<_>| loop {
        match tokio::time::timeout(std::time::Duration::from_secs(20), ws.next())
            .await
            .unwrap()
            .unwrap()
            .unwrap()
        {
            Message::Binary(b) => {
                let (h, png) = protocol::stream::FrameHeader::decode(&b).unwrap();
                assert_eq!((h.width, h.height), (64, 48));
                assert!(!png.is_empty());
                ws.send(Message::Text(
                    serde_json::json!({"type": "ack", "frame": h.frame})
                        .to_string()
                        .into(),
                ))
                .await
                .unwrap();
                return;
            }
            Message::Text(t) => assert!(!t.contains("\"error\""), "{t}"),
            _ => {}
        }
    };
    let send = |v: serde_json::Value| Message::Text(v.to_string().into());
    ws.send(send(
        serde_json::json!({"type": "hello", "protocol_version": 1}),
    ))
    .await
    .unwrap();
    let lighting: Vec<serde_json::Value> = (0..40)
        .map(|i| serde_json::json!({"index": i * 9, "rgb": [1.0, 0.5, 0.25]}))
        .collect();
    ws.send(send(serde_json::json!({"type": "set_lighting", "seq": 1, "lighting": {"kind": "coefficients", "lighting": {"resolution": 8, "terms": lighting}}}))).await.unwrap();
    next_frame(&mut ws).await;
    frames += 1;
    // One value changed and one term added: two coefficients, not the whole lighting, go up.
    ws.send(send(serde_json::json!({"type": "update_lighting", "seq": 2, "resolution": 8, "changes": [{"index": 9, "rgb": [2.0, 1.0, 0.5]}, {"index": 5, "rgb": [0.1, 0.1, 0.1]}]}))).await.unwrap();
    next_frame(&mut ws).await;
    frames += 1;
    let metrics = reqwest::get(format!("http://{addr}/metrics"))
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    assert!(
        metrics.contains(&format!("relight_gpu_frames_total {frames}\n")),
        "{metrics}"
    );
    assert!(
        metrics.contains("relight_gpu_coefficients_uploaded_total 42\n"),
        "{metrics}"
    );
}

#[test]
fn a_frame_beyond_the_device_limits_fails_alone() {
    let Some(mut ctx) = device(BUDGET) else {
        return;
    };
    ctx.limit_binding_size(1 << 20);
    let ctx = Arc::new(ctx);
    let file = common::plane_transport();
    let scene = GpuScene::upload(&ctx, &file).unwrap();
    let lighting = random_lighting(384, 8, 50, 4);
    let mut camera = resolve_camera(&file, None, 4096).unwrap();
    // 512 × 512 linear rows are 4 MiB, over the 1 MiB binding.
    camera.width = 512;
    camera.height = 512;
    match scene.render(&lighting, &camera, &coverage_output(true), &Backdrop::Black) {
        Err(GpuError::Failed(m)) => assert!(m.contains("exceeds the device's limits"), "{m}"),
        other => panic!("expected a refusal, got {:?}", other.map(|f| f.width)),
    }
    assert_eq!(ctx.lost(), None, "a refused frame does not lose the device");
    camera.width = 64;
    camera.height = 48;
    let f = scene
        .render(&lighting, &camera, &coverage_output(true), &Backdrop::Black)
        .unwrap();
    assert_eq!((f.width, f.height), (64, 48));
}

/// Random visibility rows (ascending indices, ± values) for `vertices` vertices of a 6×8² basis.
fn random_visibility(vertices: usize, seed: u64) -> scenes::triple::VisibilityRows {
    random_visibility_at(protocol::CubemapLayout::new(8).unwrap(), vertices, seed)
}

/// [`random_visibility`] over `layout`.
fn random_visibility_at(
    layout: protocol::CubemapLayout,
    vertices: usize,
    seed: u64,
) -> scenes::triple::VisibilityRows {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
    let rows: Vec<Vec<(u32, f32)>> = (0..vertices)
        .map(|_| {
            let mut row = Vec::new();
            for i in 0..layout.texel_count() as u32 {
                if rng.gen_bool(0.25) {
                    row.push((i, rng.gen_range(-1.0..1.0)));
                }
            }
            row
        })
        .collect();
    scenes::triple::VisibilityRows::from_rows(layout, &rows)
}

/// A selection reading rows `rows` of two glossy materials (and, for every seventh vertex, none:
/// a Lambertian-like vertex; every eleventh faces away).
fn random_selection(
    vertices: usize,
    rows: std::ops::Range<u32>,
    seed: u64,
) -> Vec<relight_server::triple::VertexLobe> {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
    (0..vertices)
        .map(|v| {
            let w: [f32; 4] = std::array::from_fn(|_| rng.gen_range(0.0..1.0));
            let sum: f32 = w.iter().sum();
            let mut lobe = relight_server::triple::VertexLobe {
                material: (v % 2) as u16,
                rows: std::array::from_fn(|_| rng.gen_range(rows.clone())),
                weights: w.map(|x| x / sum),
                lobe_scale: [rng.gen(), rng.gen(), rng.gen()],
                diffuse: [rng.gen(), rng.gen(), rng.gen()],
            };
            if v % 5 == 0 {
                // A tap on the grid: one row, weight 1.
                lobe.weights = [1.0, 0.0, 0.0, 0.0];
            }
            if v % 7 == 0 {
                lobe.lobe_scale = [0.0; 3];
            }
            if v % 11 == 0 {
                lobe.lobe_scale = [0.0; 3];
                lobe.diffuse = [0.0; 3];
            }
            lobe
        })
        .collect()
}

/// A Phong material of `exponent` and a GGX conductor (α 0.3), tabulated over `layout` to
/// `tolerance`.
fn phong_and_ggx(
    layout: protocol::CubemapLayout,
    exponent: f32,
    tolerance: f32,
) -> Vec<relight_server::triple::TripleMaterial> {
    [
        scenes::brdf::Material::Phong {
            exponent,
            specular_reflectance: [0.5, 0.4, 0.3],
            diffuse_reflectance: [0.2, 0.2, 0.2],
        },
        scenes::brdf::Material::RoughConductor {
            alpha: 0.3,
            specular_reflectance: [0.9, 0.8, 0.6],
            eta: None,
            k: None,
        },
    ]
    .iter()
    .map(|m| relight_server::triple::TripleMaterial::tabulated(m, layout, 8, tolerance))
    .collect()
}

/// The triple-product gather on the GPU against the CPU's, frame after frame as a session edits one
/// thing at a time: within 1e-4 of the CPU for every vertex, with visibility in several chunks, a
/// view change uploading only the products it adds, a repeated frame uploading nothing, a lighting
/// change refilling the pool, and a view that reads more than the pool's free slots evicting what it
/// does not read.
#[test]
fn triple_gather_on_the_gpu_matches_the_cpu() {
    use relight_server::triple::gpu::{GpuTriple, TripleInputs};
    use relight_server::triple::{relight as triple_relight, LightingProducts};
    let Some(mut ctx) = device(BUDGET) else {
        return;
    };
    let vertices = 1_500;
    let visibility = random_visibility(vertices, 11);
    let layout = visibility.layout;
    // 1,500 rows of ~96 entries (576 KB): 128 KiB bindings make five chunks, and a pool of 84
    // slots of 6 KiB over four bindings of 21.
    ctx.limit_binding_size(128 << 10);
    let ctx = Arc::new(ctx);
    let scene = GpuScene::upload(&ctx, &random_file(vertices, 3_000, Quantization::I16)).unwrap();
    let triple = GpuTriple::upload(&ctx, &visibility, &vec![[0.0; 3]; vertices], &[]).unwrap();
    assert_eq!((triple.chunks(), triple.capacity()), (5, 84));
    let materials = phong_and_ggx(layout, 30.0, 0.0);
    // (lighting seed, selection rows): a first frame; a view change overlapping it; the same frame
    // again; a lighting change; a view reading 80 rows of which few are held. Products made on the
    // CPU and uploaded, then made on the device from its copy of the tables (products.wgsl), each
    // way with a pool of its own.
    let frames = [
        (1, 0..30),
        (1, 20..50),
        (1, 20..50),
        (2, 20..50),
        (2, 100..140),
    ];
    // The tables (1.2 MB) exceed the 128 KiB bindings: there the CPU makes every product. The
    // device makes them where its bindings hold the tables.
    assert!(!materials.iter().any(|m| triple.makes_products(&m.table)));
    let whole = Arc::new(device(BUDGET).expect("a device was found above"));
    let whole_scene =
        GpuScene::upload(&whole, &random_file(vertices, 3_000, Quantization::I16)).unwrap();
    for on_device in [false, true] {
        let (ctx, scene) = match on_device {
            false => (&ctx, &scene),
            true => (&whole, &whole_scene),
        };
        let triple = GpuTriple::upload(ctx, &visibility, &vec![[0.0; 3]; vertices], &[]).unwrap();
        assert_eq!(
            materials.iter().all(|m| triple.makes_products(&m.table)),
            on_device
        );
        let mut uploads = Vec::new();
        let mut products = None::<(u64, LightingProducts)>;
        for (k, (seed, rows)) in frames.clone().into_iter().enumerate() {
            let lighting = random_lighting(layout.texel_count(), 8, 200, seed);
            if products.as_ref().map(|p| p.0) != Some(seed) {
                products = Some((seed, LightingProducts::new(layout, &lighting)));
            }
            let p = &mut products.as_mut().unwrap().1;
            let selection = random_selection(vertices, rows, k as u64 / 2);
            let made = p.prepare_rows(&materials, &selection, None, |_| !on_device);
            assert_eq!(
                made == 0,
                on_device || k == 2,
                "frame {k}: {made} made on the CPU"
            );
            let inputs = TripleInputs {
                materials: &materials,
                selection: &selection,
                products: p,
                lighting_key: seed,
            };
            uploads.push(
                scene
                    .evaluate_triple(&triple, &inputs)
                    .unwrap()
                    .coefficients_uploaded,
            );
            let mut reference = LightingProducts::new(layout, &lighting);
            reference.prepare(&materials, &selection);
            let cpu = triple_relight(&visibility, &selection, &reference);
            let gpu = scene.triple_radiance(&triple, &inputs).unwrap();
            let err = max_relative(&gpu, &cpu, 1e-2);
            assert!(
                err < 1e-4,
                "frame {k}, products on the device {on_device}: max relative difference {err}"
            );
            // Vertices facing away are black.
            assert!(gpu.iter().step_by(11).all(|c| *c == [0.0; 3]));
        }
        // Rows × 2 materials: 60 products; 40 new (20 held, the 40 unread ones evicted for room);
        // none; 60 for the new lighting; 80 (all 60 held evicted).
        assert_eq!(uploads, [60, 40, 0, 60, 80], "on the device {on_device}");
    }
    // A view reading more products than the pool holds is refused (the service renders that frame
    // on the CPU).
    let lighting = random_lighting(layout.texel_count(), 8, 200, 3);
    let mut p = LightingProducts::new(layout, &lighting);
    let selection = random_selection(vertices, 0..60, 9);
    p.prepare(&materials, &selection);
    let inputs = TripleInputs {
        materials: &materials,
        selection: &selection,
        products: &p,
        lighting_key: 3,
    };
    let err = scene.evaluate_triple(&triple, &inputs).unwrap_err();
    assert!(
        err.to_string().contains("120 lighting × BRDF products") && err.to_string().contains("84"),
        "{err}"
    );
}

/// Products made on the device (products.wgsl) at the face sizes its workgroup arrays are sized for
/// (16² and 32², the service's): the gather over them within 1e-4 of the CPU's over the CPU's
/// products, for a Phong and a GGX table whose rows touch few faces and most of them.
#[test]
fn triple_products_on_the_device_match_the_cpu_at_every_face_size() {
    use relight_server::triple::gpu::{GpuTriple, TripleInputs};
    use relight_server::triple::{relight as triple_relight, LightingProducts};
    let Some(ctx) = device(BUDGET) else {
        return;
    };
    let ctx = Arc::new(ctx);
    let vertices = 200;
    let scene = GpuScene::upload(&ctx, &random_file(vertices, 3_000, Quantization::I16)).unwrap();
    for n in [16, 32] {
        let layout = protocol::CubemapLayout::new(n).unwrap();
        let visibility = random_visibility_at(layout, vertices, n as u64);
        let triple = GpuTriple::upload(&ctx, &visibility, &vec![[0.0; 3]; vertices], &[]).unwrap();
        let materials = phong_and_ggx(layout, 200.0, 0.01);
        assert!(materials.iter().all(|m| triple.makes_products(&m.table)));
        let lighting = random_lighting(layout.texel_count(), n, 300, 5);
        let selection = random_selection(vertices, 0..40, 1);
        let mut on_device = LightingProducts::new(layout, &lighting);
        assert_eq!(
            on_device.prepare_rows(&materials, &selection, None, |_| false),
            0
        );
        let inputs = TripleInputs {
            materials: &materials,
            selection: &selection,
            products: &on_device,
            lighting_key: 1,
        };
        let gpu = scene.triple_radiance(&triple, &inputs).unwrap();
        let mut reference = LightingProducts::new(layout, &lighting);
        reference.prepare(&materials, &selection);
        let cpu = triple_relight(&visibility, &selection, &reference);
        let err = max_relative(&gpu, &cpu, 1e-2);
        assert!(err < 1e-4, "6×{n}²: max relative difference {err}");
    }
}

/// A scene loaded with its triple-product transport on a server with a GPU renders the triple mode
/// there: a glossy member's frame comes from the GPU (no fallback) and matches the CPU's frame of
/// the same request as closely as the wavelet mode's GPU frames match the CPU rasterizer, also when
/// the wavelet transport's mesh was refined and the triple transport's was not (as in the demo).
#[test]
fn the_triple_mode_renders_on_the_gpu_like_the_cpu() {
    let triple = common::plane_triple_transport();
    let refined = common::refined_plane_transport();
    let scenes::transport::ReceiverGeometry::Vertices { positions, .. } = &refined.geometry else {
        unreachable!()
    };
    assert!(positions.len() > triple.positions.len());
    for wavelet in [common::plane_transport(), refined] {
        triple_frame_on_the_gpu_like_the_cpu(wavelet, triple.clone());
    }
}

fn triple_frame_on_the_gpu_like_the_cpu(
    wavelet: WaveletTransportFile,
    triple: scenes::triple::TripleTransportFile,
) {
    use relight_server::render::LoadedScene;
    let Some(ctx) = device(BUDGET) else { return };
    let state = gpu_state(Arc::new(ctx));
    let scene = state
        .insert_scene("plane", wavelet, ModeFiles::triple(triple.clone()))
        .unwrap();
    let gpu_triple = scene.triple.as_ref().unwrap().gpu.as_ref();
    assert!(gpu_triple.is_some_and(|t| t.vertices() > 0));
    let mut cpu_scene = LoadedScene::cpu(scene.file.clone());
    cpu_scene.attach_triple(triple).unwrap();
    let material = serde_json::json!({"m": {"type": "rough_conductor", "alpha": 0.1, "specular_reflectance": [0.9, 0.6, 0.5]}});
    let lighting: protocol::api::LightingSpec = serde_json::from_value(
        serde_json::json!({"kind": "environment", "name": "sunset", "terms": 300}),
    )
    .unwrap();
    let frame =
        |scene: &LoadedScene| exr_frame(&state, scene, "triple", Some(&material), &lighting, None);
    let ((g, gpu), (c, cpu)) = (frame(&scene), frame(&cpu_scene));
    assert!(gpu.gpu, "{:?}", gpu.gpu_fallback);
    assert!(!cpu.gpu);
    assert!(gpu.gpu_coefficients_uploaded > 0);
    // The tolerance of `gpu_rasterized_images_match_the_cpu_rasterizer`, for the same reason: the
    // radiance agrees within 1e-4 (above), the rasterizers snap edges in their own arithmetic.
    let l2 = relative_l2(&g.rgb, &c.rgb);
    let peak = c.rgb.iter().flatten().fold(0f32, |m, v| m.max(*v));
    assert!(peak > 0.0);
    let close = g
        .rgb
        .iter()
        .zip(&c.rgb)
        .filter(|(a, b)| (0..3).all(|k| (a[k] - b[k]).abs() <= 1e-3 * b[k].abs().max(1e-3 * peak)))
        .count() as f64
        / g.rgb.len() as f64;
    eprintln!("triple frame: relative L2 {l2:.2e}, {close:.4} of pixels within 1e-3");
    assert!(
        l2 < 0.01 && close > 0.99,
        "relative L2 {l2}, {close} of pixels close"
    );
}

/// A GPU triple frame gathers only the vertices that may face its view
/// (`raster::vertices_facing`; the device rasterizes after the gather, so the frame cannot ask which
/// vertices the view reads): the same frame, bit for bit, linear and tone mapped, as one gathered at
/// every vertex, from a view of the whole scene, a close view of one corner and a view from below
/// (back faces only); its radiance is the every-vertex gather's at the vertices kept and zero at the
/// others.
#[test]
fn gpu_triple_frames_gather_only_the_vertices_facing_the_view() {
    use relight_server::raster::{vertices_facing, RasterMesh};
    use relight_server::render::{
        render_pixels, resolve_lighting, FrameMode, FramePixels, Timings,
    };
    use relight_server::triple::scene::TripleCache;
    let Some(ctx) = device(BUDGET) else { return };
    let state = gpu_state(Arc::new(ctx));
    let scene = state
        .insert_scene(
            "plane",
            common::plane_transport(),
            ModeFiles::triple(common::plane_triple_transport()),
        )
        .unwrap();
    let material = serde_json::json!({"m": {"type": "rough_conductor", "alpha": 0.1, "specular_reflectance": [0.9, 0.6, 0.5]}});
    let mode = scene
        .frame_mode(Some("triple"), Some(&material), &state.families, None)
        .unwrap();
    let FrameMode::Triple { materials, .. } = &mode else {
        unreachable!("the triple mode")
    };
    let spec: protocol::api::LightingSpec = serde_json::from_value(
        serde_json::json!({"kind": "environment", "name": "sunset", "terms": 300}),
    )
    .unwrap();
    let lighting = resolve_lighting(&scene.file, &spec, &state.environments).unwrap();
    let triple = scene.triple.as_ref().unwrap();
    let (gpu, gpu_triple) = (scene.gpu.as_ref().unwrap(), triple.gpu.as_ref().unwrap());
    let mesh = RasterMesh {
        positions: &triple.file.positions,
        triangles: &triple.file.triangles,
    };
    let vertices = mesh.positions.len();
    // (origin, target, vertices facing).
    let views = [
        ([0.0, 2.0, 2.0], [0.0, 0.0, 0.0], vertices),
        ([0.7, 0.25, 0.7], [1.0, 0.0, 1.0], 4),
        ([0.3, -1.5, 0.4], [0.0, 0.0, 0.0], 0),
    ];
    let mut session = TripleCache::default();
    for (k, (origin, target, expected)) in views.into_iter().enumerate() {
        let camera = Camera {
            origin,
            target,
            up: [0.0, 1.0, 0.0],
            fov_x_deg: 60.0,
            width: 96,
            height: 72,
        };
        let facing = vertices_facing(mesh, &camera);
        assert_eq!(
            facing.iter().filter(|&&f| f).count(),
            expected,
            "view {k}: vertices facing of {vertices}"
        );
        // A session keeps them for its next frame from the same camera (and finds a new
        // camera's: `session` held the previous view's).
        let kept = triple.facing(&camera, &mut session);
        assert_eq!(*kept, *facing);
        assert!(Arc::ptr_eq(&kept, &triple.facing(&camera, &mut session)));
        let view = protocol::api::ViewSpec::Camera { camera };
        let eye = glam::Vec3::from(origin);
        for format in [ImageFormat::Exr, ImageFormat::Png] {
            let output = OutputSpec {
                format,
                background: Background::Black,
                ..OutputSpec::default()
            };
            let mut timings = Timings::default();
            let served = render_pixels(
                &scene,
                &mode,
                &lighting,
                Some(&view),
                &output,
                &Backdrop::Black,
                &state.limits.frame(),
                None,
                &mut timings,
            )
            .unwrap();
            assert!(timings.gpu, "{:?}", timings.gpu_fallback);
            let mut cache = TripleCache::default();
            let inputs = triple.inputs(materials, &lighting, eye, &mut cache, None);
            let every = gpu
                .render_triple(gpu_triple, &inputs, &camera, &output, &Backdrop::Black)
                .unwrap();
            match (served, every.pixels) {
                (FramePixels::Linear { frame, .. }, GpuPixels::Linear(all)) => {
                    assert!(frame.alpha.iter().any(|&a| a > 0.0), "view {k}: covered");
                    assert_eq!(frame.alpha, all.alpha, "view {k}: coverage");
                    let differ = (frame.rgb.iter().zip(&all.rgb)).filter(|(a, b)| a != b);
                    assert_eq!(differ.count(), 0, "view {k}: linear pixels differ");
                }
                (FramePixels::Srgb8 { rgba, .. }, GpuPixels::Srgb8(all)) => {
                    let differ = rgba.chunks(4).zip(all.chunks(4)).filter(|(a, b)| a != b);
                    assert_eq!(differ.count(), 0, "view {k}: tone-mapped pixels differ");
                }
                _ => panic!("view {k}: {format:?} frames of different kinds"),
            }
        }
        let mut every_cache = TripleCache::default();
        let every = gpu
            .triple_radiance(
                gpu_triple,
                &triple.inputs(materials, &lighting, eye, &mut every_cache, None),
            )
            .unwrap();
        let mut facing_cache = TripleCache::default();
        let kept = gpu
            .triple_radiance(
                gpu_triple,
                &triple.inputs(materials, &lighting, eye, &mut facing_cache, Some(&facing)),
            )
            .unwrap();
        for v in 0..vertices {
            let want = if facing[v] { every[v] } else { [0.0; 3] };
            assert_eq!(kept[v], want, "view {k}, vertex {v}");
        }
        assert!(every.iter().any(|c| *c != [0.0; 3]));
    }
}

/// A scene baked without the wavelet mode is on the GPU too: its host (the triple file's header and
/// receivers, no matrix) is uploaded, and its triple frames come from the GPU, the same frames bit
/// for bit as the scene's served with its wavelet file.
#[test]
fn a_scene_without_the_wavelet_mode_renders_its_triple_frames_on_the_gpu() {
    let Some(ctx) = device(BUDGET) else { return };
    let state = gpu_state(Arc::new(ctx));
    let triple = common::plane_triple_transport();
    let hosted = state
        .insert_scene(
            "plane",
            common::plane_transport(),
            ModeFiles::triple(triple.clone()),
        )
        .unwrap();
    let alone = state
        .insert_modes("solo", ModeFiles::triple(triple))
        .unwrap();
    assert!(
        !alone.wavelet
            && alone.live_gpu().is_some()
            && alone.triple.as_ref().unwrap().gpu.is_some()
    );
    let material = serde_json::json!({"m": {"type": "rough_conductor", "alpha": 0.1, "specular_reflectance": [0.9, 0.6, 0.5]}});
    let lighting: protocol::api::LightingSpec = serde_json::from_value(
        serde_json::json!({"kind": "environment", "name": "sunset", "terms": 300}),
    )
    .unwrap();
    let frame = |scene| exr_frame(&state, scene, "triple", Some(&material), &lighting, None);
    let ((a, at), (b, bt)) = (frame(&hosted), frame(&alone));
    assert!(
        at.gpu && bt.gpu,
        "{:?} {:?}",
        at.gpu_fallback,
        bt.gpu_fallback
    );
    assert!(b.alpha.iter().any(|&x| x > 0.0));
    assert!(a == b, "the frames differ");
}

/// The SH mode's kernel against the CPU evaluator: vertex receivers with bounced colour and pixel
/// receivers, each transfer cut into several dispatches (a lowered binding size), within 1e-4 of
/// each receiver's radiance; and a pixel frame through the whole pipeline, GPU against CPU.
#[test]
fn sh_kernel_matches_the_cpu() {
    use relight_server::sh::gpu::GpuSh;
    let Some(mut ctx) = device(BUDGET) else {
        return;
    };
    ctx.limit_binding_size(64 << 10);
    let ctx = Arc::new(ctx);
    // The plane scene, its floor subdivided finer: 293 vertices.
    let manifest = common::PLANE_SCENE.replace("subdivisions = 4", "subdivisions = 16");
    let scene = scenes::Scene::from_manifest(
        scenes::SceneManifest::parse(&manifest, PathBuf::from("."), "inline").unwrap(),
    )
    .unwrap();
    let camera = *scene.manifest.camera(None).unwrap().1;
    for (spec, bounces, order) in [
        (ReceiverSpec::Vertices, 1, 6),
        (ReceiverSpec::Vertices, 0, 12),
        (ReceiverSpec::Pixels(camera), 1, 4),
    ] {
        let settings = BakeSettings {
            resolution: 8,
            samples_per_texel: 1,
            pixel_samples: 1,
            bounces,
            block_size: 16,
            ..BakeSettings::default()
        };
        let wavelet = bake_wavelet(&scene, &spec, &settings, &ProgressBar::hidden()).unwrap();
        let sh =
            scenes::sh::bake_sh(&scene, &spec, &settings, order, &ProgressBar::hidden()).unwrap();
        let gpu_scene = GpuScene::upload(&ctx, &wavelet).unwrap();
        let gpu_sh = GpuSh::upload(&ctx, &sh).unwrap();
        assert!(gpu_sh.chunks() > 1, "{} dispatches", gpu_sh.chunks());
        let mut rng = rand_pcg::Pcg64::seed_from_u64(order as u64);
        let mut lighting = protocol::sh::ShLighting::zero(order);
        for c in &mut lighting.coefficients {
            *c = [
                rng.gen_range(-0.3..0.5),
                rng.gen_range(-0.3..0.5),
                rng.gen_range(-0.3..0.5),
            ];
        }
        lighting.coefficients[0] = [3.0, 2.0, 1.5];
        let cpu =
            relight_server::sh::relight(&sh.transfer, &sh.tints, sh.indirect.as_ref(), &lighting);
        let gpu = gpu_scene.sh_radiance(&gpu_sh, &lighting).unwrap();
        assert_eq!(gpu.len(), cpu.len());
        let worst = max_relative(&gpu, &cpu, 1e-3);
        assert!(worst < 1e-4, "{spec:?}, order {order}: {worst}");
        // A lighting of another order is refused, not misread.
        let other = protocol::sh::ShLighting::zero(order + 1);
        assert!(gpu_scene.sh_radiance(&gpu_sh, &other).is_err());

        if let ReceiverSpec::Pixels(_) = spec {
            let (g, c) = sh_frames(&ctx, wavelet, sh, None, |scene| {
                assert!(scene.sh.as_ref().unwrap().gpu.is_some())
            });
            let worst = max_relative(&g.rgb, &c.rgb, 1e-3);
            assert!(worst < 1e-4, "pixel frame: {worst}");
        }
    }
}

/// One SH-mode frame of `wavelet` with `sh` through the service (sunset turned 40°, `material`
/// swapped in), on the GPU (whose loaded scene `on_gpu` checks) and on the CPU: their frames, once
/// the GPU's is known to be the GPU's.
fn sh_frames(
    ctx: &Arc<GpuContext>,
    wavelet: WaveletTransportFile,
    sh: scenes::sh::ShTransportFile,
    material: Option<&serde_json::Value>,
    on_gpu: impl FnOnce(&relight_server::render::LoadedScene),
) -> (Frame, Frame) {
    use relight_server::render::LoadedScene;
    let state = gpu_state(ctx.clone());
    let gpu_scene = state
        .insert_scene(
            "sh",
            wavelet.clone(),
            ModeFiles {
                sh: Some(sh.clone()),
                ..ModeFiles::default()
            },
        )
        .unwrap();
    on_gpu(&gpu_scene);
    let mut cpu_scene = LoadedScene::cpu(wavelet);
    cpu_scene.attach_sh(sh).unwrap();
    let spec: protocol::api::LightingSpec = serde_json::from_value(
        serde_json::json!({"kind": "environment", "name": "sunset", "rotation_deg": 40}),
    )
    .unwrap();
    let frame = |scene: &LoadedScene| exr_frame(&state, scene, "sh", material, &spec, None);
    let ((g, gpu), (c, cpu)) = (frame(&gpu_scene), frame(&cpu_scene));
    assert!(gpu.gpu, "{:?}", gpu.gpu_fallback);
    assert!(!cpu.gpu);
    assert_eq!((g.width, g.height), (c.width, c.height));
    (g, c)
}

/// The SH mode's glossy path on the GPU against the CPU's (`exit` of `transferred`): the plane
/// scene with a Phong floor, the matrices at order 4 cut into several dispatches (a lowered
/// binding size), within 1e-4 of every vertex's radiance for the baked materials and for a GGX
/// conductor, a rough plastic and a Lambertian swapped in, from three eyes (one below the roof,
/// whose vertices then read the BRDF above their horizon); a lighting of another order and too
/// few materials are refused; and a whole frame through the service takes the GPU path and
/// matches the CPU's frame.
#[test]
fn sh_glossy_path_matches_the_cpu() {
    use glam::Vec3;
    use relight_server::sh::glossy::{relight_glossy, GlossyMaterial};
    use relight_server::sh::glossy_gpu::{GlossyInputs, GpuShGlossy};
    use scenes::brdf::Material;
    let Some(mut ctx) = device(BUDGET) else {
        return;
    };
    ctx.limit_binding_size(200 << 10);
    let ctx = Arc::new(ctx);
    let scene = glossy_plane_scene();
    let settings = BakeSettings {
        resolution: 8,
        samples_per_texel: 1,
        block_size: 16,
        ..BakeSettings::default()
    };
    let order = 4;
    let wavelet = bake_wavelet(
        &scene,
        &ReceiverSpec::Vertices,
        &settings,
        &ProgressBar::hidden(),
    )
    .unwrap();
    let mut sh = scenes::sh::bake_sh(
        &scene,
        &ReceiverSpec::Vertices,
        &settings,
        6,
        &ProgressBar::hidden(),
    )
    .unwrap();
    let glossy =
        scenes::sh::glossy::bake_glossy(&scene, &settings, order, &ProgressBar::hidden()).unwrap();
    sh.glossy = Some(glossy.clone());
    let scenes::transport::ReceiverGeometry::Vertices {
        positions,
        normals,
        triangles,
    } = &sh.geometry
    else {
        unreachable!("vertex receivers")
    };
    let gpu_scene = GpuScene::upload(&ctx, &wavelet).unwrap();
    let gpu_glossy = GpuShGlossy::upload(&ctx, &glossy, positions, normals, triangles).unwrap();
    assert!(
        gpu_glossy.chunks() > 1,
        "{} dispatches",
        gpu_glossy.chunks()
    );

    let mut rng = rand_pcg::Pcg64::seed_from_u64(4);
    let mut lighting = protocol::sh::ShLighting::zero(order);
    for c in &mut lighting.coefficients {
        *c = std::array::from_fn(|_| rng.gen_range(-0.3..0.5));
    }
    lighting.coefficients[0] = [3.0, 2.0, 1.5];
    let baked: Vec<Material> = sh.meta.materials.values().cloned().collect();
    let swaps = [
        Material::RoughConductor {
            alpha: 0.3,
            specular_reflectance: [0.9, 0.6, 0.5],
            eta: None,
            k: None,
        },
        Material::RoughPlastic {
            alpha: 0.2,
            int_ior: 1.5,
            diffuse_reflectance: 0.4,
            specular_reflectance: 1.0,
        },
        Material::Lambertian {
            albedo: [0.3, 0.6, 0.9],
        },
    ];
    let sets: Vec<Vec<Material>> = std::iter::once(baked.clone())
        .chain(swaps.iter().map(|m| vec![m.clone(); baked.len()]))
        .collect();
    for (k, set) in sets.iter().enumerate() {
        let materials: Vec<Arc<GlossyMaterial>> = set
            .iter()
            .map(|m| Arc::new(GlossyMaterial::new(m, order)))
            .collect();
        for eye in [
            Vec3::new(0.0, 2.0, 2.0),
            Vec3::new(1.5, 1.0, -0.5),
            Vec3::new(0.1, 0.3, 0.2),
        ] {
            let cpu = relight_glossy(&glossy, positions, normals, &materials, &lighting, eye);
            let inputs = GlossyInputs {
                lighting: &lighting,
                materials: &materials,
                eye,
            };
            let gpu = gpu_scene.sh_glossy_radiance(&gpu_glossy, &inputs).unwrap();
            assert_eq!(gpu.len(), cpu.len());
            let worst = max_relative(&gpu, &cpu, 1e-3);
            assert!(worst < 1e-4, "material set {k}, eye {eye}: {worst}");
        }
    }
    let materials: Vec<Arc<GlossyMaterial>> = baked
        .iter()
        .map(|m| Arc::new(GlossyMaterial::new(m, order)))
        .collect();
    let other = protocol::sh::ShLighting::zero(order + 1);
    let refused = |lighting: &protocol::sh::ShLighting, materials: &[Arc<GlossyMaterial>]| {
        let inputs = GlossyInputs {
            lighting,
            materials,
            eye: Vec3::new(0.0, 2.0, 2.0),
        };
        gpu_scene.sh_glossy_radiance(&gpu_glossy, &inputs).is_err()
    };
    assert!(refused(&other, &materials), "a lighting of another order");
    assert!(refused(&lighting, &materials[..1]), "too few materials");

    // A whole frame through the service: the GPU path, and the CPU's frame.
    let material = serde_json::json!({"gloss": {"type": "rough_conductor", "alpha": 0.3}});
    let (g, c) = sh_frames(&ctx, wavelet, sh, Some(&material), |scene| {
        assert!(scene.sh.as_ref().unwrap().gpu_glossy.is_some())
    });
    // The rasterizers snap triangle edges in their own arithmetic (see
    // `gpu_rasterized_images_match_the_cpu_rasterizer`); the radiance itself agrees within 1e-4
    // (above). Measured on lavapipe: 1.5e-5.
    let l2 = relative_l2(&g.rgb, &c.rgb);
    eprintln!("glossy SH frame, GPU against CPU: relative L2 {l2:.2e}");
    assert!(
        l2 < 1e-3,
        "GPU against CPU glossy SH frame: relative L2 {l2}"
    );
}

/// The plane scene with a glossy floor and a Lambertian roof, the floor subdivided finer (293
/// vertices).
fn glossy_plane_scene() -> scenes::Scene {
    let manifest = common::PLANE_SCENE
        .replace("subdivisions = 4", "subdivisions = 16")
        .replacen("material = \"m\"", "material = \"gloss\"", 1)
        + r#"
[materials.gloss]
type = "phong"
exponent = 12.0
specular_reflectance = [0.6, 0.5, 0.4]
diffuse_reflectance = [0.2, 0.25, 0.3]
"#;
    scenes::Scene::from_manifest(
        scenes::SceneManifest::parse(&manifest, PathBuf::from("."), "inline").unwrap(),
    )
    .unwrap()
}

/// The in–out mode's kernels against the CPU evaluator, frame after frame as a session edits one
/// thing at a time (a first frame, a view change, a lighting change, a material swapped in, the
/// first lighting back; a view below some vertices' horizon): within 1e-4 of the CPU for every vertex, for plain factor rows (f32 and
/// quantized) and clustered ones, the factor matrix cut into several dispatches (a lowered binding
/// size); and sessions under different lightings rendering at once. A view change uploads no
/// lighting.
#[test]
fn inout_kernels_match_the_cpu() {
    use relight_server::inout::gpu::{GpuInOut, InOutInputs};
    use relight_server::inout::InOutScene;
    use scenes::inout::cpca::ClusterSettings;
    use scenes::inout::{bake_inout, InOutSettings};
    use scenes::transport::Truncation;
    let Some(mut ctx) = device(BUDGET) else {
        return;
    };
    ctx.limit_binding_size(64 << 10);
    let ctx = Arc::new(ctx);
    let scene = glossy_plane_scene();
    let base = BakeSettings {
        resolution: 8,
        samples_per_texel: 1,
        block_size: 64,
        ..BakeSettings::default()
    };
    let wavelet = bake_wavelet(
        &scene,
        &ReceiverSpec::Vertices,
        &base,
        &ProgressBar::hidden(),
    )
    .unwrap();
    // More than one tile of 256 rows: 30 clusters × 4 rows × K factors.
    let clustered = Some(ClusterSettings {
        clusters: 30,
        vectors: 3,
    });
    for (truncation, quantization, clustering) in [
        (Truncation::None, Quantization::F32, None),
        (Truncation::TopK(60), Quantization::I16, None),
        (Truncation::None, Quantization::I16, clustered),
    ] {
        let settings = BakeSettings {
            truncation,
            quantization,
            ..base.clone()
        };
        let inout = InOutSettings {
            clustering,
            ..InOutSettings::default()
        };
        let file = bake_inout(&scene, &settings, &inout, &ProgressBar::hidden()).unwrap();
        let case = format!("{truncation:?}, {quantization:?}, {clustering:?}");
        // A scene of its own, so that its frame slots start with no lighting.
        let gpu_scene = GpuScene::upload(&ctx, &wavelet).unwrap();
        let gpu = GpuInOut::upload(&ctx, &file).unwrap();
        eprintln!("{case}: {} relight dispatches", gpu.relight_dispatches());
        assert!(gpu.relight_dispatches() > 1, "{case}");
        let cpu = InOutScene::new(file);
        assert!(cpu.factors() > 1, "{case}: {} factors", cpu.factors());
        let baked = cpu.materials(&Default::default()).unwrap();
        let swapped = cpu
            .materials(
                &[(
                    "gloss".to_string(),
                    scenes::brdf::Material::Phong {
                        exponent: 10.0,
                        specular_reflectance: [0.3, 0.5, 0.6],
                        diffuse_reflectance: [0.1, 0.1, 0.1],
                    },
                )]
                .into(),
            )
            .unwrap();
        // `below` the glossy floor (y = 0) and the roof: every vertex sees it below its horizon
        // and reads its BRDF at the horizon (`view_above_horizon`).
        let (near, far, below) = (
            glam::Vec3::new(0.3, 1.5, 1.2),
            glam::Vec3::new(-2.0, 0.7, -1.0),
            glam::Vec3::new(0.3, -0.4, 1.2),
        );
        // (lighting seed, eye, materials, whether the lighting is new to the device).
        let frames = [
            (1, near, &baked, true),
            (1, below, &baked, false),
            (1, far, &baked, false),
            (2, far, &baked, true),
            (2, far, &swapped, false),
            (1, near, &swapped, true),
        ];
        for (k, (seed, eye, materials, relit)) in frames.into_iter().enumerate() {
            let lighting = random_lighting(6 * 64, 8, 150, seed);
            let inputs = InOutInputs {
                lighting: &lighting,
                materials,
                eye,
            };
            let uploaded = gpu_scene
                .evaluate_inout(&gpu, &inputs)
                .unwrap()
                .coefficients_uploaded;
            assert_eq!(
                uploaded > 0,
                relit,
                "{case}, frame {k}: {uploaded} uploaded"
            );
            let on_gpu = gpu_scene.inout_radiance(&gpu, &inputs).unwrap();
            let on_cpu = cpu.radiance(materials, &lighting, eye).unwrap();
            assert_eq!(on_gpu.len(), on_cpu.len());
            let err = max_relative_to_receiver(&on_gpu, &on_cpu, 1e-3);
            assert!(
                err < 1e-4,
                "{case}, frame {k}: max relative difference {err}"
            );
            // Lit, and not trivially: some vertices face away from the eye or see only shadow.
            assert!(on_cpu.iter().any(|c| c.iter().any(|&v| v > 0.0)));
        }
        // Sessions under different lightings and views at once: each frame is its own inputs'
        // (the device state a frame relies on is held from its uploads to its submission).
        std::thread::scope(|threads| {
            for t in 0..4u64 {
                let (gpu_scene, gpu, cpu, baked) = (&gpu_scene, &gpu, &cpu, &baked);
                let case = &case;
                threads.spawn(move || {
                    for f in 0..4u64 {
                        let lighting = random_lighting(6 * 64, 8, 150, 10 + (t + f) % 3);
                        let eye = glam::Vec3::new(t as f32 - 1.5, 1.0 + 0.2 * f as f32, 1.0);
                        let inputs = InOutInputs {
                            lighting: &lighting,
                            materials: baked,
                            eye,
                        };
                        let on_gpu = gpu_scene.inout_radiance(gpu, &inputs).unwrap();
                        let on_cpu = cpu.radiance(baked, &lighting, eye).unwrap();
                        let err = max_relative_to_receiver(&on_gpu, &on_cpu, 1e-3);
                        assert!(err < 1e-4, "{case}, thread {t}, frame {f}: {err}");
                    }
                });
            }
        });
    }
}

/// A scene loaded with its in–out transport on a server with a GPU renders the in–out mode there:
/// a lighting change and then a view change (which evaluates the view step only) come from the GPU
/// (no fallback) and match the CPU's frames of the same requests as closely as the wavelet mode's
/// GPU frames match the CPU rasterizer, or closer: the radiance agrees within 1e-4 (above), and
/// the rasterizers differ only where a sample falls within rounding of an edge (a relative L2 of
/// about 1.5e-5 here; held under 1e-3).
#[test]
fn the_inout_mode_renders_on_the_gpu_like_the_cpu() {
    use relight_server::render::LoadedScene;
    let Some(ctx) = device(BUDGET) else { return };
    let scene = glossy_plane_scene();
    let settings = BakeSettings {
        resolution: 8,
        samples_per_texel: 1,
        ..BakeSettings::default()
    };
    let wavelet = bake_wavelet(
        &scene,
        &ReceiverSpec::Vertices,
        &settings,
        &ProgressBar::hidden(),
    )
    .unwrap();
    let inout = scenes::inout::bake_inout(
        &scene,
        &settings,
        &Default::default(),
        &ProgressBar::hidden(),
    )
    .unwrap();
    let state = gpu_state(Arc::new(ctx));
    let on_gpu = state
        .insert_scene(
            "plane",
            wavelet.clone(),
            ModeFiles {
                inout: Some(inout.clone()),
                ..ModeFiles::default()
            },
        )
        .unwrap();
    assert!(on_gpu.inout.as_ref().unwrap().gpu.is_some());
    let mut on_cpu = LoadedScene::cpu(wavelet);
    on_cpu.attach_inout(inout).unwrap();
    let lighting: protocol::api::LightingSpec = serde_json::from_value(
        serde_json::json!({"kind": "environment", "name": "sunset", "terms": 300}),
    )
    .unwrap();
    for (k, origin) in [[0.0, 2.0, 2.0], [1.5, 1.2, -1.8]].into_iter().enumerate() {
        let view: protocol::api::ViewSpec = serde_json::from_value(serde_json::json!({
            "kind": "camera",
            "camera": {"origin": origin, "target": [0.0, 0.0, 0.0], "up": [0.0, 1.0, 0.0],
                       "fov_x_deg": 60.0, "width": 96, "height": 72}
        }))
        .unwrap();
        let frame =
            |scene: &LoadedScene| exr_frame(&state, scene, "inout", None, &lighting, Some(&view));
        let ((g, gpu), (c, cpu)) = (frame(&on_gpu), frame(&on_cpu));
        assert!(gpu.gpu, "{:?}", gpu.gpu_fallback);
        assert!(!cpu.gpu);
        // The first frame uploads the lighting; the view change reuses the device's factor light.
        assert_eq!(gpu.gpu_coefficients_uploaded > 0, k == 0);
        let peak = c.rgb.iter().flatten().fold(0f32, |m, v| m.max(*v));
        assert!(peak > 0.0);
        let l2 = relative_l2(&g.rgb, &c.rgb);
        eprintln!("in–out frame {k}: relative L2 {l2:.2e}");
        assert!(l2 < 1e-3, "frame {k}: relative L2 {l2}");
    }
}

/// The GPU lost in the middle of a load run: every session keeps getting frames, from the CPU, with
/// no error and no edit left without a frame.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sessions_under_load_keep_streaming_when_the_gpu_is_lost() {
    use relight_server::http::{AppState, Limits};
    let Some(ctx) = device(BUDGET) else { return };
    let ctx = Arc::new(ctx);
    let (limits_workers, sessions) = (2, 4);
    let limits = Limits {
        render_workers: limits_workers,
        ..Limits::default()
    };
    let mut state = AppState::new(common::bundled_environments(), limits);
    state.gpu = Some(ctx.clone());
    let state = Arc::new(state);
    let scene = state
        .insert_scene("plane", common::plane_transport(), Default::default())
        .unwrap();
    assert_eq!(scene.backend(), "gpu");
    let addr = common::spawn(state.clone()).await;
    let config = load::Config {
        server: format!("http://{addr}"),
        allow_host: None,
        scene: None,
        sessions,
        duration_s: 3.0,
        rate_hz: 20.0,
        orbit_every: 5,
        ramp_up_s: 0.2,
        scenario: load::Scenario::Steady,
        size: 128,
        format: "jpeg".into(),
        token: None,
    };
    let harness = tokio::spawn(async move { load::run(&config, |_| {}).await });
    // Let the sessions stream from the GPU for a while, then lose it under them.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    while common::metric(&addr, "relight_gpu_frames_total").await < 8 {
        assert!(std::time::Instant::now() < deadline, "no GPU frames");
        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
    }
    tokio::time::sleep(std::time::Duration::from_millis(300)).await;
    let before = common::metric(&addr, "relight_frames_total").await;
    ctx.destroy_device();
    let lost_at = common::metric(&addr, "relight_gpu_frames_total").await;
    let report = harness.await.unwrap().unwrap();
    eprint!("{}", report.table());
    assert_eq!(report.errors.total, 0, "{:?}", report.errors.by_code);
    assert_eq!(report.edits.unreflected, 0, "every edit reaches a frame");
    assert_eq!(common::metric(&addr, "relight_gpu_device_lost").await, 1);
    // Only the frames the GPU had finished before it went were still counted on it after: a
    // frame is counted when it is sent, and between its render and its send it can hold a worker
    // (rendering or encoding, `render_workers` of them) or wait for one (each session holds at
    // most one rendered frame waiting to be encoded). A frame the loss failed is rendered again
    // on the CPU, a fallback; everything after came from the CPU, at a rate that kept every
    // session served.
    let in_flight = limits_workers + sessions;
    let gpu_after = common::metric(&addr, "relight_gpu_frames_total").await - lost_at;
    assert!(
        gpu_after <= in_flight as u64,
        "{gpu_after} GPU frames after the loss, {in_flight} at most in flight"
    );
    let after = common::metric(&addr, "relight_frames_total").await - before;
    assert!(after >= 4 * 10, "{after} frames after the loss");
    assert!(report.frames.per_session_min >= 10.0, "{:?}", report.frames);
    assert_eq!(scene.backend(), "cpu");
}
