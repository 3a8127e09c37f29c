use super::*;
use crate::bake::{bake_texel_rows, BakeSettings, ReceiverSpec};
use crate::manifest::SceneManifest;
use crate::mesh::Scene;
use crate::transport::{ReceiverGeometry, TransportError};
use indicatif::ProgressBar;
use protocol::sh::{terms, CubemapSh};
use protocol::{Camera, CubemapLayout, HaarCubemap};

fn scene() -> Scene {
    crate::test_scenes::floor_and_roof(6)
}

fn settings(bounces: u32) -> BakeSettings {
    BakeSettings {
        resolution: 8,
        samples_per_texel: 1,
        pixel_samples: 2,
        bounces,
        block_size: 10,
        ..BakeSettings::default()
    }
}

fn camera() -> Camera {
    Camera {
        origin: [0.3, 2.0, 3.0],
        target: [0.0, 0.0, 0.0],
        up: [0.0, 1.0, 0.0],
        fov_x_deg: 50.0,
        width: 9,
        height: 7,
    }
}

#[test]
fn bake_is_the_projection_of_the_texel_rows() {
    // The SH bake traces the wavelet bake's rays: its vectors are exactly the projections of the
    // brute-force texel rows, direct and bounced, for vertices and pixels.
    let scene = scene();
    let order = 4;
    for (spec, bounces) in [
        (ReceiverSpec::Vertices, 0),
        (ReceiverSpec::Vertices, 1),
        (ReceiverSpec::Pixels(camera()), 1),
    ] {
        let s = settings(bounces);
        let file = bake_sh(&scene, &spec, &s, order, &ProgressBar::hidden()).unwrap();
        let rows = bake_texel_rows(&scene, &spec, &s).unwrap();
        let sh = CubemapSh::new(rows.layout, order);
        assert_eq!(file.tints, rows.tints);
        let t = terms(order);
        let mut expect = vec![0f32; t];
        for r in 0..rows.receivers() {
            sh.transfer(rows.row(r), &mut expect);
            assert_eq!(file.transfer.row(r, 0), expect, "receiver {r}");
        }
        assert_eq!(file.indirect.is_some(), rows.indirect.is_some());
        if let (Some(ind), Some(texel)) = (&file.indirect, &rows.indirect) {
            let texels = rows.layout.texel_count();
            for r in 0..rows.receivers() {
                for c in 0..3 {
                    let at = (r * 3 + c) * texels;
                    sh.transfer(&texel[at..at + texels], &mut expect);
                    assert_eq!(ind.row(r, c), expect, "receiver {r}, channel {c}");
                }
            }
        }
    }
}

#[test]
fn constant_light_matches_the_texel_sum_exactly() {
    // Y₀₀ is constant, so for a constant environment the SH dot product is the texel sum of the
    // row (the wavelet mode's answer with every term) at any order.
    let scene = scene();
    let s = settings(0);
    let file = bake_sh(
        &scene,
        &ReceiverSpec::Vertices,
        &s,
        2,
        &ProgressBar::hidden(),
    )
    .unwrap();
    let rows = bake_texel_rows(&scene, &ReceiverSpec::Vertices, &s).unwrap();
    let layout = CubemapLayout::new(8).unwrap();
    let light = CubemapSh::new(layout, 2).project(&HaarCubemap::constant(layout, [1.0; 3]));
    for r in 0..rows.receivers() {
        let row = file.transfer.row(r, 0);
        let sh: f64 = row
            .iter()
            .zip(&light.coefficients)
            .map(|(t, l)| *t as f64 * l[0] as f64)
            .sum();
        let texel: f64 = rows.row(r).iter().map(|&v| v as f64).sum();
        assert!(
            (sh - texel).abs() < 1e-5 * texel.max(1e-3),
            "{sh} vs {texel}"
        );
    }
}

#[test]
fn files_round_trip_exactly() {
    let scene = scene();
    for spec in [ReceiverSpec::Vertices, ReceiverSpec::Pixels(camera())] {
        let mut file = bake_sh(&scene, &spec, &settings(1), 3, &ProgressBar::hidden()).unwrap();
        if spec == ReceiverSpec::Vertices {
            let g = glossy::bake_glossy(&scene, &settings(0), 2, &ProgressBar::hidden()).unwrap();
            assert_eq!(g.values.len(), g.vertices() * glossy::packed_len(2));
            file.glossy = Some(g);
        }
        assert!(file.indirect.is_some());
        let bytes = file.to_bytes();
        let back = ShTransportFile::from_bytes(&bytes, "t.rlt").unwrap();
        assert_eq!(back, file);
        assert_eq!(back.to_bytes(), bytes);
        assert!(matches!(
            (&spec, &back.geometry),
            (ReceiverSpec::Vertices, ReceiverGeometry::Vertices { .. })
                | (ReceiverSpec::Pixels(_), ReceiverGeometry::Pixels { .. })
        ));
    }
}

#[test]
fn damaged_files_are_refused_each_with_its_reason() {
    let scene = scene();
    let file = bake_sh(
        &scene,
        &ReceiverSpec::Vertices,
        &settings(0),
        2,
        &ProgressBar::hidden(),
    )
    .unwrap();
    let bytes = file.to_bytes();
    let cut = &bytes[..bytes.len() - 100];
    assert!(matches!(
        ShTransportFile::from_bytes(cut, "t"),
        Err(TransportError::Truncated { .. })
    ));
    let mut flipped = bytes.clone();
    flipped[bytes.len() - 50] ^= 1;
    assert!(matches!(
        ShTransportFile::from_bytes(&flipped, "t"),
        Err(TransportError::Checksum { .. })
    ));
    let wavelet = crate::wavelet::bake_wavelet(
        &scene,
        &ReceiverSpec::Vertices,
        &settings(0),
        &ProgressBar::hidden(),
    )
    .unwrap();
    let err = ShTransportFile::from_bytes(&wavelet.to_bytes(), "w.rlt").unwrap_err();
    assert_eq!(
        err.to_string(),
        "w.rlt: a wavelet-mode transport file, not an SH-mode transport file"
    );
    let err = crate::WaveletTransportFile::from_bytes(&bytes, "s.rlt").unwrap_err();
    assert_eq!(
        err.to_string(),
        "s.rlt: an SH-mode transport file, not a wavelet-mode transport file"
    );
}

#[test]
fn forged_contents_are_refused_each_with_its_reason() {
    // Files whose checksum holds but whose contents no bake writes (found by the sh_transport
    // fuzz target): each would overflow or misread a frame.
    let scene = scene();
    let good = bake_sh(
        &scene,
        &ReceiverSpec::Vertices,
        &settings(1),
        2,
        &ProgressBar::hidden(),
    )
    .unwrap();
    let mut nan_tint = good.clone();
    nan_tint.tints[3][1] = f32::NAN;
    let mut huge = good.clone();
    huge.transfer.values[5] = 3e38;
    let mut blocks = good.clone();
    let ind = blocks.indirect.as_mut().unwrap();
    *ind = ShTransfer::from_rows(
        2,
        3,
        ind.block_size + 1,
        &(0..ind.receivers as usize)
            .map(|r| (0..3).flat_map(|c| ind.row(r, c)).collect())
            .collect::<Vec<_>>(),
    );
    for (file, reason) in [
        (nan_tint, "a tint is negative, not finite or beyond 1e4"),
        (huge, "transfer: a value is not finite or beyond ±1e4"),
        (
            blocks,
            "indirect transfer: blocks of 11 receivers, the transfer's of 10",
        ),
    ] {
        let err = ShTransportFile::from_bytes(&file.to_bytes(), "f").unwrap_err();
        assert_eq!(
            err.to_string(),
            format!("f: malformed transport file: {reason}")
        );
    }
}

#[test]
fn glossy_matrices_are_the_projection_of_the_cosine_rows() {
    // M_ij = Σ_t R(t) Ȳ_i(t) Ȳ_j(t), R the texel rows of ∫ V cos: their M₀ⱼ √(4π) is the diffuse
    // transfer of a white Lambertian (ρ/π = 1/π) up to that π, and M is symmetric by storage.
    let scene = scene();
    let s = settings(0);
    let g = glossy::bake_glossy(&scene, &s, 3, &ProgressBar::hidden()).unwrap();
    let white = {
        let mut w = scene.clone();
        for (_, m) in w.materials.iter_mut() {
            *m = crate::brdf::Material::Lambertian { albedo: [1.0; 3] };
        }
        w
    };
    let diffuse = bake_sh(
        &white,
        &ReceiverSpec::Vertices,
        &s,
        3,
        &ProgressBar::hidden(),
    )
    .unwrap();
    let t = terms(3);
    let dc = (4.0 * std::f32::consts::PI).sqrt() / std::f32::consts::PI;
    for v in 0..g.vertices() {
        let row0 = &g.packed(v)[..t];
        let expect = diffuse.transfer.row(v, 0);
        for (j, (m, e)) in row0.iter().zip(&expect).enumerate() {
            assert!(
                (m * dc - e).abs() < 1e-5,
                "vertex {v}, M0{j}: {} vs {e}",
                m * dc
            );
        }
    }
    for (settings, reason) in [
        (settings(1), "bounces must be 0"),
        (
            BakeSettings {
                adaptive_vertices: Some(10),
                ..settings(0)
            },
            "adaptive",
        ),
    ] {
        let err = glossy::bake_glossy(&scene, &settings, 3, &ProgressBar::hidden()).unwrap_err();
        assert!(err.to_string().contains(reason), "{err}");
    }
    let err = glossy::bake_glossy(&scene, &s, 9, &ProgressBar::hidden()).unwrap_err();
    assert!(err.to_string().contains("go to order 8"), "{err}");
}

#[test]
fn bad_settings_are_refused() {
    let scene = scene();
    let err = bake_sh(
        &scene,
        &ReceiverSpec::Vertices,
        &settings(0),
        31,
        &ProgressBar::hidden(),
    )
    .unwrap_err();
    assert_eq!(
        err.to_string(),
        "invalid bake settings: spherical-harmonic order 31 is above the maximum of 30"
    );
    let adaptive = BakeSettings {
        adaptive_vertices: Some(100),
        ..settings(0)
    };
    let err = bake_sh(
        &scene,
        &ReceiverSpec::Vertices,
        &adaptive,
        2,
        &ProgressBar::hidden(),
    )
    .unwrap_err();
    assert!(err.to_string().contains("adaptive"), "{err}");
}

/// Irradiance errors of the order-`order` approximation of a bundled environment at the cube's 26
/// face, edge and corner normals, against the brute force `Σ_t Ω_t L_t max(n·ω_t, 0)` on a 6×64²
/// cubemap of the same map (luminance): the mean and worst error relative to each normal's
/// irradiance, and the worst relative to the brightest normal's.
fn irradiance_errors(name: &str, order: u32) -> (f64, f64, f64) {
    use protocol::sh::irradiance;
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/envs");
    let layout = CubemapLayout::new(64).unwrap();
    let sh = CubemapSh::new(layout, order);
    let solid = layout.solid_angles();
    let env = crate::load_environment(&dir.join(format!("{name}.exr"))).unwrap();
    let cubemap = env
        .image
        .to_cubemap_supersampled(layout, Default::default(), 2);
    let light = sh.project(&cubemap);
    let lum = |c: [f64; 3]| 0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2];
    let pairs: Vec<(f64, f64)> = (0..27)
        .filter(|&k| k != 13)
        .map(|k| {
            let n = [k % 3, (k / 3) % 3, k / 9].map(|i| i as f64 - 1.0);
            let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            let n = n.map(|v| v / len);
            let mut exact = [0f64; 3];
            for (t, c) in cubemap.texels.iter().enumerate() {
                let d = layout.texel_direction(t);
                let cos = (d.x as f64 * n[0] + d.y as f64 * n[1] + d.z as f64 * n[2]).max(0.0);
                for k in 0..3 {
                    exact[k] += solid[t] * c[k] as f64 * cos;
                }
            }
            let approx = irradiance(&light, order, n).map(|v| v as f64);
            (lum(exact), lum(approx))
        })
        .collect();
    let peak = pairs.iter().fold(0f64, |m, p| m.max(p.0));
    let of_peak = pairs
        .iter()
        .fold(0f64, |m, (e, a)| m.max((a - e).abs() / peak));
    let relative: Vec<f64> = pairs.iter().map(|(e, a)| (a - e).abs() / e).collect();
    let mean = relative.iter().sum::<f64>() / relative.len() as f64;
    let worst = relative.iter().fold(0f64, |m, &r| m.max(r));
    println!(
        "{name}, order {order}: relative to each normal's irradiance mean {:.2}%, worst {:.2}%; \
         worst against the brightest normal's {:.2}%",
        100.0 * mean,
        100.0 * worst,
        100.0 * of_peak
    );
    (mean, worst, of_peak)
}

#[test]
fn nine_terms_give_natural_environments_irradiance_within_3_percent() {
    // Ramamoorthi and Hanrahan's finding for natural lighting: order 2 captures irradiance to
    // about 1% on average, more at the worst normal. It holds for the three broad environments
    // (measured 2026-12-18: mean 1.5 to 2.2%, worst 1.0 to 1.5% of the brightest normal's), where
    // each normal's own relative error still reaches 6 to 14% at the normals facing away from the
    // light. The studio's few small lamps are not natural lighting in that sense: 31% mean, 7.8%
    // of the brightest normal's, and its order-10 check is below.
    for name in ["apartment", "city", "sunset"] {
        let (mean, _, of_peak) = irradiance_errors(name, protocol::sh::IRRADIANCE_ORDER);
        assert!(
            mean < 0.03 && of_peak < 0.03,
            "{name}: mean {mean}, of peak {of_peak}"
        );
    }
}

#[test]
fn irradiance_converges_with_the_order_for_every_bundled_environment() {
    // The clamped cosine's coefficients fall as l^(−5/2), so the error of a lamp-like source falls
    // about as L^(−3/2): order 10 brings the broad environments within 0.2% of the brightest
    // normal's irradiance, and the studio needs order 20 for 1%. This also holds the brute force
    // and the projection to each other.
    for (name, order, bound) in [
        ("apartment", 10, 0.002),
        ("city", 10, 0.002),
        ("sunset", 10, 0.002),
        ("studio", 10, 0.02),
        ("studio", 20, 0.01),
    ] {
        let (_, _, of_peak) = irradiance_errors(name, order);
        assert!(of_peak < bound, "{name}, order {order}: {of_peak}");
    }
}

#[test]
fn unshadowed_transfer_is_the_bake_of_an_unoccluded_surface() {
    // A lone floor sees its whole upper hemisphere, so the ray-traced transfer is the analytic
    // cosine's up to the bake's Monte Carlo error (4 stratified rays per 6×32² texel, weighted by
    // the solid angle where each falls: no bias).
    let floor = r#"
name = "floor"
[[objects]]
name = "floor"
plane = { size = 2.0, subdivisions = 2 }
material = "m"
[materials.m]
type = "lambertian"
albedo = [0.6, 0.5, 0.4]
"#;
    let scene = Scene::from_manifest(
        SceneManifest::parse(floor, std::path::PathBuf::from("."), "t").unwrap(),
    )
    .unwrap();
    let s = BakeSettings {
        samples_per_texel: 4,
        resolution: 32,
        ..settings(0)
    };
    let order = 6;
    let traced = bake_sh(
        &scene,
        &ReceiverSpec::Vertices,
        &s,
        order,
        &ProgressBar::hidden(),
    )
    .unwrap();
    let analytic = bake::bake_unshadowed(&scene, &s, order).unwrap();
    assert!(traced.shadowed && !analytic.shadowed);
    assert_eq!(analytic.meta.rays, 0);
    assert_eq!(traced.tints, analytic.tints);
    for r in 0..traced.transfer.receivers as usize {
        let (a, b) = (traced.transfer.row(r, 0), analytic.transfer.row(r, 0));
        for (i, (x, y)) in a.iter().zip(&b).enumerate() {
            assert!(
                (x - y).abs() < 1e-3 * b[0],
                "vertex {r}, T{i}: traced {x}, analytic {y}"
            );
        }
    }
    let bytes = analytic.to_bytes();
    assert_eq!(ShTransportFile::from_bytes(&bytes, "u").unwrap(), analytic);
}
