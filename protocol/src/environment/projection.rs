//! Area-correct projection of a lat-long environment onto the cubemap, fast enough to redo on every
//! rotation.
//!
//! A texel's radiance is the solid-angle mean of the bilinear lat-long image over the texel,
//! estimated from `k × k` stratified samples of the texel weighted by the solid-angle density
//! ([`LatLongImage::to_cubemap_supersampled`] computes exactly that, one direction at a time). The
//! samples' image coordinates depend on the layout and the image size only, and a rotation about +Y
//! shifts them all by the same `u` (see the `environment` module docs). So [`CubemapSampling`]
//! computes every sample's position and weight once, and a projection under any rotation is one
//! bilinear lookup per sample, without trigonometry; an exposure change scales the result.

use super::{EnvironmentTransform, LatLongImage};
use crate::cubemap::{CubemapLayout, HaarCubemap};

/// One sample of a texel: image column coordinate at rotation 0 (`x = u·W − ½`, texel `i` centred at
/// `x = i`), where the row above it starts in the [`PaddedImage`], its weight towards the row
/// below, and its solid-angle weight.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Sample {
    x: f32,
    row_start: u32,
    fy: f32,
    weight: f32,
}

/// A lat-long image laid out for sampling: each row as RGBA texels `W − 1, 0, 1, …, W − 1, 0, 1, …,
/// W − 1, 0` (`2W + 2` entries), so that the bilinear lookup at any `x ∈ [−1, 2W)` (two turns) reads
/// entries `⌊x⌋ + 1` and `⌊x⌋ + 2`, without wrapping.
#[derive(Clone, Debug, PartialEq)]
pub struct PaddedImage {
    width: u32,
    height: u32,
    rows: Vec<[f32; 4]>,
}

impl PaddedImage {
    /// The padded copy of `image`.
    pub fn new(image: &LatLongImage) -> Self {
        let w = image.width as usize;
        let mut rows = Vec::with_capacity((2 * w + 2) * image.height as usize);
        for row in image.texels.chunks_exact(w) {
            let turn = row[w - 1..].iter().chain(row).chain(row).chain(&row[..1]);
            rows.extend(turn.map(|p| [p[0], p[1], p[2], 0.0]));
        }
        Self {
            width: image.width,
            height: image.height,
            rows,
        }
    }

    /// Bytes held.
    pub fn bytes(&self) -> usize {
        self.rows.len() * 16
    }

    /// The image's `(width, height)`.
    pub fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }
}

/// The sample positions and weights of every texel of a layout, for images of one size.
#[derive(Clone, Debug, PartialEq)]
pub struct CubemapSampling {
    layout: CubemapLayout,
    width: u32,
    height: u32,
    /// Samples per texel side.
    k: u32,
    /// `k²` samples per texel, in texel order.
    samples: Vec<Sample>,
    /// Per texel, `1 / Σ weights`.
    inverse_weight: Vec<f64>,
}

/// Samples per texel side for an image `width` wide: every image texel sampled about twice along
/// each axis (a cube face spans a quarter of the image's width), 2 to 64.
pub fn samples_per_side(layout: CubemapLayout, width: u32) -> u32 {
    ((2 * width).div_ceil(4 * layout.resolution())).clamp(2, 64)
}

impl CubemapSampling {
    /// Samples for `width × height` images, `k` per texel side (0: [`samples_per_side`]).
    pub fn new(layout: CubemapLayout, width: u32, height: u32, k: u32) -> Self {
        assert!(
            width >= 1 && height >= 2,
            "a lat-long image is at least 1×2"
        );
        let k = if k == 0 {
            samples_per_side(layout, width)
        } else {
            k
        };
        let texels = layout.texel_count();
        let per_texel = (k * k) as usize;
        let mut samples = Vec::with_capacity(texels * per_texel);
        let mut inverse_weight = Vec::with_capacity(texels);
        for t in 0..texels {
            let (face, s, tt) = layout.texel_coords(t);
            let mut total = 0f64;
            for sy in 0..k {
                for sx in 0..k {
                    let (a, b) = layout.face_coords(
                        s,
                        tt,
                        (sx as f64 + 0.5) / k as f64,
                        (sy as f64 + 0.5) / k as f64,
                    );
                    let weight = CubemapLayout::solid_angle_density(a, b);
                    let d = face.direction(a, b);
                    let d = glam::Vec3::new(d[0] as f32, d[1] as f32, d[2] as f32).normalize();
                    let (u, v) = LatLongImage::direction_to_uv(d, 0.0);
                    // As LatLongImage::sample_uv places texels.
                    let y = (v * (height - 1) as f64).clamp(0.0, (height - 1) as f64);
                    let row = (y.floor() as u32).min(height - 2);
                    samples.push(Sample {
                        x: (u * width as f64 - 0.5) as f32,
                        row_start: row * (2 * width + 2),
                        fy: (y - row as f64) as f32,
                        weight: weight as f32,
                    });
                    total += weight as f32 as f64;
                }
            }
            inverse_weight.push(1.0 / total);
        }
        Self {
            layout,
            width,
            height,
            k,
            samples,
            inverse_weight,
        }
    }

    /// The layout.
    pub fn layout(&self) -> CubemapLayout {
        self.layout
    }

    /// The image size it samples, `(width, height)`.
    pub fn image_size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// Samples per texel side.
    pub fn samples_per_side(&self) -> u32 {
        self.k
    }

    /// Bytes held.
    pub fn bytes(&self) -> usize {
        self.samples.len() * std::mem::size_of::<Sample>() + self.inverse_weight.len() * 8
    }

    /// Projects `image` under `transform`: each texel's weighted mean of its samples of the rotated
    /// image, times `2^exposure_ev`. Splits the texels over the available cores.
    pub fn project(&self, image: &PaddedImage, transform: EnvironmentTransform) -> HaarCubemap {
        assert_eq!(
            (image.width, image.height),
            (self.width, self.height),
            "sampling made for another image size"
        );
        let w = self.width as usize;
        // u of the image = u of the direction + rotation / 360.
        let shift = ((transform.rotation_deg as f64 / 360.0).rem_euclid(1.0) * w as f64) as f32;
        let scale = 2f64.powf(transform.exposure_ev as f64);
        let per_texel = (self.k * self.k) as usize;
        let padded = &image.rows;
        assert_eq!(padded.len(), (2 * w + 2) * self.height as usize);
        let project_texel = |t: usize| -> [f32; 3] {
            let mut acc = [0f32; 4];
            for s in &self.samples[t * per_texel..][..per_texel] {
                // x + 1 ∈ [½, 2W + 1): truncation is the floor (f32::floor is a libm call on
                // baseline x86-64) plus one, the padded row's entry for ⌊x⌋.
                let x = s.x + shift + 1.0;
                let xi = x as u32;
                let fx = x - xi as f32;
                let top = (s.row_start + xi.min(2 * w as u32)) as usize;
                let bottom = top + 2 * w + 2;
                debug_assert!(bottom + 1 < padded.len());
                // SAFETY: `row_start` is at most (H − 2)(2W + 2) (`new`) and the in-row index at most
                // 2W, and the padded image holds H rows of 2W + 2 (checked above), so
                // bottom + 1 < (2W + 2)·H.
                let (a, b, c, d) = unsafe {
                    (
                        *padded.get_unchecked(top),
                        *padded.get_unchecked(top + 1),
                        *padded.get_unchecked(bottom),
                        *padded.get_unchecked(bottom + 1),
                    )
                };
                for ch in 0..4 {
                    let upper = a[ch] + (b[ch] - a[ch]) * fx;
                    let lower = c[ch] + (d[ch] - c[ch]) * fx;
                    acc[ch] += s.weight * (upper + (lower - upper) * s.fy);
                }
            }
            let k = self.inverse_weight[t] * scale;
            [acc[0], acc[1], acc[2]].map(|a| (a as f64 * k) as f32)
        };
        let count = self.layout.texel_count();
        let threads = std::thread::available_parallelism()
            .map_or(1, |n| n.get())
            .min(8);
        let mut out = vec![[0f32; 3]; count];
        if threads <= 1 || count * per_texel < 1 << 15 {
            for (t, o) in out.iter_mut().enumerate() {
                *o = project_texel(t);
            }
        } else {
            // Small chunks handed out in turn to this thread and `threads − 1` helpers, so that a
            // core that starts late or runs slow (a busy or descheduled one) takes fewer.
            const CHUNK: usize = 256;
            let next = std::sync::atomic::AtomicUsize::new(0);
            let chunks: Vec<std::sync::Mutex<&mut [[f32; 3]]>> =
                out.chunks_mut(CHUNK).map(std::sync::Mutex::new).collect();
            let work = || loop {
                let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let Some(chunk) = chunks.get(k) else { break };
                let mut chunk = chunk.lock().unwrap();
                for (j, o) in chunk.iter_mut().enumerate() {
                    *o = project_texel(k * CHUNK + j);
                }
            };
            std::thread::scope(|scope| {
                for _ in 1..threads {
                    scope.spawn(work);
                }
                work();
            });
        }
        HaarCubemap {
            layout: self.layout,
            texels: out,
        }
    }
}
