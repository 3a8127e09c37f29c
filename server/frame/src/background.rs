//! What shows behind the scene, composited under a frame's coverage: the environment at full
//! resolution, the environment as the kept lighting coefficients reconstruct it, black, or nothing.
//!
//! A pixel's background is the radiance arriving along the camera ray through its centre; the
//! frame's premultiplied radiance gets `(1 − coverage)` of it (`over` compositing). Lat-long lookups
//! follow [`protocol::LatLongImage::radiance`] (bilinear, Mitsuba's mapping), with `atan2` replaced by
//! a polynomial accurate to about 1e-5 rad (a thousandth of a texel of a 512-wide map), because the
//! background is looked up once per uncovered pixel of every frame.

use std::sync::Arc;

use glam::Vec3;
use protocol::camera::CameraFrame;
use protocol::{haar, Camera, CubemapLayout, LatLongImage, SparseLighting};
use rayon::prelude::*;

use crate::raster::Frame;

/// A frame's background.
#[derive(Clone, Debug)]
pub enum Backdrop {
    /// Nothing: coverage stays in the frame's alpha.
    Transparent,
    /// Black.
    Black,
    /// A lat-long environment, rotated about +Y and scaled (its exposure).
    Environment {
        /// The map.
        image: Arc<LatLongImage>,
        /// Rotation about +Y, degrees, as [`protocol::LatLongImage::radiance`] takes it.
        rotation_deg: f32,
        /// Radiance multiplier (`2^exposure_ev` of the lighting).
        scale: f32,
    },
    /// Cubemap texel radiance, shown texel by texel (the n-term approximation is constant over
    /// texels).
    Cubemap {
        /// Layout.
        layout: CubemapLayout,
        /// Radiance per texel.
        texels: Vec<[f32; 3]>,
    },
}

impl Backdrop {
    /// What `lighting`'s coefficients reconstruct on the cubemap (the inverse Haar transform).
    pub fn approximation(lighting: &SparseLighting) -> Self {
        let layout = CubemapLayout::new(lighting.resolution)
            .expect("validated lighting has a supported resolution");
        let texels = haar::inverse_cubemap(layout, &lighting.to_dense(layout));
        Self::Cubemap { layout, texels }
    }

    /// Whether pixels end up opaque.
    pub fn is_opaque(&self) -> bool {
        !matches!(self, Self::Transparent)
    }

    /// Radiance arriving from world direction `d` (any length), by the protocol's own lookups: the
    /// reference the compositing is tested against.
    pub fn radiance(&self, d: Vec3) -> [f32; 3] {
        match self {
            Self::Transparent | Self::Black => [0.0; 3],
            Self::Environment {
                image,
                rotation_deg,
                scale,
            } => image
                .radiance(d.normalize(), *rotation_deg)
                .map(|v| v * scale),
            Self::Cubemap { layout, texels } => texels[layout.texel_of_direction(d)],
        }
    }

    /// Adds the background under `frame`'s coverage (seen by `camera`, whose size is the frame's)
    /// and makes the frame opaque; a transparent backdrop leaves it as it is.
    pub fn composite(&self, frame: &mut Frame, camera: &Camera) {
        self.composite_with(frame, camera, None);
    }

    /// [`Backdrop::composite`], reusing the lookups of the last call through `cache` where the
    /// camera, the map and its rotation (or the cubemap's layout) are the same and a row's
    /// uncovered pixels too: the same frame, bit for bit. An exposure change or new cubemap
    /// texels (a lighting edit under the approximation backdrop) still hits.
    pub fn composite_cached(&self, frame: &mut Frame, camera: &Camera, cache: &mut BackdropCache) {
        self.composite_with(frame, camera, Some(cache));
    }

    fn composite_with(
        &self,
        frame: &mut Frame,
        camera: &Camera,
        cache: Option<&mut BackdropCache>,
    ) {
        if !self.is_opaque() {
            return;
        }
        let w = frame.width as usize;
        let key = match self {
            Self::Transparent => return,
            Self::Black => {
                // Nothing to add: black under the coverage.
                frame.alpha.fill(1.0);
                return;
            }
            Self::Environment {
                image,
                rotation_deg,
                ..
            } => BackdropKey {
                map: Arc::as_ptr(image) as usize,
                rotation: rotation_deg.to_bits(),
                camera: *camera,
            },
            Self::Cubemap { layout, .. } => BackdropKey {
                map: 0,
                rotation: layout.resolution(),
                camera: *camera,
            },
        };
        // Found once: every row's rays start from it.
        let view = camera.frame();
        let rows = frame
            .rgb
            .par_chunks_mut(w)
            .zip(frame.alpha.par_chunks_mut(w))
            .enumerate();
        let Some(cache) = cache else {
            rows.for_each_init(OpenRow::default, |open, (j, (rgb, alpha))| {
                self.find_row(camera, &view, j, alpha, open);
                self.add_row(open, rgb, alpha);
            });
            return;
        };
        let h = frame.height as usize;
        if cache.key.as_ref() != Some(&key) || cache.rows.len() != h {
            cache.key = None;
            cache.rows.resize_with(h, OpenRow::default);
            for row in &mut cache.rows {
                row.clear();
            }
        }
        let found = std::sync::atomic::AtomicU64::new(0);
        rows.zip(cache.rows.par_iter_mut())
            .for_each(|((j, (rgb, alpha)), open)| {
                if !open.fits(alpha) {
                    self.find_row(camera, &view, j, alpha, open);
                    found.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                }
                self.add_row(open, rgb, alpha);
            });
        cache.key = Some(key);
        cache.rows_found += found.into_inner();
    }

    /// Row `j`'s uncovered pixels (coverage below 1) into `open`: their columns and each one's
    /// background, unscaled radiance from the map or the cube texel.
    /// `view` is `camera`'s frame.
    fn find_row(
        &self,
        camera: &Camera,
        view: &CameraFrame,
        j: usize,
        alpha: &[f32],
        open: &mut OpenRow,
    ) {
        open.clear();
        open.set_open(alpha);
        let w = camera.width as usize;
        // Unscaled: the scale is applied as the row is added, so that an exposure change reuses it.
        let lookup = LatLongLookup::of(self).map(|l| LatLongLookup { scale: 1.0, ..l });
        let direction = row_rays(camera, view, j);
        let mut keep = |i: usize, radiance: [f32; 3], texel: u32| {
            if alpha[i] < 1.0 {
                open.columns.push(i as u32);
                match lookup {
                    Some(_) => open.radiance.push(radiance),
                    None => open.texels.push(texel),
                }
            }
        };
        // Four pixels at a time: their map coordinates or cube texels as one vector.
        #[cfg(not(target_arch = "x86_64"))]
        let start = 0;
        #[cfg(target_arch = "x86_64")]
        let start = {
            let quads = w / 4;
            for q in 0..quads {
                if alpha[4 * q..4 * q + 4].iter().all(|&a| a >= 1.0) {
                    continue;
                }
                let d: [Vec3; 4] = std::array::from_fn(|k| direction(4 * q + k));
                match (&lookup, self) {
                    (Some(l), _) => {
                        let rgb = sse::sample(l, &sse::uv(&d, l.shift));
                        for (k, &rgb) in rgb.iter().enumerate() {
                            keep(4 * q + k, rgb, 0);
                        }
                    }
                    (None, Self::Cubemap { layout, .. }) => {
                        let t = sse::cube_texels(&d, layout.resolution());
                        for (k, &t) in t.iter().enumerate() {
                            keep(4 * q + k, [0.0; 3], t);
                        }
                    }
                    _ => {}
                }
            }
            quads * 4
        };
        for i in start..w {
            if alpha[i] >= 1.0 {
                continue;
            }
            match (&lookup, self) {
                (Some(l), _) => keep(i, l.radiance(direction(i)), 0),
                (None, Self::Cubemap { layout, .. }) => {
                    keep(i, [0.0; 3], layout.texel_of_direction(direction(i)) as u32)
                }
                _ => {}
            }
        }
    }

    /// Adds `open`'s background under a row's coverage and makes the row opaque.
    fn add_row(&self, open: &OpenRow, rgb: &mut [[f32; 3]], alpha: &mut [f32]) {
        match self {
            Self::Environment { scale, .. } => {
                for (&i, radiance) in open.columns.iter().zip(&open.radiance) {
                    let i = i as usize;
                    let rest = 1.0 - alpha[i];
                    let bg = radiance.map(|v| v * scale);
                    for c in 0..3 {
                        rgb[i][c] += rest * bg[c];
                    }
                }
            }
            Self::Cubemap { texels, .. } => {
                for (&i, &t) in open.columns.iter().zip(&open.texels) {
                    let i = i as usize;
                    let rest = 1.0 - alpha[i];
                    let bg = texels[t as usize];
                    for c in 0..3 {
                        rgb[i][c] += rest * bg[c];
                    }
                }
            }
            Self::Black | Self::Transparent => {}
        }
        alpha.fill(1.0);
    }
}

impl Backdrop {
    /// For `relight bench latency`: the map lookups of every pixel of `camera`'s frame (their
    /// directions' `(u, v)` found first, outside the timing), one at a time and four lanes at a
    /// time as frames make them, each the best of `rounds`, ms on one thread; `None` for a
    /// backdrop without a map. Both give the same bits (a test holds them so).
    pub fn time_map_lookups(&self, camera: &Camera, rounds: usize) -> Option<(f64, f64)> {
        let l = LatLongLookup::of(self)?;
        let (w, h) = (camera.width as usize, camera.height as usize);
        let view = camera.frame();
        /// Four pixels' map coordinates.
        type FourPlaces = [(f32, f32); 4];
        let places: Vec<FourPlaces> = (0..h)
            .flat_map(|j| {
                let ray = row_rays(camera, &view, j);
                (0..w / 4).map(move |q| std::array::from_fn(|k| fast_uv(ray(4 * q + k), l.shift)))
            })
            .collect();
        let best = |f: &dyn Fn(&FourPlaces) -> [[f32; 3]; 4]| {
            (0..rounds.max(1))
                .map(|_| {
                    let start = std::time::Instant::now();
                    for four in &places {
                        std::hint::black_box(f(four));
                    }
                    start.elapsed().as_secs_f64() * 1e3
                })
                .fold(f64::INFINITY, f64::min)
        };
        let one_at_a_time = best(&|four| four.map(|(u, v)| l.sample(u, v)));
        #[cfg(target_arch = "x86_64")]
        let four_lanes = best(&|four| sse::sample(&l, four));
        #[cfg(not(target_arch = "x86_64"))]
        let four_lanes = one_at_a_time;
        Some((one_at_a_time, four_lanes))
    }
}

/// The ray through the centre of each pixel `i` of row `j` of `camera`'s frame, whose frame is
/// `view` (world space, not of unit length; the row's part found once).
fn row_rays(camera: &Camera, view: &CameraFrame, j: usize) -> impl Fn(usize) -> Vec3 {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let t = view.tan_half_fov;
    let aspect = h as f32 / w as f32;
    let sy = 1.0 - 2.0 * (j as f32 + 0.5) / h as f32;
    let row = view.forward + view.image_up * (sy * t * aspect);
    let right = view.right;
    move |i: usize| {
        let sx = 2.0 * (i as f32 + 0.5) / w as f32 - 1.0;
        row + right * (sx * t)
    }
}

/// The background lookups of a still camera, kept between a client's frames (a session's): per
/// row, the pixels the background shows through and what each one looks up.
#[derive(Debug, Default)]
pub struct BackdropCache {
    key: Option<BackdropKey>,
    rows: Vec<OpenRow>,
    /// Rows whose lookups had to be found (all of them when the camera or the map moved).
    pub rows_found: u64,
}

impl BackdropCache {
    /// The bytes it holds.
    pub fn bytes(&self) -> usize {
        self.rows
            .iter()
            .map(|r| {
                r.columns.capacity() * 4 + r.radiance.capacity() * 12 + r.texels.capacity() * 4
            })
            .sum()
    }
}

/// What the lookups depend on beyond a row's coverage.
#[derive(Debug, PartialEq)]
struct BackdropKey {
    /// The map's address (an `Arc` the backdrop holds), or 0 for a cubemap.
    map: usize,
    /// The rotation's bits, or the cubemap's resolution.
    rotation: u32,
    camera: Camera,
}

/// One row's uncovered pixels and their lookups.
#[derive(Clone, Debug, Default)]
struct OpenRow {
    /// Columns whose coverage is below 1, ascending.
    columns: Vec<u32>,
    /// Per column, the map's radiance (environment backdrops), before the scale.
    radiance: Vec<[f32; 3]>,
    /// Per column, the cube texel (cubemap backdrops).
    texels: Vec<u32>,
    /// The same columns as bits: bit `k` of word `w` is column `64w + k` (what [`Self::fits`]
    /// compares, 64 columns a word).
    open: Vec<u64>,
}

impl OpenRow {
    fn clear(&mut self) {
        self.columns.clear();
        self.radiance.clear();
        self.texels.clear();
        self.open.clear();
    }

    /// Takes the columns of `alpha` below 1 as this row's ([`Self::open`]; the lookups are the
    /// caller's).
    fn set_open(&mut self, alpha: &[f32]) {
        self.open.clear();
        self.open.extend(alpha.chunks(64).map(open_bits));
    }

    /// Whether these are the columns of `alpha` below 1.
    fn fits(&self, alpha: &[f32]) -> bool {
        self.open.len() == alpha.len().div_ceil(64)
            && alpha
                .chunks(64)
                .zip(&self.open)
                .all(|(a, &bits)| open_bits(a) == bits)
    }
}

/// Bit `k` set where `alpha[k] < 1` (at most 64 columns; a NaN coverage counts as covered, as
/// everywhere here): four columns a compare in SSE2 (a 512² frame's rows in 0.03 ms instead of the
/// 0.15 ms of one column at a time).
#[inline]
fn open_bits(alpha: &[f32]) -> u64 {
    let mut bits = 0u64;
    let quads = alpha.chunks_exact(4);
    let tail = quads.remainder();
    for (k, q) in quads.enumerate() {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: SSE2 is part of x86-64; the load is of four f32s in bounds (unaligned).
        let four = unsafe {
            use std::arch::x86_64::*;
            _mm_movemask_ps(_mm_cmplt_ps(_mm_loadu_ps(q.as_ptr()), _mm_set1_ps(1.0))) as u64
        };
        #[cfg(not(target_arch = "x86_64"))]
        let four = q
            .iter()
            .enumerate()
            .fold(0u64, |m, (b, &a)| m | u64::from(a < 1.0) << b);
        bits |= four << (4 * k);
    }
    let done = alpha.len() - tail.len();
    for (b, &a) in tail.iter().enumerate() {
        bits |= u64::from(a < 1.0) << (done + b);
    }
    bits
}

/// A lat-long map ready for fast lookups.
struct LatLongLookup<'a> {
    image: &'a LatLongImage,
    /// `rotation / 360`, added to `u`.
    shift: f32,
    scale: f32,
}

impl<'a> LatLongLookup<'a> {
    fn of(backdrop: &'a Backdrop) -> Option<Self> {
        match backdrop {
            Backdrop::Environment {
                image,
                rotation_deg,
                scale,
            } => Some(Self {
                image,
                shift: (*rotation_deg as f64 / 360.0).rem_euclid(1.0) as f32,
                scale: *scale,
            }),
            _ => None,
        }
    }

    /// Bilinear radiance from direction `d` (any length).
    #[inline]
    fn radiance(&self, d: Vec3) -> [f32; 3] {
        let (u, v) = fast_uv(d, self.shift);
        self.sample(u, v)
    }

    /// Bilinear radiance at `(u, v)` ∈ [0, 1]², as `LatLongImage::sample_uv` places texels.
    #[inline]
    fn sample(&self, u: f32, v: f32) -> [f32; 3] {
        let (w, h) = (self.image.width as usize, self.image.height as usize);
        let x = u * w as f32 - 0.5;
        let y = (v * (h - 1) as f32).clamp(0.0, (h - 1) as f32);
        // x ∈ [−½, W): shift by one so that truncation is the floor.
        let xi = (x + 1.0) as usize;
        let fx = x + 1.0 - xi as f32;
        let x0 = if xi == 0 { w - 1 } else { xi - 1 };
        let x1 = if x0 + 1 == w { 0 } else { x0 + 1 };
        let y0 = (y as usize).min(h - 2);
        let fy = y - y0 as f32;
        let t = |x: usize, y: usize| self.image.texels[y * w + x];
        let (a, b, c, e) = (t(x0, y0), t(x1, y0), t(x0, y0 + 1), t(x1, y0 + 1));
        std::array::from_fn(|k| {
            let top = a[k] + (b[k] - a[k]) * fx;
            let bottom = c[k] + (e[k] - c[k]) * fx;
            (top + (bottom - top) * fy) * self.scale
        })
    }
}

/// `atan(z)` for `|z| ≤ 1`, within 1e-5 (Abramowitz and Stegun 4.4.49).
#[inline(always)]
fn atan_unit(z: f32) -> f32 {
    let z2 = z * z;
    z * (0.999_866 + z2 * (-0.330_299_5 + z2 * (0.180_141 + z2 * (-0.085_133 + z2 * 0.020_835_1))))
}

/// `atan2(y, x)` in (−π, π], within 1e-5.
#[inline(always)]
fn fast_atan2(y: f32, x: f32) -> f32 {
    use std::f32::consts::{FRAC_PI_2, PI};
    let (ax, ay) = (x.abs(), y.abs());
    let (big, small) = (ax.max(ay), ax.min(ay));
    if big == 0.0 {
        return 0.0;
    }
    let a = atan_unit(small / big);
    let a = if ay > ax { FRAC_PI_2 - a } else { a };
    let a = if x < 0.0 { PI - a } else { a };
    if y < 0.0 {
        -a
    } else {
        a
    }
}

/// The lat-long `(u, v)` of direction `d` (any length) at rotation `shift · 360°`
/// ([`protocol::LatLongImage::direction_to_uv`], in single precision).
#[inline(always)]
fn fast_uv(d: Vec3, shift: f32) -> (f32, f32) {
    use std::f32::consts::{PI, TAU};
    let u = fast_atan2(d.x, -d.z) / TAU + shift;
    let u = u - (u as i32) as f32 + if u < 0.0 { 1.0 } else { 0.0 };
    let v = fast_atan2((d.x * d.x + d.z * d.z).sqrt(), d.y) / PI;
    (u.clamp(0.0, 1.0), v.clamp(0.0, 1.0))
}

/// [`fast_uv`] four directions at a time in SSE2 (every x86-64 CPU has it), the same arithmetic in
/// the same order lane by lane.
#[cfg(target_arch = "x86_64")]
mod sse {
    use std::arch::x86_64::*;

    use glam::Vec3;

    use super::LatLongLookup;

    /// `atan2(y, x)` of four lanes, as [`super::fast_atan2`].
    #[inline(always)]
    unsafe fn atan2(y: __m128, x: __m128) -> __m128 {
        use std::f32::consts::{FRAC_PI_2, PI};
        let sign = _mm_set1_ps(-0.0);
        let (ax, ay) = (_mm_andnot_ps(sign, x), _mm_andnot_ps(sign, y));
        let steep = _mm_cmpgt_ps(ay, ax);
        let (big, small) = (_mm_max_ps(ax, ay), _mm_min_ps(ax, ay));
        let z = _mm_div_ps(small, big);
        let z2 = _mm_mul_ps(z, z);
        let c = |v: f32| _mm_set1_ps(v);
        let mut p = c(0.020_835_1);
        for k in [-0.085_133, 0.180_141, -0.330_299_5, 0.999_866] {
            p = _mm_add_ps(c(k), _mm_mul_ps(z2, p));
        }
        let a = _mm_mul_ps(z, p);
        let select =
            |m: __m128, t: __m128, f: __m128| _mm_or_ps(_mm_and_ps(m, t), _mm_andnot_ps(m, f));
        let a = select(steep, _mm_sub_ps(c(FRAC_PI_2), a), a);
        let a = select(_mm_cmplt_ps(x, _mm_setzero_ps()), _mm_sub_ps(c(PI), a), a);
        let a = select(
            _mm_cmplt_ps(y, _mm_setzero_ps()),
            _mm_sub_ps(_mm_setzero_ps(), a),
            a,
        );
        // Both zero: 0.
        select(_mm_cmpeq_ps(big, _mm_setzero_ps()), _mm_setzero_ps(), a)
    }

    /// The cubemap texels (`CubemapLayout::texel_of_direction`) of four directions, in single
    /// precision, on an `n`-texel face: the major axis (ties to x, then y, as the protocol breaks
    /// them), the face coordinates, the texel.
    #[inline(always)]
    pub(super) fn cube_texels(d: &[Vec3; 4], n: u32) -> [u32; 4] {
        // SAFETY: SSE2 is part of x86-64; the stores are of local arrays.
        unsafe {
            let x = _mm_setr_ps(d[0].x, d[1].x, d[2].x, d[3].x);
            let y = _mm_setr_ps(d[0].y, d[1].y, d[2].y, d[3].y);
            let z = _mm_setr_ps(d[0].z, d[1].z, d[2].z, d[3].z);
            let sign = _mm_set1_ps(-0.0);
            let (ax, ay, az) = (
                _mm_andnot_ps(sign, x),
                _mm_andnot_ps(sign, y),
                _mm_andnot_ps(sign, z),
            );
            let zero = _mm_setzero_ps();
            let select =
                |m: __m128, t: __m128, f: __m128| _mm_or_ps(_mm_and_ps(m, t), _mm_andnot_ps(m, f));
            let neg = |v: __m128| _mm_sub_ps(zero, v);
            let on_x = _mm_and_ps(_mm_cmpge_ps(ax, ay), _mm_cmpge_ps(ax, az));
            let on_y = _mm_andnot_ps(on_x, _mm_cmpge_ps(ay, az));
            let (px, py, pz) = (
                _mm_cmpgt_ps(x, zero),
                _mm_cmpgt_ps(y, zero),
                _mm_cmpgt_ps(z, zero),
            );
            // Per face: the major extent, u and v numerators, the face index (as the protocol's
            // table: +X (−z, −y), −X (z, −y), +Y (x, z), −Y (x, −z), +Z (x, −y), −Z (−x, −y)).
            let major = select(on_x, ax, select(on_y, ay, az));
            let un = select(
                on_x,
                select(px, neg(z), z),
                select(on_y, x, select(pz, x, neg(x))),
            );
            let vn = select(on_x, neg(y), select(on_y, select(py, z, neg(z)), neg(y)));
            let face = select(
                on_x,
                select(px, _mm_set1_ps(0.0), _mm_set1_ps(1.0)),
                select(
                    on_y,
                    select(py, _mm_set1_ps(2.0), _mm_set1_ps(3.0)),
                    select(pz, _mm_set1_ps(4.0), _mm_set1_ps(5.0)),
                ),
            );
            let nf = _mm_set1_ps(n as f32);
            let to_texel = |c: __m128| {
                let t = _mm_mul_ps(
                    _mm_mul_ps(_mm_add_ps(c, _mm_set1_ps(1.0)), _mm_set1_ps(0.5)),
                    nf,
                );
                // Non-negative after the clamp, so truncation is the floor.
                _mm_min_ps(_mm_max_ps(t, zero), _mm_set1_ps(n as f32 - 1.0))
            };
            let s = to_texel(_mm_div_ps(un, major));
            let t = to_texel(_mm_div_ps(vn, major));
            let (mut fs, mut ss, mut ts) = ([0f32; 4], [0f32; 4], [0f32; 4]);
            _mm_storeu_ps(fs.as_mut_ptr(), face);
            _mm_storeu_ps(ss.as_mut_ptr(), s);
            _mm_storeu_ps(ts.as_mut_ptr(), t);
            std::array::from_fn(|k| fs[k] as u32 * n * n + ts[k] as u32 * n + ss[k] as u32)
        }
    }

    /// [`LatLongLookup::sample`] at four `(u, v)` (each in [0, 1]², as [`uv`] gives them): the
    /// texel coordinates and weights four lanes at a time, the bilinear blend three channels at a
    /// time, the same arithmetic in the same order, so the same bits. A new camera or rotation
    /// looks up every uncovered pixel: with the scalar lookup this was a tenth of a fresh 512²
    /// view's CPU time in the served demo along an orbit (2026-12-25).
    #[inline(always)]
    pub(super) fn sample(l: &LatLongLookup, uv: &[(f32, f32); 4]) -> [[f32; 3]; 4] {
        let (w, h) = (l.image.width as usize, l.image.height as usize);
        // SAFETY: SSE2 is part of x86-64; the stores are of local arrays. The lanes convert to
        // i32 exactly: x + 1 lies in [½, W + ½] and y in [0, H − 1].
        unsafe {
            let u = _mm_setr_ps(uv[0].0, uv[1].0, uv[2].0, uv[3].0);
            let v = _mm_setr_ps(uv[0].1, uv[1].1, uv[2].1, uv[3].1);
            let one = _mm_set1_ps(1.0);
            let x = _mm_sub_ps(_mm_mul_ps(u, _mm_set1_ps(w as f32)), _mm_set1_ps(0.5));
            let top_row = _mm_set1_ps((h - 1) as f32);
            let y = _mm_min_ps(
                _mm_max_ps(_mm_mul_ps(v, top_row), _mm_setzero_ps()),
                top_row,
            );
            let shifted = _mm_add_ps(x, one);
            let xi = _mm_cvttps_epi32(shifted);
            let fx = _mm_sub_ps(shifted, _mm_cvtepi32_ps(xi));
            let last = _mm_set1_epi32(h as i32 - 2);
            let yt = _mm_cvttps_epi32(y);
            // min(trunc(y), H − 2) in SSE2's 32-bit compares.
            let below = _mm_cmplt_epi32(yt, last);
            let y0 = _mm_or_si128(_mm_and_si128(below, yt), _mm_andnot_si128(below, last));
            let fy = _mm_sub_ps(y, _mm_cvtepi32_ps(y0));
            let (mut xis, mut y0s, mut fxs, mut fys) = ([0i32; 4], [0i32; 4], [0f32; 4], [0f32; 4]);
            _mm_storeu_si128(xis.as_mut_ptr().cast(), xi);
            _mm_storeu_si128(y0s.as_mut_ptr().cast(), y0);
            _mm_storeu_ps(fxs.as_mut_ptr(), fx);
            _mm_storeu_ps(fys.as_mut_ptr(), fy);
            let scale = _mm_set1_ps(l.scale);
            std::array::from_fn(|k| {
                let xi = xis[k] as usize;
                let x0 = if xi == 0 { w - 1 } else { xi - 1 };
                let x1 = if x0 + 1 == w { 0 } else { x0 + 1 };
                let row = y0s[k] as usize * w;
                let t = |i: usize| {
                    let t = l.image.texels[i];
                    _mm_setr_ps(t[0], t[1], t[2], 0.0)
                };
                let (a, b) = (t(row + x0), t(row + x1));
                let (c, e) = (t(row + w + x0), t(row + w + x1));
                let (fx, fy) = (_mm_set1_ps(fxs[k]), _mm_set1_ps(fys[k]));
                let top = _mm_add_ps(a, _mm_mul_ps(_mm_sub_ps(b, a), fx));
                let bottom = _mm_add_ps(c, _mm_mul_ps(_mm_sub_ps(e, c), fx));
                let blend = _mm_mul_ps(
                    _mm_add_ps(top, _mm_mul_ps(_mm_sub_ps(bottom, top), fy)),
                    scale,
                );
                let mut out = [0f32; 4];
                _mm_storeu_ps(out.as_mut_ptr(), blend);
                [out[0], out[1], out[2]]
            })
        }
    }

    /// The lat-long `(u, v)` of four directions at rotation `shift · 360°`.
    #[inline(always)]
    pub(super) fn uv(d: &[Vec3; 4], shift: f32) -> [(f32, f32); 4] {
        use std::f32::consts::{PI, TAU};
        // SAFETY: SSE2 is part of x86-64; the stores are of local arrays.
        unsafe {
            let x = _mm_setr_ps(d[0].x, d[1].x, d[2].x, d[3].x);
            let y = _mm_setr_ps(d[0].y, d[1].y, d[2].y, d[3].y);
            let z = _mm_setr_ps(d[0].z, d[1].z, d[2].z, d[3].z);
            let zero = _mm_setzero_ps();
            let one = _mm_set1_ps(1.0);
            let u = _mm_add_ps(
                _mm_div_ps(atan2(x, _mm_sub_ps(zero, z)), _mm_set1_ps(TAU)),
                _mm_set1_ps(shift),
            );
            let whole = _mm_cvtepi32_ps(_mm_cvttps_epi32(u));
            let u = _mm_add_ps(_mm_sub_ps(u, whole), _mm_and_ps(_mm_cmplt_ps(u, zero), one));
            let r = _mm_sqrt_ps(_mm_add_ps(_mm_mul_ps(x, x), _mm_mul_ps(z, z)));
            let v = _mm_div_ps(atan2(r, y), _mm_set1_ps(PI));
            let clamp = |a: __m128| _mm_min_ps(_mm_max_ps(a, zero), one);
            let (mut us, mut vs) = ([0f32; 4], [0f32; 4]);
            _mm_storeu_ps(us.as_mut_ptr(), clamp(u));
            _mm_storeu_ps(vs.as_mut_ptr(), clamp(v));
            std::array::from_fn(|k| (us[k], vs[k]))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Reproducible numbers in [0, 1) (a 32-bit LCG from `seed`), the tests' random inputs.
    fn uniform(seed: u32) -> impl FnMut() -> f32 {
        let mut state = seed;
        move || {
            state = state.wrapping_mul(1664525).wrapping_add(1013904223);
            (state >> 8) as f32 / (1 << 24) as f32
        }
    }

    /// A row's open columns as bits agree with the columns below 1 one at a time, for rows of
    /// any length (whole words and a partial one) and coverage 0, 1, just below 1, above 1,
    /// negative and NaN; and a row fits only the coverage it was set from.
    #[test]
    fn open_bits_are_the_columns_below_one() {
        let values = [
            0.0f32,
            1.0,
            0.999_999_94,
            0.25,
            1.5,
            -0.0,
            -1.0,
            f32::NAN,
            f32::INFINITY,
        ];
        let mut state = 5u32;
        let mut next = |n: usize| {
            state = state.wrapping_mul(1664525).wrapping_add(1013904223);
            (state >> 8) as usize % n
        };
        for width in [1usize, 7, 8, 63, 64, 65, 130, 512] {
            for _ in 0..50 {
                // Runs of one value, as a frame's coverage comes (mostly 0 or 1).
                let mut alpha = Vec::with_capacity(width);
                while alpha.len() < width {
                    let v = values[next(values.len())];
                    let run = 1 + next(20);
                    alpha.extend(std::iter::repeat_n(v, run.min(width - alpha.len())));
                }
                let mut row = OpenRow::default();
                row.set_open(&alpha);
                for (i, &a) in alpha.iter().enumerate() {
                    let bit = row.open[i / 64] >> (i % 64) & 1 == 1;
                    assert_eq!(bit, a < 1.0, "width {width}, column {i}: {a}");
                }
                assert!(row.fits(&alpha));
                let k = next(width);
                let mut other = alpha.clone();
                other[k] = if alpha[k] < 1.0 { 1.0 } else { 0.5 };
                assert!(!row.fits(&other), "width {width}: column {k} changed");
            }
        }
    }

    #[test]
    fn fast_lookups_agree_with_the_protocol_mapping() {
        let mut u = uniform(11);
        let mut r = || u() * 2.0 - 1.0;
        for _ in 0..20_000 {
            let d = Vec3::new(r(), r(), r());
            if d.length() < 1e-3 {
                continue;
            }
            for rot in [0.0f32, 37.0, -250.0] {
                let (u, v) = fast_uv(d * 3.0, (rot as f64 / 360.0).rem_euclid(1.0) as f32);
                let (u0, v0) = LatLongImage::direction_to_uv(d.normalize(), rot);
                let du = (u as f64 - u0).abs();
                // 1e-5 rad of azimuth and of polar angle, plus single-precision rounding.
                assert!(du.min(1.0 - du) < 2e-6, "{d} {rot}: u {u} vs {u0}");
                assert!((v as f64 - v0).abs() < 4e-6, "{d} {rot}: v {v} vs {v0}");
            }
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_sse_lookup_is_the_scalar_one() {
        let mut u = uniform(17);
        let mut r = || u() * 2.0 - 1.0;
        for _ in 0..20_000 {
            let mut d: [Vec3; 4] = std::array::from_fn(|_| Vec3::new(r(), r(), r()));
            d[3] = Vec3::new(0.0, r(), 0.0);
            for shift in [0.0, 0.3] {
                let fast = sse::uv(&d, shift);
                for k in 0..4 {
                    let (u, v) = fast_uv(d[k], shift);
                    assert_eq!(
                        (fast[k].0.to_bits(), fast[k].1.to_bits()),
                        (u.to_bits(), v.to_bits()),
                        "{}",
                        d[k]
                    );
                }
            }
        }
    }

    /// Four lanes at once give the scalar lookup's bits, at random places, on the map's edges
    /// (u 0 and 1, the wrap across the seam; v 0 and 1) and on texel centres, on maps of odd and
    /// even sides, with a scale.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_sse_sample_is_the_scalar_one() {
        let mut r = uniform(29);
        for (w, h) in [(2u32, 2u32), (7, 3), (64, 32), (513, 257)] {
            let texels: Vec<[f32; 3]> = (0..w * h).map(|_| [r(), r() * 4.0, r() * 0.5]).collect();
            let backdrop = Backdrop::Environment {
                image: Arc::new(LatLongImage {
                    width: w,
                    height: h,
                    texels,
                }),
                rotation_deg: 0.0,
                scale: 1.7,
            };
            let l = LatLongLookup::of(&backdrop).unwrap();
            let centre = |i: u32, n: u32| (i as f32 + 0.5) / n as f32;
            let mut places: Vec<(f32, f32)> = (0..4000).map(|_| (r(), r())).collect();
            places.extend([(0.0, 0.0), (1.0, 1.0), (0.0, 1.0), (1.0, 0.0)]);
            places.extend([
                (0.5 / w as f32, 0.5),
                (1.0 - 0.5 / w as f32, 0.5),
                (1e-7, 0.99),
            ]);
            places.extend((0..w.min(64)).map(|i| (centre(i, w), centre(i % h, h))));
            for four in places.chunks(4) {
                let uv: [(f32, f32); 4] = std::array::from_fn(|k| four[k % four.len()]);
                let fast = sse::sample(&l, &uv);
                for k in 0..4 {
                    let want = l.sample(uv[k].0, uv[k].1);
                    assert_eq!(
                        fast[k].map(f32::to_bits),
                        want.map(f32::to_bits),
                        "{w}×{h} at {:?}",
                        uv[k]
                    );
                }
            }
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_sse_cube_texels_are_the_protocol_ones() {
        let mut u = uniform(23);
        let mut r = || u() * 2.0 - 1.0;
        for n in [8, 32, 128] {
            let layout = CubemapLayout::new(n).unwrap();
            for _ in 0..20_000 {
                let d: [Vec3; 4] = std::array::from_fn(|_| Vec3::new(r(), r(), r()));
                let fast = sse::cube_texels(&d, n);
                for k in 0..4 {
                    // Single precision may split a texel boundary the other way; never more.
                    let want = layout.texel_of_direction(d[k]);
                    if fast[k] as usize != want {
                        let p = |t: usize| layout.texel_direction(t);
                        assert!(
                            p(fast[k] as usize).dot(p(want)) > (2.5 / n as f32).cos(),
                            "{} at {n}: {} vs {want}",
                            d[k],
                            fast[k]
                        );
                    }
                }
            }
            // Face centres and axes land where the protocol puts them.
            for t in [0, n as usize * n as usize * 3 + 5, layout.texel_count() - 1] {
                let d = layout.texel_direction(t);
                assert_eq!(sse::cube_texels(&[d; 4], n), [t as u32; 4]);
            }
        }
    }

    #[test]
    fn the_background_shows_the_map_along_each_pixel_ray() {
        // A map that is dark but for one bright texel: the pixel whose ray points at it shows it,
        // a covered pixel shows only its own radiance, and the rest match the protocol lookup.
        let (w, h) = (64u32, 32u32);
        let mut texels = vec![[0.1, 0.2, 0.3]; (w * h) as usize];
        for (k, t) in texels.iter_mut().enumerate() {
            t[0] += (k % 7) as f32 * 0.01;
        }
        // Texel (16, 16): u = 16.5/64, v = 16/31; at rotation 90° it is seen from another direction.
        texels[(16 * w + 16) as usize] = [50.0, 40.0, 30.0];
        let image = Arc::new(LatLongImage {
            width: w,
            height: h,
            texels,
        });
        let rotation = 90.0;
        let bright = LatLongImage::uv_to_direction(16.5 / 64.0, 16.0 / 31.0, rotation);
        let camera = Camera {
            origin: [0.0; 3],
            target: bright.to_array(),
            up: [0.0, 1.0, 0.0],
            fov_x_deg: 20.0,
            width: 33,
            height: 33,
        };
        let backdrop = Backdrop::Environment {
            image: image.clone(),
            rotation_deg: rotation,
            scale: 2.0,
        };
        let mut frame = Frame {
            width: 33,
            height: 33,
            rgb: vec![[0.0; 3]; 33 * 33],
            alpha: vec![0.0; 33 * 33],
        };
        // One covered pixel, one half covered.
        frame.rgb[0] = [1.0; 3];
        frame.alpha[0] = 1.0;
        frame.rgb[1] = [0.5; 3];
        frame.alpha[1] = 0.5;
        backdrop.composite(&mut frame, &camera);
        assert!(frame.alpha.iter().all(|&a| a == 1.0));
        assert_eq!(frame.rgb[0], [1.0; 3]);
        // The centre pixel looks straight at the bright texel's centre.
        let centre = frame.rgb[16 * 33 + 16];
        assert!((centre[0] - 100.0).abs() < 0.5, "{centre:?}");
        let view = camera.frame();
        for j in 0..33 {
            for i in 0..33 {
                let k = j * 33 + i;
                let d = camera.ray_direction(&view, i as f32 + 0.5, j as f32 + 0.5);
                let want = backdrop.radiance(d);
                let under = if k == 1 { 0.5 } else { 1.0 };
                let own = if k == 1 { 0.5 } else { 0.0 };
                if k == 0 {
                    continue;
                }
                // The lookup's 1e-5 rad shifts the bilinear weights by about 1e-4 of a texel, next to
                // a texel 500 times brighter than its neighbours.
                for c in 0..3 {
                    let expected = own + under * want[c];
                    assert!(
                        (frame.rgb[k][c] - expected).abs() <= 1e-2 * expected.max(1.0),
                        "({i}, {j}): {:?} vs {want:?}",
                        frame.rgb[k]
                    );
                }
            }
        }
    }

    #[test]
    fn the_approximation_backdrop_is_the_inverse_transform() {
        let layout = CubemapLayout::new(8).unwrap();
        let texels: Vec<[f32; 3]> = (0..layout.texel_count())
            .map(|i| [(i % 5) as f32, (i % 3) as f32, 1.0])
            .collect();
        let coefficients = haar::forward_cubemap(layout, &texels);
        let lighting = SparseLighting::from_dense(layout, &coefficients);
        let Backdrop::Cubemap { texels: back, .. } = Backdrop::approximation(&lighting) else {
            panic!("a cubemap")
        };
        for (a, b) in back.iter().zip(&texels) {
            for c in 0..3 {
                assert!((a[c] - b[c]).abs() < 1e-4);
            }
        }
    }

    #[test]
    fn cached_lookups_composite_exactly_as_fresh_ones() {
        let (w, h) = (64u32, 32u32);
        let texels: Vec<[f32; 3]> = (0..w * h)
            .map(|k| {
                [
                    (k % 13) as f32 * 0.1,
                    (k % 7) as f32 * 0.2,
                    1.0 + (k % 5) as f32,
                ]
            })
            .collect();
        let image = Arc::new(LatLongImage {
            width: w,
            height: h,
            texels,
        });
        let camera = Camera {
            origin: [0.0; 3],
            target: [0.3, 0.1, -1.0],
            up: [0.0, 1.0, 0.0],
            fov_x_deg: 70.0,
            width: 37,
            height: 21,
        };
        // A frame with a covered disc, a partly covered ring and open corners.
        let frame = |radius: f32| {
            let mut f = Frame {
                width: 37,
                height: 21,
                rgb: vec![[0.25, 0.5, 0.75]; 37 * 21],
                alpha: vec![0.0; 37 * 21],
            };
            for j in 0..21 {
                for i in 0..37 {
                    let r = ((i as f32 - 18.0).powi(2) + (j as f32 - 10.0).powi(2)).sqrt();
                    f.alpha[j * 37 + i] = ((radius - r) / 2.0).clamp(0.0, 1.0);
                }
            }
            f
        };
        let environment = |rotation_deg: f32, scale: f32| Backdrop::Environment {
            image: image.clone(),
            rotation_deg,
            scale,
        };
        let layout = CubemapLayout::new(8).unwrap();
        let cube = |offset: f32| Backdrop::Cubemap {
            layout,
            texels: (0..layout.texel_count())
                .map(|t| [t as f32 * 0.01 + offset, 1.0, offset])
                .collect(),
        };
        // Rows whose uncovered pixels differ between the two radii: only those are looked up again.
        let open = |f: &Frame, j: usize| -> Vec<bool> {
            f.alpha[j * 37..(j + 1) * 37]
                .iter()
                .map(|&a| a < 1.0)
                .collect()
        };
        let (small, large) = (frame(8.0), frame(9.0));
        let changed = (0..21)
            .filter(|&j| open(&small, j) != open(&large, j))
            .count() as u64;
        assert!(changed > 0 && changed < 21);
        let mut moved = camera;
        moved.target[0] += 0.2;
        let mut cache = BackdropCache::default();
        // (backdrop, camera, coverage radius, rows found afresh)
        let steps = [
            (environment(30.0, 1.0), camera, 8.0, 21),
            (environment(30.0, 4.0), camera, 8.0, 0),
            (environment(30.0, 4.0), camera, 9.0, changed),
            (environment(45.0, 4.0), camera, 9.0, 21),
            (environment(45.0, 4.0), moved, 9.0, 21),
            (cube(0.0), moved, 9.0, 21),
            (cube(2.0), moved, 9.0, 0),
            (Backdrop::Black, moved, 9.0, 0),
        ];
        for (k, (backdrop, camera, radius, found)) in steps.iter().enumerate() {
            let before = cache.rows_found;
            let (mut fresh, mut cached) = (frame(*radius), frame(*radius));
            backdrop.composite(&mut fresh, camera);
            backdrop.composite_cached(&mut cached, camera, &mut cache);
            assert_eq!(cached, fresh, "step {k}");
            assert_eq!(cache.rows_found - before, *found, "step {k}");
        }
        assert!(cache.bytes() > 0);
    }
}
