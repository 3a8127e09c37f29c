//! The frames as served, end to end: exposure and tone curve under every bundled environment, the
//! clamp mode's faithfulness to the plain curve, and the background's placement.

use indicatif::ProgressBar;
use protocol::api::{Background, ImageFormat, LightingSpec, OutputSpec, ToneCurve, ViewSpec};
use protocol::Weighting;
use relight_tests::repo;
use scenes::bake::{BakeSettings, ReceiverSpec};
use scenes::wavelet::{bake_wavelet, WaveletTransportFile};
use scenes::Scene;
use server::render::{render_encoded, EnvironmentLibrary, FrameLimits, LoadedScene};
use server::tonemap::Display;

/// The demo scene baked small (the frames' exposure does not depend on the bake's noise).
fn demo() -> (WaveletTransportFile, EnvironmentLibrary) {
    let scene = Scene::load(&repo().join("scenes/demo/scene.toml")).unwrap();
    let settings = BakeSettings {
        resolution: 16,
        samples_per_texel: 1,
        ..BakeSettings::default()
    };
    let file = bake_wavelet(
        &scene,
        &ReceiverSpec::Vertices,
        &settings,
        &ProgressBar::hidden(),
    )
    .unwrap();
    let envs = EnvironmentLibrary::from_dir(&repo().join("scenes/assets/envs")).unwrap();
    (file, envs)
}

fn lighting(name: &str, rotation_deg: f32) -> LightingSpec {
    LightingSpec::Environment {
        name: name.into(),
        rotation_deg,
        exposure_ev: 0.0,
        terms: 300,
        weighting: Weighting::Area,
    }
}

fn view() -> ViewSpec {
    ViewSpec::Preset {
        name: "front".into(),
        width: Some(256),
        height: Some(256),
    }
}

fn render(
    scene: &LoadedScene,
    envs: &EnvironmentLibrary,
    spec: &LightingSpec,
    output: &OutputSpec,
) -> Vec<u8> {
    render_encoded(
        scene,
        &server::render::FrameMode::Wavelet,
        spec,
        Some(&view()),
        output,
        envs,
        &FrameLimits::default(),
    )
    .unwrap()
    .bytes
}

#[test]
fn default_frames_are_well_exposed_under_every_bundled_environment() {
    let (file, envs) = demo();
    let scene = LoadedScene::cpu(file);
    let names = envs.names();
    assert_eq!(names.len(), 4, "{names:?}");
    for name in &names {
        for rotation in [0.0, 90.0, 225.0] {
            let spec = lighting(name, rotation);
            // The covered pixels: the scene's own coverage, from a transparent PNG.
            let transparent = OutputSpec {
                background: Background::Transparent,
                ..OutputSpec::default()
            };
            let coverage = image::load_from_memory(&render(&scene, &envs, &spec, &transparent))
                .unwrap()
                .to_rgba8();
            let served =
                image::load_from_memory(&render(&scene, &envs, &spec, &OutputSpec::default()))
                    .unwrap()
                    .to_rgb8();
            let (mut covered, mut clipped, mut sum) = (0usize, 0usize, 0f64);
            for (p, c) in served.pixels().zip(coverage.pixels()) {
                if c.0[3] == 255 {
                    covered += 1;
                    clipped += usize::from(p.0.iter().any(|&v| v >= 254));
                    sum += p.0.iter().map(|&v| v as f64 / 255.0).sum::<f64>() / 3.0;
                }
            }
            let clip = clipped as f64 / covered as f64;
            let mean = sum / covered as f64;
            println!("{name} rot {rotation}: {covered} covered pixels, {:.2}% clip, mean display value {mean:.3}", 100.0 * clip);
            assert!(covered > 256 * 256 / 3, "{name}: {covered} covered");
            assert!(
                clip <= 0.02,
                "{name} rot {rotation}: {:.2}% of covered pixels clip",
                100.0 * clip
            );
            assert!(
                (0.2..=0.8).contains(&mean),
                "{name} rot {rotation}: mean display value {mean:.3}"
            );
        }
    }
}

#[test]
fn the_clamp_curve_is_the_plain_clip_of_earlier_versions() {
    // Clamp, its default of no auto exposure, one sample, black: exactly `clip(2^ev · L)` through
    // the sRGB curve of the linear frame (the EXR of the same request).
    let (file, envs) = demo();
    let scene = LoadedScene::cpu(file);
    let spec = lighting("studio", 0.0);
    let clamp = OutputSpec {
        tonemap: ToneCurve::Clamp,
        exposure_ev: -1.5,
        background: Background::Black,
        antialias: false,
        ..OutputSpec::default()
    };
    assert!(!clamp.auto_exposure());
    let png = image::load_from_memory(&render(&scene, &envs, &spec, &clamp))
        .unwrap()
        .to_rgb8();
    let dir = std::env::temp_dir().join(format!("relight-clamp-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let exr = OutputSpec {
        format: ImageFormat::Exr,
        ..clamp
    };
    std::fs::write(dir.join("f.exr"), render(&scene, &envs, &spec, &exr)).unwrap();
    let linear = server::encode::read_exr(&dir.join("f.exr")).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    let plain = Display {
        curve: ToneCurve::Clamp,
        scale: 2f32.powf(-1.5),
    };
    let mut worst = 0;
    for (p, l) in png.pixels().zip(&linear.rgb) {
        let want = plain.codes_exact(*l);
        for c in 0..3 {
            worst = worst.max(p.0[c].abs_diff(want[c]));
        }
    }
    // The served table is within one code of the exact curve.
    assert!(worst <= 1, "{worst} codes");
    // And studio's bright lights do clip there: what the filmic default avoids.
    let clipped = png
        .pixels()
        .filter(|p| p.0.iter().any(|&v| v >= 254))
        .count();
    assert!(clipped > 0);
}
