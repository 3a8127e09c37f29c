//! Loading latitude-longitude environment maps from OpenEXR and Radiance HDR files.

use std::path::Path;

use protocol::LatLongImage;

/// Why an environment map could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum EnvironmentError {
    /// The file could not be read or decoded.
    #[error("cannot decode environment {path}: {message}")]
    Decode { path: String, message: String },
    /// Not a 2:1 lat-long image of a usable size.
    #[error(
        "environment {path} is {width}x{height}: expected a 2:1 lat-long image, 8x4 to 16384x8192"
    )]
    Shape {
        path: String,
        width: u32,
        height: u32,
    },
    /// The extension is neither `.exr` nor `.hdr`.
    #[error("environment {0}: unsupported format (expected .exr or .hdr)")]
    Format(String),
    /// A NaN or infinite texel.
    #[error("environment {path}: texel ({x}, {y}) is not finite")]
    NonFinite { path: String, x: u32, y: u32 },
}

/// A decoded environment and what loading had to repair.
#[derive(Debug, Clone)]
pub struct LoadedEnvironment {
    /// The radiance image, all texels finite and non-negative.
    pub image: LatLongImage,
    /// Texels that had at least one negative channel and were clamped to zero.
    pub clamped_texels: usize,
}

/// Which file format an environment is in, from its name or its first bytes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EnvironmentFormat {
    /// OpenEXR.
    Exr,
    /// Radiance RGBE.
    Hdr,
}

impl EnvironmentFormat {
    /// Sniffs the magic number.
    pub fn sniff(bytes: &[u8]) -> Option<Self> {
        if bytes.starts_with(&[0x76, 0x2f, 0x31, 0x01]) {
            Some(Self::Exr)
        } else if bytes.starts_with(b"#?") {
            Some(Self::Hdr)
        } else {
            None
        }
    }
}

/// Loads an environment file (`.exr` or `.hdr`), clamping negative texels to zero with a warning.
pub fn load_environment(path: &Path) -> Result<LoadedEnvironment, EnvironmentError> {
    let name = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|e| EnvironmentError::Decode {
        path: name.clone(),
        message: e.to_string(),
    })?;
    decode_environment(&bytes, &name)
}

/// Decodes environment bytes; `name` is used in messages only.
pub fn decode_environment(bytes: &[u8], name: &str) -> Result<LoadedEnvironment, EnvironmentError> {
    let decode_err = |message: String| EnvironmentError::Decode {
        path: name.to_string(),
        message,
    };
    let shape_err = |(width, height): (u32, u32)| EnvironmentError::Shape {
        path: name.to_string(),
        width,
        height,
    };
    // The size is checked from the file's header before any texel is decoded: a forged size must
    // not make the decoder allocate (found by fuzz/, environment: 100 GB for a 2 KB upload).
    let (width, height, mut texels) = match EnvironmentFormat::sniff(bytes) {
        Some(EnvironmentFormat::Exr) => {
            let meta = exr::meta::MetaData::read_from_buffered(std::io::Cursor::new(bytes), false)
                .map_err(|e| decode_err(e.to_string()))?;
            for header in &meta.headers {
                let size = header.layer_size;
                let size = (
                    u32::try_from(size.width()).unwrap_or(u32::MAX),
                    u32::try_from(size.height()).unwrap_or(u32::MAX),
                );
                if !is_lat_long_shape(size.0, size.1) {
                    return Err(shape_err(size));
                }
            }
            decode_exr(bytes).map_err(decode_err)?
        }
        Some(EnvironmentFormat::Hdr) => {
            let mut reader = image::ImageReader::with_format(
                std::io::Cursor::new(bytes),
                image::ImageFormat::Hdr,
            );
            let mut limits = image::Limits::default();
            limits.max_image_width = Some(2 * MAX_ENVIRONMENT_HEIGHT);
            limits.max_image_height = Some(MAX_ENVIRONMENT_HEIGHT);
            reader.limits(limits);
            let img = reader
                .decode()
                .map_err(|e| decode_err(e.to_string()))?
                .into_rgb32f();
            let (w, h) = img.dimensions();
            let texels = img.pixels().map(|p| p.0).collect();
            (w, h, texels)
        }
        None => return Err(EnvironmentError::Format(name.to_string())),
    };
    if !is_lat_long_shape(width, height) {
        return Err(shape_err((width, height)));
    }
    let mut clamped_texels = 0;
    for (i, t) in texels.iter_mut().enumerate() {
        if !t.iter().all(|v| v.is_finite()) {
            return Err(EnvironmentError::NonFinite {
                path: name.to_string(),
                x: i as u32 % width,
                y: i as u32 / width,
            });
        }
        if t.iter().any(|&v| v < 0.0) {
            clamped_texels += 1;
            for v in t.iter_mut() {
                *v = v.max(0.0);
            }
        }
    }
    if clamped_texels > 0 {
        tracing::warn!(
            environment = name,
            clamped_texels,
            "environment has texels with negative radiance; clamped to zero"
        );
    }
    Ok(LoadedEnvironment {
        image: LatLongImage {
            width,
            height,
            texels,
        },
        clamped_texels,
    })
}

/// The tallest environment accepted, texels (and twice that wide).
pub const MAX_ENVIRONMENT_HEIGHT: u32 = 8192;

/// Whether `width × height` is a lat-long map the service takes: twice as wide as tall, 4 to
/// [`MAX_ENVIRONMENT_HEIGHT`] texels tall.
fn is_lat_long_shape(width: u32, height: u32) -> bool {
    (4..=MAX_ENVIRONMENT_HEIGHT).contains(&height) && width == 2 * height
}

type Decoded = (u32, u32, Vec<[f32; 3]>);

fn decode_exr(bytes: &[u8]) -> Result<Decoded, String> {
    use exr::prelude::*;
    let image = read()
        .no_deep_data()
        .largest_resolution_level()
        .rgba_channels(
            |resolution, _| {
                let (w, h) = (resolution.width(), resolution.height());
                (w as u32, h as u32, vec![[0.0f32; 3]; w * h])
            },
            |(w, _, texels): &mut Decoded, pos, (r, g, b, _a): (f32, f32, f32, f32)| {
                texels[pos.y() * *w as usize + pos.x()] = [r, g, b];
            },
        )
        .first_valid_layer()
        .all_attributes()
        .from_buffered(std::io::Cursor::new(bytes))
        .map_err(|e| e.to_string())?;
    Ok(image.layer_data.channel_data.pixels)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refuses_unknown_bytes_and_truncation() {
        assert!(matches!(
            decode_environment(b"hello", "x"),
            Err(EnvironmentError::Format(_))
        ));
        let bytes = std::fs::read(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/assets/envs/sunset.exr"
        ))
        .unwrap();
        assert!(matches!(
            decode_environment(&bytes[..bytes.len() / 2], "half"),
            Err(EnvironmentError::Decode { .. })
        ));
    }

    #[test]
    fn bundled_exr_is_clamped_and_matches_reference_statistics() {
        let env = load_environment(Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/assets/envs/sunset.exr"
        )))
        .unwrap();
        assert_eq!((env.image.width, env.image.height), (512, 256));
        // The reference README counts 406 raw texels with a negative channel and a maximum of 801.
        assert_eq!(env.clamped_texels, 406);
        let max = env
            .image
            .texels
            .iter()
            .flat_map(|t| t.iter())
            .fold(0.0f32, |a, &b| a.max(b));
        assert!((max - 801.0).abs() < 1.0, "{max}");
        assert!(env.image.texels.iter().all(|t| t.iter().all(|&v| v >= 0.0)));
    }
}
