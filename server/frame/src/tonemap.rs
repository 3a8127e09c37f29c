//! From linear radiance to display values: exposure, then a tone curve, then sRGB.
//!
//! * **Exposure.** With auto exposure (the default of the filmic curve), the frame's key is the
//!   geometric mean of the luminance `Y = 0.2126 R + 0.7152 G + 0.0722 B` of the pixels a surface
//!   covers, weighted by their coverage, over those with `Y > 0` (back faces and unlit pixels carry
//!   no information about exposure); the background does not count, so the environment behind the
//!   scene does not darken it. The key is mapped to middle grey 0.18, and `exposure_ev` offsets that
//!   in stops: `scale = 0.18 / key · 2^ev`. Without auto exposure, `scale = 2^ev`.
//! * **Filmic curve**: AgX's base look (Troy Sobotka's AgX, as in Blender 4): an inset matrix, a
//!   log2 encoding of 16.5 stops around middle grey (−10 to +6.5), a sigmoid (a sixth-order
//!   polynomial fit), the inverse matrix, and a 2.2 power back to linear, then the sRGB curve.
//!   Middle grey lands at sRGB code 128, highlights roll off to white about 6.5 stops above the key
//!   instead of clipping, and saturated lights desaturate towards white as film does.
//! * **Clamp**: `clip(scale · radiance)` through the sRGB curve, the tone mapping of earlier
//!   versions.
//!
//! The GPU's tone mapper (gpu/shaders/display.wgsl) evaluates the same definitions with the
//! constants below passed in, and tests hold the two within one code.

use protocol::api::ToneCurve;
use rayon::prelude::*;

use crate::raster::Frame;

#[cfg(target_arch = "x86_64")]
mod lanes;

/// Rec. 709 luminance weights of linear RGB.
pub const LUMINANCE: [f32; 3] = [0.2126, 0.7152, 0.0722];

/// Middle grey: where auto exposure puts the frame's key.
pub const MIDDLE_GREY: f32 = 0.18;

/// AgX's inset matrix (rows), applied to linear RGB before the log encoding.
pub const AGX_INSET: [[f32; 3]; 3] = [
    [0.842_479_06, 0.078_433_6, 0.079_223_745],
    [0.042_328_242, 0.878_468_6, 0.079_166_13],
    [0.042_375_655, 0.078_433_6, 0.879_143],
];

/// The log encoding's range, stops: middle grey −10 and +6.5.
pub const AGX_MIN_EV: f32 = -12.473_931;
/// See [`AGX_MIN_EV`].
pub const AGX_MAX_EV: f32 = 4.026_069;

/// The sigmoid's polynomial on the encoded value `t ∈ [0, 1]`, coefficients of `t⁶` down to `t⁰`.
pub const AGX_SIGMOID: [f32; 7] = [15.5, -40.14, 31.96, -6.868, 0.4298, 0.1191, -0.00232];

/// The outset matrix: the inverse of [`AGX_INSET`] (rows).
pub fn agx_outset() -> [[f32; 3]; 3] {
    static OUTSET: std::sync::OnceLock<[[f32; 3]; 3]> = std::sync::OnceLock::new();
    *OUTSET.get_or_init(|| {
        let m = glam::DMat3::from_cols_array_2d(&AGX_INSET.map(|r| r.map(f64::from))).transpose();
        let inv = m.inverse().transpose().to_cols_array_2d();
        inv.map(|r| r.map(|x| x as f32))
    })
}

fn mul(m: &[[f32; 3]; 3], v: [f32; 3]) -> [f32; 3] {
    std::array::from_fn(|r| m[r][0] * v[0] + m[r][1] * v[1] + m[r][2] * v[2])
}

/// The sigmoid of one encoded channel value, `x` after the inset matrix.
fn agx_sigmoid(x: f32) -> f32 {
    let t = ((x.max(1e-10).log2() - AGX_MIN_EV) / (AGX_MAX_EV - AGX_MIN_EV)).clamp(0.0, 1.0);
    AGX_SIGMOID.iter().fold(0.0, |acc, &c| acc * t + c)
}

/// AgX of exposed linear RGB, exactly: display-referred linear RGB in [0, 1] (before the sRGB
/// curve). The definition the lookup tables and the GPU are tested against.
pub fn agx(rgb: [f32; 3]) -> [f32; 3] {
    let s = mul(&AGX_INSET, rgb).map(agx_sigmoid);
    mul(&agx_outset(), s).map(|v| v.clamp(0.0, 1.0).powf(2.2))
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

/// An 8-bit code of a display value in [0, 1], rounded to nearest.
fn code(x: f32) -> u8 {
    (srgb_encode(x) * 255.0 + 0.5) as u8
}

/// Entries of the sRGB lookup table over linear [0, 1] (clamp curve).
const SRGB_LUT_SIZE: usize = 1 << 16;

/// 8-bit sRGB codes of linear values `i / (SRGB_LUT_SIZE − 1)`. The step is fine enough that the
/// table's code differs from the exact curve's by at most one (tested).
fn srgb_lut() -> &'static [u8; SRGB_LUT_SIZE] {
    static LUT: std::sync::OnceLock<Box<[u8; SRGB_LUT_SIZE]>> = std::sync::OnceLock::new();
    LUT.get_or_init(|| {
        let mut t = Box::new([0u8; SRGB_LUT_SIZE]);
        for (i, v) in t.iter_mut().enumerate() {
            *v = code(i as f32 / (SRGB_LUT_SIZE - 1) as f32);
        }
        t
    })
}

/// `log2(1 + t)` for `t ∈ [0, 1)`: a degree-6 least-squares polynomial on Chebyshev nodes, without a
/// constant term (exact at powers of two), within 2.5e-6.
const LOG2_MANTISSA: [f32; 6] = [
    1.442_534_8,
    -0.718_033_6,
    0.457_158_12,
    -0.277_341_65,
    0.121_472_95,
    -0.025_792_345,
];

/// `log2(x)` of a positive normal float: its exponent plus [`LOG2_MANTISSA`] of its mantissa.
#[inline(always)]
fn log2_polynomial(x: f32) -> f32 {
    let bits = x.to_bits();
    let exponent = ((bits >> 23) & 0xff) as i32 - 127;
    let t = f32::from_bits((bits & 0x7f_ffff) | 0x3f80_0000) - 1.0;
    let c = LOG2_MANTISSA;
    let p = (((((c[5] * t + c[4]) * t + c[3]) * t + c[2]) * t + c[1]) * t + c[0]) * t;
    exponent as f32 + p
}

/// The served sigmoid of one inset channel value: [`agx_sigmoid`] with [`log2_polynomial`].
#[inline(always)]
fn agx_sigmoid_served(x: f32) -> f32 {
    let t = ((log2_polynomial(x.max(1e-10)) - AGX_MIN_EV) * (1.0 / (AGX_MAX_EV - AGX_MIN_EV)))
        .clamp(0.0, 1.0);
    let c = AGX_SIGMOID;
    (((((c[0] * t + c[1]) * t + c[2]) * t + c[3]) * t + c[4]) * t + c[5]) * t + c[6]
}

/// Entries of the table from AgX's outset value (display-referred, before the 2.2 power) to codes.
const DISPLAY_LUT_SIZE: usize = 4096;

fn display_lut() -> &'static [u8; DISPLAY_LUT_SIZE + 1] {
    static LUT: std::sync::OnceLock<Box<[u8; DISPLAY_LUT_SIZE + 1]>> = std::sync::OnceLock::new();
    LUT.get_or_init(|| {
        let mut t = Box::new([0u8; DISPLAY_LUT_SIZE + 1]);
        for (i, v) in t.iter_mut().enumerate() {
            *v = code((i as f32 / DISPLAY_LUT_SIZE as f32).powf(2.2));
        }
        t
    })
}

/// The frame's key (see the module docs): `None` when no covered pixel has positive luminance.
pub fn frame_key(frame: &Frame) -> Option<f32> {
    let (weight, sum) = frame
        .rgb
        .par_chunks(8192)
        .zip(frame.alpha.par_chunks(8192))
        .map(|(rgb, alpha)| {
            #[cfg(target_arch = "x86_64")]
            let (weight, sum, done) = lanes::key_sums(lanes::InstructionSet::best(), rgb, alpha);
            #[cfg(not(target_arch = "x86_64"))]
            let (weight, sum, done) = (0.0, 0.0, 0);
            let (tail_weight, tail_sum) = key_sums_scalar(&rgb[done..], &alpha[done..]);
            (weight + tail_weight, sum + tail_sum)
        })
        .reduce(|| (0.0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1));
    (weight > 0.0).then(|| (sum / weight).exp2() as f32)
}

/// The key's sums `(Σ a, Σ a · log2(Y / a))` over the pixels with coverage `a > 0` and a finite
/// luminance `Y > 0`, one pixel at a time (the reference of the vector kernels, and their tail).
fn key_sums_scalar(rgb: &[[f32; 3]], alpha: &[f32]) -> (f64, f64) {
    let (mut weight, mut sum) = (0f64, 0f64);
    for (p, &a) in rgb.iter().zip(alpha) {
        let y = LUMINANCE[0] * p[0] + LUMINANCE[1] * p[1] + LUMINANCE[2] * p[2];
        if a > 0.0 && y > 0.0 && y.is_finite() {
            weight += a as f64;
            sum += a as f64 * log2_polynomial((y / a).max(f32::MIN_POSITIVE)) as f64;
        }
    }
    (weight, sum)
}

/// The exposure multiplier for `frame` (before compositing the background) under `curve` with
/// `auto` exposure and an offset of `exposure_ev` stops.
pub fn exposure_scale(frame: &Frame, auto: bool, exposure_ev: f32) -> f32 {
    let offset = 2f32.powf(exposure_ev);
    if !auto {
        return offset;
    }
    match frame_key(frame) {
        Some(key) => MIDDLE_GREY / key * offset,
        None => offset,
    }
}

/// Display settings of one frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Display {
    /// The curve.
    pub curve: ToneCurve,
    /// Radiance is multiplied by this first.
    pub scale: f32,
}

impl Display {
    /// The display codes of linear radiance `rgb` (not premultiplied), as served.
    #[inline(always)]
    fn codes(&self, rgb: [f32; 3]) -> [u8; 3] {
        match self.curve {
            ToneCurve::Clamp => {
                let lut = srgb_lut();
                let k = self.scale * (SRGB_LUT_SIZE - 1) as f32;
                // NaN and negatives map to 0, values above 1 clip to white.
                rgb.map(|v| lut[(v * k + 0.5).clamp(0.0, (SRGB_LUT_SIZE - 1) as f32) as usize])
            }
            ToneCurve::Filmic => {
                let lut = display_lut();
                let exposed = rgb.map(|v| v * self.scale);
                let s = mul(&AGX_INSET, exposed).map(agx_sigmoid_served);
                mul(&agx_outset(), s).map(|v| {
                    lut[(v * DISPLAY_LUT_SIZE as f32 + 0.5).clamp(0.0, DISPLAY_LUT_SIZE as f32)
                        as usize]
                })
            }
        }
    }

    /// The exact code of `rgb` (no tables): the reference the tables are held to.
    pub fn codes_exact(&self, rgb: [f32; 3]) -> [u8; 3] {
        let exposed = rgb.map(|v| v * self.scale);
        match self.curve {
            ToneCurve::Clamp => exposed.map(code),
            ToneCurve::Filmic => agx(exposed).map(code),
        }
    }

    /// 8-bit sRGB rows of `frame`: RGB, or with `alpha` RGBA with straight (not premultiplied)
    /// colour, rows in parallel.
    pub fn to_srgb8(&self, frame: &Frame, alpha: bool) -> Vec<u8> {
        let channels = if alpha { 4 } else { 3 };
        let mut out = vec![0u8; frame.rgb.len() * channels];
        out.par_chunks_mut(channels * 4096)
            .zip(frame.rgb.par_chunks(4096))
            .zip(frame.alpha.par_chunks(4096))
            .for_each(|((o, px), a)| {
                let straight = |p: &[f32; 3], a: f32| {
                    if !alpha {
                        *p
                    } else if a > 0.0 {
                        p.map(|v| v / a)
                    } else {
                        [0.0; 3]
                    }
                };
                #[cfg(target_arch = "x86_64")]
                let done = {
                    let curve = match self.curve {
                        ToneCurve::Filmic => lanes::Curve::Filmic(&display_lut()[..]),
                        ToneCurve::Clamp => lanes::Curve::Clamp(&srgb_lut()[..]),
                    };
                    let set = lanes::InstructionSet::best();
                    let pixels = lanes::Pixels {
                        rgb: px,
                        alpha: a,
                        straight: alpha,
                    };
                    lanes::codes_row(set, curve, self.scale, pixels, o, channels)
                };
                #[cfg(not(target_arch = "x86_64"))]
                let done = 0;
                for i in done..px.len() {
                    let o = &mut o[i * channels..][..channels];
                    o[..3].copy_from_slice(&self.codes(straight(&px[i], a[i])));
                }
                if alpha {
                    for (o, &a) in o.chunks_exact_mut(4).zip(a) {
                        o[3] = (a.clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
                    }
                }
            });
        out
    }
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
    fn the_outset_inverts_the_inset() {
        let o = agx_outset();
        for r in 0..3 {
            for c in 0..3 {
                let x: f32 = (0..3).map(|k| o[r][k] * AGX_INSET[k][c]).sum();
                assert!((x - if r == c { 1.0 } else { 0.0 }).abs() < 1e-6);
            }
        }
    }

    #[test]
    fn agx_puts_middle_grey_mid_scale_and_rolls_highlights_off() {
        let grey = Display {
            curve: ToneCurve::Filmic,
            scale: 1.0,
        };
        assert_eq!(grey.codes_exact([MIDDLE_GREY; 3]), [128; 3]);
        // Monotonic, black at black, white only far above the key.
        let mut last = 0u8;
        for i in 0..400 {
            let x = MIDDLE_GREY * 2f32.powf(-12.0 + i as f32 * 0.05);
            let c = grey.codes_exact([x; 3])[0];
            assert!(c >= last, "{x}: {c} after {last}");
            last = c;
        }
        assert!(grey.codes_exact([0.0; 3])[0] <= 1);
        assert!(grey.codes_exact([MIDDLE_GREY * 2f32.powf(4.0); 3])[0] < 250);
        assert!(grey.codes_exact([MIDDLE_GREY * 2f32.powf(7.0); 3])[0] >= 254);
        // A saturated bright red light desaturates towards white, as film does, instead of
        // clipping to a flat primary.
        let red = grey.codes_exact([20.0, 0.5, 0.5]);
        assert!(red[1] > 150 && red[0] > red[1], "{red:?}");
        let clamp = Display {
            curve: ToneCurve::Clamp,
            scale: 1.0,
        };
        assert!(clamp.codes_exact([20.0, 0.5, 0.5])[1] < 190);
    }

    #[test]
    fn the_tables_are_within_one_code_of_the_curves() {
        for curve in [ToneCurve::Filmic, ToneCurve::Clamp] {
            for scale in [1.0, 0.37] {
                let d = Display { curve, scale };
                let mut state = 3u32;
                for i in 0..60_000 {
                    state = state.wrapping_mul(1664525).wrapping_add(1013904223);
                    let r = (state >> 8) as f32 / (1 << 24) as f32;
                    // Log-spread intensities from 2⁻¹⁶ to 2⁸, and a few special values.
                    let x = 2f32.powf(-16.0 + 24.0 * r);
                    let rgb = match i % 4 {
                        0 => [x; 3],
                        1 => [x, x * 0.3, x * 0.01],
                        2 => [0.0, x, f32::NAN],
                        _ => [x * 0.5, -x, x * 2.0],
                    };
                    let rgb = rgb.map(|v| if v.is_nan() { 0.0 } else { v.max(0.0) });
                    let (fast, exact) = (d.codes(rgb), d.codes_exact(rgb));
                    for c in 0..3 {
                        assert!(
                            fast[c].abs_diff(exact[c]) <= 1,
                            "{curve:?} {rgb:?}: {fast:?} vs {exact:?}"
                        );
                    }
                }
            }
        }
    }

    /// Radiance for the kernel tests: log-spread values from 2⁻²⁰ to 2¹⁰, tinted, with zeros,
    /// NaN, infinities and negatives among them; coverage 0, 1, fractional, NaN.
    fn hostile_pixels(count: usize) -> (Vec<[f32; 3]>, Vec<f32>) {
        let mut state = 5u32;
        let mut r = || {
            state = state.wrapping_mul(1664525).wrapping_add(1013904223);
            (state >> 8) as f32 / (1 << 24) as f32
        };
        let mut rgb = Vec::with_capacity(count);
        let mut alpha = Vec::with_capacity(count);
        for i in 0..count {
            let x = 2f32.powf(-20.0 + 30.0 * r());
            rgb.push(match i % 11 {
                0 => [0.0; 3],
                1 => [f32::NAN, x, x],
                2 => [f32::INFINITY, x, 0.1 * x],
                3 => [-x, x, x],
                _ => [x, x * r(), x * r()],
            });
            alpha.push(match i % 7 {
                0 => 0.0,
                1 => 1.0,
                2 => f32::NAN,
                _ => r(),
            });
        }
        (rgb, alpha)
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn every_vector_kernel_gives_the_scalar_codes_bit_for_bit() {
        // An odd count, so that each kernel leaves a tail, and runs that start mid-frame.
        let (rgb, alpha) = hostile_pixels(20_011);
        for set in lanes::InstructionSet::supported() {
            for curve in [ToneCurve::Filmic, ToneCurve::Clamp] {
                for scale in [0.73, 12.0] {
                    let d = Display { curve, scale };
                    for straight in [false, true] {
                        let channels = if straight { 4 } else { 3 };
                        let mut out = vec![0u8; rgb.len() * channels];
                        let table = match curve {
                            ToneCurve::Filmic => lanes::Curve::Filmic(&display_lut()[..]),
                            ToneCurve::Clamp => lanes::Curve::Clamp(&srgb_lut()[..]),
                        };
                        let (px, a) = (&rgb[3..], &alpha[3..]);
                        let pixels = lanes::Pixels {
                            rgb: px,
                            alpha: a,
                            straight,
                        };
                        let done = lanes::codes_row(
                            set,
                            table,
                            scale,
                            pixels,
                            &mut out[3 * channels..],
                            channels,
                        );
                        assert!(done + 16 > px.len() && done > 0, "{set:?}: {done}");
                        for (i, (p, &a)) in px.iter().zip(a).take(done).enumerate() {
                            let p = match straight {
                                false => *p,
                                true if a > 0.0 => p.map(|v| v / a),
                                true => [0.0; 3],
                            };
                            let at = (3 + i) * channels;
                            assert_eq!(
                                out[at..at + 3],
                                d.codes(p),
                                "{set:?} {curve:?} {scale} {straight}: pixel {i} {p:?}"
                            );
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn rows_are_within_one_code_of_the_exact_curves() {
        // Through the row function, with and without alpha, tails included.
        let d = Display {
            curve: ToneCurve::Filmic,
            scale: 0.73,
        };
        let frame = Frame {
            width: 7,
            height: 3,
            rgb: (0..21).map(|i| [0.01 * i as f32, 0.3, 2.0]).collect(),
            alpha: (0..21).map(|i| (i % 4) as f32 / 3.0).collect(),
        };
        for alpha in [false, true] {
            let bytes = d.to_srgb8(&frame, alpha);
            let n = if alpha { 4 } else { 3 };
            for (i, (p, &a)) in frame.rgb.iter().zip(&frame.alpha).enumerate() {
                let straight = if !alpha {
                    *p
                } else if a > 0.0 {
                    p.map(|v| v / a)
                } else {
                    [0.0; 3]
                };
                let want = d.codes_exact(straight);
                for c in 0..3 {
                    assert!(bytes[i * n + c].abs_diff(want[c]) <= 1, "{i} {alpha}");
                }
            }
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn every_vector_key_agrees_with_the_scalar_sums() {
        let (rgb, alpha) = hostile_pixels(20_011);
        let (weight, sum) = key_sums_scalar(&rgb, &alpha);
        assert!(weight > 1000.0);
        for set in lanes::InstructionSet::supported() {
            let (w, s, done) = lanes::key_sums(set, &rgb, &alpha);
            let (tw, ts) = key_sums_scalar(&rgb[done..], &alpha[done..]);
            assert!(done + 16 > rgb.len(), "{set:?}");
            assert!(((w + tw) - weight).abs() <= 1e-6 * weight, "{set:?}");
            assert!(
                ((s + ts) - sum).abs() <= 1e-6 * sum.abs(),
                "{set:?}: {} vs {sum}",
                s + ts
            );
        }
    }

    #[test]
    fn log2_polynomial_is_accurate() {
        for i in 0..10_000 {
            let x = 2f32.powf(-30.0 + i as f32 * 0.006_1);
            assert!((log2_polynomial(x) - x.log2()).abs() < 5e-6, "{x}");
        }
    }

    #[test]
    fn the_key_is_the_covered_pixels_log_average() {
        // Two covered pixels of luminance 0.5 and 2 (key 1), one half-covered pixel of straight
        // luminance 4 (premultiplied 2), one uncovered bright pixel and one black covered pixel,
        // neither of which counts.
        let frame = Frame {
            width: 5,
            height: 1,
            rgb: vec![[0.5; 3], [2.0; 3], [2.0; 3], [100.0; 3], [0.0; 3]],
            alpha: vec![1.0, 1.0, 0.5, 0.0, 1.0],
        };
        let key = frame_key(&frame).unwrap();
        // log2 average: (−1 + 1 + 0.5·2) / 2.5 = 0.4.
        assert!((key - 2f32.powf(0.4)).abs() < 1e-5, "{key}");
        assert!((exposure_scale(&frame, true, 1.0) - MIDDLE_GREY / key * 2.0).abs() < 1e-5);
        assert_eq!(exposure_scale(&frame, false, 1.0), 2.0);
        // Scaling the radiance does not change the exposed frame.
        let brighter = Frame {
            rgb: frame.rgb.iter().map(|p| p.map(|v| v * 8.0)).collect(),
            ..frame.clone()
        };
        let k = exposure_scale(&brighter, true, 0.0) * 8.0 / exposure_scale(&frame, true, 0.0);
        assert!((k - 1.0).abs() < 1e-5);
    }
}
