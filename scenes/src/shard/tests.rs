use super::*;
use crate::transport::Quantization;

fn scene() -> Scene {
    crate::test_scenes::floor_and_roof(10)
}

/// Small blocks, so that blocks (and their 16-bit scales) straddle the parts' boundaries.
fn settings() -> BakeSettings {
    BakeSettings {
        resolution: 8,
        samples_per_texel: 1,
        pixel_samples: 2,
        block_size: 40,
        ..BakeSettings::default()
    }
}

fn camera() -> Camera {
    Camera {
        origin: [0.3, 2.0, 3.0],
        target: [0.0, 0.0, 0.0],
        up: [0.0, 1.0, 0.0],
        fov_x_deg: 50.0,
        width: 23,
        height: 11,
    }
}

/// Asserts two files' bytes are equal, naming the first difference (not printing megabytes).
fn assert_same_bytes(a: &[u8], b: &[u8], what: &str) {
    let first = a.iter().zip(b).position(|(x, y)| x != y);
    assert!(
        first.is_none() && a.len() == b.len(),
        "{what}: {} and {} bytes, first difference at {first:?}",
        a.len(),
        b.len()
    );
}

/// Bakes `count` parts, each through its file's bytes, and merges them.
fn sharded(
    scene: &Scene,
    spec: &ReceiverSpec,
    settings: &BakeSettings,
    mode: PartMode,
    count: u32,
) -> Merged {
    let parts = (0..count)
        .map(|index| {
            let shard = Shard { index, count };
            let part =
                bake_part(scene, spec, settings, mode, shard, &ProgressBar::hidden()).unwrap();
            let bytes = part.to_bytes();
            let read = PartFile::from_bytes(&bytes, "part").unwrap();
            assert_eq!(read, part, "part {shard} round trip");
            (format!("part-{index}"), read)
        })
        .collect();
    merge(parts).unwrap()
}

#[test]
fn shards_partition_the_receivers_evenly() {
    for total in 0..60 {
        for count in 1..12 {
            let ranges: Vec<_> = (0..count)
                .map(|index| Shard { index, count }.range(total))
                .collect();
            assert_eq!(ranges[0].start, 0);
            assert_eq!(ranges.last().unwrap().end, total);
            for w in ranges.windows(2) {
                assert_eq!(w[0].end, w[1].start);
            }
            let (min, max) = (
                ranges.iter().map(|r| r.len()).min().unwrap(),
                ranges.iter().map(|r| r.len()).max().unwrap(),
            );
            assert!(max - min <= 1, "{total} into {count}: {min}..{max}");
        }
    }
    assert_eq!("3/8".parse(), Ok(Shard { index: 3, count: 8 }));
    assert_eq!(Shard { index: 3, count: 8 }.to_string(), "3/8");
    for bad in ["8/8", "0/0", "-1/2", "a/b", "1", "", "1/4097"] {
        assert!(bad.parse::<Shard>().is_err(), "{bad:?}");
    }
}

#[test]
fn sharded_vertex_bakes_merge_to_the_single_bake_byte_for_byte() {
    let scene = scene();
    let spec = ReceiverSpec::Vertices;
    for quantization in [Quantization::I16, Quantization::F32] {
        let settings = BakeSettings {
            quantization,
            ..settings()
        };
        let mut single =
            crate::wavelet::bake_wavelet(&scene, &spec, &settings, &ProgressBar::hidden()).unwrap();
        assert!(single.transport.blocks.len() > 2);
        for count in [1, 3, 7] {
            let Merged::Wavelet(merged) =
                sharded(&scene, &spec, &settings, PartMode::Wavelet, count)
            else {
                panic!("a wavelet file")
            };
            single.meta.bake_seconds = merged.meta.bake_seconds;
            assert_same_bytes(
                &merged.to_bytes(),
                &single.to_bytes(),
                &format!("{count} parts, {quantization:?}"),
            );
        }
    }
}

#[test]
fn sharded_pixel_bakes_with_coloured_interreflection_merge_to_the_single_bake() {
    let scene = scene();
    let spec = ReceiverSpec::Pixels(camera());
    let settings = BakeSettings {
        bounces: 1,
        ..settings()
    };
    let mut single =
        crate::wavelet::bake_wavelet(&scene, &spec, &settings, &ProgressBar::hidden()).unwrap();
    assert!(
        single.indirect.is_some(),
        "the red floor bounces coloured light"
    );
    let Merged::Wavelet(merged) = sharded(&scene, &spec, &settings, PartMode::Wavelet, 4) else {
        panic!("a wavelet file")
    };
    single.meta.bake_seconds = merged.meta.bake_seconds;
    assert_same_bytes(&merged.to_bytes(), &single.to_bytes(), "merged");
}

#[test]
fn sharded_triple_bakes_merge_to_the_single_bake_byte_for_byte() {
    let scene = scene();
    let settings = settings();
    let mut single = crate::triple::bake_triple(&scene, &settings, &ProgressBar::hidden()).unwrap();
    let Merged::Triple(merged) = sharded(
        &scene,
        &ReceiverSpec::Vertices,
        &settings,
        PartMode::Triple,
        5,
    ) else {
        panic!("a triple file")
    };
    single.meta.bake_seconds = merged.meta.bake_seconds;
    assert_same_bytes(&merged.to_bytes(), &single.to_bytes(), "merged");
}

/// SH bakes of vertices (blocks of 40 across the cuts) and of pixels with coloured
/// interreflection (the RGB transfer) merge to the single bake byte for byte.
#[test]
fn sharded_sh_bakes_merge_to_the_single_bake_byte_for_byte() {
    let scene = scene();
    let bounces = BakeSettings {
        bounces: 1,
        ..settings()
    };
    for (spec, settings, count, glossy_order) in [
        (ReceiverSpec::Vertices, settings(), 3, None),
        (ReceiverSpec::Pixels(camera()), bounces, 4, None),
        // With glossy matrices, as `relight bake --glossy-order` adds them.
        (ReceiverSpec::Vertices, settings(), 3, Some(3)),
    ] {
        let order = 4;
        let mut single =
            crate::sh::bake_sh(&scene, &spec, &settings, order, &ProgressBar::hidden()).unwrap();
        if let Some(g) = glossy_order {
            let direct = BakeSettings {
                bounces: 0,
                ..settings.clone()
            };
            single.glossy = Some(
                crate::sh::glossy::bake_glossy(&scene, &direct, g, &ProgressBar::hidden()).unwrap(),
            );
        }
        let mode = PartMode::Sh {
            order,
            glossy_order,
        };
        let Merged::Sh(merged) = sharded(&scene, &spec, &settings, mode, count) else {
            panic!("an SH file")
        };
        assert_eq!(merged.glossy.is_some(), glossy_order.is_some());
        assert_eq!(
            merged.indirect.is_some(),
            spec != ReceiverSpec::Vertices,
            "the red floor's bounced light is coloured"
        );
        single.meta.bake_seconds = merged.meta.bake_seconds;
        assert_same_bytes(
            &merged.to_bytes(),
            &single.to_bytes(),
            &format!("{spec:?} in {count}"),
        );
    }
}

/// An SH part must hold every coefficient of its order, and parts of two orders are of two bakes.
#[test]
fn sh_parts_are_dense_and_of_one_order() {
    let scene = scene();
    let spec = ReceiverSpec::Vertices;
    let part = |order, index| {
        (
            format!("order-{order}-{index}"),
            bake_part(
                &scene,
                &spec,
                &settings(),
                PartMode::Sh {
                    order,
                    glossy_order: None,
                },
                Shard { index, count: 2 },
                &ProgressBar::hidden(),
            )
            .unwrap(),
        )
    };
    match merge(vec![part(3, 0), part(4, 1)]) {
        Err(MergeError::Foreign { what, .. }) => {
            assert_eq!(what, "SH order 4 mode, not SH order 3")
        }
        other => panic!("{:?}", other.map(|m| m.meta().clone())),
    }
    let (_, mut sparse) = part(3, 1);
    sparse.rows.rows[2].remove(5);
    match PartFile::from_bytes(&sparse.to_bytes(), "p") {
        Err(TransportError::Malformed { what, .. }) => {
            assert_eq!(what, "SH rows without all 16 coefficients")
        }
        other => panic!("{:?}", other.map(|p| p.meta)),
    }
    let (_, mut huge) = part(3, 1);
    huge.rows.rows[0][0].1 = 2e4;
    match PartFile::from_bytes(&huge.to_bytes(), "p") {
        Err(TransportError::Malformed { what, .. }) => {
            assert_eq!(what, "an SH transfer value beyond ±1e4")
        }
        other => panic!("{:?}", other.map(|p| p.meta)),
    }
    let (_, mut beyond) = part(3, 1);
    beyond.meta.mode = PartMode::Sh {
        order: 31,
        glossy_order: None,
    };
    match PartFile::from_bytes(&beyond.to_bytes(), "p") {
        Err(TransportError::Malformed { what, .. }) => assert!(what.contains("31"), "{what}"),
        other => panic!("{:?}", other.map(|p| p.meta)),
    }
}

#[test]
fn bakes_that_cannot_be_cut_are_refused() {
    let scene = scene();
    let shard = Shard { index: 0, count: 2 };
    let bake = |spec: &ReceiverSpec, settings: &BakeSettings, mode| {
        bake_part(&scene, spec, settings, mode, shard, &ProgressBar::hidden())
    };
    let bounces = BakeSettings {
        bounces: 1,
        ..settings()
    };
    let adaptive = BakeSettings {
        adaptive_vertices: Some(200),
        ..settings()
    };
    for (spec, settings, mode, says) in [
        (
            ReceiverSpec::Vertices,
            &bounces,
            PartMode::Wavelet,
            "direct light only",
        ),
        (
            ReceiverSpec::Vertices,
            &adaptive,
            PartMode::Wavelet,
            "refine",
        ),
        (
            ReceiverSpec::Pixels(camera()),
            &settings(),
            PartMode::Triple,
            "vertex receivers only",
        ),
    ] {
        match bake(&spec, settings, mode) {
            Err(BakeError::Settings(m)) => assert!(m.contains(says), "{m}"),
            other => panic!("{spec:?} {mode:?}: {:?}", other.map(|p| p.meta)),
        }
    }
}

#[test]
fn merge_refuses_missing_duplicated_and_foreign_parts() {
    let scene = scene();
    let spec = ReceiverSpec::Vertices;
    let settings = settings();
    let part = |index, count, settings: &BakeSettings, mode| {
        let shard = Shard { index, count };
        (
            format!("{mode:?}-{shard}"),
            bake_part(&scene, &spec, settings, mode, shard, &ProgressBar::hidden()).unwrap(),
        )
    };
    let parts: Vec<_> = (0..3)
        .map(|i| part(i, 3, &settings, PartMode::Wavelet))
        .collect();
    assert!(matches!(merge(Vec::new()), Err(MergeError::NoParts)));
    match merge(vec![parts[0].clone(), parts[2].clone()]) {
        Err(MergeError::Missing { count: 3, missing }) => assert_eq!(missing, [1]),
        other => panic!("{:?}", other.map(|m| m.meta().clone())),
    }
    match merge(vec![
        parts[0].clone(),
        parts[1].clone(),
        parts[1].clone(),
        parts[2].clone(),
    ]) {
        Err(MergeError::Duplicate { shard, .. }) => assert_eq!(shard, Shard { index: 1, count: 3 }),
        other => panic!("{:?}", other.map(|m| m.meta().clone())),
    }
    let other_seed = BakeSettings {
        seed: 2,
        ..settings.clone()
    };
    let mut other_scene = parts[1].clone();
    other_scene.1.meta.bake.scene_hash = "0".repeat(16);
    let foreign = [
        (part(1, 3, &other_seed, PartMode::Wavelet), "other settings"),
        (part(1, 3, &settings, PartMode::Triple), "triple mode"),
        (
            part(1, 4, &settings, PartMode::Wavelet),
            "one of 4 parts, not 3",
        ),
        (other_scene, "another version of the scene"),
    ];
    for (stranger, says) in foreign {
        match merge(vec![parts[0].clone(), stranger, parts[2].clone()]) {
            Err(MergeError::Foreign { what, path, .. }) => {
                assert!(what.contains(says), "{path}: {what}")
            }
            other => panic!("{says}: {:?}", other.map(|m| m.meta().clone())),
        }
    }
}

#[test]
fn damaged_parts_are_refused_with_their_own_errors() {
    let scene = scene();
    let part = bake_part(
        &scene,
        &ReceiverSpec::Vertices,
        &settings(),
        PartMode::Wavelet,
        Shard { index: 1, count: 2 },
        &ProgressBar::hidden(),
    )
    .unwrap();
    let bytes = part.to_bytes();
    assert!(matches!(
        PartFile::from_bytes(&bytes[..bytes.len() - 9], "p"),
        Err(TransportError::Truncated { .. })
    ));
    let mut flipped = bytes.clone();
    let at = bytes.len() / 2;
    flipped[at] ^= 0x40;
    assert!(matches!(
        PartFile::from_bytes(&flipped, "p"),
        Err(TransportError::Checksum { .. })
    ));
    // A part whose range is not its shard's (a forged or mislabelled file).
    let mut moved = part.clone();
    moved.meta.first_receiver -= 1;
    match PartFile::from_bytes(&moved.to_bytes(), "p") {
        Err(TransportError::Malformed { what, .. }) => {
            assert!(what.contains("holds receivers"), "{what}")
        }
        other => panic!("{:?}", other.map(|p| p.meta)),
    }
    // A part whose vertex normal is finite but not of unit length (it lit NaN frames in a whole
    // file; part files share the check).
    let mut stretched = part.clone();
    let ReceiverGeometry::Vertices { normals, .. } = &mut stretched.geometry else {
        unreachable!("a vertex bake's part holds vertex geometry");
    };
    normals[0] = [0.0, 0.0, 1.7e38];
    match PartFile::from_bytes(&stretched.to_bytes(), "p") {
        Err(TransportError::Malformed { what, .. }) => {
            assert!(what.contains("unit length"), "{what}")
        }
        other => panic!("{:?}", other.map(|p| p.meta)),
    }
    // A whole transport file is not a part.
    let whole = crate::wavelet::bake_wavelet(
        &scene,
        &ReceiverSpec::Vertices,
        &settings(),
        &ProgressBar::hidden(),
    )
    .unwrap();
    assert!(matches!(
        PartFile::from_bytes(&whole.to_bytes(), "p"),
        Err(TransportError::WrongKind { .. })
    ));
}

#[test]
fn a_transport_header_reads_alone() {
    let scene = scene();
    let file = crate::wavelet::bake_wavelet(
        &scene,
        &ReceiverSpec::Vertices,
        &settings(),
        &ProgressBar::hidden(),
    )
    .unwrap();
    let dir = std::env::temp_dir().join(format!("relight-header-{}", std::process::id()));
    let path = dir.join("scene.rlt");
    file.write(&path).unwrap();
    assert_eq!(WaveletTransportFile::read_header(&path).unwrap(), file.meta);
    // Too short, or another kind of file, each with its own error.
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..20]).unwrap();
    assert!(matches!(
        WaveletTransportFile::read_header(&path),
        Err(TransportError::Io { .. })
    ));
    let part = bake_part(
        &scene,
        &ReceiverSpec::Vertices,
        &settings(),
        PartMode::Wavelet,
        Shard::WHOLE,
        &ProgressBar::hidden(),
    )
    .unwrap();
    part.write(&path).unwrap();
    assert!(matches!(
        WaveletTransportFile::read_header(&path),
        Err(TransportError::WrongKind { .. })
    ));
    std::fs::remove_dir_all(&dir).ok();
}

/// Glossy matrices in SH parts: of vertex receivers only, as many as the part's vertices at their
/// order and within an SH file's bounds, and a part with them is of another bake than one without.
#[test]
fn glossy_sh_parts_are_checked() {
    let scene = scene();
    let part = |glossy_order, index| {
        bake_part(
            &scene,
            &ReceiverSpec::Vertices,
            &settings(),
            PartMode::Sh {
                order: 3,
                glossy_order,
            },
            Shard { index, count: 2 },
            &ProgressBar::hidden(),
        )
    };
    match merge(vec![
        ("plain".into(), part(None, 0).unwrap()),
        ("glossy".into(), part(Some(2), 1).unwrap()),
    ]) {
        Err(MergeError::Foreign { what, .. }) => assert_eq!(
            what,
            "SH order 3 with glossy matrices of order 2 mode, not SH order 3"
        ),
        other => panic!("{:?}", other.map(|m| m.meta().clone())),
    }
    let malformed = |part: PartFile| match PartFile::from_bytes(&part.to_bytes(), "p") {
        Err(TransportError::Malformed { what, .. }) => what,
        other => panic!("{:?}", other.map(|p| p.meta)),
    };
    let mut short = part(Some(2), 1).unwrap();
    short.glossy.pop();
    assert!(
        malformed(short).starts_with("glossy transfer: "),
        "a matrix value missing"
    );
    let mut huge = part(Some(2), 1).unwrap();
    huge.glossy[7] = f32::NAN;
    assert_eq!(
        malformed(huge),
        "glossy transfer: a value is not finite or beyond ±1e4"
    );
    let mut high = part(Some(2), 0).unwrap();
    high.meta.mode = PartMode::Sh {
        order: 3,
        glossy_order: Some(9),
    };
    assert_eq!(malformed(high), "glossy order 9 above the maximum of 8");
    let pixels = bake_part(
        &scene,
        &ReceiverSpec::Pixels(camera()),
        &settings(),
        PartMode::Sh {
            order: 3,
            glossy_order: Some(2),
        },
        Shard::WHOLE,
        &ProgressBar::hidden(),
    );
    assert!(
        matches!(&pixels, Err(BakeError::Settings(m)) if m.contains("vertex receivers only")),
        "{:?}",
        pixels.map(|p| p.meta)
    );
    // A part without glossy matrices reads as before they existed: its header names none.
    let plain = part(None, 0).unwrap();
    let header = String::from_utf8_lossy(&plain.to_bytes()).into_owned();
    assert!(
        !header.contains("glossy"),
        "the header names no glossy order"
    );
}
