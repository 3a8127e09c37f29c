use super::*;
use indicatif::ProgressBar;
use protocol::sh::{CubemapSh, ShLighting};
use protocol::{CubemapLayout, HaarCubemap, LightingTerm};
use scenes::bake::{BakeSettings, ReceiverSpec};
use scenes::manifest::SceneManifest;
use scenes::Scene;

/// A coloured floor under a grey roof, so that bounced light is coloured and an RGB transfer
/// exists.
const SCENE: &str = r#"
name = "sh-test"
[[objects]]
name = "floor"
plane = { size = 3.0, subdivisions = 8 }
material = "red"
[[objects]]
name = "roof"
plane = { size = 0.7 }
translation = [0.0, 0.3, 0.0]
material = "grey"
[materials.red]
type = "lambertian"
albedo = [0.8, 0.3, 0.2]
[materials.grey]
type = "lambertian"
albedo = [0.5, 0.5, 0.5]
"#;

fn file(order: u32, bounces: u32, block_size: u32) -> scenes::sh::ShTransportFile {
    let scene =
        Scene::from_manifest(SceneManifest::parse(SCENE, ".".into(), "t").unwrap()).unwrap();
    let settings = BakeSettings {
        resolution: 8,
        samples_per_texel: 1,
        bounces,
        block_size,
        ..BakeSettings::default()
    };
    scenes::sh::bake_sh(
        &scene,
        &ReceiverSpec::Vertices,
        &settings,
        order,
        &ProgressBar::hidden(),
    )
    .unwrap()
}

fn lighting(order: u32) -> ShLighting {
    let mut seed = 17u64;
    let mut next = || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        (seed >> 40) as f32 / (1u64 << 24) as f32 - 0.5
    };
    let mut l = ShLighting::zero(order);
    for (i, c) in l.coefficients.iter_mut().enumerate() {
        let fall = 1.0 / (1.0 + protocol::sh::band(i) as f32);
        *c = [next() * fall, next() * fall, next() * fall];
    }
    l.coefficients[0] = [3.0, 2.5, 2.0];
    l
}

#[test]
fn fast_kernel_matches_the_reference() {
    // Blocks of 7 receivers (not a divisor of the count), with and without bounced light.
    for (order, bounces) in [(2, 0), (6, 1), (12, 0)] {
        let f = file(order, bounces, 7);
        assert_eq!(f.indirect.is_some(), bounces > 0);
        let l = lighting(order);
        let fast = relight(&f.transfer, &f.tints, f.indirect.as_ref(), &l);
        let slow = relight_reference(&f.transfer, &f.tints, f.indirect.as_ref(), &l);
        let scale = slow.iter().flatten().fold(0f32, |m, v| m.max(v.abs()));
        for (r, (a, b)) in fast.iter().zip(&slow).enumerate() {
            for c in 0..3 {
                assert!(
                    (a[c] - b[c]).abs() <= 1e-5 * scale,
                    "order {order}, receiver {r}: {a:?} vs {b:?}"
                );
            }
        }
    }
}

#[test]
fn haar_lighting_converts_as_its_reconstruction_projects() {
    let layout = CubemapLayout::new(8).unwrap();
    let order = 7;
    let cubemap_sh = CubemapSh::new(layout, order);
    let to_sh = HaarToSh::new(&cubemap_sh);
    // A sparse Haar lighting: a few coefficients of every kind.
    let lighting = protocol::SparseLighting {
        resolution: 8,
        terms: [0u32, 1, 5, 64, 65, 200, 383]
            .iter()
            .enumerate()
            .map(|(k, &index)| LightingTerm {
                index,
                rgb: [1.0 + k as f32, 0.5, -0.25 * k as f32],
            })
            .collect(),
    };
    let texels = protocol::haar::inverse_cubemap(layout, &lighting.to_dense(layout));
    let expect = cubemap_sh.project(&HaarCubemap { layout, texels });
    let got = to_sh.convert(&lighting);
    for (g, e) in got.coefficients.iter().zip(&expect.coefficients) {
        for c in 0..3 {
            assert!((g[c] - e[c]).abs() < 1e-5, "{g:?} vs {e:?}");
        }
    }
}

mod glossy {
    use super::*;
    use crate::sh::glossy::{relight_glossy, relight_glossy_reference, GlossyMaterial};
    use glam::Vec3;
    use scenes::brdf::Material;
    use scenes::sh::glossy::bake_glossy;
    use std::sync::Arc;

    fn scene() -> Scene {
        Scene::from_manifest(SceneManifest::parse(SCENE, ".".into(), "t").unwrap()).unwrap()
    }

    fn settings() -> BakeSettings {
        BakeSettings {
            resolution: 16,
            samples_per_texel: 1,
            ..BakeSettings::default()
        }
    }

    fn geometry(scene: &Scene) -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
        (
            scene.mesh.positions.iter().map(|p| p.to_array()).collect(),
            scene.mesh.normals.iter().map(|p| p.to_array()).collect(),
        )
    }

    #[test]
    fn lambertian_materials_give_the_diffuse_transfer_at_the_matrices_order() {
        // √(4π) F₀₀ = Σ_j L_j Σ_t R(t) Ȳ_j(t) (Y₀₀ is constant): the diffuse transfer of the same
        // rays, whatever the albedo, which the tint and the transfer's mean albedo make.
        let scene = scene();
        let order = 4;
        let glossy = bake_glossy(&scene, &settings(), order, &ProgressBar::hidden()).unwrap();
        let diffuse = scenes::sh::bake_sh(
            &scene,
            &ReceiverSpec::Vertices,
            &settings(),
            order,
            &ProgressBar::hidden(),
        )
        .unwrap();
        let materials: Vec<Arc<GlossyMaterial>> = scene
            .materials
            .iter()
            .map(|(_, m)| Arc::new(GlossyMaterial::new(m, order)))
            .collect();
        let l = lighting(order);
        let (positions, normals) = geometry(&scene);
        let eye = Vec3::new(0.5, 2.0, 1.5);
        let got = relight_glossy(&glossy, &positions, &normals, &materials, &l, eye);
        let expect = relight(&diffuse.transfer, &diffuse.tints, None, &l);
        let scale = expect.iter().flatten().fold(0f32, |m, v| m.max(v.abs()));
        // Every vertex, those seen from behind included: their view is read at the horizon, where a
        // Lambertian BRDF is what it is elsewhere.
        for (v, (a, b)) in got.iter().zip(&expect).enumerate() {
            for c in 0..3 {
                assert!(
                    (a[c] - b[c]).abs() < 2e-5 * scale,
                    "vertex {v}: {a:?} vs {b:?}"
                );
            }
        }
    }

    /// Texel rows of `∫_t V cos dω` of `scene`'s vertices, from the wavelet bake of the same rays
    /// with every material a grey Lambertian (`ρ/π · ∫ V cos`).
    fn cosine_rows(scene: &Scene, settings: &BakeSettings) -> (CubemapLayout, Vec<Vec<f32>>) {
        let mut grey = scene.clone();
        for (_, m) in grey.materials.iter_mut() {
            *m = Material::Lambertian { albedo: [0.5; 3] };
        }
        let rows = scenes::bake::bake_texel_rows(&grey, &ReceiverSpec::Vertices, settings).unwrap();
        let scale = 2.0 * std::f32::consts::PI;
        let rows = (0..rows.receivers())
            .map(|r| rows.row(r).iter().map(|v| v * scale).collect())
            .collect();
        (CubemapLayout::new(settings.resolution).unwrap(), rows)
    }

    #[test]
    fn glossy_path_converges_to_the_brute_force_integral() {
        // A broad Phong lobe (exponent 3) and a smooth sky: the SH path truncates the product of
        // lighting, visibility and cosine (the matrix's order) and the lobe; its error against the
        // texel integral of the same parameterized BRDF falls with the order.
        let scene = scene();
        let s = settings();
        let (layout, rows) = cosine_rows(&scene, &s);
        let (positions, normals) = geometry(&scene);
        let phong = Material::Phong {
            exponent: 3.0,
            specular_reflectance: [0.6, 0.5, 0.4],
            diffuse_reflectance: [0.2, 0.2, 0.3],
        };
        let eye = Vec3::new(0.6, 1.8, 1.7);
        let mut sky = ShLighting::zero(2);
        sky.coefficients[0] = [3.0, 3.0, 3.2];
        sky.coefficients[1] = [1.5, 1.4, 1.2]; // brighter above (+Y)
        sky.coefficients[3] = [0.6, 0.4, 0.2];
        let mut errors = Vec::new();
        for order in [2u32, 4, 8] {
            let glossy = bake_glossy(&scene, &s, order, &ProgressBar::hidden()).unwrap();
            let materials: Vec<Arc<GlossyMaterial>> = scene
                .materials
                .iter()
                .map(|_| Arc::new(GlossyMaterial::new(&phong, order)))
                .collect();
            let l = sky.to_order(order);
            let got = relight_glossy(&glossy, &positions, &normals, &materials, &l, eye);
            let truth = relight_glossy_reference(
                layout, &rows, &glossy, &positions, &normals, &materials, &l, eye,
            );
            errors.push(crate::reference::relative_l2(&got, &truth));
        }
        println!("glossy SH against the texel integral, orders 2, 4, 8: {errors:?}");
        // Measured: 1.2%, 0.056%, 0.056% (by order 4 the texel quadrature's floor).
        assert!(
            errors[1] < 0.1 * errors[0] && errors[2] < 1.05 * errors[1] && errors[2] < 2e-3,
            "{errors:?}"
        );
    }

    #[test]
    fn highlights_follow_the_view_and_diffuse_light_does_not() {
        let scene = scene();
        let order = 4;
        let glossy = bake_glossy(&scene, &settings(), order, &ProgressBar::hidden()).unwrap();
        let (positions, normals) = geometry(&scene);
        let l = lighting(order);
        let at = |material: &Material, eye: Vec3| {
            let materials: Vec<Arc<GlossyMaterial>> = scene
                .materials
                .iter()
                .map(|_| Arc::new(GlossyMaterial::new(material, order)))
                .collect();
            relight_glossy(&glossy, &positions, &normals, &materials, &l, eye)
        };
        let lambertian = Material::Lambertian { albedo: [0.7; 3] };
        let phong = Material::Phong {
            exponent: 10.0,
            specular_reflectance: [0.8; 3],
            diffuse_reflectance: [0.1; 3],
        };
        // Two views from above that see every vertex's front (the floor and the roof face +Y).
        let (a, b) = (Vec3::new(0.0, 3.0, 0.5), Vec3::new(2.0, 2.5, -1.0));
        assert_eq!(at(&lambertian, a), at(&lambertian, b));
        let d = crate::reference::relative_l2(&at(&phong, a), &at(&phong, b));
        assert!(d > 0.05, "Phong radiance from two views: relative L2 {d}");
    }

    #[test]
    fn a_glossy_material_in_a_new_colour_is_integrated_once_for_every_colour() {
        // The service's glossy materials take their parameterization from the family library:
        // one integration for every colour of a material, the same material as integrating it
        // directly (to the recolouring's rounding).
        let scene = scene();
        let order = 3;
        let mut file = super::file(4, 0, 64);
        file.glossy =
            Some(bake_glossy(&scene, &settings(), order, &ProgressBar::hidden()).unwrap());
        let sh = crate::sh::ShScene::new(file);
        let library = crate::triple::materials::FamilyLibrary::new(None);
        let phong = |red: f32| Material::Phong {
            exponent: 20.0,
            specular_reflectance: [red, 0.3, 0.2],
            diffuse_reflectance: [0.1, 0.2, 0.3],
        };
        for red in [0.2, 0.4, 0.6] {
            let overrides = [("red".to_string(), phong(red))].into_iter().collect();
            let materials = sh.glossy_materials(&overrides, &library).unwrap();
            let names: Vec<&String> = sh.file.meta.materials.keys().collect();
            let served = &materials[names.iter().position(|n| *n == "red").unwrap()];
            let direct = GlossyMaterial::new(&phong(red), order);
            assert_eq!(served.lambda, direct.lambda);
            assert_eq!(served.brdf.shape, direct.brdf.shape);
            for (a, b) in served.brdf.lobe_scale.iter().zip(&direct.brdf.lobe_scale) {
                for c in 0..3 {
                    assert!(
                        (a[c] - b[c]).abs() <= 1e-5 * b[c].abs().max(1e-3),
                        "{a:?} {b:?}"
                    );
                }
            }
        }
        // The grey material is Lambertian: its parameterization is one more integration.
        assert_eq!(library.integrations(), 2, "one per colourless material");
    }

    #[test]
    fn the_scene_keeps_the_recent_lightings_transferred_light() {
        let scene = scene();
        let order = 3;
        let mut file = super::file(6, 0, 64);
        file.glossy =
            Some(bake_glossy(&scene, &settings(), order, &ProgressBar::hidden()).unwrap());
        let sh = crate::sh::ShScene::new(file);
        let glossy = sh.file.glossy.as_ref().unwrap();
        let light = |k: f32| {
            let mut l = lighting(6);
            l.coefficients[1] = [k, 0.5 * k, 0.25];
            l
        };
        let first = sh.transferred(&light(1.0));
        assert!(Arc::ptr_eq(&first, &sh.transferred(&light(1.0))), "kept");
        assert_eq!(
            *first,
            crate::sh::glossy::transferred(glossy, &light(1.0).to_order(order)),
            "the glossy order's part of the lighting"
        );
        let second = sh.transferred(&light(2.0));
        assert_ne!(*second, *first);
        for k in 3..=crate::sh::scene::KEPT_TRANSFERRED + 1 {
            sh.transferred(&light(k as f32));
        }
        let again = sh.transferred(&light(1.0));
        assert!(
            !Arc::ptr_eq(&first, &again),
            "evicted after {} others",
            crate::sh::scene::KEPT_TRANSFERRED
        );
        assert_eq!(*again, *first);
    }
}

#[test]
fn a_refined_wavelet_scene_takes_the_sh_mode_of_its_own_mesh() {
    use crate::render::{render_encoded, EnvironmentLibrary, FrameLimits, LoadedScene};
    use protocol::api::{LightingSpec, OutputSpec, ViewSpec};
    let scene =
        Scene::from_manifest(SceneManifest::parse(SCENE, ".".into(), "t").unwrap()).unwrap();
    let n = scene.mesh.positions.len() as u32;
    let refined = scenes::wavelet::bake_wavelet(
        &scene,
        &ReceiverSpec::Vertices,
        &BakeSettings {
            resolution: 8,
            samples_per_texel: 1,
            adaptive_vertices: Some(2 * n),
            ..BakeSettings::default()
        },
        &ProgressBar::hidden(),
    )
    .unwrap();
    assert!(refined.meta.receivers > n);
    let mut loaded = LoadedScene::cpu(refined);
    loaded.attach_sh(file(4, 0, 64)).unwrap();
    let mut coefficients = vec![[0.0f32; 3]; 9];
    coefficients[0] = [2.0; 3];
    let spec = LightingSpec::Sh {
        lighting: ShLighting {
            order: 2,
            coefficients,
        },
        backdrop: None,
    };
    let families = crate::triple::materials::FamilyLibrary::new(None);
    let mode = loaded
        .frame_mode(Some("sh"), None, &families, None)
        .unwrap();
    let camera = protocol::Camera {
        origin: [0.0, 2.0, 2.0],
        target: [0.0, 0.0, 0.0],
        up: [0.0, 1.0, 0.0],
        fov_x_deg: 60.0,
        width: 32,
        height: 24,
    };
    let render = |scene: &LoadedScene| {
        render_encoded(
            scene,
            &mode,
            &spec,
            Some(&ViewSpec::Camera { camera }),
            &OutputSpec::default(),
            &EnvironmentLibrary::default(),
            &FrameLimits::default(),
        )
        .unwrap()
        .bytes
    };
    // The SH frame is its own mesh's: the same as beside an unrefined wavelet bake.
    let mut unrefined = LoadedScene::cpu(
        scenes::wavelet::bake_wavelet(
            &scene,
            &ReceiverSpec::Vertices,
            &BakeSettings {
                resolution: 8,
                samples_per_texel: 1,
                ..BakeSettings::default()
            },
            &ProgressBar::hidden(),
        )
        .unwrap(),
    );
    unrefined.attach_sh(file(4, 0, 64)).unwrap();
    assert_eq!(render(&loaded), render(&unrefined));
}
