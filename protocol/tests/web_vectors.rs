//! Test vectors of the lighting basis for the browser client's TypeScript port
//! (`web-client/src/basis`): cubemap directions and solid angles, direction → texel, Haar indexing,
//! lat-long lookups and the area-correct projection, forward and inverse Haar, the three weightings
//! of the non-linear approximation, and its error; the spherical harmonics (the functions at
//! directions, the clamped-cosine lobe, Gauss–Legendre rules, a cubemap's texel means and its
//! projection, rotation about +Y); and the WebSocket frame header's bytes.
//!
//! The committed `web-client/test/vectors.json` must equal what this code generates, so a change to
//! the basis that the port does not follow fails here, and the port's tests fail against the new
//! file. Regenerate it with
//!
//! ```sh
//! RELIGHT_WRITE_VECTORS=1 cargo test -p relight-protocol --test web_vectors
//! ```
//!
//! Every `f32` is written through `f64`, so that the decimal is the float's exact value and a
//! JavaScript `Math.fround` of the parsed number gives back the same bits.

use std::path::PathBuf;

use glam::Vec3;
use relight_protocol::environment::EnvironmentTransform;
use relight_protocol::haar::{
    forward_cubemap, inverse_cubemap, support_fractions, BasisFunction, HaarKind,
};
use relight_protocol::lighting::{approximate, relative_error};
use relight_protocol::sh::{self, CubemapSh, ShRotation};
use relight_protocol::{CubemapLayout, LatLongImage, Weighting};
use serde_json::{json, Value};

/// A small deterministic generator (SplitMix64), so that the vectors need no random crate.
struct Stream(u64);

impl Stream {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
}

fn f32s(v: &[f32]) -> Value {
    Value::from(v.iter().map(|&x| x as f64).collect::<Vec<f64>>())
}

fn rgbs(v: &[[f32; 3]]) -> Value {
    f32s(&v.iter().flatten().copied().collect::<Vec<f32>>())
}

fn vectors() -> Value {
    let layout = CubemapLayout::new(8).unwrap();
    let n = layout.texel_count();
    let mut rng = Stream(2026);

    let texels: Vec<Value> = (0..n)
        .map(|t| {
            let d = layout.texel_direction(t);
            json!({
                "direction": f32s(&d.to_array()),
                "solid_angle": layout.texel_solid_angle(t),
            })
        })
        .collect();

    let directions: Vec<Value> = (0..256)
        .map(|_| {
            let d = [
                2.0 * rng.unit() - 1.0,
                2.0 * rng.unit() - 1.0,
                2.0 * rng.unit() - 1.0,
            ];
            let (face, a, b) = relight_protocol::cubemap::face_coords_of_direction(d);
            json!({
                "direction": d,
                "face": face as u32,
                "a": a,
                "b": b,
                "texel": layout.texel_of_direction_f64(d),
            })
        })
        .collect();

    let basis: Vec<Value> = (0..n as u32)
        .map(|i| {
            let f = BasisFunction::from_index(layout, i).unwrap();
            let kind = match f.kind {
                HaarKind::Scaling => "scaling",
                HaarKind::Horizontal => "horizontal",
                HaarKind::Vertical => "vertical",
                HaarKind::Diagonal => "diagonal",
            };
            json!([f.face as u32, kind, f.level, f.x, f.y])
        })
        .collect();

    // A 32×16 image: a dim gradient, a few bright texels (a sun), all finite and non-negative.
    let (width, height) = (32u32, 16u32);
    let image = LatLongImage {
        width,
        height,
        texels: (0..width * height)
            .map(|k| {
                let bright = if rng.unit() < 0.03 { 40.0 } else { 0.0 };
                let base = 0.2 + (k / width) as f32 / height as f32;
                [
                    base + rng.unit() as f32 + bright,
                    base * 0.8 + 0.5 * rng.unit() as f32,
                    base * 1.2 + 0.25 * rng.unit() as f32 + 0.5 * bright,
                ]
            })
            .collect(),
    };
    let lookups: Vec<Value> = (0..64)
        .map(|_| {
            let (u, v) = (rng.unit(), rng.unit());
            json!({"u": u, "v": v, "rgb": f32s(&image.sample_uv(u, v))})
        })
        .collect();
    let mappings: Vec<Value> = (0..64)
        .map(|k| {
            let d = Vec3::new(
                2.0 * rng.unit() as f32 - 1.0,
                2.0 * rng.unit() as f32 - 1.0,
                2.0 * rng.unit() as f32 - 1.0,
            )
            .normalize();
            let rotation = [0.0f32, 90.0, -37.5, 400.0][k % 4];
            let (u, v) = LatLongImage::direction_to_uv(d, rotation);
            json!({
                "direction": f32s(&d.to_array()),
                "rotation_deg": rotation as f64,
                "u": u,
                "v": v,
                "back": f32s(&LatLongImage::uv_to_direction(u, v, rotation).to_array()),
            })
        })
        .collect();
    let transforms = [
        EnvironmentTransform::default(),
        EnvironmentTransform {
            rotation_deg: 37.5,
            exposure_ev: 1.5,
        },
        EnvironmentTransform {
            rotation_deg: -200.0,
            exposure_ev: -2.0,
        },
    ];
    let projections: Vec<Value> = transforms
        .iter()
        .map(|t| {
            json!({
                "rotation_deg": t.rotation_deg as f64,
                "exposure_ev": t.exposure_ev as f64,
                "texels": rgbs(&image.to_cubemap(layout, *t).texels),
            })
        })
        .collect();

    // The transforms of the first projection, and the inverse of random coefficients.
    let cubemap = image.to_cubemap(layout, transforms[0]).texels;
    let coefficients = forward_cubemap(layout, &cubemap);
    let random: Vec<[f32; 3]> = (0..n)
        .map(|_| std::array::from_fn(|_| (2.0 * rng.unit() - 1.0) as f32))
        .collect();
    let transport_weights: Vec<f32> = (0..n).map(|_| rng.unit() as f32).collect();
    let mut approximations = Vec::new();
    for weighting in Weighting::ALL {
        for terms in [10usize, 50, 200, n] {
            let weights =
                (weighting == Weighting::Transport).then_some(transport_weights.as_slice());
            let a = approximate(layout, &coefficients, terms, weighting, weights).unwrap();
            approximations.push(json!({
                "weighting": weighting.name(),
                "terms": terms,
                "indices": a.terms.iter().map(|t| t.index).collect::<Vec<u32>>(),
                "relative_error": relative_error(&coefficients, &a),
            }));
        }
    }
    // Spherical harmonics: f64 throughout but for the texel means and the coefficients (f32).
    let mut evaluations: Vec<Value> = [
        [0.0, 0.0, 1.0],
        [0.0, 0.0, -2.0],
        [0.0, 1.0, 0.0],
        [3.0, 0.0, 0.0],
    ]
    .into_iter()
    .chain((0..28).map(|_| {
        [
            2.0 * rng.unit() - 1.0,
            2.0 * rng.unit() - 1.0,
            2.0 * rng.unit() - 1.0,
        ]
    }))
    .enumerate()
    .map(|(k, d)| {
        let order = if k % 8 == 0 { sh::MAX_ORDER } else { 6 };
        let mut values = vec![0.0; sh::terms(order)];
        sh::evaluate(order, d, &mut values);
        json!({"direction": d, "order": order, "values": values})
    })
    .collect();
    evaluations.truncate(32);
    let sh_order = 4;
    let means = CubemapSh::new(layout, sh_order);
    let projected = means.project(&relight_protocol::cubemap::HaarCubemap {
        layout,
        texels: cubemap.clone(),
    });
    let rotations: Vec<Value> = [37.5f32, -200.0]
        .into_iter()
        .map(|degrees| {
            let r = ShRotation::about_y(sh_order, degrees);
            json!({
                "degrees": degrees as f64,
                "bands": (0..=sh_order).map(|l| r.band(l).to_vec()).collect::<Vec<_>>(),
                "rotated": rgbs(&r.apply(&projected).coefficients),
            })
        })
        .collect();
    let rules: Vec<Value> = [2usize, 4, 7, 16]
        .into_iter()
        .map(|k| json!({"count": k, "rule": sh::gauss_legendre(k)}))
        .collect();
    let texel_means: Vec<f32> = (0..n).flat_map(|t| means.texel(t).to_vec()).collect();
    let spherical_harmonics = json!({
        "evaluations": evaluations,
        "cosine_lobe": (0..=sh::MAX_ORDER).map(sh::cosine_lobe).collect::<Vec<f64>>(),
        "gauss_legendre": rules,
        "order": sh_order,
        "texel_means": f32s(&texel_means),
        "projection": rgbs(&projected.coefficients),
        "rotations": rotations,
    });
    let header = relight_protocol::stream::FrameHeader {
        frame: 7,
        control_seq: 0x0102_0304,
        width: 640,
        height: 360,
        format: relight_protocol::api::ImageFormat::Jpeg,
        evaluate_us: 1500,
        rasterize_us: 2,
        encode_us: 0xAABB_CCDD,
        lighting_us: 300,
    };
    json!({
        "generated_by": "protocol/tests/web_vectors.rs",
        "protocol_version": relight_protocol::PROTOCOL_VERSION,
        "frame_header": {
            "frame": header.frame,
            "control_seq": header.control_seq,
            "width": header.width,
            "height": header.height,
            "format": "jpeg",
            "evaluate_us": header.evaluate_us,
            "rasterize_us": header.rasterize_us,
            "encode_us": header.encode_us,
            "lighting_us": header.lighting_us,
            "bytes": header.encode().to_vec(),
        },
        "resolution": layout.resolution(),
        "texels": texels,
        "directions": directions,
        "basis": basis,
        "support_fractions": f32s(&support_fractions(layout)),
        "image": {"width": width, "height": height, "texels": rgbs(&image.texels)},
        "lookups": lookups,
        "mappings": mappings,
        "projections": projections,
        "haar": {
            "texels": rgbs(&cubemap),
            "coefficients": rgbs(&coefficients),
            "random_coefficients": rgbs(&random),
            "random_inverse": rgbs(&inverse_cubemap(layout, &random)),
        },
        "transport_weights": f32s(&transport_weights),
        "approximations": approximations,
        "spherical_harmonics": spherical_harmonics,
    })
}

#[test]
fn the_web_clients_vectors_are_current() {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../web-client/test/vectors.json");
    let text = serde_json::to_string(&vectors()).unwrap() + "\n";
    if std::env::var_os("RELIGHT_WRITE_VECTORS").is_some() {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, &text).unwrap();
        return;
    }
    let committed = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        committed == text,
        "{} is not what the basis generates now: regenerate it with RELIGHT_WRITE_VECTORS=1 cargo test -p relight-protocol --test web_vectors, and update web-client/src/basis to match",
        path.display()
    );
}
