use super::cpca::ClusterSettings;
use super::*;
use crate::bake::{bake_texel_rows, compress_row, BakeError, BakeSettings, ReceiverSpec};
use crate::mesh::Scene;
use crate::transport::{BlockValues, Quantization, TransportError, Truncation};
use indicatif::ProgressBar;

fn settings() -> BakeSettings {
    BakeSettings {
        resolution: 8,
        samples_per_texel: 1,
        block_size: 10,
        truncation: Truncation::None,
        quantization: Quantization::F32,
        ..BakeSettings::default()
    }
}

/// A glossy floor (Phong) under a grey roof.
fn glossy_scene(exponent: f32) -> Scene {
    crate::test_scenes::floor_under_roof(
        5,
        "shiny",
        &format!(
            "type = \"phong\"\nexponent = {exponent}\nspecular_reflectance = [0.4, 0.4, 0.3]\ndiffuse_reflectance = [0.3, 0.2, 0.1]"
        ),
    )
}

/// A plain matrix's row of receiver `r` as `(index, value)`.
fn matrix_row(t: &crate::transport::SparseTransport, r: usize) -> Vec<(u32, f32)> {
    let block = t
        .blocks
        .iter()
        .find(|b| {
            (b.first_receiver as usize..(b.first_receiver + b.receivers) as usize).contains(&r)
        })
        .unwrap();
    let local = (r - block.first_receiver as usize) as u16;
    let BlockValues::F32(values) = &block.values else {
        panic!("f32 values")
    };
    let mut row = Vec::new();
    for i in 0..block.column_offsets.len() - 1 {
        for e in block.column(i) {
            if block.rows[e] == local {
                row.push((i as u32, values[e]));
            }
        }
    }
    row
}

#[test]
fn a_lambertian_factor_row_is_the_wavelet_row_over_its_albedo() {
    // The in–out bake traces the wavelet vertex bake's rays: a Lambertian material's one factor
    // row, times its outgoing factor, is the wavelet mode's row times the receiver's tint.
    let scene = crate::test_scenes::floor_and_roof(4);
    let s = settings();
    let file = bake_inout(
        &scene,
        &s,
        &InOutSettings::default(),
        &ProgressBar::hidden(),
    )
    .unwrap();
    let InOutTransport::Plain { factors, matrix } = &file.transport else {
        panic!("plain")
    };
    assert_eq!(*factors, 1);
    let texel = bake_texel_rows(&scene, &ReceiverSpec::Vertices, &s).unwrap();
    let mut scratch = Vec::new();
    for v in 0..file.positions.len() {
        let m = &file.materials[file.vertex_material[v] as usize];
        assert!(m.error < 1e-6);
        let mut h = [[0f32; 3]; 1];
        m.tables.outgoing(
            glam::Vec3::new(0.2, 0.3, 0.9).normalize(),
            &mut scratch,
            &mut h,
        );
        let wavelet = compress_row(texel.layout, texel.row(v), Truncation::None);
        let inout = matrix_row(matrix, v);
        assert_eq!(
            wavelet.iter().map(|e| e.0).collect::<Vec<_>>(),
            inout.iter().map(|e| e.0).collect::<Vec<_>>(),
            "vertex {v}: the same coefficients"
        );
        for c in 0..3 {
            for (w, i) in wavelet.iter().zip(&inout) {
                let (want, got) = (w.1 * texel.tints[v][c], i.1 * h[0][c]);
                assert!(
                    (want - got).abs() <= 1e-5 * want.abs().max(1e-3),
                    "vertex {v} channel {c}: {got} against {want}"
                );
            }
        }
    }
}

#[test]
fn a_glossy_material_keeps_the_fewest_factors_within_the_bound() {
    let scene = glossy_scene(10.0);
    let inout = InOutSettings {
        max_terms: 40,
        bound: 0.2,
        clustering: None,
    };
    let factors = bake::factor_materials(&scene, &inout).unwrap();
    // Name order: grey, shiny.
    assert_eq!(factors[0].tables.len(), 1);
    let shiny = &factors[1];
    assert!(
        shiny.tables.len() > 4 && shiny.error <= 0.2,
        "{}",
        shiny.tables.len()
    );
    let strict = InOutSettings {
        max_terms: 4,
        bound: 0.05,
        clustering: None,
    };
    match bake::factor_materials(&scene, &strict) {
        Err(BakeError::Settings(e)) => assert!(e.contains("\"shiny\""), "{e}"),
        other => panic!("{other:?}"),
    }
}

#[test]
fn files_round_trip_and_refuse_damage() {
    let scene = glossy_scene(10.0);
    let s = BakeSettings {
        truncation: Truncation::TopK(40),
        quantization: Quantization::I16,
        ..settings()
    };
    for clustering in [
        None,
        Some(ClusterSettings {
            clusters: 4,
            vectors: 2,
        }),
    ] {
        let inout = InOutSettings {
            max_terms: 8,
            bound: 0.5,
            clustering,
        };
        let file = bake_inout(&scene, &s, &inout, &ProgressBar::hidden()).unwrap();
        let bytes = file.to_bytes();
        assert_eq!(InOutTransportFile::from_bytes(&bytes, "t").unwrap(), file);
        // Another kind's reader names this one.
        match crate::wavelet::WaveletTransportFile::from_bytes(&bytes, "t") {
            Err(TransportError::WrongKind { found, .. }) => assert!(found.contains("in–out")),
            other => panic!("{other:?}"),
        }
        let mut flipped = bytes.clone();
        let at = bytes.len() / 2;
        flipped[at] ^= 1;
        assert!(matches!(
            InOutTransportFile::from_bytes(&flipped, "t"),
            Err(TransportError::Checksum { .. })
        ));
        assert!(InOutTransportFile::from_bytes(&bytes[..bytes.len() - 9], "t").is_err());
        // A forged cluster index, with a valid checksum, is refused by name.
        if let InOutTransport::Clustered(c) = &file.transport {
            let mut forged = file.clone();
            let mut bad = c.clone();
            bad.cluster_of[0] = c.clusters() as u32;
            forged.transport = InOutTransport::Clustered(bad);
            match InOutTransportFile::from_bytes(&forged.to_bytes(), "t") {
                Err(TransportError::Malformed { what, .. }) => {
                    assert!(what.contains("cluster out of range"), "{what}")
                }
                other => panic!("{other:?}"),
            }
        }
        let mut forged = file.clone();
        forged.materials[1].tables.incoming[3] = f32::NAN;
        match InOutTransportFile::from_bytes(&forged.to_bytes(), "t") {
            Err(TransportError::Malformed { what, .. }) => {
                assert!(what.contains("incoming factors"), "{what}")
            }
            other => panic!("{other:?}"),
        }
    }
}

#[test]
fn clustered_error_falls_with_vectors_and_vanishes_with_a_cluster_per_vertex() {
    let scene = glossy_scene(10.0);
    let s = settings();
    let errors: Vec<f64> = [(4, 0), (4, 2), (4, 6), (1_000, 0)]
        .into_iter()
        .map(|(clusters, vectors)| {
            let inout = InOutSettings {
                max_terms: 8,
                bound: 0.5,
                clustering: Some(ClusterSettings { clusters, vectors }),
            };
            let file = bake_inout(&scene, &s, &inout, &ProgressBar::hidden()).unwrap();
            let InOutTransport::Clustered(c) = &file.transport else {
                panic!("clustered")
            };
            c.error
        })
        .collect();
    assert!(
        errors[0] > errors[1] && errors[1] > errors[2],
        "error against vectors: {errors:?}"
    );
    assert!(errors[3] < 1e-6, "one vertex a cluster: {errors:?}");
}
