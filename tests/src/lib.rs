//! Shared helpers for Relight's end-to-end tests.

use std::path::{Path, PathBuf};

/// The repository root.
pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Path of a file under `tests/data`.
pub fn data(rel: &str) -> PathBuf {
    repo().join("tests/data").join(rel)
}

/// Reads the first channel of a single-channel OpenEXR image (the reference masks).
pub fn read_mask(path: &Path) -> Vec<f32> {
    let img = exr::prelude::read_first_flat_layer_from_file(path).expect("mask EXR");
    img.layer_data.channel_data.list[0]
        .sample_data
        .values_as_f32()
        .collect()
}

/// Relative L2 error over RGB of the pixels where `mask ≥ 0.999`.
pub fn masked_relative_l2(test: &[[f32; 3]], reference: &[[f32; 3]], mask: &[f32]) -> f64 {
    let (mut num, mut den) = (0f64, 0f64);
    for ((t, r), &m) in test.iter().zip(reference).zip(mask) {
        if m >= 0.999 {
            for c in 0..3 {
                num += (t[c] as f64 - r[c] as f64).powi(2);
                den += (r[c] as f64).powi(2);
            }
        }
    }
    (num / den).sqrt()
}
