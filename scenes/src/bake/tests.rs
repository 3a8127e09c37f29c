//! Vertices baked from a fixed view against the view-independent vertex bake.

use glam::Vec3;

use super::{bake_texel_rows, bake_texel_rows_viewed, BakeSettings, ReceiverSpec};
use crate::test_scenes::floor_under_roof;

fn settings() -> BakeSettings {
    BakeSettings {
        resolution: 8,
        samples_per_texel: 1,
        ..BakeSettings::default()
    }
}

/// A Lambertian surface looks the same from everywhere: its rows from any eye (above, grazing,
/// below the floor) are the view-independent bake's, the same rays.
#[test]
fn a_lambertian_vertex_seen_from_any_eye_is_the_vertex_bake() {
    let scene = floor_under_roof(
        4,
        "white",
        "type = \"lambertian\"\nalbedo = [0.7, 0.7, 0.7]",
    );
    let plain = bake_texel_rows(&scene, &ReceiverSpec::Vertices, &settings()).unwrap();
    for eye in [
        Vec3::new(0.3, 3.0, 2.0),
        Vec3::new(9.0, 0.01, 0.0),
        Vec3::new(0.0, -2.0, 0.5),
    ] {
        let viewed = bake_texel_rows_viewed(&scene, &settings(), eye).unwrap();
        assert_eq!(viewed.tints, plain.tints);
        let worst = viewed
            .rows
            .iter()
            .zip(&plain.rows)
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max);
        let peak = plain.rows.iter().copied().fold(0f32, f32::max);
        assert!(worst <= 1e-6 * peak, "{eye}: {worst} against {peak}");
    }
}

/// A near-mirror's row from a fixed eye peaks at the texel of the view mirrored about the normal.
#[test]
fn a_glossy_vertex_row_peaks_at_the_mirror_direction_of_its_view() {
    let scene = floor_under_roof(4, "chrome", "type = \"rough_conductor\"\nalpha = 0.05");
    let layout = settings().validate().unwrap();
    let eye = Vec3::new(1.5, 1.2, 2.5);
    let viewed = bake_texel_rows_viewed(&scene, &settings(), eye).unwrap();
    let mesh = &scene.mesh;
    let mut checked = 0;
    for v in 0..mesh.positions.len() {
        let (p, n) = (mesh.positions[v], mesh.normals[v]);
        // The floor's corners, which the roof does not shade towards the mirror direction.
        if n.y < 0.99 || p.x.abs() < 1.9 || p.z.abs() < 1.9 {
            continue;
        }
        let wo = (eye - p).normalize();
        let mirror = 2.0 * n.dot(wo) * n - wo;
        let row = viewed.row(v);
        let peak = (0..row.len())
            .max_by(|&a, &b| row[a].total_cmp(&row[b]))
            .unwrap();
        assert_eq!(peak, layout.texel_of_direction(mirror), "vertex {v} at {p}");
        checked += 1;
    }
    assert_eq!(checked, 4);
    let plain = bake_texel_rows(&scene, &ReceiverSpec::Vertices, &settings()).unwrap();
    assert_ne!(viewed.rows, plain.rows);
}

#[test]
fn interreflection_is_refused_for_a_fixed_view() {
    let scene = floor_under_roof(
        2,
        "white",
        "type = \"lambertian\"\nalbedo = [0.7, 0.7, 0.7]",
    );
    let s = BakeSettings {
        bounces: 1,
        ..settings()
    };
    let e = bake_texel_rows_viewed(&scene, &s, Vec3::Y).unwrap_err();
    assert!(e.to_string().contains("direct light only"), "{e}");
}

/// An unoccluded, upward-facing Lambertian vertex of albedo 1 has `T_t = ∫_texel cos/π dω`, which
/// on the +Y face is `∫∫ (1 + a² + b²)⁻² / π da db` over the texel's face coordinates. Samples
/// uniform in face coordinates weighted by the solid angle there estimate it without bias: with
/// 16×16 strata, the mean of the plane's four vertices (independent streams) is within 0.15% of
/// it in every texel at 6×8² (0.05% measured). Weighting every sample by the texel's mean solid
/// angle instead was 0.39% off, a bias that more samples do not remove.
#[test]
fn texel_rows_of_an_open_plane_are_the_exact_cosine_integrals() {
    use protocol::cubemap::CubeFace;
    let manifest = r#"
name = "open-plane"
[[objects]]
name = "floor"
plane = { size = 2.0, subdivisions = 1 }
material = "white"
[materials.white]
type = "lambertian"
albedo = [1.0, 1.0, 1.0]
"#;
    let manifest =
        crate::manifest::SceneManifest::parse(manifest, std::path::PathBuf::from("."), "t")
            .unwrap();
    let scene = crate::mesh::Scene::from_manifest(manifest).unwrap();
    let s = BakeSettings {
        samples_per_texel: 256,
        ..settings()
    };
    let layout = s.validate().unwrap();
    let rows = bake_texel_rows(&scene, &ReceiverSpec::Vertices, &s).unwrap();
    let nodes = protocol::sh::gauss_legendre(16);
    let mut worst = 0f64;
    for t in 0..layout.texel_count() {
        let (face, fs, ft) = layout.texel_coords(t);
        if face != CubeFace::PosY {
            continue;
        }
        let (a0, b0) = layout.face_coords(fs, ft, 0.0, 0.0);
        let (a1, b1) = layout.face_coords(fs, ft, 1.0, 1.0);
        let (ha, hb) = ((a1 - a0) / 2.0, (b1 - b0) / 2.0);
        let mut exact = 0.0;
        for &(x, wx) in &nodes {
            for &(y, wy) in &nodes {
                let (a, b) = (a0 + ha * (x + 1.0), b0 + hb * (y + 1.0));
                exact += wx * wy * ha * hb * (1.0 + a * a + b * b).powi(-2);
            }
        }
        exact /= std::f64::consts::PI;
        let n = rows.receivers();
        let mean = (0..n).map(|v| rows.row(v)[t] as f64).sum::<f64>() / n as f64;
        worst = worst.max((mean / exact - 1.0).abs());
    }
    assert!(worst < 1.5e-3, "worst texel off by {worst}");
}
