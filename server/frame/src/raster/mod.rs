//! CPU rasterization of per-vertex radiance into antialiased frames.
//!
//! Each pixel is sampled at [`Samples::positions`] (one at the centre, or Vulkan's four standard
//! positions), and each sample is shaded on its own: perspective-correct interpolation of the
//! vertex radiance, a depth test on interpolated 1/view depth. The pixel is the mean of its samples,
//! with uncovered samples contributing nothing: [`Frame::rgb`] is premultiplied by the coverage
//! [`Frame::alpha`], which is what the background is composited under.
//!
//! A pixel's samples are first resolved into fragments: which front triangles they see, with
//! their corners' barycentric weights summed (nothing of the radiance), then the fragments are
//! shaded with the vertex radiance. [`RasterCache`] keeps a client's last fragments, so that a
//! frame whose camera has not moved (a lighting edit) is only shaded, a tenth of the time. Coverage is exact and
//! watertight (`setup`: fixed-point vertices, integer edge functions, a top-left fill rule), so a
//! closed mesh leaves no sample uncovered inside its silhouette. Back faces (one-sided surfaces seen
//! from behind) are drawn black but still occlude and cover.
//!
//! [`rasterize`] draws bands of rows in parallel; in a band it tests every sample of a narrow
//! triangle's box with four samples a pixel (most of a detailed mesh's triangles cover a few
//! pixels) and walks the exact spans of the others row by row, both in integers and so to the
//! same frame bit for bit;
//! [`reference::rasterize_reference`] tests every sample of every bounding box in double
//! precision, and tests hold the two together.

pub mod facing;
pub mod reference;
pub mod setup;
mod shared;

use protocol::Camera;
use rayon::prelude::*;

pub use facing::vertices_facing;
pub use reference::rasterize_reference;
use setup::{CornerWeights, PackedTriangle, ScreenTriangle, SUBPIXEL};
pub use shared::{rasterize_through, SharedViews};

/// A linear-radiance RGB image with coverage, rows top to bottom.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// `width · height` RGB radiance values, row-major, premultiplied by `alpha`.
    pub rgb: Vec<[f32; 3]>,
    /// Per pixel, the fraction of its samples that a surface covers (0 to 1).
    pub alpha: Vec<f32>,
}

impl Frame {
    /// An opaque frame (coverage 1 everywhere) of radiance `rgb`.
    pub fn opaque(width: u32, height: u32, rgb: Vec<[f32; 3]>) -> Self {
        let alpha = vec![1.0; rgb.len()];
        Self {
            width,
            height,
            rgb,
            alpha,
        }
    }
}

impl Frame {
    /// Holes: pixels not fully covered although their four neighbours are (a surface that is
    /// closed there leaves none; see the tests of both rasterizers).
    pub fn holes(&self) -> Vec<(u32, u32)> {
        let (w, h) = (self.width, self.height);
        let mut out = Vec::new();
        for j in 1..h.saturating_sub(1) {
            for i in 1..w.saturating_sub(1) {
                let a = |i: u32, j: u32| self.alpha[(j * w + i) as usize];
                if a(i, j) < 1.0 && [a(i - 1, j), a(i + 1, j), a(i, j - 1), a(i, j + 1)] == [1.0; 4]
                {
                    out.push((i, j));
                }
            }
        }
        out
    }
}

/// Samples per pixel.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Samples {
    /// One, at the pixel centre (no antialiasing).
    One,
    /// Four, at Vulkan's standard 4× positions (a rotated grid), box-filtered.
    #[default]
    Four,
}

impl Samples {
    /// Sample positions within a pixel, in pixels from its top-left corner (multiples of 1/16, so
    /// exact on the fixed-point grid).
    pub fn positions(self) -> &'static [[f32; 2]] {
        match self {
            Samples::One => &[[0.5, 0.5]],
            Samples::Four => &[
                [0.375, 0.125],
                [0.875, 0.375],
                [0.125, 0.625],
                [0.625, 0.875],
            ],
        }
    }

    /// How many.
    pub fn count(self) -> usize {
        self.positions().len()
    }
}

/// A world-space triangle mesh to rasterize.
#[derive(Clone, Copy, Debug)]
pub struct RasterMesh<'a> {
    /// Vertex positions.
    pub positions: &'a [[f32; 3]],
    /// Triangles (counter-clockwise seen from the front).
    pub triangles: &'a [[u32; 3]],
}

/// Rows per band: bands rasterize in parallel without sharing pixels.
const BAND: usize = 16;

/// With four samples a pixel (on x86-64), triangles narrower than this many columns have every
/// sample of their box tested ([`Band::fill_box`]); wider ones, and every triangle with one
/// sample a pixel, walk their spans ([`Band::fill_spans`]). Fresh 512² views of the demo along
/// an orbit took about a fifth less CPU time than with spans alone, 1024² ones 5-10% less; with
/// one sample a pixel boxes gained nothing at 512² and lost at 1024².
const BOX_COLUMNS: i64 = 16;

/// How a pass draws its triangles. Each way gives the same frame bit for bit; the tests vary them.
#[derive(Clone, Copy, Debug)]
struct Drawing {
    /// With four samples, triangles narrower than this many columns are drawn by
    /// [`Band::fill_box`], wider ones by [`Band::fill_spans`].
    box_columns: i64,
    /// Back faces hidden behind what a band's front faces left are skipped ([`Nearest`]).
    skip_hidden_backs: bool,
}

/// How frames are drawn.
const DRAWING: Drawing = Drawing {
    box_columns: BOX_COLUMNS,
    skip_hidden_backs: true,
};

/// Every visible triangle of `mesh`, clipped and set up, in mesh order, each corner's weights the
/// unit vector of its place in the source triangle.
pub(crate) fn screen_triangles(mesh: RasterMesh, camera: &Camera) -> Vec<ScreenTriangle> {
    let mut buffers = SetupBuffers::default();
    buffers.set_up(mesh, camera);
    (buffers.chunks.iter())
        .flat_map(|c| c.triangles.iter().map(|t| t.unpack(&c.clipped)))
        .collect()
}

/// The buffers a view is set up in: its projected vertices, its screen triangles and their bins.
/// Frames take them from a few kept between frames ([`SetupBuffers::take`]), whoever's frames
/// they were: buffers new each frame (megabytes of screen triangles for the demo) cost a page
/// fault a page to fill and, on a thread of its own, as much again to hand back (a fresh 512² view
/// on one thread took 24 CPU ms instead of 14, 2026-12-24), and buffers kept per client would hold
/// that much for every session.
#[derive(Debug, Default)]
struct SetupBuffers {
    vertices: Vec<setup::ProjectedVertex>,
    /// Per chunk of [`Self::CHUNK`] mesh triangles (set up in parallel), its screen triangles:
    /// triangle `i` of chunk `c` is known as `c << INDEX_BITS | i` ([`screen_triangle`]).
    chunks: Vec<Chunk>,
    /// Per band of [`BAND`] rows, the screen triangles that reach it.
    binned: Vec<Vec<u32>>,
}

/// Bits of a screen triangle's id that number it in its chunk; the others number the chunk.
const INDEX_BITS: u32 = 14;

// A mesh triangle clipped by the five planes is a fan of at most six screen triangles.
const _: () = assert!(SetupBuffers::CHUNK * 6 <= 1 << INDEX_BITS);

/// The screen triangles of one chunk of mesh triangles, packed, and the corner weights of those
/// that clipping cut.
#[derive(Debug, Default)]
struct Chunk {
    triangles: Vec<PackedTriangle>,
    clipped: Vec<CornerWeights>,
}

impl Extend<ScreenTriangle> for Chunk {
    fn extend<I: IntoIterator<Item = ScreenTriangle>>(&mut self, triangles: I) {
        for t in triangles {
            self.triangles
                .push(PackedTriangle::pack(&t, &mut self.clipped));
        }
    }
}

/// The screen triangle known as `id` among `chunks` ([`SetupBuffers::chunks`]), packed, and its
/// chunk's clipped corner weights.
#[inline(always)]
fn screen_triangle(chunks: &[Chunk], id: u32) -> (&PackedTriangle, &[CornerWeights]) {
    let chunk = &chunks[(id >> INDEX_BITS) as usize];
    (
        &chunk.triangles[(id & ((1 << INDEX_BITS) - 1)) as usize],
        &chunk.clipped,
    )
}

/// Set-up buffers kept between frames: as many as frames set up views at once, up to
/// [`SetupBuffers::KEPT`].
static SPARE_SETUPS: std::sync::Mutex<Vec<SetupBuffers>> = std::sync::Mutex::new(Vec::new());

impl SetupBuffers {
    /// Mesh triangles set up per parallel task.
    const CHUNK: usize = 2048;

    /// Buffers kept between frames at most.
    const KEPT: usize = 4;

    /// Bytes of buffers kept between frames at most: four sets of the demo's (about 8.5 MB each at
    /// any image size), or one of a 300K-vertex bake's (50 MB). A mesh too large for them has its
    /// buffers made anew each frame, which costs little beside rasterizing it.
    const KEPT_BYTES: usize = 64 << 20;

    /// Buffers another frame used (with their memory), or new ones.
    fn take() -> Self {
        let mut spare = SPARE_SETUPS.lock().unwrap_or_else(|e| e.into_inner());
        spare.pop().unwrap_or_default()
    }

    /// Keeps these for the next frame's [`Self::take`], unless [`Self::KEPT`] are kept already or
    /// they would take the kept bytes past [`Self::KEPT_BYTES`].
    fn give_back(self) {
        let mut spare = SPARE_SETUPS.lock().unwrap_or_else(|e| e.into_inner());
        let kept: usize = spare.iter().map(Self::bytes).sum();
        if spare.len() < Self::KEPT && kept + self.bytes() <= Self::KEPT_BYTES {
            spare.push(self);
        }
    }

    /// The bytes its buffers hold.
    fn bytes(&self) -> usize {
        use std::mem::size_of;
        self.vertices.capacity() * size_of::<setup::ProjectedVertex>()
            + self.chunks.capacity() * size_of::<Chunk>()
            + (self.chunks.iter())
                .map(|c| {
                    c.triangles.capacity() * size_of::<PackedTriangle>()
                        + c.clipped.capacity() * size_of::<CornerWeights>()
                })
                .sum::<usize>()
            + self.binned.capacity() * size_of::<Vec<u32>>()
            + self.binned.iter().map(|b| b.capacity() * 4).sum::<usize>()
    }

    /// Sets up every visible triangle of `mesh` from `camera` into `chunks` (clipped, in mesh
    /// order, each corner's weights the unit vector of its place in the source triangle).
    fn set_up(&mut self, mesh: RasterMesh, camera: &Camera) {
        assert!(
            mesh.triangles.len().div_ceil(Self::CHUNK) <= 1 << (32 - INDEX_BITS),
            "more triangles than screen triangle ids can number"
        );
        setup::project_vertices(mesh.positions, camera, &mut self.vertices);
        let chunks = mesh.triangles.len().div_ceil(Self::CHUNK);
        self.chunks.resize_with(chunks, Chunk::default);
        let vertices = &self.vertices;
        mesh.triangles
            .par_chunks(Self::CHUNK)
            .zip(self.chunks.par_iter_mut())
            .enumerate()
            .for_each(|(c, (chunk, out))| {
                out.triangles.clear();
                out.clipped.clear();
                for (k, t) in chunk.iter().enumerate() {
                    let v = t.map(|v| &vertices[v as usize]);
                    let source = (c * Self::CHUNK + k) as u32;
                    setup::screen_triangles(v, source, camera.width, camera.height, out);
                }
            });
    }

    /// Bins the screen triangles by the bands of `height` rows they reach: front faces first,
    /// back faces after. Most back faces lie behind the front faces of their own mesh, and a
    /// sample they no longer win skips its weights and stores (a fresh 512² view of the demo
    /// rasterized 12% faster, 2026-12-24). The frame does not depend on the order: a sample keeps
    /// the nearest surface (only faces that coincide, at one depth on one sample, would go to the
    /// first drawn).
    fn bin(&mut self, height: usize) {
        let bands = height.div_ceil(BAND);
        self.binned.truncate(bands);
        self.binned.iter_mut().for_each(Vec::clear);
        self.binned.resize_with(bands, Vec::new);
        for front in [true, false] {
            for (c, chunk) in self.chunks.iter().enumerate() {
                let facing = chunk.triangles.iter().enumerate();
                for (i, t) in facing.filter(|(_, t)| t.front() == front) {
                    let id = (c as u32) << INDEX_BITS | i as u32;
                    let rows = t.rows();
                    for band in self
                        .binned
                        .iter_mut()
                        .take(rows.1 as usize / BAND + 1)
                        .skip(rows.0 as usize / BAND)
                    {
                        band.push(id);
                    }
                }
            }
        }
    }
}

/// The columns `i` of triangle `t` covered by its `N` samples on each row in turn, exactly and
/// without a division a row. On a row, sample `s` at fixed point `(SUBPIXEL·i + ox_s, y)` is
/// inside edge `e` when `E(i) = step·i + at0 ≥ 1` (`step = a_e·SUBPIXEL`, `at0 = a_e·ox_s + b_e·y +
/// c_e`): for `step > 0` that is `i ≥ −⌊(at0 − 1) / step⌋`, for `step < 0` `i ≤ ⌊(at0 − 1) / −step⌋`,
/// for `step = 0` every column or none. Each edge keeps, per sample, that floor and its remainder;
/// the next row adds `b_e·SUBPIXEL` to every `at0`, so the floor and remainder step by that
/// increment's own (exact integer arithmetic, the same spans as dividing on every row; tested
/// against the reference rasterizer, which tests every sample).
struct SpanWalk<const N: usize> {
    edges: [EdgeWalk<N>; 3],
    /// The triangle's columns.
    columns: (i64, i64),
}

/// One edge of a [`SpanWalk`]: `⌊(at0_s − 1) / divisor⌋` and its remainder in `[0, divisor)` for
/// each sample `s` on the current row.
#[derive(Clone, Copy)]
struct EdgeWalk<const N: usize> {
    /// The sign of the edge's column step: +1 bounds the spans below, −1 above, 0 not at all (its
    /// divisor is then 1, so the floor is `at0 − 1` itself, and a negative one empties the row).
    sign: i64,
    /// `|step|`, or 1.
    divisor: i64,
    /// `⌊b·SUBPIXEL / divisor⌋` and the remainder: a row's step.
    row_quotient: i64,
    row_remainder: i64,
    quotient: [i64; N],
    remainder: [i64; N],
}

impl<const N: usize> SpanWalk<N> {
    /// The walk of `t`'s samples at fixed-point offsets `fixed` (within a pixel) from row `j`.
    fn new(t: &ScreenTriangle, fixed: &[(i64, i64); N], j: i64) -> Self {
        let edges = std::array::from_fn(|e| {
            let step = t.a[e] * SUBPIXEL;
            let divisor = step.abs().max(1);
            let row = t.b[e] * SUBPIXEL;
            let below: [i64; N] = std::array::from_fn(|s| {
                t.a[e] * fixed[s].0 + t.b[e] * (j * SUBPIXEL + fixed[s].1) + t.c[e] - 1
            });
            EdgeWalk {
                sign: step.signum(),
                divisor,
                row_quotient: row.div_euclid(divisor),
                row_remainder: row.rem_euclid(divisor),
                quotient: below.map(|n| n.div_euclid(divisor)),
                remainder: below.map(|n| n.rem_euclid(divisor)),
            }
        });
        Self {
            edges,
            columns: t.columns,
        }
    }

    /// Each sample's span on the current row (`(lo, hi)`, empty when `hi < lo`), within the
    /// triangle's columns.
    #[inline(always)]
    fn spans(&self) -> [(i64, i64); N] {
        std::array::from_fn(|s| {
            let (mut lo, mut hi) = self.columns;
            for e in &self.edges {
                let f = e.quotient[s];
                lo = lo.max(if e.sign > 0 { -f } else { i64::MIN });
                hi = hi.min(if e.sign < 0 || (e.sign == 0 && f < 0) {
                    f
                } else {
                    i64::MAX
                });
            }
            if hi < lo {
                EMPTY_SPAN
            } else {
                (lo, hi)
            }
        })
    }

    /// On to the next row.
    #[inline(always)]
    fn next_row(&mut self) {
        for e in &mut self.edges {
            for s in 0..N {
                let r = e.remainder[s] + e.row_remainder;
                let carry = r >= e.divisor;
                e.remainder[s] = if carry { r - e.divisor } else { r };
                e.quotient[s] += e.row_quotient + i64::from(carry);
            }
        }
    }
}

/// An empty span: outside every column, so that it leaves a union of spans as it is.
const EMPTY_SPAN: (i64, i64) = (i64::MAX / 2, i64::MIN / 2);

/// Rasterizes `mesh` with per-vertex `radiance` from `camera` (whose size sets the frame's), with
/// `samples` per pixel. Each pixel's fragments are shaded as they are found and not kept; a
/// [`RasterCache`] keeps them.
pub fn rasterize(
    mesh: RasterMesh,
    radiance: &[[f32; 3]],
    camera: &Camera,
    samples: Samples,
) -> Frame {
    new_frame(mesh, Some(radiance), camera, samples, None, DRAWING)
}

/// [`rasterize`] drawn as `drawing` says: each way gives the same frame, bit for bit.
#[cfg(test)]
fn rasterize_drawn(
    mesh: RasterMesh,
    radiance: &[[f32; 3]],
    camera: &Camera,
    samples: Samples,
    drawing: Drawing,
) -> Frame {
    new_frame(mesh, Some(radiance), camera, samples, None, drawing)
}

/// What a camera sees of a mesh, independent of the radiance on it: per pixel its coverage and
/// the surfaces its samples saw, as fragments. A fragment is one front-facing mesh triangle and
/// the barycentric weights of its three corners summed over the pixel's samples that saw it,
/// divided by the sample count, so that the pixel's radiance is `Σ_fragments Σ_k w_k · L[corner
/// k]`: the mean of its samples' perspective-correct interpolations, exactly as linear as they
/// are. Samples on back faces cover but add nothing (they are drawn black). An interior pixel has
/// one fragment, a pixel on an edge two to four.
#[derive(Clone, Debug, Default)]
struct Visibility {
    width: u32,
    height: u32,
    /// Triangles of the mesh it was made for (a check on [`Visibility::shade`]'s argument).
    triangles: usize,
    /// Samples a pixel.
    samples: usize,
    /// Per pixel, how many of its samples a surface covers: its coverage times `samples`, a
    /// quarter of the bytes of the coverage itself.
    covered: Vec<u8>,
    /// Per pixel, how many fragments it has (at most the sample count).
    counts: Vec<u8>,
    /// Per band of [`BAND`] rows, its pixels' fragments in pixel order.
    bands: Vec<Vec<Fragment>>,
}

/// One triangle's share of a pixel (see [`Visibility`]).
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C, align(16))]
struct Fragment {
    /// The mesh triangle.
    triangle: u32,
    /// Its corners' weights (in mesh order), already divided by the sample count.
    weights: [f32; 3],
}

/// Per-vertex radiance over a mesh's triangles: what fragments are shaded with (none: black, for a
/// pass that only finds a view's fragments).
#[derive(Clone, Copy)]
struct Shading<'a> {
    triangles: &'a [[u32; 3]],
    radiance: Option<&'a [[f32; 3]]>,
}

impl<'a> Shading<'a> {
    fn new(mesh: RasterMesh<'a>, radiance: Option<&'a [[f32; 3]]>) -> Self {
        Self {
            triangles: mesh.triangles,
            radiance,
        }
    }

    /// A pixel's radiance from its fragments: the one place fragments are shaded, so that a
    /// cached visibility shades exactly as a fresh pass.
    #[inline(always)]
    fn pixel(&self, fragments: &[Fragment]) -> [f32; 3] {
        let mut acc = [0f32; 3];
        let Some(radiance) = self.radiance else {
            return acc;
        };
        for f in fragments {
            let corners = self.triangles[f.triangle as usize];
            for (k, &v) in corners.iter().enumerate() {
                let l = radiance[v as usize];
                for c in 0..3 {
                    acc[c] += f.weights[k] * l[c];
                }
            }
        }
        acc
    }
}

/// A frame of the camera's size: finds the visibility of `mesh` from `camera` with `samples` per
/// pixel (coverage exact and watertight, the depth test on interpolated 1 / view depth, per
/// sample) and shades it from `radiance` (black without: a view found before its radiance). With
/// `kept`, the fragments are kept there, in the buffers it already has; triangles are drawn as
/// `drawing` says.
fn new_frame(
    mesh: RasterMesh,
    radiance: Option<&[[f32; 3]]>,
    camera: &Camera,
    samples: Samples,
    kept: Option<&mut Visibility>,
    drawing: Drawing,
) -> Frame {
    let pixels = camera.width as usize * camera.height as usize;
    let mut frame = Frame {
        width: camera.width,
        height: camera.height,
        rgb: vec![[0.0; 3]; pixels],
        alpha: vec![0.0; pixels],
    };
    let (w, h) = (camera.width as usize, camera.height as usize);
    let mut buffers = SetupBuffers::take();
    buffers.set_up(mesh, camera);
    buffers.bin(h);
    let bands = buffers.binned.len();
    let pass = Pass {
        triangles: &buffers.chunks,
        binned: &buffers.binned,
        width: w,
        shading: Shading::new(mesh, radiance),
        drawing,
    };
    let Some(v) = kept else {
        match samples {
            Samples::One => pass.run::<1>(&mut frame, None),
            Samples::Four => pass.run::<4>(&mut frame, None),
        }
        buffers.give_back();
        return frame;
    };
    v.width = camera.width;
    v.height = camera.height;
    v.triangles = mesh.triangles.len();
    v.counts.resize(w * h, 0);
    v.bands.resize_with(bands, Vec::new);
    let kept = Some((v.counts.as_mut_slice(), v.bands.as_mut_slice()));
    match samples {
        Samples::One => pass.run::<1>(&mut frame, kept),
        Samples::Four => pass.run::<4>(&mut frame, kept),
    }
    buffers.give_back();
    // The coverage is a count of samples over their number, so the count is exact.
    v.samples = samples.count();
    let n = v.samples as f32;
    v.covered.clear();
    v.covered
        .extend(frame.alpha.iter().map(|&a| (a * n).round() as u8));
    frame
}

impl Visibility {
    /// The frame of per-vertex `radiance` over the mesh triangles `triangles` (those this
    /// visibility was made from).
    ///
    /// # Panics
    /// When `triangles` is not as long as the mesh's, or `radiance` misses a vertex.
    fn shade(&self, triangles: &[[u32; 3]], radiance: &[[f32; 3]]) -> Frame {
        assert_eq!(
            triangles.len(),
            self.triangles,
            "shaded with another mesh than its own"
        );
        let shading = Shading {
            triangles,
            radiance: Some(radiance),
        };
        let (w, pixels) = (self.width as usize, self.covered.len());
        assert!(
            self.counts.len() == pixels && self.bands.len() == pixels.div_ceil(w * BAND),
            "a visibility of its own size"
        );
        // Every pixel is written once below, so not zeroed first (the zeroing was 3% of the
        // server's CPU under 128 lighting-only sessions, 2026-12-24).
        let mut rgb: Vec<[f32; 3]> = Vec::with_capacity(pixels);
        rgb.spare_capacity_mut()[..pixels]
            .par_chunks_mut(w * BAND)
            .zip(self.counts.par_chunks(w * BAND))
            .zip(self.bands.par_iter())
            .for_each(|((rgb, counts), fragments)| {
                let mut at = 0;
                for (out, &n) in rgb.iter_mut().zip(counts) {
                    let n = n as usize;
                    out.write(shading.pixel(&fragments[at..at + n]));
                    at += n;
                }
            });
        // SAFETY: the bands' chunks above cover the first `pixels` elements (as many chunks as
        // bands, `counts` as long as them, asserted), and each element was written.
        unsafe { rgb.set_len(pixels) };
        Frame {
            width: self.width,
            height: self.height,
            rgb,
            alpha: self.coverage(),
        }
    }

    /// Per pixel, the fraction of its samples that a surface covers: the frame's alpha, with the
    /// bits a fresh pass gives it (the count times the reciprocal of the sample count).
    fn coverage(&self) -> Vec<f32> {
        let scale = 1.0 / self.samples as f32;
        self.covered.iter().map(|&c| c as f32 * scale).collect()
    }

    /// The bytes it holds.
    fn bytes(&self) -> usize {
        self.covered.capacity()
            + self.counts.capacity()
            + self
                .bands
                .iter()
                .map(|b| b.capacity() * std::mem::size_of::<Fragment>())
                .sum::<usize>()
    }
}

/// The last visibility a client's frames used, so that a frame whose camera has not moved (a
/// lighting or material edit) is only shaded: one client's cache (a session's), used one frame at
/// a time. When the camera moves, the new visibility is found into the old one's buffers.
///
/// A mesh is known by its slices' addresses and lengths. So the caller must not change a mesh it
/// has rasterized through the cache while that memory stays in use (a session holds its scene,
/// whose meshes do not change, for as long as it lives).
#[derive(Debug, Default)]
pub struct RasterCache {
    key: Option<CacheKey>,
    /// Its own, or one a [`SharedViews`] lends (shared: a new view is then found into new
    /// buffers).
    visibility: std::sync::Arc<Visibility>,
    /// Frames that reused the cached visibility.
    pub hits: u64,
    /// Frames that had to find it.
    pub misses: u64,
}

#[derive(Clone, Debug, PartialEq)]
struct CacheKey {
    positions: (usize, usize),
    triangles: (usize, usize),
    camera: Camera,
    samples: Samples,
}

impl CacheKey {
    /// The view of `mesh` (known by its slices' addresses and lengths) from `camera`.
    fn of(mesh: RasterMesh, camera: &Camera, samples: Samples) -> Self {
        Self {
            positions: (mesh.positions.as_ptr() as usize, mesh.positions.len()),
            triangles: (mesh.triangles.as_ptr() as usize, mesh.triangles.len()),
            camera: *camera,
            samples,
        }
    }
}

impl RasterCache {
    /// [`rasterize`], with the visibility of the last call when it had the same mesh, camera and
    /// samples: the same frame, bit for bit.
    pub fn rasterize(
        &mut self,
        mesh: RasterMesh,
        radiance: &[[f32; 3]],
        camera: &Camera,
        samples: Samples,
    ) -> Frame {
        self.rasterize_shared(None, mesh, radiance, camera, samples)
    }

    /// [`Self::rasterize`], and when the view is not this cache's, `shared`'s visibility of it
    /// if it has one (a hit; the same frame, bit for bit). A view this cache finds is offered to
    /// `shared` ([`SharedViews`] keeps the views more than one frame has needed).
    pub fn rasterize_shared(
        &mut self,
        shared: Option<&SharedViews>,
        mesh: RasterMesh,
        radiance: &[[f32; 3]],
        camera: &Camera,
        samples: Samples,
    ) -> Frame {
        match self.take_view(shared, mesh, Some(radiance), camera, samples) {
            Some(frame) => frame,
            None => self.visibility.shade(mesh.triangles, radiance),
        }
    }

    /// Makes the view of `mesh` from `camera` with `samples` this cache's, before its radiance is
    /// known: `shared`'s when it keeps it, else found (and offered to `shared`) without shading.
    /// Then [`Self::read_vertices`] answers for it, and the next [`Self::rasterize_shared`] of it
    /// only shades: a frame can evaluate just the vertices its view reads, whatever the view.
    pub fn find_view(
        &mut self,
        shared: Option<&SharedViews>,
        mesh: RasterMesh,
        camera: &Camera,
        samples: Samples,
    ) {
        self.take_view(shared, mesh, None, camera, samples);
    }

    /// The view made this cache's: `None` when it was (a hit), or `shared` kept it; else it is
    /// found, with its frame shaded from `radiance` as it is found (black without).
    fn take_view(
        &mut self,
        shared: Option<&SharedViews>,
        mesh: RasterMesh,
        radiance: Option<&[[f32; 3]]>,
        camera: &Camera,
        samples: Samples,
    ) -> Option<Frame> {
        let key = CacheKey::of(mesh, camera, samples);
        if self.key.as_ref() == Some(&key) {
            self.hits += 1;
            return None;
        }
        if let Some(v) = shared.and_then(|s| s.get(&key)) {
            self.hits += 1;
            self.visibility = v;
            self.key = Some(key);
            return None;
        }
        self.misses += 1;
        // Unset while the new one is found: a panic midway leaves no key on half a visibility.
        self.key = None;
        if std::sync::Arc::get_mut(&mut self.visibility).is_none() {
            self.visibility = Default::default();
        }
        let visibility = std::sync::Arc::get_mut(&mut self.visibility).expect("just made unique");
        let frame = new_frame(mesh, radiance, camera, samples, Some(visibility), DRAWING);
        if let Some(s) = shared {
            s.offer(&key, &self.visibility);
        }
        self.key = Some(key);
        Some(frame)
    }

    /// The vertices whose radiance the next [`Self::rasterize`] of `mesh` from `camera` with
    /// `samples` reads, when this cache holds that view's visibility (the corners of every
    /// triangle with a fragment in it, `mask[v]`); `None` when the view is not the cached one (its
    /// rasterization finds a new visibility, which may read any vertex). A frame shaded from
    /// radiance that is right at these vertices, whatever it holds at the others, is the same
    /// frame bit for bit: an evaluator may compute only these.
    pub fn read_vertices(
        &self,
        mesh: RasterMesh,
        camera: &Camera,
        samples: Samples,
    ) -> Option<Vec<bool>> {
        if self.key.as_ref() != Some(&CacheKey::of(mesh, camera, samples)) {
            return None;
        }
        let mut mask = vec![false; mesh.positions.len()];
        let mut last = u32::MAX;
        for fragment in self.visibility.bands.iter().flatten() {
            // Neighbouring fragments are mostly of one triangle.
            if fragment.triangle != last {
                last = fragment.triangle;
                for &v in &mesh.triangles[last as usize] {
                    mask[v as usize] = true;
                }
            }
        }
        Some(mask)
    }

    /// The bytes the cached visibility holds, when it is this cache's own (0 while it is a view a
    /// [`SharedViews`] keeps, which counts it).
    pub fn bytes(&self) -> usize {
        match std::sync::Arc::strong_count(&self.visibility) {
            1 => self.visibility.bytes(),
            _ => 0,
        }
    }
}

/// One visibility pass over every band, in parallel.
struct Pass<'a> {
    triangles: &'a [Chunk],
    binned: &'a [Vec<u32>],
    width: usize,
    shading: Shading<'a>,
    drawing: Drawing,
}

impl<'a> Pass<'a> {
    /// Band `k`, whose triangles are `tris`.
    fn band<'b>(&self, k: usize, tris: &'b [u32]) -> Band<'b>
    where
        'a: 'b,
    {
        Band {
            triangles: self.triangles,
            tris,
            y0: (k * BAND) as i64,
            width: self.width,
            drawing: self.drawing,
        }
    }

    /// Runs the bands with `N` samples a pixel into `frame`'s rows; with `kept`, each band's
    /// fragment counts and fragments are kept there (one vector per band, reused). Each worker
    /// keeps one band's sample buffer (and, when nothing is kept, one band's counts and
    /// fragments) for all the bands it takes: fresh buffers per band cost megabytes of page
    /// faults at 1024².
    fn run<const N: usize>(
        &self,
        frame: &mut Frame,
        kept: Option<(&mut [u8], &mut [Vec<Fragment>])>,
    ) {
        let rows = self.width * BAND;
        let bands = frame
            .rgb
            .par_chunks_mut(rows)
            .zip(frame.alpha.par_chunks_mut(rows))
            .zip(self.binned.par_iter())
            .enumerate();
        let shading = &self.shading;
        match kept {
            Some((counts, fragments)) => bands
                .zip(counts.par_chunks_mut(rows))
                .zip(fragments.par_iter_mut())
                .for_each_init(
                    Vec::new,
                    |scratch, (((k, ((rgb, alpha), tris)), counts), fragments)| {
                        self.band(k, tris)
                            .rasterize::<N>(rgb, alpha, counts, fragments, shading, scratch);
                    },
                ),
            None => bands.for_each_init(
                || (Vec::new(), Vec::new(), Vec::new()),
                |(scratch, counts, fragments), (k, ((rgb, alpha), tris))| {
                    counts.resize(rgb.len(), 0);
                    self.band(k, tris)
                        .rasterize::<N>(rgb, alpha, counts, fragments, shading, scratch);
                },
            ),
        }
    }
}

/// The `N` samples of one pixel, each with the nearest surface's 1 / view depth so far (0: none),
/// its barycentric weights and its tag ([`ScreenTriangle::tag`]), channel-planar so that the samples of a pixel
/// are processed as one vector.
#[derive(Clone, Copy)]
#[repr(C, align(16))]
struct PixelSamples<const N: usize> {
    q: [f32; N],
    weights: [[f32; N]; 3],
    tag: [u32; N],
}

/// A triangle's per-sample constants on one row: the weights of vertices 1 and 2 at the row's
/// pixel 0, in pixels from the triangle's origin.
#[derive(Clone, Copy)]
#[repr(C, align(16))]
struct RowLanes<const N: usize> {
    l1: [f32; N],
    l2: [f32; N],
}

impl<const N: usize> RowLanes<N> {
    /// On row `y` (pixels below the triangle's origin), for samples at `positions` in a pixel.
    #[inline(always)]
    fn at(t: &Interpolation, positions: &[[f32; 2]; N], y: f32) -> Self {
        let [p1, p2] = t.planes;
        Self {
            l1: std::array::from_fn(|s| {
                p1[0] + p1[1] * positions[s][0] + p1[2] * (y + positions[s][1])
            }),
            l2: std::array::from_fn(|s| {
                p2[0] + p2[1] * positions[s][0] + p2[2] * (y + positions[s][1])
            }),
        }
    }
}

/// Each sample's covered span on one row, in pixels from the triangle's origin (`first > last`:
/// none).
#[derive(Clone, Copy)]
#[repr(C, align(16))]
struct RowSpans<const N: usize> {
    first: [f32; N],
    last: [f32; N],
}

/// Takes the samples of the pixel `x` pixels right of the triangle's origin that are `covered`
/// and nearer, for the triangle tagged `tag`: the portable kernel.
#[inline(always)]
fn shade_pixel<const N: usize>(
    px: &mut PixelSamples<N>,
    lanes: &RowLanes<N>,
    t: &Interpolation,
    x: f32,
    tag: u32,
    covered: [bool; N],
) {
    let [p1, p2] = t.planes;
    let l1: [f32; N] = std::array::from_fn(|s| (lanes.l1[s] + p1[1] * x).max(0.0));
    let l2: [f32; N] = std::array::from_fn(|s| (lanes.l2[s] + p2[1] * x).max(0.0));
    let l0: [f32; N] = std::array::from_fn(|s| (1.0 - l1[s] - l2[s]).max(0.0));
    let q: [f32; N] = std::array::from_fn(|s| l0[s] * t.q[0] + l1[s] * t.q[1] + l2[s] * t.q[2]);
    for s in 0..N {
        if covered[s] & (q[s] > px.q[s]) {
            let inverse = 1.0 / q[s];
            for c in 0..3 {
                px.weights[c][s] =
                    (l0[s] * t.qw[0][c] + l1[s] * t.qw[1][c] + l2[s] * t.qw[2][c]) * inverse;
            }
            px.q[s] = q[s];
            px.tag[s] = tag;
        }
    }
}

/// The four-sample kernel in SSE2 (every x86-64 CPU has it): the samples of a pixel are one
/// vector, and whether a sample is taken is a lane mask, never a branch.
#[cfg(target_arch = "x86_64")]
mod sse {
    use std::arch::x86_64::*;

    use super::{Interpolation, PixelSamples, RowLanes, RowSpans, ScreenTriangle, SUBPIXEL};

    /// A narrow triangle's three edge functions at a pixel's four samples, in 32-bit lanes: their
    /// values at the current row's first column of its box, and their steps a column and a row.
    pub(super) struct BoxEdges {
        at: [__m128i; 3],
        column: [__m128i; 3],
        row: [__m128i; 3],
    }

    impl BoxEdges {
        /// `t`'s edges at the samples (fixed-point offsets `fixed` in a pixel) of pixel `origin`
        /// (column, row), for a walk over `size` (columns, rows) pixels from it; `None` when a
        /// value the walk reaches (a step past the last column and row included) does not fit
        /// in 32 bits.
        #[inline(always)]
        pub(super) fn new(
            t: &ScreenTriangle,
            fixed: &[(i64, i64); 4],
            origin: (i64, i64),
            size: (i64, i64),
        ) -> Option<Self> {
            let mut at = [[0i32; 4]; 3];
            for e in 0..3 {
                let (dx, dy) = (t.a[e] * SUBPIXEL, t.b[e] * SUBPIXEL);
                for s in 0..4 {
                    let v = t.a[e] * (origin.0 * SUBPIXEL + fixed[s].0)
                        + t.b[e] * (origin.1 * SUBPIXEL + fixed[s].1)
                        + t.c[e];
                    if v.abs() + dx.abs() * size.0 + dy.abs() * size.1 > i32::MAX as i64 {
                        return None;
                    }
                    at[e][s] = v as i32;
                }
            }
            // SAFETY: SSE2 is part of x86-64; the values fit in 32 bits (checked above; the steps
            // are at most the values' reach).
            unsafe {
                Some(Self {
                    at: at.map(|v| _mm_setr_epi32(v[0], v[1], v[2], v[3])),
                    column: std::array::from_fn(|e| _mm_set1_epi32((t.a[e] * SUBPIXEL) as i32)),
                    row: std::array::from_fn(|e| _mm_set1_epi32((t.b[e] * SUBPIXEL) as i32)),
                })
            }
        }

        /// Calls `take(pixel, i, covered)` for each pixel of `row` (the current row's, from the
        /// box's first column; `i` counts from it) that a sample of the triangle is inside, with
        /// those samples' lane mask; then steps to the next row.
        #[inline(always)]
        pub(super) fn row(
            &mut self,
            row: &mut [PixelSamples<4>],
            mut take: impl FnMut(&mut PixelSamples<4>, i64, __m128),
        ) {
            let mut edges = self.at;
            for (i, px) in row.iter_mut().enumerate() {
                let covered = inside(&edges);
                // SAFETY: SSE2 is part of x86-64.
                unsafe {
                    if _mm_movemask_ps(covered) != 0 {
                        take(px, i as i64, covered);
                    }
                    for e in 0..3 {
                        edges[e] = _mm_add_epi32(edges[e], self.column[e]);
                    }
                }
            }
            for e in 0..3 {
                // SAFETY: SSE2 is part of x86-64.
                self.at[e] = unsafe { _mm_add_epi32(self.at[e], self.row[e]) };
            }
        }
    }

    /// The samples whose span holds column `x` (a lane mask).
    #[inline(always)]
    pub(super) fn within(spans: &RowSpans<4>, x: f32) -> __m128 {
        // SAFETY: SSE2 is part of x86-64; the loads are of 16-byte-aligned [f32; 4]s.
        unsafe {
            let xv = _mm_set1_ps(x);
            _mm_and_ps(
                _mm_cmpge_ps(xv, _mm_load_ps(spans.first.as_ptr())),
                _mm_cmple_ps(xv, _mm_load_ps(spans.last.as_ptr())),
            )
        }
    }

    /// The samples inside all three edges whose values at them are `edges` (exact integers: a
    /// sample is inside when every value is positive; a lane mask).
    #[inline(always)]
    pub(super) fn inside(edges: &[__m128i; 3]) -> __m128 {
        // SAFETY: SSE2 is part of x86-64.
        unsafe {
            let zero = _mm_setzero_si128();
            _mm_castsi128_ps(_mm_and_si128(
                _mm_and_si128(
                    _mm_cmpgt_epi32(edges[0], zero),
                    _mm_cmpgt_epi32(edges[1], zero),
                ),
                _mm_cmpgt_epi32(edges[2], zero),
            ))
        }
    }

    /// [`super::shade_pixel`] for four samples, `covered` a lane mask; the same arithmetic in the
    /// same order.
    #[inline(always)]
    pub(super) fn shade_pixel(
        px: &mut PixelSamples<4>,
        lanes: &RowLanes<4>,
        t: &Interpolation,
        x: f32,
        tag: u32,
        covered: __m128,
    ) {
        // SAFETY: SSE2 is part of x86-64; the loads and stores are of 16-byte-aligned [f32; 4]s
        // and [u32; 4]s.
        unsafe {
            let xv = _mm_set1_ps(x);
            let zero = _mm_setzero_ps();
            let [p1, p2] = t.planes;
            let l1 = _mm_max_ps(
                _mm_add_ps(
                    _mm_load_ps(lanes.l1.as_ptr()),
                    _mm_mul_ps(_mm_set1_ps(p1[1]), xv),
                ),
                zero,
            );
            let l2 = _mm_max_ps(
                _mm_add_ps(
                    _mm_load_ps(lanes.l2.as_ptr()),
                    _mm_mul_ps(_mm_set1_ps(p2[1]), xv),
                ),
                zero,
            );
            let l0 = _mm_max_ps(_mm_sub_ps(_mm_sub_ps(_mm_set1_ps(1.0), l1), l2), zero);
            let weigh = |a: f32, b: f32, c: f32| {
                _mm_add_ps(
                    _mm_add_ps(
                        _mm_mul_ps(l0, _mm_set1_ps(a)),
                        _mm_mul_ps(l1, _mm_set1_ps(b)),
                    ),
                    _mm_mul_ps(l2, _mm_set1_ps(c)),
                )
            };
            let q = weigh(t.q[0], t.q[1], t.q[2]);
            let old_q = _mm_load_ps(px.q.as_ptr());
            let take = _mm_and_ps(covered, _mm_cmpgt_ps(q, old_q));
            if _mm_movemask_ps(take) == 0 {
                return;
            }
            let select = |new: __m128, old: __m128| {
                _mm_or_ps(_mm_and_ps(take, new), _mm_andnot_ps(take, old))
            };
            let inverse = _mm_div_ps(_mm_set1_ps(1.0), q);
            for c in 0..3 {
                let value = _mm_mul_ps(weigh(t.qw[0][c], t.qw[1][c], t.qw[2][c]), inverse);
                let old = _mm_load_ps(px.weights[c].as_ptr());
                _mm_store_ps(px.weights[c].as_mut_ptr(), select(value, old));
            }
            _mm_store_ps(px.q.as_mut_ptr(), select(q, old_q));
            let tags = px.tag.as_mut_ptr().cast::<__m128i>();
            let old_tag = _mm_castsi128_ps(_mm_load_si128(tags));
            let new_tag = _mm_castsi128_ps(_mm_set1_epi32(tag as i32));
            _mm_store_si128(tags, _mm_castps_si128(select(new_tag, old_tag)));
        }
    }
}

/// What a band's front faces left: per run of [`Nearest::COLUMNS`] pixels of each row, the least
/// 1 / view depth its samples hold (0 where one is uncovered), so that a back face behind all of
/// it is skipped. Most back faces of a closed mesh are: along an orbit of the served demo at 512²,
/// 84% of a band's back faces were skipped, and fresh views took 8-15% less CPU time
/// (docs/BENCHMARKS.md). The frame is the same bit for bit, since a sample takes a surface only
/// when it is strictly nearer than what it holds.
struct Nearest {
    /// Runs a row.
    runs: usize,
    least: Vec<f32>,
}

impl Nearest {
    /// Pixels a run.
    const COLUMNS: usize = 4;

    /// Of a band's sample buffer `pixels`, rows of `width`.
    fn of<const N: usize>(pixels: &[PixelSamples<N>], width: usize) -> Self {
        let least = pixels
            .chunks(width)
            .flat_map(|row| {
                row.chunks(Self::COLUMNS).map(|run| {
                    // Lane by lane first (one vector minimum a pixel), then across the lanes.
                    let lanes = run.iter().fold([f32::INFINITY; N], |m, p| {
                        std::array::from_fn(|s| if p.q[s] < m[s] { p.q[s] } else { m[s] })
                    });
                    lanes
                        .into_iter()
                        .fold(f32::INFINITY, |m, q| if q < m { q } else { m })
                })
            })
            .collect();
        Self {
            runs: width.div_ceil(Self::COLUMNS),
            least,
        }
    }

    /// Whether every sample of a triangle's box (its `columns` on the band's rows `rows`, counted
    /// from the band's first) holds a surface nearer than any point of the triangle, whose corners
    /// are at 1 / view depth `q`. 1 / view depth is affine over the triangle, so its greatest is
    /// at a corner; the kernels' barycentrics, clamped at zero, may
    /// exceed it by a rounding, which the margin covers.
    fn hides(&self, q: &[f32; 3], columns: (i64, i64), rows: (i64, i64)) -> bool {
        let far = q.iter().fold(0f32, |m, &q| m.max(q)) * (1.0 + 1e-5);
        let runs = (
            columns.0 as usize / Self::COLUMNS,
            columns.1 as usize / Self::COLUMNS,
        );
        (rows.0..=rows.1).all(|r| {
            let row = r as usize * self.runs;
            self.least[row + runs.0..=row + runs.1]
                .iter()
                .all(|&q| q > far)
        })
    }
}

/// One band of rows and the triangles that reach it.
struct Band<'a> {
    triangles: &'a [Chunk],
    tris: &'a [u32],
    y0: i64,
    width: usize,
    drawing: Drawing,
}

impl Band<'_> {
    /// Finds the band's visibility with the `N`-sample pattern and shades it: its rows of `rgb`,
    /// `alpha` and `counts` (as long as `alpha` or longer), and its `fragments` (cleared first);
    /// `scratch` is the sample buffer (cleared on entry, left cleared).
    fn rasterize<const N: usize>(
        &self,
        rgb: &mut [[f32; 3]],
        alpha: &mut [f32],
        counts: &mut [u8],
        fragments: &mut Vec<Fragment>,
        shading: &Shading,
        scratch: &mut Vec<PixelSamples<N>>,
    ) {
        let positions: [[f32; 2]; N] = match N {
            1 => std::array::from_fn(|s| Samples::One.positions()[s]),
            _ => std::array::from_fn(|s| Samples::Four.positions()[s]),
        };
        let fixed =
            positions.map(|[x, y]| ((x * SUBPIXEL as f32) as i64, (y * SUBPIXEL as f32) as i64));
        let w = self.width;
        let rows = alpha.len() / w;
        let y1 = self.y0 + rows as i64 - 1;
        let empty = PixelSamples::<N> {
            q: [0.0; N],
            weights: [[0.0; N]; 3],
            tag: [0; N],
        };
        if scratch.len() < rows * w {
            scratch.resize(rows * w, empty);
        }
        let pixels = &mut scratch[..rows * w];
        let mut nearest = None;
        for &k in self.tris {
            let (packed, clipped) = screen_triangle(self.triangles, k);
            let rows = packed.rows();
            let rows = (rows.0.max(self.y0), rows.1.min(y1));
            // The band's back faces come after its front faces ([`SetupBuffers::bin`]): one
            // behind what the front faces left everywhere in its box changes nothing.
            if !packed.front() && self.drawing.skip_hidden_backs {
                let nearest = nearest.get_or_insert_with(|| Nearest::of(pixels, w));
                let box_rows = (rows.0 - self.y0, rows.1 - self.y0);
                if nearest.hides(&packed.q, packed.columns(), box_rows) {
                    continue;
                }
            }
            let t = &packed.unpack(clipped);
            #[cfg(target_arch = "x86_64")]
            if N == 4 && t.columns.1 - t.columns.0 < self.drawing.box_columns {
                // SAFETY: with N = 4 the types are the same (a slice cast keeps its length).
                let pixels4 =
                    unsafe { &mut *(pixels as *mut [PixelSamples<N>] as *mut [PixelSamples<4>]) };
                let positions4: &[[f32; 2]; 4] = positions[..].try_into().expect("N = 4");
                let fixed4: &[(i64, i64); 4] = fixed[..].try_into().expect("N = 4");
                if self.fill_box(t, rows, positions4, fixed4, pixels4) {
                    continue;
                }
            }
            self.fill_spans(t, rows, &positions, &fixed, pixels);
        }
        // Resolve: coverage counts every covered sample, back faces included; each front-facing
        // triangle the samples saw becomes one fragment with their weights summed.
        let scale = 1.0 / N as f32;
        fragments.clear();
        for (((out, a), n), px) in rgb
            .iter_mut()
            .zip(alpha.iter_mut())
            .zip(counts.iter_mut())
            .zip(pixels.iter_mut())
        {
            let first = fragments.len();
            // The common cases first: no sample covered (the background), and every sample on
            // one front triangle (inside a triangle).
            if px.q.iter().all(|&q| q <= 0.0) {
                (*out, *a, *n) = ([0.0; 3], 0.0, 0);
                continue;
            }
            let tag = px.tag[0];
            if tag >> 31 == 0 && px.q.iter().all(|&q| q > 0.0) && px.tag.iter().all(|&t| t == tag) {
                let weights = px.weights.map(|w| w.iter().sum::<f32>() * scale);
                fragments.push(Fragment {
                    triangle: tag,
                    weights,
                });
                (*a, *n) = (1.0, 1);
                *out = shading.pixel(&fragments[first..]);
                *px = empty;
                continue;
            }
            let mut covered = 0;
            for s in 0..N {
                if px.q[s] <= 0.0 {
                    continue;
                }
                covered += 1;
                if px.tag[s] >> 31 != 0 {
                    continue;
                }
                let weights = [0, 1, 2].map(|c| px.weights[c][s] * scale);
                match fragments[first..]
                    .iter_mut()
                    .find(|f: &&mut Fragment| f.triangle == px.tag[s])
                {
                    Some(f) => {
                        for c in 0..3 {
                            f.weights[c] += weights[c];
                        }
                    }
                    None => fragments.push(Fragment {
                        triangle: px.tag[s],
                        weights,
                    }),
                }
            }
            *a = covered as f32 * scale;
            *n = (fragments.len() - first) as u8;
            *out = shading.pixel(&fragments[first..]);
            *px = empty;
        }
    }
}

impl Band<'_> {
    /// Takes the samples of `t` on `rows` (of this band) into `pixels` (the band's), walking each
    /// sample's exact span row by row ([`SpanWalk`]).
    fn fill_spans<const N: usize>(
        &self,
        t: &ScreenTriangle,
        rows: (i64, i64),
        positions: &[[f32; 2]; N],
        fixed: &[(i64, i64); N],
        pixels: &mut [PixelSamples<N>],
    ) {
        let interp = Interpolation::of(t);
        let tag = t.tag();
        let mut walk = SpanWalk::new(t, fixed, rows.0);
        for j in rows.0..=rows.1 {
            // Each sample's exact span on this row, and their union.
            let spans = walk.spans();
            walk.next_row();
            let lo = spans.iter().map(|s| s.0).min().unwrap();
            let hi = spans.iter().map(|s| s.1).max().unwrap();
            if hi < lo {
                continue;
            }
            let lanes = RowLanes::at(&interp, positions, (j - interp.origin.1) as f32);
            let bounds = RowSpans::<N> {
                first: spans.map(|s| (s.0 - interp.origin.0) as f32),
                last: spans.map(|s| (s.1 - interp.origin.0) as f32),
            };
            let row = &mut pixels[(j - self.y0) as usize * self.width..][..self.width];
            for (i, px) in (lo..=hi).zip(&mut row[lo as usize..=hi as usize]) {
                let x = (i - interp.origin.0) as f32;
                #[cfg(target_arch = "x86_64")]
                if N == 4 {
                    // SAFETY: with N = 4 the types are the same.
                    let (px, lanes, bounds) = unsafe {
                        (
                            &mut *(px as *mut PixelSamples<N>).cast::<PixelSamples<4>>(),
                            &*(&lanes as *const RowLanes<N>).cast::<RowLanes<4>>(),
                            &*(&bounds as *const RowSpans<N>).cast::<RowSpans<4>>(),
                        )
                    };
                    sse::shade_pixel(px, lanes, &interp, x, tag, sse::within(bounds, x));
                    continue;
                }
                let covered =
                    std::array::from_fn(|s| (x >= bounds.first[s]) & (x <= bounds.last[s]));
                shade_pixel(px, &lanes, &interp, x, tag, covered);
            }
        }
    }

    /// Takes the four samples a pixel of `t` on `rows` (of this band) into `pixels` (the band's),
    /// testing every sample of its columns against its edge functions, stepped exactly in SSE2's
    /// 32-bit lanes: for a narrow triangle (most of a detailed mesh's cover a few pixels) that
    /// costs less than finding its spans. `false`, with nothing drawn, where an edge value the
    /// walk reaches does not fit in 32 bits.
    #[cfg(target_arch = "x86_64")]
    fn fill_box(
        &self,
        t: &ScreenTriangle,
        rows: (i64, i64),
        positions: &[[f32; 2]; 4],
        fixed: &[(i64, i64); 4],
        pixels: &mut [PixelSamples<4>],
    ) -> bool {
        let (i0, i1) = t.columns;
        let size = (i1 - i0 + 1, rows.1 - rows.0 + 1);
        let Some(mut edges) = sse::BoxEdges::new(t, fixed, (i0, rows.0), size) else {
            return false;
        };
        let interp = Interpolation::of(t);
        let tag = t.tag();
        for j in rows.0..=rows.1 {
            let lanes = RowLanes::at(&interp, positions, (j - interp.origin.1) as f32);
            let at = (j - self.y0) as usize * self.width;
            edges.row(
                &mut pixels[at + i0 as usize..=at + i1 as usize],
                |px, i, covered| {
                    let x = (i0 + i - interp.origin.0) as f32;
                    sse::shade_pixel(px, &lanes, &interp, x, tag, covered);
                },
            );
        }
        true
    }
}

/// A triangle's screen-space interpolation: barycentric weights are affine in the sample position,
/// `λ_k = g_k + gx_k·x + gy_k·y` for vertices 1 and 2 (vertex 0 takes the rest, and weights are
/// clamped at 0 against rounding), in pixels from the corner of the triangle's pixel box (small
/// numbers, so single precision keeps them exact enough); the perspective-correct weights in the
/// source triangle are `Σ λ_k q_k w_k / Σ λ_k q_k`, and `Σ λ_k q_k` is the interpolated 1 / view
/// depth that the depth test compares.
pub(crate) struct Interpolation {
    /// The pixel box's corner `(column, row)`.
    pub origin: (i64, i64),
    /// Per weight (vertices 1 and 2): value at the origin, x and y slopes per pixel.
    planes: [[f32; 3]; 2],
    q: [f32; 3],
    /// Each vertex's barycentric weights times its `q`.
    qw: [[f32; 3]; 3],
}

impl Interpolation {
    pub fn of(t: &ScreenTriangle) -> Self {
        // λ_1 = E_2 / area (edge 2 runs v2 → v0, opposite v1) and λ_2 = E_0 / area, both zero at v0.
        let area = (t.a[0] * t.fixed[2][0] + t.b[0] * t.fixed[2][1] + t.c[0]) as f64;
        let origin = (t.columns.0, t.rows.0);
        let unit = SUBPIXEL as f64;
        let (dx, dy) = (
            origin.0 as f64 - t.fixed[0][0] as f64 / unit,
            origin.1 as f64 - t.fixed[0][1] as f64 / unit,
        );
        let plane = |e: usize| {
            let gx = t.a[e] as f64 * unit / area;
            let gy = t.b[e] as f64 * unit / area;
            [(gx * dx + gy * dy) as f32, gx as f32, gy as f32]
        };
        Self {
            origin,
            planes: [plane(2), plane(0)],
            q: t.q,
            qw: std::array::from_fn(|k| t.weights[k].map(|c| c * t.q[k])),
        }
    }
}

#[cfg(test)]
mod tests;
