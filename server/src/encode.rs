//! Frame encoding: tone mapping to sRGB PNG/JPEG and linear OpenEXR.

use std::path::Path;

use crate::raster::Frame;

/// Display settings for 8-bit output.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ToneMap {
    /// Exposure in stops: displayed = clip(2^ev · radiance).
    pub exposure_ev: f32,
}

/// The sRGB opto-electronic transfer function on [0, 1].
pub fn srgb_encode(x: f32) -> f32 {
    let x = x.clamp(0.0, 1.0);
    if x <= 0.003_130_8 {
        12.92 * x
    } else {
        1.055 * x.powf(1.0 / 2.4) - 0.055
    }
}

/// Tone maps a frame to 8-bit sRGB, row-major RGB bytes.
pub fn to_srgb8(frame: &Frame, tone: ToneMap) -> Vec<u8> {
    let scale = 2f32.powf(tone.exposure_ev);
    frame
        .rgb
        .iter()
        .flat_map(|p| p.map(|c| (srgb_encode(c * scale) * 255.0 + 0.5) as u8))
        .collect()
}

/// Why a frame could not be written.
#[derive(Debug, thiserror::Error)]
pub enum EncodeError {
    /// Image encoder error.
    #[error("cannot encode {path}: {message}")]
    Encode { path: String, message: String },
}

/// Writes an 8-bit sRGB PNG.
pub fn write_png(frame: &Frame, tone: ToneMap, path: &Path) -> Result<(), EncodeError> {
    let bytes = to_srgb8(frame, tone);
    image::save_buffer_with_format(
        path,
        &bytes,
        frame.width,
        frame.height,
        image::ColorType::Rgb8,
        image::ImageFormat::Png,
    )
    .map_err(|e| EncodeError::Encode {
        path: path.display().to_string(),
        message: e.to_string(),
    })
}

/// Writes linear radiance as a 32-bit float RGB OpenEXR.
pub fn write_exr(frame: &Frame, path: &Path) -> Result<(), EncodeError> {
    let w = frame.width as usize;
    exr::prelude::write_rgb_file(path, w, frame.height as usize, |x, y| {
        let p = frame.rgb[y * w + x];
        (p[0], p[1], p[2])
    })
    .map_err(|e| EncodeError::Encode {
        path: path.display().to_string(),
        message: e.to_string(),
    })
}

/// Reads the RGB channels of an OpenEXR file as a frame (for tests and comparisons).
pub fn read_exr(path: &Path) -> Result<Frame, EncodeError> {
    use exr::prelude::*;
    let img = read_first_rgba_layer_from_file(
        path,
        |res, _| {
            (
                res.width() as u32,
                res.height() as u32,
                vec![[0f32; 3]; res.width() * res.height()],
            )
        },
        |(w, _, px): &mut (u32, u32, Vec<[f32; 3]>), pos, (r, g, b, _a): (f32, f32, f32, f32)| {
            px[pos.y() * *w as usize + pos.x()] = [r, g, b];
        },
    )
    .map_err(|e| EncodeError::Encode {
        path: path.display().to_string(),
        message: e.to_string(),
    })?;
    let (width, height, rgb) = img.layer_data.channel_data.pixels;
    Ok(Frame { width, height, rgb })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn srgb_curve_endpoints() {
        assert_eq!(srgb_encode(0.0), 0.0);
        assert!((srgb_encode(1.0) - 1.0).abs() < 1e-6);
        assert!((srgb_encode(0.5) - 0.7354).abs() < 1e-3);
    }

    #[test]
    fn exr_round_trip_is_exact() {
        let frame = Frame {
            width: 3,
            height: 2,
            rgb: vec![
                [0.5, 1.25, 1e-3],
                [2.0, 0.0, 7.5],
                [1.0; 3],
                [0.1; 3],
                [3.0; 3],
                [0.0; 3],
            ],
        };
        let dir = std::env::temp_dir().join(format!("relight-exr-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("f.exr");
        write_exr(&frame, &p).unwrap();
        assert_eq!(read_exr(&p).unwrap(), frame);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
