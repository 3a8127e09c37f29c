//! End-to-end checks of the bake and the CPU relighting against brute-force references.

use glam::Vec3;
use indicatif::ProgressBar;
use protocol::environment::EnvironmentTransform;
use protocol::{
    CubemapLayout, HaarCubemap, LatLongImage, LightingError, SparseLighting, Weighting,
};
use relight_tests::data;
use scenes::bake::{bake_texel_rows, BakeSettings, ReceiverSpec};
use scenes::manifest::SceneManifest;
use scenes::transport::{Quantization, TransportError, Truncation};
use scenes::wavelet::{bake_wavelet, WaveletTransportFile};
use scenes::{load_environment, Scene};
use server::lighting::ProjectedEnvironment;
use server::reference::{brute_force, relative_l2};
use server::RelightError;

fn exact_settings(resolution: u32) -> BakeSettings {
    BakeSettings {
        resolution,
        samples_per_texel: 1,
        truncation: Truncation::None,
        quantization: Quantization::F32,
        block_size: 1000,
        ..BakeSettings::default()
    }
}

/// Bakes vertex receivers without a progress bar.
fn bake_vertices(scene: &Scene, settings: &BakeSettings) -> WaveletTransportFile {
    bake_wavelet(
        scene,
        &ReceiverSpec::Vertices,
        settings,
        &ProgressBar::hidden(),
    )
    .unwrap()
}

fn scene_from(text: &str) -> Scene {
    Scene::from_manifest(SceneManifest::parse(text, data("mitsuba"), "inline").unwrap()).unwrap()
}

fn sunset(layout: CubemapLayout, rotation: f32) -> ProjectedEnvironment {
    let env = load_environment(&data("../../scenes/assets/envs/sunset.exr")).unwrap();
    ProjectedEnvironment::new(
        &env.image,
        layout,
        EnvironmentTransform {
            rotation_deg: rotation,
            exposure_ev: 0.0,
        },
    )
}

#[test]
fn full_lighting_without_truncation_equals_brute_force() {
    let scene = Scene::load(&data("mitsuba/scene.toml")).unwrap();
    let settings = exact_settings(16);
    let dense = bake_texel_rows(&scene, &ReceiverSpec::Vertices, &settings).unwrap();
    let file = bake_vertices(&scene, &settings);
    let proj = sunset(file.transport.layout, 30.0);
    let fast = server::relight(&file, &proj.exact()).unwrap();
    let reference = brute_force(&dense, &proj.cubemap);
    let err = relative_l2(&fast, &reference);
    assert!(err < 1e-4, "relative error {err}");
    // 16-bit quantization stays close.
    let q = bake_vertices(
        &scene,
        &BakeSettings {
            quantization: Quantization::I16,
            ..settings
        },
    );
    let err = relative_l2(&server::relight(&q, &proj.exact()).unwrap(), &reference);
    assert!(err < 1e-3, "i16 relative error {err}");
}

const PLANE: &str = r#"
name = "plane"
[[objects]]
name = "floor"
plane = { size = 2.0, subdivisions = 8 }
material = "m"
[materials.m]
type = "lambertian"
albedo = [0.3, 0.5, 0.7]
"#;

#[test]
fn unoccluded_convex_object_under_unit_radiance_returns_its_albedo() {
    let scene = scene_from(PLANE);
    let file = bake_vertices(
        &scene,
        &BakeSettings {
            resolution: 16,
            samples_per_texel: 4,
            ..exact_settings(16)
        },
    );
    let layout = file.transport.layout;
    let cube = HaarCubemap::constant(layout, [1.0; 3]);
    let lighting = SparseLighting::from_dense(
        layout,
        &protocol::haar::forward_cubemap(layout, &cube.texels),
    );
    // A constant cubemap has only the six scaling coefficients.
    assert_eq!(lighting.terms.len(), 6);
    let out = server::relight(&file, &lighting).unwrap();
    for r in out {
        for (c, a) in [0.3f32, 0.5, 0.7].iter().enumerate() {
            assert!((r[c] / a - 1.0).abs() < 5e-3, "{r:?}");
        }
    }
}

#[test]
fn shadow_falls_where_the_geometry_says() {
    // A 4x4 floor, a 1x1 roof at height 1 above its centre, and light only from a small cap around the
    // zenith: the floor under the roof is in shadow, the rest is lit.
    let text = format!(
        "{}\n[[objects]]\nname = \"roof\"\nplane = {{ size = 1.0 }}\ntranslation = [0.0, 1.0, 0.0]\nmaterial = \"m\"\n",
        PLANE.replace("size = 2.0, subdivisions = 8", "size = 4.0, subdivisions = 40")
    );
    let scene = scene_from(&text);
    let file = bake_vertices(
        &scene,
        &BakeSettings {
            resolution: 32,
            samples_per_texel: 4,
            ..exact_settings(32)
        },
    );
    let (w, h) = (256u32, 128u32);
    let texels = (0..w * h)
        .map(|i| if (i / w) < 4 { [100.0; 3] } else { [0.0; 3] })
        .collect();
    let env = LatLongImage {
        width: w,
        height: h,
        texels,
    };
    let proj =
        ProjectedEnvironment::new(&env, file.transport.layout, EnvironmentTransform::default());
    let out = server::relight(&file, &proj.exact()).unwrap();
    let floor = &scene.mesh.objects[0];
    let (mut shadow, mut lit) = (Vec::new(), Vec::new());
    for v in floor.vertices.clone() {
        let p: Vec3 = scene.mesh.positions[v as usize];
        let l = out[v as usize][1];
        if p.x.abs() < 0.35 && p.z.abs() < 0.35 {
            shadow.push(l);
        } else if p.x.abs() > 1.0 || p.z.abs() > 1.0 {
            lit.push(l);
        }
    }
    let max_shadow = shadow.iter().cloned().fold(0.0f32, f32::max);
    let min_lit = lit.iter().cloned().fold(f32::MAX, f32::min);
    assert!(!shadow.is_empty() && !lit.is_empty());
    assert!(
        max_shadow < 0.02 * min_lit,
        "shadow {max_shadow} vs lit {min_lit}"
    );
}

#[test]
fn relit_error_falls_as_lighting_terms_rise() {
    let scene = Scene::load(&data("mitsuba/scene.toml")).unwrap();
    let file = bake_vertices(&scene, &exact_settings(32));
    let proj = sunset(file.transport.layout, 0.0);
    let exact = server::relight(&file, &proj.exact()).unwrap();
    for w in Weighting::ALL {
        let errors: Vec<f64> = [50, 200, 1000, 4000]
            .iter()
            .map(|&n| {
                let l = proj
                    .approximate(n, w, Some(&file.column_weights()))
                    .unwrap();
                relative_l2(&server::relight(&file, &l).unwrap(), &exact)
            })
            .collect();
        println!("{}: {errors:?}", w.name());
        assert!(
            errors.windows(2).all(|p| p[1] < p[0]),
            "{}: {errors:?}",
            w.name()
        );
        assert!(errors[3] < 0.01, "{}: {errors:?}", w.name());
    }
}

#[test]
fn bad_lighting_gets_its_own_error() {
    let scene = scene_from(PLANE);
    let file = bake_vertices(&scene, &exact_settings(8));
    let t = |index, v: f32| protocol::LightingTerm { index, rgb: [v; 3] };
    let run = |resolution, terms| server::relight(&file, &SparseLighting { resolution, terms });
    assert!(matches!(
        run(16, vec![]),
        Err(RelightError::Lighting(LightingError::ResolutionMismatch {
            expected: 8,
            got: 16
        }))
    ));
    assert!(matches!(
        run(8, vec![t(384, 1.0)]),
        Err(RelightError::Lighting(
            LightingError::IndexOutOfRange { .. }
        ))
    ));
    assert!(matches!(
        run(8, vec![t(1, f32::NAN)]),
        Err(RelightError::Lighting(LightingError::NonFinite { .. }))
    ));
    assert!(matches!(
        run(8, vec![t(1, 1.0), t(1, 2.0)]),
        Err(RelightError::Lighting(LightingError::DuplicateIndex { .. }))
    ));
    assert!(run(8, vec![t(1, 1.0)]).is_ok());
}

#[test]
fn transport_files_round_trip_and_refuse_damage() {
    let scene = scene_from(PLANE);
    let file = bake_vertices(
        &scene,
        &BakeSettings {
            resolution: 8,
            ..BakeSettings::default()
        },
    );
    let dir = std::env::temp_dir().join(format!("relight-transport-{}", std::process::id()));
    let path = dir.join("plane.rlt");
    file.write(&path).unwrap();
    // Nothing but the file is left behind.
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1);
    let back = WaveletTransportFile::read(&path).unwrap();
    assert_eq!(back, file);
    back.check_scene(&scene).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let parse = |b: &[u8]| WaveletTransportFile::from_bytes(b, "t");
    assert!(matches!(
        parse(&bytes[..bytes.len() - 100]),
        Err(TransportError::Truncated { .. })
    ));
    assert!(matches!(
        parse(&bytes[..5]),
        Err(TransportError::Truncated { .. })
    ));
    let mut flipped = bytes.clone();
    let k = bytes.len() - 50;
    flipped[k] ^= 0x40;
    assert!(matches!(
        parse(&flipped),
        Err(TransportError::Checksum { .. })
    ));
    assert!(matches!(
        parse(b"GIF89a not a transport file"),
        Err(TransportError::BadMagic(_))
    ));
    let mut version = bytes.clone();
    version[8] = 99;
    assert!(matches!(
        parse(&version),
        Err(TransportError::Version { found: 99, .. })
    ));
    // A well-formed, checksummed file whose column lists a receiver twice (relighting relies on
    // each column holding a receiver at most once).
    let mut twice = file.clone();
    let b = &mut twice.transport.blocks[0];
    let i = (0..b.column_offsets.len() - 1)
        .find(|&i| b.column_offsets[i + 1] - b.column_offsets[i] >= 2)
        .unwrap();
    let k = b.column_offsets[i] as usize;
    b.rows[k + 1] = b.rows[k];
    match parse(&twice.to_bytes()) {
        Err(TransportError::Malformed { what, .. }) => {
            assert!(what.contains("not ascending"), "{what}")
        }
        other => panic!("expected Malformed, got {other:?}"),
    }
    let other = scene_from(&PLANE.replace("0.3, 0.5, 0.7", "0.3, 0.5, 0.6"));
    assert!(matches!(
        back.check_scene(&other),
        Err(TransportError::SceneMismatch { .. })
    ));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bake_is_deterministic_for_a_seed() {
    let scene = scene_from(PLANE);
    let s = BakeSettings {
        resolution: 8,
        ..BakeSettings::default()
    };
    let a = bake_vertices(&scene, &s);
    let b = bake_vertices(&scene, &s);
    assert_eq!(a.transport, b.transport);
}

#[test]
fn interreflection_adds_light_within_the_furnace_bound() {
    // Under constant unit radiance a receiver of albedo a that sees a fraction f of other surfaces
    // (radiance at most a) gets a(1 - f) directly and at most a·f·a more from one bounce: the bounce
    // must add light and stay below a.
    let scene = Scene::load(&data("mitsuba/scene.toml")).unwrap();
    let s0 = BakeSettings {
        resolution: 16,
        samples_per_texel: 4,
        ..exact_settings(16)
    };
    let s1 = BakeSettings {
        bounces: 1,
        ..s0.clone()
    };
    let direct = bake_vertices(&scene, &s0);
    let bounced = bake_vertices(&scene, &s1);
    let layout = direct.transport.layout;
    let cube = HaarCubemap::constant(layout, [1.0; 3]);
    let lighting = SparseLighting::from_dense(
        layout,
        &protocol::haar::forward_cubemap(layout, &cube.texels),
    );
    let a = server::relight(&direct, &lighting).unwrap();
    let b = server::relight(&bounced, &lighting).unwrap();
    let bunny = &scene.mesh.objects[0];
    let mut gained = 0;
    for v in bunny.vertices.clone() {
        let (d, i) = (a[v as usize][0], b[v as usize][0]);
        assert!(
            i >= d - 1e-6 && i <= 0.8 * 1.005,
            "vertex {v}: direct {d}, with bounce {i}"
        );
        if i > d + 0.01 {
            gained += 1;
        }
    }
    // Most of the bunny sees the ground or itself.
    assert!(
        gained > bunny.vertices.len() / 4,
        "{gained} of {} vertices gained light",
        bunny.vertices.len()
    );
}

/// The colour-bleeding scene (tests/data/corner): a white floor meeting a red wall.
fn corner_text() -> String {
    std::fs::read_to_string(data("corner/scene.toml")).unwrap()
}

/// Unit radiance from every direction, every coefficient.
fn unit_lighting(layout: CubemapLayout) -> SparseLighting {
    let cube = HaarCubemap::constant(layout, [1.0; 3]);
    SparseLighting::from_dense(
        layout,
        &protocol::haar::forward_cubemap(layout, &cube.texels),
    )
}

/// The corner scene's camera, at 24×24 pixels.
fn corner_camera() -> protocol::Camera {
    let mut camera = scene_from(&corner_text()).manifest.cameras["corner"];
    camera.width = 24;
    camera.height = 24;
    camera
}

#[test]
fn coloured_interreflection_equals_brute_force_for_both_receiver_kinds() {
    let scene = scene_from(&corner_text());
    let wall = &scene.mesh.objects[1];
    // rotation_x_deg = 90 turns the plane's +Y normal to +Z.
    let n = scene.mesh.normals[wall.vertices.start as usize];
    assert!((n - Vec3::Z).length() < 1e-6, "{n}");
    let settings = BakeSettings {
        bounces: 2,
        ..exact_settings(8)
    };
    for spec in [
        ReceiverSpec::Vertices,
        ReceiverSpec::Pixels(corner_camera()),
    ] {
        let dense = bake_texel_rows(&scene, &spec, &settings).unwrap();
        let file = bake_wavelet(&scene, &spec, &settings, &ProgressBar::hidden()).unwrap();
        let indirect = file
            .indirect
            .as_ref()
            .expect("a red wall bakes RGB bounced light");
        assert_eq!(indirect.channels(), 3);
        assert!(dense.indirect.is_some());
        let proj = sunset(file.transport.layout, 70.0);
        let fast = server::relight(&file, &proj.exact()).unwrap();
        let reference = brute_force(&dense, &proj.cubemap);
        let err = relative_l2(&fast, &reference);
        assert!(err < 1e-4, "{spec:?}: relative L2 {err}");
        // Without the indirect matrix the result is the direct light alone: the bounce matters.
        let direct =
            server::evaluate::relight_transport(&file.transport, &file.tints, None, &proj.exact())
                .unwrap();
        assert!(relative_l2(&direct, &reference) > 0.02, "{spec:?}");
    }
}

#[test]
fn a_red_wall_bleeds_red_onto_a_white_floor() {
    let scene = scene_from(&corner_text());
    let settings = |bounces| BakeSettings {
        bounces,
        samples_per_texel: 4,
        ..exact_settings(16)
    };
    let relit = |bounces| {
        let file = bake_vertices(&scene, &settings(bounces));
        server::relight(&file, &unit_lighting(file.transport.layout)).unwrap()
    };
    let (direct, bounced) = (relit(0), relit(2));
    let floor = scene.mesh.objects[0].vertices.clone();
    let (mut near, mut far) = (Vec::new(), Vec::new());
    for v in floor {
        let (p, d, b) = (
            scene.mesh.positions[v as usize],
            direct[v as usize],
            bounced[v as usize],
        );
        // Direct light on a white floor is white; bounced light only adds, and a floor of albedo
        // 0.8 under unit radiance stays below 0.8 in every channel (the furnace bound).
        assert!(
            (d[0] - d[1]).abs() < 1e-5 && (d[1] - d[2]).abs() < 1e-5,
            "{d:?}"
        );
        for c in 0..3 {
            assert!(
                b[c] >= d[c] - 1e-5 && b[c] <= 0.8 * 1.005,
                "vertex {v}: {d:?} -> {b:?}"
            );
        }
        // Green and blue bounce off the wall at a tenth of red's strength.
        let excess = b[0] - b[1];
        assert!((b[1] - b[2]).abs() < 1e-4, "{b:?}");
        if p.x.abs() < 0.5 && p.z < -0.8 {
            near.push(excess);
        } else if p.x.abs() < 0.5 && p.z > 0.8 {
            far.push(excess);
        }
    }
    let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len() as f32;
    assert!(!near.is_empty() && !far.is_empty());
    // Beside the wall it fills about half of the floor's cosine-weighted view (form factor F ≈ 0.5)
    // and its radiance is about 0.5 · albedo, so the red excess is near 0.8 · F · (0.8 − 0.1) · 0.5
    // ≈ 0.14 at its foot; two units away F is about 0.1 (measured: 0.108 and 0.039).
    assert!(
        mean(&near) > 0.07,
        "red excess beside the wall {}",
        mean(&near)
    );
    assert!(
        mean(&near) > 2.0 * mean(&far),
        "near {} far {}",
        mean(&near),
        mean(&far)
    );
}

#[test]
fn grey_surfaces_fold_bounces_into_the_scalar_transport_and_agree_with_the_rgb_path() {
    // A grey wall folds its bounced light into the scalar matrix; a wall a hair off grey takes the
    // RGB path. Both must give the same light.
    let grey = corner_text().replace("[0.8, 0.1, 0.1]", "[0.5, 0.5, 0.5]");
    let off = corner_text().replace("[0.8, 0.1, 0.1]", "[0.5, 0.5, 0.50001]");
    let settings = BakeSettings {
        bounces: 2,
        ..exact_settings(8)
    };
    let bake_of = |text: &str| bake_vertices(&scene_from(text), &settings);
    let (a, b) = (bake_of(&grey), bake_of(&off));
    assert!(a.indirect.is_none() && b.indirect.is_some());
    let proj = sunset(a.transport.layout, 10.0);
    let (x, y) = (
        server::relight(&a, &proj.exact()).unwrap(),
        server::relight(&b, &proj.exact()).unwrap(),
    );
    let err = relative_l2(&y, &x);
    assert!(err < 1e-4, "relative L2 {err}");
}

#[test]
fn transport_files_with_bounced_colour_round_trip_and_refuse_mismatched_blocks() {
    let scene = scene_from(&corner_text());
    let settings = BakeSettings {
        resolution: 8,
        bounces: 1,
        ..BakeSettings::default()
    };
    let file = bake_vertices(&scene, &settings);
    let bytes = file.to_bytes();
    let back = WaveletTransportFile::from_bytes(&bytes, "t").unwrap();
    assert_eq!(back, file);
    assert!(back.transport_bytes() > back.transport.bytes());
    // An indirect matrix cut into other blocks than the direct one's is refused on read.
    let mut wrong = file.clone();
    let rows: Vec<Vec<(u32, [f32; 3])>> = (0..file.meta.receivers).map(|_| Vec::new()).collect();
    wrong.indirect = Some(scenes::transport::SparseTransport::from_rows(
        file.transport.layout,
        &rows,
        100,
        Quantization::I16,
    ));
    match WaveletTransportFile::from_bytes(&wrong.to_bytes(), "t") {
        Err(TransportError::Malformed { what, .. }) => {
            assert!(what.contains("blocks differ"), "{what}")
        }
        other => panic!("expected Malformed, got {other:?}"),
    }
}

#[test]
fn the_indirect_matrix_takes_its_own_truncation() {
    let scene = scene_from(&corner_text());
    let full = BakeSettings {
        bounces: 1,
        ..exact_settings(8)
    };
    let coarse = BakeSettings {
        indirect_truncation: Some(Truncation::TopK(8)),
        ..full.clone()
    };
    let (a, b) = (bake_vertices(&scene, &full), bake_vertices(&scene, &coarse));
    // The scalar matrix is untouched; each receiver keeps at most 8 coefficients per channel.
    assert_eq!(a.transport, b.transport);
    let (ia, ib) = (a.indirect.as_ref().unwrap(), b.indirect.as_ref().unwrap());
    assert!(
        ib.entries() <= 3 * 8 * b.meta.receivers as usize,
        "{}",
        ib.entries()
    );
    assert!(
        ib.entries() * 4 < ia.entries(),
        "{} vs {}",
        ib.entries(),
        ia.entries()
    );
    // The eight largest coefficients per channel of smooth bounced light already carry most of it
    // (measured: 1.2% relative L2 of the whole result under unit radiance).
    let lighting = unit_lighting(a.transport.layout);
    let (x, y) = (
        server::relight(&a, &lighting).unwrap(),
        server::relight(&b, &lighting).unwrap(),
    );
    let err = relative_l2(&y, &x);
    assert!(err > 0.0 && err < 0.02, "relative L2 {err}");
}

#[test]
fn an_interreflection_bake_beyond_memory_is_refused_before_it_starts() {
    // 1025² vertices at 6×128² texels: four dense rows per vertex would take 1.6 TB.
    let scene = scene_from(&PLANE.replace("subdivisions = 8", "subdivisions = 1024"));
    let settings = BakeSettings {
        resolution: 128,
        bounces: 1,
        ..BakeSettings::default()
    };
    let needed = scenes::bake::interreflection_bytes(&scene, &ReceiverSpec::Vertices, &settings);
    assert_eq!(needed, 4 * 1025 * 1025 * 6 * 128 * 128 * 4);
    let start = std::time::Instant::now();
    match bake_wavelet(
        &scene,
        &ReceiverSpec::Vertices,
        &settings,
        &ProgressBar::hidden(),
    ) {
        Err(scenes::bake::BakeError::TooLarge {
            vertices, texels, ..
        }) => assert_eq!((vertices, texels), (1025 * 1025, 6 * 128 * 128)),
        other => panic!(
            "expected TooLarge, got {:?}",
            other.map(|f| f.meta.receivers)
        ),
    }
    assert!(
        start.elapsed().as_secs() < 30,
        "refused only after {:?}",
        start.elapsed()
    );
}
