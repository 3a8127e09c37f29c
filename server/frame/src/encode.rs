//! Frame encoding: 8-bit sRGB PNG and JPEG (through [`crate::tonemap`]), linear OpenEXR.
//!
//! JPEG goes through libjpeg-turbo (the `turbojpeg` feature, on by default; Debian's
//! `libturbojpeg0-dev`), 4:2:0 chroma as browsers expect; without the feature, through the `image`
//! crate's encoder, about eight times slower.

use std::path::Path;

use image::ImageEncoder;
use protocol::api::ImageFormat;

use crate::raster::Frame;
use crate::tonemap::Display;

/// Why a frame could not be written.
#[derive(Debug, thiserror::Error)]
pub enum EncodeError {
    /// Image encoder error.
    #[error("cannot encode {path}: {message}")]
    Encode { path: String, message: String },
}

fn error(what: impl std::fmt::Display, message: impl std::fmt::Display) -> EncodeError {
    EncodeError::Encode {
        path: what.to_string(),
        message: message.to_string(),
    }
}

/// Encodes a linear frame: PNG or JPEG through `display` (with `alpha`, a PNG keeps the frame's
/// coverage as straight alpha; JPEG has none), or linear 32-bit float OpenEXR, RGB, or with `alpha`
/// RGBA premultiplied as OpenEXR defines it (display settings ignored).
pub fn encode(
    frame: &Frame,
    format: ImageFormat,
    quality: u8,
    display: Display,
    alpha: bool,
) -> Result<Vec<u8>, EncodeError> {
    match format {
        ImageFormat::Png | ImageFormat::Jpeg => {
            let alpha = alpha && format == ImageFormat::Png;
            let bytes = display.to_srgb8(frame, alpha);
            encode_srgb8(
                &bytes,
                frame.width,
                frame.height,
                if alpha { 4 } else { 3 },
                format,
                quality,
            )
        }
        ImageFormat::Exr => encode_exr(frame, alpha),
    }
}

fn encode_exr(frame: &Frame, alpha: bool) -> Result<Vec<u8>, EncodeError> {
    use exr::prelude::*;
    let mut out = Vec::new();
    let w = frame.width as usize;
    let size = (w, frame.height as usize);
    let sink = std::io::Cursor::new(&mut out);
    let result = if alpha {
        let channels = SpecificChannels::rgba(|pos: Vec2<usize>| {
            let k = pos.y() * w + pos.x();
            let p = frame.rgb[k];
            (p[0], p[1], p[2], frame.alpha[k])
        });
        Image::from_layer(Layer::new(
            size,
            LayerAttributes::default(),
            Encoding::FAST_LOSSLESS,
            channels,
        ))
        .write()
        .to_buffered(sink)
    } else {
        let channels = SpecificChannels::rgb(|pos: Vec2<usize>| {
            let p = frame.rgb[pos.y() * w + pos.x()];
            (p[0], p[1], p[2])
        });
        Image::from_layer(Layer::new(
            size,
            LayerAttributes::default(),
            Encoding::FAST_LOSSLESS,
            channels,
        ))
        .write()
        .to_buffered(sink)
    };
    result.map_err(|e| error("EXR frame", e))?;
    Ok(out)
}

/// Encodes 8-bit sRGB rows of `channels` bytes per pixel (3: RGB, 4: RGBA with straight alpha) as
/// PNG (fast compression, Sub filter) or JPEG (`quality` 1..=100; an alpha channel is dropped). EXR
/// needs linear radiance: [`encode`] it from a [`Frame`] instead.
pub fn encode_srgb8(
    bytes: &[u8],
    width: u32,
    height: u32,
    channels: usize,
    format: ImageFormat,
    quality: u8,
) -> Result<Vec<u8>, EncodeError> {
    let what = format!("{format:?} frame");
    let mut out = Vec::new();
    match format {
        ImageFormat::Png => image::codecs::png::PngEncoder::new_with_quality(
            &mut out,
            image::codecs::png::CompressionType::Fast,
            image::codecs::png::FilterType::Sub,
        )
        .write_image(
            bytes,
            width,
            height,
            if channels == 4 {
                image::ExtendedColorType::Rgba8
            } else {
                image::ExtendedColorType::Rgb8
            },
        )
        .map_err(|e| error(&what, e))?,
        ImageFormat::Jpeg => return encode_jpeg(bytes, width, height, channels, quality),
        ImageFormat::Exr => {
            return Err(error(what, "EXR holds linear radiance, not sRGB bytes"));
        }
    }
    Ok(out)
}

/// JPEG with 4:2:0 chroma.
#[cfg(feature = "turbojpeg")]
fn encode_jpeg(
    bytes: &[u8],
    width: u32,
    height: u32,
    channels: usize,
    quality: u8,
) -> Result<Vec<u8>, EncodeError> {
    let image = turbojpeg::Image {
        pixels: bytes,
        width: width as usize,
        pitch: width as usize * channels,
        height: height as usize,
        format: if channels == 4 {
            turbojpeg::PixelFormat::RGBX
        } else {
            turbojpeg::PixelFormat::RGB
        },
    };
    let out = turbojpeg::compress(
        image,
        quality.clamp(1, 100) as i32,
        turbojpeg::Subsamp::Sub2x2,
    )
    .map_err(|e| error("JPEG frame", e))?;
    Ok(out.to_vec())
}

/// JPEG with the `image` crate's encoder.
#[cfg(not(feature = "turbojpeg"))]
fn encode_jpeg(
    bytes: &[u8],
    width: u32,
    height: u32,
    channels: usize,
    quality: u8,
) -> Result<Vec<u8>, EncodeError> {
    let rgb: std::borrow::Cow<[u8]> = if channels == 4 {
        bytes
            .chunks_exact(4)
            .flat_map(|p| [p[0], p[1], p[2]])
            .collect::<Vec<u8>>()
            .into()
    } else {
        bytes.into()
    };
    let mut out = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, quality.clamp(1, 100))
        .write_image(&rgb, width, height, image::ExtendedColorType::Rgb8)
        .map_err(|e| error("JPEG frame", e))?;
    Ok(out)
}

fn write_file(path: &Path, bytes: &[u8]) -> Result<(), EncodeError> {
    std::fs::write(path, bytes).map_err(|e| error(path.display(), e))
}

/// Writes an 8-bit sRGB PNG (opaque).
pub fn write_png(frame: &Frame, display: Display, path: &Path) -> Result<(), EncodeError> {
    write_file(path, &encode(frame, ImageFormat::Png, 100, display, false)?)
}

/// Writes linear radiance as a 32-bit float RGB OpenEXR.
pub fn write_exr(frame: &Frame, path: &Path) -> Result<(), EncodeError> {
    write_file(path, &encode_exr(frame, false)?)
}

/// Reads an OpenEXR file as a frame: its RGB, and its alpha where it has one (1 where not). For
/// tests and comparisons.
pub fn read_exr(path: &Path) -> Result<Frame, EncodeError> {
    let bytes = std::fs::read(path).map_err(|e| error(path.display(), e))?;
    decode_exr(&bytes).map_err(|EncodeError::Encode { message, .. }| error(path.display(), message))
}

/// [`read_exr`] of an EXR image in memory (a frame as the API sends it).
pub fn decode_exr(bytes: &[u8]) -> Result<Frame, EncodeError> {
    use exr::prelude::*;
    type Pixels = (u32, Vec<[f32; 3]>, Vec<f32>);
    let img = read()
        .no_deep_data()
        .largest_resolution_level()
        .rgba_channels(
            |res, _| {
                let n = res.width() * res.height();
                (res.width() as u32, vec![[0f32; 3]; n], vec![1f32; n])
            },
            |(w, rgb, alpha): &mut Pixels, pos, (r, g, b, a): (f32, f32, f32, f32)| {
                let p = pos.y() * *w as usize + pos.x();
                rgb[p] = [r, g, b];
                alpha[p] = a;
            },
        )
        .first_valid_layer()
        .all_attributes()
        .from_buffered(std::io::Cursor::new(bytes))
        .map_err(|e| error("EXR image", e))?;
    let size = img.layer_data.size;
    let (width, rgb, alpha) = img.layer_data.channel_data.pixels;
    Ok(Frame {
        width,
        height: size.height() as u32,
        rgb,
        alpha,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::api::ToneCurve;

    #[test]
    fn exr_round_trip_is_exact() {
        let frame = Frame::opaque(
            3,
            2,
            vec![
                [0.5, 1.25, 1e-3],
                [2.0, 0.0, 7.5],
                [1.0; 3],
                [0.1; 3],
                [3.0; 3],
                [0.0; 3],
            ],
        );
        let dir = std::env::temp_dir().join(format!("relight-exr-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("f.exr");
        write_exr(&frame, &p).unwrap();
        assert_eq!(read_exr(&p).unwrap(), frame);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn transparent_png_keeps_coverage_as_straight_alpha() {
        let frame = Frame {
            width: 2,
            height: 1,
            rgb: vec![[0.25; 3], [0.0; 3]],
            alpha: vec![0.5, 0.0],
        };
        let display = Display {
            curve: ToneCurve::Clamp,
            scale: 1.0,
        };
        let png = encode(&frame, ImageFormat::Png, 90, display, true).unwrap();
        let img = image::load_from_memory(&png).unwrap().to_rgba8();
        // Straight colour 0.5 → sRGB code 188; alpha 0.5 → 128.
        assert_eq!(img.get_pixel(0, 0).0, [188, 188, 188, 128]);
        assert_eq!(img.get_pixel(1, 0).0[3], 0);
    }

    #[test]
    fn jpeg_round_trips_within_its_quality() {
        let (w, h) = (64u32, 48u32);
        let rgb: Vec<u8> = (0..w * h)
            .flat_map(|i| {
                let (x, y) = (i % w, i / w);
                [(x * 4) as u8, (y * 5) as u8, 128]
            })
            .collect();
        let jpeg = encode_srgb8(&rgb, w, h, 3, ImageFormat::Jpeg, 95).unwrap();
        assert_eq!(&jpeg[..2], &[0xFF, 0xD8]);
        let back = image::load_from_memory(&jpeg).unwrap().to_rgb8();
        assert_eq!((back.width(), back.height()), (w, h));
        let worst = back
            .as_raw()
            .iter()
            .zip(&rgb)
            .map(|(a, b)| a.abs_diff(*b))
            .max()
            .unwrap();
        assert!(worst <= 12, "largest difference {worst} codes");
    }
}
