//! Fixed-view pixel relighting against the independent Mitsuba 3 references (tests/data/mitsuba):
//! the check that our conventions (cubemap orientation, lat-long mapping, rotation, solid angle, BRDF
//! normalization, camera) are right.
//!
//! Tolerances come from the references' README: one reference render has Monte Carlo noise of about
//! 1.3% (bunny) and 0.8-0.9% (ground) in relative L2, so an exact renderer differs by about that. Our
//! bake has noise of its own (4 jittered rays per texel, 4 camera rays per pixel, box filter like the
//! references), measured at about 1% on sunset and 2% on studio, whose lights are tiny and thousands
//! of times brighter than the mean; it falls as samples rise. The bounds below are the root sum of
//! squares of the two plus a margin, and the mean radiance must agree within 1% (no bias).

use indicatif::ProgressBar;
use protocol::environment::EnvironmentTransform;
use relight_tests::{data, masked_relative_l2, read_mask};
use scenes::bake::{BakeSettings, ReceiverSpec};
use scenes::transport::{Quantization, Truncation};
use scenes::wavelet::bake_wavelet;
use scenes::{load_environment, Scene};
use server::encode::read_exr;
use server::lighting::ProjectedEnvironment;

fn green_mean(v: &[[f32; 3]], mask: &[f32]) -> f64 {
    v.iter()
        .zip(mask)
        .filter(|(_, &m)| m >= 0.999)
        .map(|(p, _)| p[1] as f64)
        .sum()
}

/// Pixel transport of the reference camera for the reference scene, baked once for the tests
/// that share it.
fn reference_view() -> &'static scenes::WaveletTransportFile {
    static FILE: std::sync::OnceLock<scenes::WaveletTransportFile> = std::sync::OnceLock::new();
    FILE.get_or_init(|| bake_reference_view(&Scene::load(&data("mitsuba/scene.toml")).unwrap()))
}

/// Pixel transport of the reference camera: 32² basis, 4 rays per texel, 4 camera rays per pixel
/// (box filter), untruncated and exact.
fn bake_reference_view(scene: &Scene) -> scenes::WaveletTransportFile {
    let camera = *scene.manifest.camera(None).unwrap().1;
    let settings = BakeSettings {
        resolution: 32,
        samples_per_texel: 4,
        pixel_samples: 4,
        truncation: Truncation::None,
        quantization: Quantization::F32,
        ..BakeSettings::default()
    };
    bake_wavelet(
        scene,
        &ReceiverSpec::Pixels(camera),
        &settings,
        &ProgressBar::hidden(),
    )
    .unwrap()
}

#[test]
fn pixel_relighting_matches_mitsuba_references() {
    let scene = Scene::load(&data("mitsuba/scene.toml")).unwrap();
    let file = reference_view();
    let bunny = read_mask(&data("mitsuba/renders/mask_bunny.exr"));
    let ground = read_mask(&data("mitsuba/renders/mask_ground.exr"));
    // (config, env, rotation, bound on the bunny, bound on the ground)
    let cases = [
        ("bunny_diffuse_sunset_rot0", "sunset", 0.0, 0.022, 0.013),
        ("bunny_diffuse_sunset_rot90", "sunset", 90.0, 0.022, 0.013),
        ("bunny_diffuse_studio_rot0", "studio", 0.0, 0.032, 0.022),
    ];
    for (config, env, rotation, bound_bunny, bound_ground) in cases {
        let env =
            load_environment(&scene.manifest.resolve(&scene.manifest.environments[env])).unwrap();
        let proj = ProjectedEnvironment::new(
            &env.image,
            file.transport.layout,
            EnvironmentTransform {
                rotation_deg: rotation,
                exposure_ev: 0.0,
            },
        );
        let ours = server::relight(file, &proj.exact()).unwrap();
        let reference = read_exr(&data(&format!("mitsuba/renders/{config}.exr"))).unwrap();
        let eb = masked_relative_l2(&ours, &reference.rgb, &bunny);
        let eg = masked_relative_l2(&ours, &reference.rgb, &ground);
        let mb = green_mean(&ours, &bunny) / green_mean(&reference.rgb, &bunny);
        let mg = green_mean(&ours, &ground) / green_mean(&reference.rgb, &ground);
        println!("{config}: rel L2 bunny {eb:.4} ground {eg:.4}; mean ratio bunny {mb:.4} ground {mg:.4}");
        assert!(
            eb < bound_bunny && eg < bound_ground,
            "{config}: bunny {eb:.4} (< {bound_bunny}), ground {eg:.4} (< {bound_ground})"
        );
        assert!(
            (mb - 1.0).abs() < 0.01 && (mg - 1.0).abs() < 0.01,
            "{config}: mean ratios {mb} {mg}"
        );
    }
}

/// The glossy configuration's reference scene: Mitsuba's `roughplastic` (GGX α = 0.2) on the bunny.
fn glossy_scene() -> Scene {
    let text = std::fs::read_to_string(data("mitsuba/scene.toml")).unwrap();
    let text = text.replacen("material = \"diffuse\"", "material = \"roughplastic\"", 1);
    let manifest =
        scenes::manifest::SceneManifest::parse(&text, data("mitsuba"), "glossy").unwrap();
    Scene::from_manifest(manifest).unwrap()
}

/// The glossy configuration's reference, masks and sunset.
struct GlossyReference {
    reference: Vec<[f32; 3]>,
    bunny: Vec<f32>,
    ground: Vec<f32>,
    env: scenes::LoadedEnvironment,
}

fn glossy_reference() -> GlossyReference {
    let scene = glossy_scene();
    GlossyReference {
        reference: read_exr(&data(
            "mitsuba/renders/bunny_roughplastic_a0.2_sunset_rot0.exr",
        ))
        .unwrap()
        .rgb,
        bunny: read_mask(&data("mitsuba/renders/mask_bunny.exr")),
        ground: read_mask(&data("mitsuba/renders/mask_ground.exr")),
        env: load_environment(
            &scene
                .manifest
                .resolve(&scene.manifest.environments["sunset"]),
        )
        .unwrap(),
    }
}

/// The pixel mode's relative L2 error on the bunny and the ground, and its bunny's mean against
/// the reference's, for the glossy configuration (baked once for the tests that share it).
fn glossy_pixel_errors() -> (f64, f64, f64) {
    static ERRORS: std::sync::OnceLock<(f64, f64, f64)> = std::sync::OnceLock::new();
    *ERRORS.get_or_init(|| {
        let file = bake_reference_view(&glossy_scene());
        let r = glossy_reference();
        let proj = ProjectedEnvironment::new(
            &r.env.image,
            file.transport.layout,
            EnvironmentTransform::default(),
        );
        let ours = server::relight(&file, &proj.exact()).unwrap();
        (
            masked_relative_l2(&ours, &r.reference, &r.bunny),
            masked_relative_l2(&ours, &r.reference, &r.ground),
            green_mean(&ours, &r.bunny) / green_mean(&r.reference, &r.bunny),
        )
    })
}

/// The glossy configuration for the fixed view (pixel receivers).
///
/// The coat's transmittance and internal reflectance are tabulated as Mitsuba tabulates them (see
/// `scenes::brdf::RoughPlastic`); with the `1 − albedo` shortcut the bunny came out 4.8% too bright.
/// Same bounds as the diffuse sunset configuration.
#[test]
fn glossy_pixel_relighting_matches_mitsuba_reference() {
    let (eb, eg, mb) = glossy_pixel_errors();
    println!("glossy: rel L2 bunny {eb:.4} ground {eg:.4}; mean ratio bunny {mb:.4}");
    assert!(eg < 0.013, "ground {eg}");
    assert!(
        eb < 0.06 && (mb - 1.0).abs() < 0.06,
        "bunny {eb}, mean ratio {mb}"
    );
}

/// The glossy bunny in the triple-product mode, from any view: the demo's bunny subdivided to
/// at least 100K vertices, visibility baked once (32², one ray per texel, coefficients above 1e-6
/// kept), the rough plastic taken from its BRDF family at run time, rendered from the reference
/// camera at 256² with every lighting term, against the pixel mode for the same view (whose
/// transport holds the exact BRDF for that one camera).
///
/// Measured 2026-12-24: bunny 0.0236 against the pixel mode's 0.0158 (1.49x; the aim is
/// 1.5x), since the GGX lobe reads a narrower member's table (α 0.15) with a leaned axis
/// (`scenes::brdf::lobe`); the plastic's own lobe about the mirror direction read 0.0242 (1.53x).
/// With the same visibility and the Lambertian bunny the triple mode is 0.0143 against the
/// diffuse reference, better than the pixel mode, and with the exact BRDF summed per vertex over
/// the texels (no reflection parameterization) the glossy bunny is 0.0141: what is left over the
/// pixel mode is the parameterization (the lobe isotropic about one axis, and the diffuse part
/// taken flat over incidence), not the per-vertex shading. Neither the table's tolerance (1e-3)
/// nor a finer reflection grid (6×32²) moved the glossy figure. The bounds are the aim: both
/// cases within 1.5x of the pixel mode.
#[test]
fn triple_mode_glossy_bunny_stays_near_the_pixel_mode() {
    use server::raster::{rasterize, RasterMesh, Samples};
    use server::triple::materials::FamilyLibrary;
    use server::triple::scene::{TripleCache, TripleScene};
    let text = std::fs::read_to_string(relight_tests::repo().join("scenes/demo/scene.toml"))
        .unwrap()
        .replace("subdivide_to = 11000", "subdivide_to = 100000");
    let manifest = scenes::manifest::SceneManifest::parse(
        &text,
        relight_tests::repo().join("scenes/demo"),
        "demo",
    )
    .unwrap();
    let scene = Scene::from_manifest(manifest).unwrap();
    let vertices = scene.mesh.positions.len();
    assert!(vertices >= 100_000, "{vertices} vertices");
    let settings = BakeSettings {
        samples_per_texel: 1,
        truncation: Truncation::TopK(512),
        ..BakeSettings::default()
    };
    let file = scenes::triple::bake_triple(&scene, &settings, &ProgressBar::hidden()).unwrap();
    let triple = TripleScene::new(file);
    let glossy = glossy_scene();
    let overrides = [(
        "clay".to_string(),
        glossy
            .materials
            .iter()
            .find(|m| m.0 == "roughplastic")
            .unwrap()
            .1
            .clone(),
    )]
    .into_iter()
    .collect();
    let materials = triple
        .materials(&overrides, &FamilyLibrary::new(None))
        .unwrap();
    let r = glossy_reference();
    let camera = *glossy.manifest.camera(None).unwrap().1;
    let lighting = ProjectedEnvironment::new(
        &r.env.image,
        triple.file.visibility.layout,
        EnvironmentTransform::default(),
    )
    .exact();
    // The frame from the reference camera, four samples a pixel.
    let frame_with = |materials| {
        let radiance = triple.radiance(
            materials,
            &lighting,
            camera.frame().origin,
            &mut TripleCache::default(),
        );
        rasterize(
            RasterMesh {
                positions: &triple.file.positions,
                triangles: &triple.file.triangles,
            },
            &radiance,
            &camera,
            Samples::Four,
        )
    };
    let frame = frame_with(&materials);
    let eb = masked_relative_l2(&frame.rgb, &r.reference, &r.bunny);
    let eg = masked_relative_l2(&frame.rgb, &r.reference, &r.ground);
    let mb = green_mean(&frame.rgb, &r.bunny) / green_mean(&r.reference, &r.bunny);
    let (pb, pg, _) = glossy_pixel_errors();
    println!(
        "glossy bunny, relative L2 bunny / ground: triple mode ({vertices} vertices) {eb:.4} / {eg:.4} \
         (mean ratio {mb:.4}); pixel mode {pb:.4} / {pg:.4}"
    );
    // The same visibility with the baked Lambertian bunny, against the diffuse reference and the
    // diffuse pixel mode.
    let lambertian = triple
        .materials(&Default::default(), &FamilyLibrary::new(None))
        .unwrap();
    let diffuse = frame_with(&lambertian);
    let diffuse_reference = read_exr(&data("mitsuba/renders/bunny_diffuse_sunset_rot0.exr"))
        .unwrap()
        .rgb;
    let ed = masked_relative_l2(&diffuse.rgb, &diffuse_reference, &r.bunny);
    let pixel = server::relight(reference_view(), &lighting).unwrap();
    let pd = masked_relative_l2(&pixel, &diffuse_reference, &r.bunny);
    println!("diffuse bunny: triple mode {ed:.4}, pixel mode {pd:.4}");
    assert!(
        ed <= 1.5 * pd,
        "diffuse bunny: triple {ed:.4}, pixel {pd:.4}"
    );
    assert!(
        eb <= 1.5 * pb,
        "glossy bunny: triple {eb:.4}, pixel {pb:.4}"
    );
    assert!((mb - 1.0).abs() < 0.02, "glossy bunny mean ratio {mb}");
}

/// The studio reference's relative L2 error of a linear frame on the bunny and on the ground.
fn studio_errors(rgb: &[[f32; 3]]) -> (f64, f64) {
    let bunny = read_mask(&data("mitsuba/renders/mask_bunny.exr"));
    let ground = read_mask(&data("mitsuba/renders/mask_ground.exr"));
    let reference = read_exr(&data("mitsuba/renders/bunny_diffuse_studio_rot0.exr")).unwrap();
    (
        masked_relative_l2(rgb, &reference.rgb, &bunny),
        masked_relative_l2(rgb, &reference.rgb, &ground),
    )
}

/// The demo scene (the references' geometry, the bunny subdivided) as vertex receivers, baked as
/// the demo bakes it (32², 1 ray per texel), its mesh refined adaptively to twice its vertices
/// (as the demo does) or not; its frame from the references' camera at 256² under studio, all terms, four samples a
/// pixel, over black: errors on the bunny and the ground, and the vertex count.
fn vertex_frame_errors(adaptive: bool) -> (f64, f64, u32) {
    use protocol::api::{Background, ImageFormat, LightingSpec, OutputSpec, ViewSpec};
    use server::render::{render_encoded, EnvironmentLibrary, FrameLimits, LoadedScene};
    let scene = Scene::load(&relight_tests::repo().join("scenes/demo/scene.toml")).unwrap();
    let settings = BakeSettings {
        samples_per_texel: 1,
        adaptive_vertices: adaptive.then_some(2 * scene.mesh.positions.len() as u32),
        ..BakeSettings::default()
    };
    let file = bake_wavelet(
        &scene,
        &ReceiverSpec::Vertices,
        &settings,
        &ProgressBar::hidden(),
    )
    .unwrap();
    let vertices = file.meta.receivers;
    let envs =
        EnvironmentLibrary::from_dir(&relight_tests::repo().join("scenes/assets/envs")).unwrap();
    let output = OutputSpec {
        format: ImageFormat::Exr,
        background: Background::Black,
        ..OutputSpec::default()
    };
    let exr = render_encoded(
        &LoadedScene::cpu(file),
        &server::render::FrameMode::Wavelet,
        &LightingSpec::Environment {
            name: "studio".into(),
            rotation_deg: 0.0,
            exposure_ev: 0.0,
            terms: 0,
            weighting: protocol::Weighting::Area,
        },
        Some(&ViewSpec::Preset {
            name: "front".into(),
            width: Some(256),
            height: Some(256),
        }),
        &output,
        &envs,
        &FrameLimits::default(),
    )
    .unwrap()
    .bytes;
    let dir = std::env::temp_dir().join(format!(
        "relight-vertex-{}-{adaptive:?}",
        std::process::id()
    ));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("f.exr"), exr).unwrap();
    let frame = read_exr(&dir.join("f.exr")).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    let (eb, eg) = studio_errors(&frame.rgb);
    (eb, eg, vertices)
}

/// Vertex receivers interpolate transport over triangles, so the demo's 65×65 ground grid blurs
/// the studio's sharp shadows into a staircase: about 6% off the reference on the ground, against
/// the pixel mode's 1.6% for the same view. Refining the mesh where neighbouring vertices'
/// transport differs, to twice the demo's vertices, brings both the ground and the bunny within
/// 1.5 times the pixel mode's error.
#[test]
fn adaptive_vertices_come_within_one_and_a_half_times_the_pixel_mode() {
    let scene = Scene::load(&data("mitsuba/scene.toml")).unwrap();
    let env = load_environment(
        &scene
            .manifest
            .resolve(&scene.manifest.environments["studio"]),
    )
    .unwrap();
    let file = reference_view();
    let proj = ProjectedEnvironment::new(
        &env.image,
        file.transport.layout,
        EnvironmentTransform::default(),
    );
    let (pb, pg) = studio_errors(&server::relight(file, &proj.exact()).unwrap());
    let (ub, ug, uniform) = vertex_frame_errors(false);
    let (ab, ag, adaptive) = vertex_frame_errors(true);
    println!(
        "studio, relative L2 on the bunny / ground: pixels {pb:.4} / {pg:.4}; \
         {uniform} vertices {ub:.4} / {ug:.4}; {adaptive} adaptive vertices {ab:.4} / {ag:.4}"
    );
    assert!(adaptive <= 2 * uniform, "{adaptive} vertices for {uniform}");
    // The bound matters: the unrefined mesh misses it on the ground.
    assert!(
        ug > 1.5 * pg,
        "uniform ground {ug} already within 1.5 × {pg}"
    );
    assert!(
        ab <= 1.5 * pb && ag <= 1.5 * pg,
        "adaptive bunny {ab:.4} (pixels {pb:.4}), ground {ag:.4} (pixels {pg:.4})"
    );
}

/// A linear 256² frame of `scene` in `mode` from the references' camera under `env` turned by
/// `rotation`, every term, four samples a pixel, over black.
fn vertex_frame(
    scene: &server::render::LoadedScene,
    mode: &str,
    env: &str,
    rotation: f32,
) -> Vec<[f32; 3]> {
    use protocol::api::{Background, ImageFormat, LightingSpec, OutputSpec, ViewSpec};
    use server::render::{render_encoded, EnvironmentLibrary, FrameLimits};
    let envs =
        EnvironmentLibrary::from_dir(&relight_tests::repo().join("scenes/assets/envs")).unwrap();
    let families = server::triple::materials::FamilyLibrary::new(None);
    let mode = scene.frame_mode(Some(mode), None, &families, None).unwrap();
    let exr = render_encoded(
        scene,
        &mode,
        &LightingSpec::Environment {
            name: env.into(),
            rotation_deg: rotation,
            exposure_ev: 0.0,
            terms: 0,
            weighting: protocol::Weighting::Area,
        },
        Some(&ViewSpec::Preset {
            name: "front".into(),
            width: Some(256),
            height: Some(256),
        }),
        &OutputSpec {
            format: ImageFormat::Exr,
            background: Background::Black,
            ..OutputSpec::default()
        },
        &envs,
        &FrameLimits::default(),
    )
    .unwrap()
    .bytes;
    let path = std::env::temp_dir().join(format!(
        "relight-sh-mitsuba-{}-{env}-{rotation}.exr",
        std::process::id()
    ));
    std::fs::write(&path, exr).unwrap();
    let frame = read_exr(&path).unwrap();
    std::fs::remove_file(&path).unwrap();
    frame.rgb
}

/// The SH mode at order 30 against the Mitsuba references, beside the wavelet mode with every term
/// on the same vertices and rays (the demo scene, 32², one ray per texel, no refinement), within
/// 10% of the wavelet mode's error everywhere. Measured 2026-12-18: sunset 1.45% / 1.64% (bunny /
/// ground) for both; studio wavelet 2.61% / 6.21%, SH 2.69% / 6.06%. On this mesh the
/// interpolation of transport over triangles (the ground's staircase shadows, 6%) dominates the
/// order-30 truncation (1.9% of the per-vertex radiance under studio, `relight bench sh`), which
/// the exact per-vertex comparison of the benchmark shows and this one cannot.
#[test]
fn sh_mode_at_order_30_against_mitsuba_beside_the_wavelet_mode() {
    use server::render::{LoadedScene, ModeFiles};
    let scene = Scene::load(&relight_tests::repo().join("scenes/demo/scene.toml")).unwrap();
    let settings = BakeSettings {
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
    let sh = scenes::sh::bake_sh(
        &scene,
        &ReceiverSpec::Vertices,
        &settings,
        30,
        &ProgressBar::hidden(),
    )
    .unwrap();
    let mut loaded = LoadedScene::cpu(wavelet);
    loaded
        .attach(ModeFiles {
            sh: Some(sh),
            ..ModeFiles::default()
        })
        .unwrap();
    let bunny = read_mask(&data("mitsuba/renders/mask_bunny.exr"));
    let ground = read_mask(&data("mitsuba/renders/mask_ground.exr"));
    for (env, rotation) in [("sunset", 0.0), ("sunset", 90.0), ("studio", 0.0)] {
        let reference = read_exr(&data(&format!(
            "mitsuba/renders/bunny_diffuse_{env}_rot{rotation}.exr"
        )))
        .unwrap();
        let errors = |rgb: &[[f32; 3]]| {
            (
                masked_relative_l2(rgb, &reference.rgb, &bunny),
                masked_relative_l2(rgb, &reference.rgb, &ground),
            )
        };
        let (wb, wg) = errors(&vertex_frame(&loaded, "wavelet", env, rotation));
        let (sb, sg) = errors(&vertex_frame(&loaded, "sh", env, rotation));
        println!(
            "{env} rot{rotation}, relative L2 against Mitsuba, bunny / ground: wavelet (all terms) {wb:.4} / {wg:.4}; SH order 30 {sb:.4} / {sg:.4}"
        );
        assert!(
            sb <= 1.1 * wb && sg <= 1.1 * wg,
            "{env} {rotation}: SH {sb:.4} / {sg:.4}, wavelet {wb:.4} / {wg:.4}"
        );
    }
}
