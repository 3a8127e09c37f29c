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
