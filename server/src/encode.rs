//! Frame encoding: tone mapping to sRGB PNG/JPEG and linear OpenEXR.

use std::path::Path;

use image::ImageEncoder;
use protocol::api::ImageFormat;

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

/// Entries of the sRGB lookup table over linear [0, 1].
const SRGB_LUT_SIZE: usize = 1 << 16;

/// 8-bit sRGB codes of linear values `i / (SRGB_LUT_SIZE − 1)`, rounded to nearest. The step is fine
/// enough that the table's code differs from the exact curve's by at most one (tested).
fn srgb_lut() -> &'static [u8; SRGB_LUT_SIZE] {
    static LUT: std::sync::OnceLock<Box<[u8; SRGB_LUT_SIZE]>> = std::sync::OnceLock::new();
    LUT.get_or_init(|| {
        let mut t = Box::new([0u8; SRGB_LUT_SIZE]);
        for (i, v) in t.iter_mut().enumerate() {
            *v = (srgb_encode(i as f32 / (SRGB_LUT_SIZE - 1) as f32) * 255.0 + 0.5) as u8;
        }
        t
    })
}

/// Tone maps a frame to 8-bit sRGB, row-major RGB bytes: `clip(2^ev · radiance)` through the sRGB
/// curve (by table), rows in parallel.
pub fn to_srgb8(frame: &Frame, tone: ToneMap) -> Vec<u8> {
    use rayon::prelude::*;
    let scale = 2f32.powf(tone.exposure_ev) * (SRGB_LUT_SIZE - 1) as f32;
    let lut = srgb_lut();
    let mut out = vec![0u8; frame.rgb.len() * 3];
    out.par_chunks_mut(3 * 4096)
        .zip(frame.rgb.par_chunks(4096))
        .for_each(|(o, px)| {
            for (o, p) in o.chunks_exact_mut(3).zip(px) {
                for c in 0..3 {
                    // NaN and negatives map to 0, values above 1 clip to white.
                    let i = (p[c] * scale + 0.5).clamp(0.0, (SRGB_LUT_SIZE - 1) as f32) as usize;
                    o[c] = lut[i];
                }
            }
        });
    out
}

/// Why a frame could not be written.
#[derive(Debug, thiserror::Error)]
pub enum EncodeError {
    /// Image encoder error.
    #[error("cannot encode {path}: {message}")]
    Encode { path: String, message: String },
}

/// Encodes a frame: 8-bit sRGB PNG or JPEG (tone mapped with `tone`; `quality` 1..=100 for JPEG), or
/// linear 32-bit float OpenEXR (tone mapping ignored).
pub fn encode(
    frame: &Frame,
    format: ImageFormat,
    quality: u8,
    tone: ToneMap,
) -> Result<Vec<u8>, EncodeError> {
    let err = |message: String| EncodeError::Encode {
        path: format!("{format:?} frame"),
        message,
    };
    match format {
        ImageFormat::Png | ImageFormat::Jpeg => encode_srgb8(
            &to_srgb8(frame, tone),
            frame.width,
            frame.height,
            format,
            quality,
        ),
        ImageFormat::Exr => {
            use exr::prelude::*;
            let mut out = Vec::new();
            let w = frame.width as usize;
            let channels = SpecificChannels::rgb(|pos: Vec2<usize>| {
                let p = frame.rgb[pos.y() * w + pos.x()];
                (p[0], p[1], p[2])
            });
            let layer = Layer::new(
                (w, frame.height as usize),
                LayerAttributes::default(),
                Encoding::FAST_LOSSLESS,
                channels,
            );
            Image::from_layer(layer)
                .write()
                .to_buffered(std::io::Cursor::new(&mut out))
                .map_err(|e| err(e.to_string()))?;
            Ok(out)
        }
    }
}

/// Encodes 8-bit sRGB RGB rows (`3 · width · height` bytes) as PNG (fast compression, Sub filter) or
/// JPEG (`quality` 1..=100). EXR needs linear radiance: [`encode`] it from a [`Frame`] instead.
pub fn encode_srgb8(
    rgb: &[u8],
    width: u32,
    height: u32,
    format: ImageFormat,
    quality: u8,
) -> Result<Vec<u8>, EncodeError> {
    let err = |message: String| EncodeError::Encode {
        path: format!("{format:?} frame"),
        message,
    };
    let mut out = Vec::new();
    match format {
        ImageFormat::Png => image::codecs::png::PngEncoder::new_with_quality(
            &mut out,
            image::codecs::png::CompressionType::Fast,
            image::codecs::png::FilterType::Sub,
        )
        .write_image(rgb, width, height, image::ExtendedColorType::Rgb8),
        ImageFormat::Jpeg => {
            image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, quality.clamp(1, 100))
                .write_image(rgb, width, height, image::ExtendedColorType::Rgb8)
        }
        ImageFormat::Exr => return Err(err("EXR holds linear radiance, not sRGB bytes".into())),
    }
    .map_err(|e| err(e.to_string()))?;
    Ok(out)
}

fn write_file(path: &Path, bytes: &[u8]) -> Result<(), EncodeError> {
    std::fs::write(path, bytes).map_err(|e| EncodeError::Encode {
        path: path.display().to_string(),
        message: e.to_string(),
    })
}

/// Writes an 8-bit sRGB PNG.
pub fn write_png(frame: &Frame, tone: ToneMap, path: &Path) -> Result<(), EncodeError> {
    write_file(path, &encode(frame, ImageFormat::Png, 100, tone)?)
}

/// Writes linear radiance as a 32-bit float RGB OpenEXR.
pub fn write_exr(frame: &Frame, path: &Path) -> Result<(), EncodeError> {
    write_file(
        path,
        &encode(frame, ImageFormat::Exr, 100, ToneMap { exposure_ev: 0.0 })?,
    )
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
    fn srgb_table_is_within_one_code_of_the_curve() {
        let tone = ToneMap { exposure_ev: 0.0 };
        let values: Vec<[f32; 3]> = (0..20_000)
            .map(|i| {
                let x = (i as f32 / 20_000.0).powi(3) * 1.2;
                [x, x * 0.5, f32::NAN]
            })
            .collect();
        let frame = Frame {
            width: values.len() as u32,
            height: 1,
            rgb: values.clone(),
        };
        let table = to_srgb8(&frame, tone);
        for (i, v) in values.iter().enumerate() {
            for c in 0..2 {
                let exact = (srgb_encode(v[c]) * 255.0 + 0.5) as u8;
                assert!(
                    (table[3 * i + c] as i32 - exact as i32).abs() <= 1,
                    "{} -> {} vs {exact}",
                    v[c],
                    table[3 * i + c]
                );
            }
            assert_eq!(table[3 * i + 2], 0, "NaN maps to black");
        }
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
