use super::*;
use crate::triple::materials::MaterialError;
use indicatif::ProgressBar;
use protocol::haar::forward_cubemap;
use protocol::CubemapLayout;
use scenes::bake::{BakeSettings, ReceiverSpec};
use scenes::brdf::Material;
use scenes::inout::cpca::ClusterSettings;
use scenes::inout::{bake_inout, InOutSettings};
use scenes::transport::{Quantization, Truncation};
use scenes::{Scene, SceneManifest};
use std::collections::BTreeMap;

/// A floor of `floor` material under a small grey roof, and a box on it: shadows, occluded
/// glossy reflections.
fn scene(floor: &str) -> Scene {
    let manifest = format!(
        r#"
name = "inout-test"
[[objects]]
name = "floor"
plane = {{ size = 4.0, subdivisions = 7 }}
material = "floor"
[[objects]]
name = "roof"
plane = {{ size = 0.8, subdivisions = 2 }}
translation = [0.3, 0.25, 0.0]
material = "grey"
[materials.floor]
{floor}
[materials.grey]
type = "lambertian"
albedo = [0.5, 0.5, 0.5]
"#
    );
    let manifest = SceneManifest::parse(&manifest, std::path::PathBuf::from("."), "t").unwrap();
    Scene::from_manifest(manifest).unwrap()
}

const PHONG: &str = r#"type = "phong"
exponent = 8.0
specular_reflectance = [0.5, 0.45, 0.4]
diffuse_reflectance = [0.3, 0.2, 0.1]"#;

const LAMBERTIAN: &str = r#"type = "lambertian"
albedo = [0.7, 0.4, 0.2]"#;

fn settings() -> BakeSettings {
    BakeSettings {
        resolution: 8,
        samples_per_texel: 4,
        block_size: 64,
        truncation: Truncation::None,
        quantization: Quantization::F32,
        ..BakeSettings::default()
    }
}

/// A sky with a bright sun: every coefficient, and the texels it came from.
fn lighting(layout: CubemapLayout) -> (Vec<[f32; 3]>, SparseLighting) {
    let sun = glam::Vec3::new(0.5, 0.7, 0.2).normalize();
    let texels: Vec<[f32; 3]> = (0..layout.texel_count())
        .map(|t| {
            let d = layout.texel_direction(t);
            let sky = 0.2 + 0.6 * d.y.max(0.0);
            let s = if d.dot(sun) > 0.93 { 20.0 } else { 0.0 };
            [sky + s, sky * 0.9 + 0.8 * s, sky * 1.1 + 0.6 * s]
        })
        .collect();
    let coeffs = forward_cubemap(layout, &texels);
    (texels, SparseLighting::from_dense(layout, &coeffs))
}

fn relative_error(a: &[[f32; 3]], b: &[[f32; 3]]) -> f64 {
    let (mut num, mut den) = (0.0f64, 0.0f64);
    for (x, y) in a.iter().zip(b) {
        for c in 0..3 {
            num += (x[c] as f64 - y[c] as f64).powi(2);
            den += (y[c] as f64).powi(2);
        }
    }
    (num / den).sqrt()
}

/// `scene` baked with `inout` at [`settings`], loaded: the scene, its materials as baked, the
/// worst factorization error of its materials, and [`lighting`] of its basis.
struct Baked {
    loaded: InOutScene,
    materials: std::sync::Arc<Vec<std::sync::Arc<ViewFactors>>>,
    worst: f64,
    texels: Vec<[f32; 3]>,
    light: SparseLighting,
}

fn baked(scene: &Scene, inout: &InOutSettings) -> Baked {
    let file = bake_inout(scene, &settings(), inout, &ProgressBar::hidden()).unwrap();
    let worst = file.materials.iter().map(|m| m.error).fold(0.0, f64::max);
    let (texels, light) = lighting(file.transport.matrix().layout);
    let loaded = InOutScene::new(file);
    let materials = loaded.materials(&BTreeMap::new()).unwrap();
    Baked {
        loaded,
        materials,
        worst,
        texels,
        light,
    }
}

const EYES: [[f32; 3]; 3] = [[0.0, 1.5, 3.0], [2.5, 0.6, -1.0], [-0.4, 3.0, 0.3]];

#[test]
fn plain_transport_matches_the_brute_force_within_the_factorization_error() {
    let scene = scene(PHONG);
    let s = settings();
    let inout = InOutSettings {
        max_terms: 24,
        bound: 0.2,
        clustering: None,
    };
    let Baked {
        loaded,
        materials,
        worst,
        texels,
        light,
    } = baked(&scene, &inout);
    assert!(
        worst > 0.05,
        "the test needs a factorization error: {worst}"
    );
    for eye in EYES {
        let eye = glam::Vec3::from(eye);
        let fast = loaded.radiance(&materials, &light, eye).unwrap();
        let reference = scenes::inout::bake::reference_radiance(&scene, &s, &texels, eye).unwrap();
        let e = relative_error(&fast, &reference);
        // The rendered error stays within the BRDF's: light blurs what the factors miss.
        assert!(
            e <= worst,
            "eye {eye}: {e:.4} against the factorization's {worst:.4}"
        );
        assert!(e > 1e-4, "eye {eye}: the factors are not exact ({e})");
    }
}

#[test]
fn clustered_transport_stays_within_the_sum_of_both_errors() {
    let scene = scene(PHONG);
    let s = settings();
    let plain = InOutSettings {
        max_terms: 24,
        bound: 0.2,
        clustering: None,
    };
    let clustered = InOutSettings {
        clustering: Some(ClusterSettings {
            clusters: 6,
            vectors: 4,
        }),
        ..plain.clone()
    };
    let p = InOutScene::new(bake_inout(&scene, &s, &plain, &ProgressBar::hidden()).unwrap());
    let file = bake_inout(&scene, &s, &clustered, &ProgressBar::hidden()).unwrap();
    let scenes::inout::InOutTransport::Clustered(c) = &file.transport else {
        panic!("clustered")
    };
    let cpca = c.error;
    assert!(cpca > 1e-3, "the test needs a clustering error: {cpca}");
    let worst = file.materials.iter().map(|m| m.error).fold(0.0, f64::max);
    let (texels, light) = lighting(file.transport.matrix().layout);
    let q = InOutScene::new(file);
    let materials = q.materials(&BTreeMap::new()).unwrap();
    for eye in EYES {
        let eye = glam::Vec3::from(eye);
        let fast = q.radiance(&materials, &light, eye).unwrap();
        let plain = p.radiance(&materials, &light, eye).unwrap();
        let reference = scenes::inout::bake::reference_radiance(&scene, &s, &texels, eye).unwrap();
        let e = relative_error(&fast, &reference);
        assert!(
            e <= worst + cpca,
            "eye {eye}: {e:.4} against {worst:.4} + {cpca:.4}"
        );
        // Against the plain transport, the clustering's error alone.
        let against_plain = relative_error(&fast, &plain);
        assert!(
            against_plain <= cpca && against_plain > 0.0,
            "eye {eye}: {against_plain:.5} against the clustering's {cpca:.5}"
        );
    }
}

#[test]
fn a_lambertian_material_with_one_factor_matches_the_wavelet_mode() {
    let scene = scene(LAMBERTIAN);
    let s = settings();
    let file = bake_inout(
        &scene,
        &s,
        &InOutSettings::default(),
        &ProgressBar::hidden(),
    )
    .unwrap();
    assert_eq!(file.transport.factors(), 1);
    let wavelet =
        scenes::wavelet::bake_wavelet(&scene, &ReceiverSpec::Vertices, &s, &ProgressBar::hidden())
            .unwrap();
    let (_, light) = lighting(wavelet.transport.layout);
    let expect = crate::relight(&wavelet, &light).unwrap();
    let loaded = InOutScene::new(file);
    let materials = loaded.materials(&BTreeMap::new()).unwrap();
    // The last eye is below the floor and the roof: every vertex sees it below its horizon, and a
    // Lambertian BRDF read at the horizon is what it is above (no dark silhouette rims).
    for eye in EYES.into_iter().chain([[0.5, -0.5, 1.0]]) {
        let got = loaded
            .radiance(&materials, &light, glam::Vec3::from(eye))
            .unwrap();
        let e = relative_error(&got, &expect);
        assert!(e < 1e-3, "{eye:?}: {e}");
    }
}

#[test]
fn a_view_change_reuses_the_lighting_and_equals_a_fresh_frame() {
    let scene = scene(PHONG);
    let s = settings();
    let inout = InOutSettings {
        max_terms: 8,
        bound: 0.5,
        clustering: None,
    };
    let file = bake_inout(&scene, &s, &inout, &ProgressBar::hidden()).unwrap();
    let (_, light) = lighting(file.transport.matrix().layout);
    let cached = InOutScene::new(file.clone());
    let materials = cached.materials(&BTreeMap::new()).unwrap();
    let first = cached.factor_light(&light).unwrap();
    for eye in EYES {
        let eye = glam::Vec3::from(eye);
        let a = cached.radiance(&materials, &light, eye).unwrap();
        assert!(std::sync::Arc::ptr_eq(
            &first,
            &cached.factor_light(&light).unwrap()
        ));
        let fresh = InOutScene::new(file.clone());
        assert_eq!(a, fresh.radiance(&materials, &light, eye).unwrap());
    }
}

#[test]
fn overrides_are_projected_onto_the_baked_factors_or_refused() {
    let scene = scene(PHONG);
    let s = settings();
    let inout = InOutSettings {
        max_terms: 24,
        bound: 0.2,
        clustering: None,
    };
    let file = bake_inout(&scene, &s, &inout, &ProgressBar::hidden()).unwrap();
    let (texels, light) = lighting(file.transport.matrix().layout);
    let loaded = InOutScene::new(file);
    // A recoloured floor: the baked factors serve it; the frame agrees with the brute force of
    // the new material.
    let recoloured = Material::Phong {
        exponent: 8.0,
        specular_reflectance: [0.2, 0.5, 0.3],
        diffuse_reflectance: [0.1, 0.3, 0.5],
    };
    let overrides = BTreeMap::from([("floor".to_string(), recoloured.clone())]);
    let materials = loaded.materials(&overrides).unwrap();
    let mut changed = scene.clone();
    changed.materials[0].1 = recoloured;
    let eye = glam::Vec3::from(EYES[0]);
    let fast = loaded.radiance(&materials, &light, eye).unwrap();
    let reference = scenes::inout::bake::reference_radiance(&changed, &s, &texels, eye).unwrap();
    let e = relative_error(&fast, &reference);
    assert!(e <= 0.2, "{e}");
    // A sharp lobe the broad one's factors cannot hold.
    let sharp = BTreeMap::from([(
        "floor".to_string(),
        Material::Phong {
            exponent: 400.0,
            specular_reflectance: [0.5; 3],
            diffuse_reflectance: [0.0; 3],
        },
    )]);
    match loaded.materials(&sharp) {
        Err(MaterialError::NotRepresentable { name, error, .. }) => {
            assert_eq!(name, "floor");
            assert!(error > 0.2);
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn frames_converge_to_the_brute_force_as_factors_are_added() {
    let scene = scene(PHONG);
    let s = settings();
    let eye = glam::Vec3::from(EYES[1]);
    let mut last = f64::INFINITY;
    for (k, bound) in [(8, 0.9), (24, 0.2), (64, 0.05), (128, 0.01)] {
        let inout = InOutSettings {
            max_terms: k,
            bound,
            clustering: None,
        };
        let Baked {
            loaded,
            materials,
            worst,
            texels,
            light,
        } = baked(&scene, &inout);
        let fast = loaded.radiance(&materials, &light, eye).unwrap();
        let reference = scenes::inout::bake::reference_radiance(&scene, &s, &texels, eye).unwrap();
        let e = relative_error(&fast, &reference);
        assert!(
            e <= worst && e < last,
            "K = {}: {e:.5} (factors {worst:.4}, before {last:.5})",
            loaded.factors()
        );
        last = e;
    }
    // 34 factors: the BRDF to 1%, the frame to 0.34% here.
    assert!(last < 0.005, "{last}");
}

/// Three views above the horizon and one below it.
#[test]
fn the_view_step_is_the_tables_outgoing_factors() {
    let m = Material::Phong {
        exponent: 10.0,
        specular_reflectance: [0.5, 0.4, 0.3],
        diffuse_reflectance: [0.1, 0.2, 0.3],
    };
    let f = scenes::brdf::factor::Factorization::of(&m, 24);
    let tables = f.tables(f.factors.len());
    let view = ViewFactors::new(tables.clone());
    let light: Vec<[f32; 3]> = (0..tables.len())
        .map(|k| [1.0 + k as f32, 0.5 - 0.1 * k as f32, 0.25])
        .collect();
    let mut scratch = Vec::new();
    let mut h = vec![[0f32; 3]; tables.len()];
    for d in [
        glam::Vec3::Z,
        glam::Vec3::new(0.3, -0.2, 0.93).normalize(),
        glam::Vec3::new(-0.9, 0.1, 0.05).normalize(),
        glam::Vec3::new(0.0, 1.0, -0.1).normalize(),
    ] {
        // The tables are the BRDF (zero below the horizon); the view step reads them above it.
        tables.outgoing(
            scenes::brdf::view_above_horizon(glam::Vec3::Z, d),
            &mut scratch,
            &mut h,
        );
        let want: [f32; 3] =
            std::array::from_fn(|c| (0..h.len()).map(|k| h[k][c] * light[k][c]).sum());
        let got = view.reflect(d, |k| light[k]);
        for c in 0..3 {
            assert!(
                (got[c] - want[c]).abs() <= 1e-5 * want[c].abs().max(1.0),
                "{d}: {got:?} {want:?}"
            );
        }
    }
}

/// The same scene and material in the in–out and triple modes: the two agree within the sum of
/// their errors against the brute force (the in–out factorization's, which it reports, and the
/// triple product's, measured here: exact for Phong up to its tables).
#[test]
fn the_inout_and_triple_modes_agree_within_their_errors() {
    use crate::triple::{relight as triple_relight, select, LightingProducts, TripleMaterial};
    let scene = scene(PHONG);
    let s = settings();
    let inout = InOutSettings {
        max_terms: 24,
        bound: 0.2,
        clustering: None,
    };
    let Baked {
        loaded,
        materials,
        worst,
        texels,
        light,
    } = baked(&scene, &inout);
    let layout = loaded.file.transport.matrix().layout;
    let visibility = scenes::triple::bake::bake_visibility(
        &scene,
        &BakeSettings {
            quantization: Quantization::I16,
            ..s.clone()
        },
        &ProgressBar::hidden(),
    )
    .unwrap();
    let triple: Vec<TripleMaterial> = scene
        .materials
        .iter()
        .map(|(_, m)| TripleMaterial::tabulated(m, layout, 16, 0.0))
        .collect();
    let positions: Vec<[f32; 3]> = scene.mesh.positions.iter().map(|p| p.to_array()).collect();
    let normals: Vec<[f32; 3]> = scene.mesh.normals.iter().map(|p| p.to_array()).collect();
    for eye in EYES {
        let eye = glam::Vec3::from(eye);
        let selection = select(
            &positions,
            &normals,
            &scene.mesh.vertex_material,
            &triple,
            eye,
        );
        let mut products = LightingProducts::new(layout, &light);
        products.prepare(&triple, &selection);
        let t = triple_relight(&visibility, &selection, &products);
        let io = loaded.radiance(&materials, &light, eye).unwrap();
        let reference = scenes::inout::bake::reference_radiance(&scene, &s, &texels, eye).unwrap();
        let triple_error = relative_error(&t, &reference);
        let apart = relative_error(&io, &t);
        assert!(
            apart <= worst + triple_error,
            "eye {eye}: {apart:.4} apart, against {worst:.4} + {triple_error:.4}"
        );
    }
}

/// The view step's lane-by-lane view points are [`ViewPoint::of`] of each vertex's local view
/// direction, for views above the horizon, below it (raised to it), straight behind the normal and
/// along it, and normals of either sign of z (the two branches of `local_frame`).
#[test]
fn batched_view_points_are_the_scalar_ones() {
    use glam::Vec3;
    let mut normals = Vec::new();
    let mut positions = Vec::new();
    let mut state = 7u64;
    let mut next = || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0
    };
    for _ in 0..61 {
        let n = Vec3::new(next(), next(), next()).normalize();
        positions.push([next(), next(), next()]);
        normals.push(n.to_array());
    }
    let eye = Vec3::new(0.3, 2.0, -0.5);
    // Straight behind and straight along the normal, and a normal of exactly -Z.
    for (p, n) in [
        (eye - Vec3::new(0.0, 0.6, 0.8), Vec3::new(0.0, 0.6, 0.8)),
        (eye + Vec3::new(0.0, 0.6, 0.8), Vec3::new(0.0, 0.6, 0.8)),
        (eye + Vec3::X, -Vec3::Z),
    ] {
        positions.push(p.to_array());
        normals.push(n.to_array());
    }
    let frames = VertexFrames::new(&positions, &normals);
    let mut points = ViewPoints::new();
    let mut below = 0;
    for first in (0..frames.len()).step_by(VIEW_BATCH) {
        points.len = VIEW_BATCH.min(frames.len() - first);
        frames.view_points(first, eye, &mut points);
        for i in 0..points.len {
            let [p, t, b, n] = frames.frame(first + i);
            let d = (eye - p).normalize();
            below += usize::from(d.dot(n) < 0.0);
            let local = Vec3::new(d.dot(t), d.dot(b), d.dot(n));
            let want = ViewPoint::of(local);
            let got = points.get(i);
            let (u, w) = (got.cell as f32 + got.weight, want.cell as f32 + want.weight);
            assert!(
                (u - w).abs() < 1e-4,
                "vertex {}: {got:?} {want:?}",
                first + i
            );
            // At the pole the azimuth is rounding's (and the factors of m > 0 vanish there).
            if local.truncate().length() > 1e-4 {
                assert!((got.cos - want.cos).abs() < 1e-5, "{got:?} {want:?}");
                assert!((got.sin - want.sin).abs() < 1e-5, "{got:?} {want:?}");
            }
        }
    }
    assert!(below > 10, "{below} views below the horizon");
}

/// The batched view step is the per-vertex one, frame for frame, from above and from below.
#[test]
fn the_batched_view_step_is_the_per_vertex_one() {
    let b = baked(&scene(PHONG), &InOutSettings::default());
    let light = b.loaded.factor_light(&b.light).unwrap();
    let file = &b.loaded.file;
    for eye in EYES.into_iter().chain([[0.5, -0.5, 1.0]]) {
        let eye = glam::Vec3::from(eye);
        let k = b.loaded.factors();
        let args = (
            &b.loaded.frames,
            &file.vertex_material[..],
            &b.materials[..],
        );
        let batched = exit(args.0, args.1, args.2, &light, k, eye);
        let single = exit_per_vertex(args.0, args.1, args.2, &light, k, eye);
        let e = relative_error(&batched, &single);
        assert!(e < 1e-5, "{eye}: {e}");
        assert!(single.iter().flatten().any(|&x| x > 0.0));
    }
}
