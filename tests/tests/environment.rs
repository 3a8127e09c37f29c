//! Environment loading and projection on the bundled maps and on Radiance HDR files.

use protocol::environment::EnvironmentTransform;
use protocol::CubemapLayout;
use relight_tests::repo;
use scenes::environment::{decode_environment, EnvironmentError};
use scenes::load_environment;

#[test]
fn bundled_environments_keep_their_power_on_every_resolution() {
    for name in ["sunset", "studio", "city", "apartment"] {
        let env = load_environment(&repo().join(format!("scenes/assets/envs/{name}.exr")))
            .unwrap()
            .image;
        let reference = env.power(4);
        for n in [8, 32, 128] {
            for rotation in [0.0, 33.0] {
                let cube = env.to_cubemap(
                    CubemapLayout::new(n).unwrap(),
                    EnvironmentTransform {
                        rotation_deg: rotation,
                        exposure_ev: 0.0,
                    },
                );
                let p = cube.power();
                for c in 0..3 {
                    let ratio = p[c] / reference[c];
                    assert!(
                        (ratio - 1.0).abs() < 5e-3,
                        "{name} n={n} rot={rotation} channel {c}: {ratio}"
                    );
                }
            }
        }
        // Exposure scales power by 2^ev.
        let cube = env.to_cubemap(
            CubemapLayout::new(16).unwrap(),
            EnvironmentTransform {
                rotation_deg: 0.0,
                exposure_ev: 1.5,
            },
        );
        let base = env.to_cubemap(
            CubemapLayout::new(16).unwrap(),
            EnvironmentTransform::default(),
        );
        assert!((cube.power()[1] / base.power()[1] - 2f64.powf(1.5)).abs() < 1e-4);
    }
}

#[test]
fn radiance_hdr_files_load_like_exr() {
    // Encode a known 2:1 image as Radiance RGBE and decode it through the loader.
    let (w, h) = (32u32, 16u32);
    let pixels: Vec<image::Rgb<f32>> = (0..w * h)
        .map(|i| image::Rgb([(i % w) as f32 / 4.0, (i / w) as f32 / 2.0, 1.5]))
        .collect();
    let mut bytes = Vec::new();
    image::codecs::hdr::HdrEncoder::new(&mut bytes)
        .encode(&pixels, w as usize, h as usize)
        .unwrap();
    let env = decode_environment(&bytes, "test.hdr").unwrap();
    assert_eq!(
        (env.image.width, env.image.height, env.clamped_texels),
        (w, h, 0)
    );
    for (got, want) in env.image.texels.iter().zip(&pixels) {
        for c in 0..3 {
            // RGBE keeps 8 bits of mantissa per channel.
            assert!(
                (got[c] - want.0[c]).abs() <= 0.01 * want.0[c].max(1.0),
                "{got:?} vs {want:?}"
            );
        }
    }
    // Not 2:1: refused with the shape error.
    let mut square = Vec::new();
    image::codecs::hdr::HdrEncoder::new(&mut square)
        .encode(&pixels[..16 * 16], 16, 16)
        .unwrap();
    assert!(matches!(
        decode_environment(&square, "square.hdr"),
        Err(EnvironmentError::Shape {
            width: 16,
            height: 16,
            ..
        })
    ));
}
