//! The triple-product mode against the wavelet mode and against a brute-force integral with the
//! true BRDF, on baked visibility.

use glam::Vec3;
use indicatif::ProgressBar;
use protocol::environment::EnvironmentTransform;
use protocol::CubemapLayout;
use relight_tests::data;
use scenes::bake::{BakeSettings, ReceiverSpec};
use scenes::brdf::lobe::ReflectionBrdf;
use scenes::brdf::table::LobeTable;
use scenes::brdf::Material;
use scenes::transport::{Quantization, Truncation};
use scenes::triple::bake::bake_visibility;
use scenes::wavelet::bake_wavelet;
use scenes::{load_environment, Scene};
use server::lighting::ProjectedEnvironment;
use server::triple::{select, LightingProducts, TripleMaterial};

fn settings() -> BakeSettings {
    BakeSettings {
        resolution: 16,
        samples_per_texel: 1,
        truncation: Truncation::None,
        quantization: Quantization::F32,
        ..BakeSettings::default()
    }
}

fn lambertian_scene() -> Scene {
    let mut scene = Scene::load(&data("mitsuba/scene.toml")).unwrap();
    let albedos = [[0.8f32, 0.6, 0.4], [0.5, 0.5, 0.5], [0.3, 0.7, 0.2]];
    for (k, (_, m)) in scene.materials.iter_mut().enumerate() {
        *m = Material::Lambertian {
            albedo: albedos[k % albedos.len()],
        };
    }
    scene
}

fn sunset(layout: CubemapLayout) -> ProjectedEnvironment {
    let env = load_environment(&data("../../scenes/assets/envs/sunset.exr")).unwrap();
    ProjectedEnvironment::new(
        &env.image,
        layout,
        EnvironmentTransform {
            rotation_deg: 40.0,
            exposure_ev: 0.0,
        },
    )
}

/// The diffuse limit: Lambertian materials in the triple-product mode give the wavelet mode's
/// radiance within 1e-3 (relative L2 over the vertices facing the camera; the triple-product mode's
/// BRDFs are one-sided towards the viewer, the wavelet mode's diffuse radiance is not).
#[test]
fn lambertian_triple_product_matches_the_wavelet_mode() {
    let scene = lambertian_scene();
    let settings = settings();
    let wavelet = bake_wavelet(
        &scene,
        &ReceiverSpec::Vertices,
        &settings,
        &ProgressBar::hidden(),
    )
    .unwrap();
    let visibility = bake_visibility(
        &scene,
        &BakeSettings {
            quantization: Quantization::I16,
            ..settings.clone()
        },
        &ProgressBar::hidden(),
    )
    .unwrap();
    let layout = visibility.layout;
    let lighting = sunset(layout).exact();
    let expected = server::relight(&wavelet, &lighting).unwrap();

    let materials: Vec<TripleMaterial> = scene
        .materials
        .iter()
        .map(|(_, m)| {
            let brdf = ReflectionBrdf::new(m);
            let table = LobeTable::build(brdf.shape, layout, CubemapLayout::new(8).unwrap(), 0.0);
            TripleMaterial {
                brdf: std::sync::Arc::new(brdf),
                table: std::sync::Arc::new(table),
            }
        })
        .collect();
    let positions: Vec<[f32; 3]> = scene.mesh.positions.iter().map(|p| p.to_array()).collect();
    let normals: Vec<[f32; 3]> = scene.mesh.normals.iter().map(|n| n.to_array()).collect();
    let eye = Vec3::new(0.3, 1.2, 3.0);
    let selection = select(
        &positions,
        &normals,
        &scene.mesh.vertex_material,
        &materials,
        eye,
    );
    let mut products = LightingProducts::new(layout, &lighting);
    products.prepare(&materials, &selection);
    let triple = server::triple::relight(&visibility, &selection, &products);

    let (mut num, mut den, mut facing) = (0.0f64, 0.0f64, 0usize);
    for v in 0..positions.len() {
        if (eye - Vec3::from(positions[v])).dot(Vec3::from(normals[v])) <= 0.0 {
            continue;
        }
        facing += 1;
        for c in 0..3 {
            num += (triple[v][c] as f64 - expected[v][c] as f64).powi(2);
            den += (expected[v][c] as f64).powi(2);
        }
    }
    assert!(
        facing > positions.len() / 3,
        "{facing} of {} vertices face the camera",
        positions.len()
    );
    let err = (num / den).sqrt();
    assert!(
        err < 1e-3,
        "triple-product Lambertian vs wavelet mode: relative L2 {err}"
    );
}

#[test]
fn visibility_bakes_refuse_what_the_mode_cannot_hold() {
    let scene = lambertian_scene();
    for (settings, reason) in [
        (
            BakeSettings {
                bounces: 1,
                ..settings()
            },
            "bounces must be 0",
        ),
        (settings(), "quantization must be i16"),
        (
            BakeSettings {
                resolution: 128,
                quantization: Quantization::I16,
                ..settings()
            },
            "at most 6×64²",
        ),
    ] {
        let err = bake_visibility(&scene, &settings, &ProgressBar::hidden()).unwrap_err();
        assert!(err.to_string().contains(reason), "{err}");
    }
}

/// A baked triple-product file survives a write and a read exactly; a damaged, cut-off or
/// wrong-kind file is refused with its own error.
#[test]
fn triple_transport_files_round_trip_and_refuse_damage() {
    use scenes::transport::TransportError;
    use scenes::triple::TripleTransportFile;
    use scenes::wavelet::WaveletTransportFile;
    let scene = lambertian_scene();
    let settings = BakeSettings {
        resolution: 8,
        quantization: Quantization::I16,
        truncation: Truncation::TopK(40),
        block_size: 1000,
        ..settings()
    };
    let file = scenes::triple::bake_triple(&scene, &settings, &ProgressBar::hidden()).unwrap();
    assert!(file.visibility.vertices() > 2 * 1000, "several blocks");
    file.check_scene(&scene).unwrap();
    let dir = std::env::temp_dir().join(format!("relight-triple-{}", std::process::id()));
    let path = dir.join("scene.triple.rlt");
    file.write(&path).unwrap();
    assert_eq!(TripleTransportFile::read(&path).unwrap(), file);
    let bytes = std::fs::read(&path).unwrap();
    let mut flipped = bytes.clone();
    flipped[bytes.len() - 100] ^= 4;
    assert!(matches!(
        TripleTransportFile::from_bytes(&flipped, "f"),
        Err(TransportError::Checksum { .. })
    ));
    assert!(matches!(
        TripleTransportFile::from_bytes(&bytes[..bytes.len() / 2], "f"),
        Err(TransportError::Truncated { .. })
    ));
    let err = WaveletTransportFile::read(&path).unwrap_err();
    assert!(matches!(err, TransportError::WrongKind { .. }), "{err}");
    assert!(
        err.to_string().contains("a triple-product transport file"),
        "{err}"
    );
    std::fs::remove_dir_all(dir).unwrap();
}
