//! From world-space triangles to screen triangles ready to rasterize: the camera's clip space,
//! clipping at the near plane and a guard band, snapping to the fixed-point grid, and the exact
//! integer edge functions with their fill rule. Both rasterizers start here.
//!
//! # Coverage
//! Vertex positions are snapped to 1/[`SUBPIXEL`] of a pixel (as GPUs do; Vulkan devices have 8 or
//! more sub-pixel bits). A sample at fixed-point `(X, Y)` is inside a triangle when each edge function
//! `E_ab = (x_b − x_a)(Y − y_a) − (y_b − y_a)(X − x_a)`, evaluated exactly in `i64` for the triangle
//! wound so that its area is positive, is positive, or zero on a *top* or *left* edge (image y
//! down: an edge going right, `Δy = 0 ∧ Δx > 0`, is a top edge; one going up, `Δy < 0`, a left edge).
//! Two triangles that share an edge traverse it in opposite directions, so a sample on it belongs to
//! exactly one of them: a closed mesh covers every sample inside its silhouette exactly once.
//!
//! # Clipping
//! Triangles that reach behind the near plane (`NEAR`, the GPU rasterizer's too) or beyond a guard
//! band around the image (which keeps fixed-point products within `i64`) are clipped in clip space
//! (Sutherland–Hodgman, then a fan). An edge is always cut from its lexicographically smaller end,
//! so the triangles on either side of a clipped edge get the same new vertex, bit for bit.

use glam::Vec3;
use protocol::Camera;

/// Sub-pixel grid: vertices snap to 1/256 pixel.
pub const SUBPIXEL: i64 = 256;

/// Nearest view depth drawn, scene units (the GPU rasterizer's near plane too).
pub const NEAR: f32 = 1e-4;

/// The guard band: clip-space `|x|, |y| ≤ GUARD · w`, about 2²⁰ pixels at the largest image side, so
/// that fixed-point coordinates stay below 2³⁰ and edge-function products below 2⁶².
const GUARD: f32 = 500.0;

/// A vertex in the camera's clip space: `x = rel·right / tan(fov/2)`, `y = rel·image_up /
/// (tan(fov/2) · H/W)`, `w` the view depth; `x/w` and `y/w` are the film coordinates in [−1, 1].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClipVertex {
    pub x: f32,
    pub y: f32,
    pub w: f32,
    /// Barycentric weights of the point in its source triangle, one per source corner
    /// (interpolated perspective-correctly): a unit vector at a corner, a blend where clipping
    /// cut an edge.
    pub weights: [f32; 3],
}

/// A vertex as every triangle at it needs it, found once a vertex rather than once a corner: in
/// clip space (weights zero: a triangle's corners set them), its clip-plane outcode and, when it is
/// inside every plane, its position snapped to the fixed-point grid and its 1 / view depth.
#[derive(Clone, Copy, Debug)]
pub struct ProjectedVertex {
    pub clip: ClipVertex,
    code: u8,
    fixed: [i64; 2],
    q: f32,
}

/// Every vertex projected for `camera`, into `out` (replacing what it held, in the memory it has).
pub fn project_vertices(positions: &[[f32; 3]], camera: &Camera, out: &mut Vec<ProjectedVertex>) {
    use rayon::prelude::*;
    let frame = camera.frame();
    let t = frame.tan_half_fov;
    let aspect = camera.height as f32 / camera.width as f32;
    let right = frame.right / t;
    let up = frame.image_up / (t * aspect);
    positions
        .par_iter()
        .map(|&p| {
            let rel = Vec3::from(p) - frame.origin;
            let clip = ClipVertex {
                x: rel.dot(right),
                y: rel.dot(up),
                w: rel.dot(frame.forward),
                weights: [0.0; 3],
            };
            let code = outcode(&clip);
            let (fixed, q) = match code {
                0 => (snap(&clip, camera.width, camera.height), 1.0 / clip.w),
                _ => ([0; 2], 0.0),
            };
            ProjectedVertex {
                clip,
                code,
                fixed,
                q,
            }
        })
        .collect_into_vec(out);
}

/// The clip planes, as `d(v) ≥ 0` inside.
const PLANES: usize = 5;

fn plane_distance(v: &ClipVertex, plane: usize) -> f32 {
    match plane {
        0 => v.w - NEAR,
        1 => GUARD * v.w - v.x,
        2 => GUARD * v.w + v.x,
        3 => GUARD * v.w - v.y,
        _ => GUARD * v.w + v.y,
    }
}

fn outcode(v: &ClipVertex) -> u8 {
    (0..PLANES).fold(0, |code, p| {
        // NaN counts as outside.
        let inside = plane_distance(v, p) >= 0.0;
        code | (u8::from(!inside) << p)
    })
}

/// The point where edge `a–b` meets `plane`, computed from the lexicographically smaller end.
fn cut(a: &ClipVertex, b: &ClipVertex, plane: usize) -> ClipVertex {
    let key = |v: &ClipVertex| (v.x.to_bits(), v.y.to_bits(), v.w.to_bits());
    let (a, b) = if key(a) <= key(b) { (a, b) } else { (b, a) };
    let (da, db) = (plane_distance(a, plane), plane_distance(b, plane));
    let t = da / (da - db);
    let lerp = |x: f32, y: f32| x + (y - x) * t;
    ClipVertex {
        x: lerp(a.x, b.x),
        y: lerp(a.y, b.y),
        w: lerp(a.w, b.w),
        weights: std::array::from_fn(|c| lerp(a.weights[c], b.weights[c])),
    }
}

/// A triangle on the fixed-point grid, wound to positive area, with its edge functions.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScreenTriangle {
    /// Fixed-point vertex coordinates (1/[`SUBPIXEL`] pixel).
    pub fixed: [[i64; 2]; 3],
    /// Edge `k` runs from vertex `k` to vertex `k + 1`: `E_k(X, Y) = a_k X + b_k Y + c_k`, with the
    /// fill rule folded into `c_k`: 1 is added on top and left edges, so that a sample is inside
    /// when every `E_k > 0` (a sample exactly on a top or left edge has `E_k = 1`).
    pub a: [i64; 3],
    pub b: [i64; 3],
    pub c: [i64; 3],
    /// 1 / view depth at each vertex.
    pub q: [f32; 3],
    /// Each vertex's barycentric weights in the source triangle (its corners in mesh order).
    pub weights: [[f32; 3]; 3],
    /// The mesh triangle this one is (or is a clipped piece of).
    pub source: u32,
    /// Whether the front face (counter-clockwise in the world) faces the camera.
    pub front: bool,
    /// Pixel rows and columns the triangle may cover (inclusive, clipped to the image).
    pub rows: (i64, i64),
    pub columns: (i64, i64),
}

impl ScreenTriangle {
    /// Its tag in the sample buffer and in [`PackedTriangle::tag`]: its mesh triangle, the top bit
    /// set for a back face.
    #[inline(always)]
    pub fn tag(&self) -> u32 {
        self.source | (u32::from(!self.front) << 31)
    }

    /// Whether fixed-point sample `(x, y)` is inside (the fill rule).
    #[inline]
    pub fn covers(&self, x: i64, y: i64) -> bool {
        (0..3).all(|k| self.a[k] * x + self.b[k] * y + self.c[k] > 0)
    }
}

/// `⌊x⌋` for |x| well below 2⁶³ (without SSE4.1 `f32::floor` is a libm call).
#[inline(always)]
pub fn floor(x: f32) -> i64 {
    let t = x as i64;
    t - ((t as f32) > x) as i64
}

/// Film coordinates in pixels of a clip-space vertex.
fn to_pixels(v: &ClipVertex, width: u32, height: u32) -> (f32, f32) {
    let inv = 1.0 / v.w;
    (
        0.5 * width as f32 * (v.x * inv + 1.0),
        0.5 * height as f32 * (1.0 - v.y * inv),
    )
}

/// A clip-space vertex (inside the clip planes) on the fixed-point grid.
fn snap(v: &ClipVertex, width: u32, height: u32) -> [i64; 2] {
    let snap = |x: f32| floor(x * SUBPIXEL as f32 + 0.5);
    let (px, py) = to_pixels(v, width, height);
    [snap(px), snap(py)]
}

/// Snaps three clip-space vertices (all inside the clip planes) of mesh triangle `source` and sets
/// up their edge functions; `None` for a triangle of zero area on the grid or one outside the
/// image.
fn setup(v: [ClipVertex; 3], source: u32, width: u32, height: u32) -> Option<ScreenTriangle> {
    let fixed = v.map(|v| snap(&v, width, height));
    let q = v.map(|v| 1.0 / v.w);
    setup_snapped(fixed, q, v.map(|v| v.weights), source, width, height)
}

/// [`setup`] of vertices already snapped (`fixed`), with their 1 / view depths `q` and
/// barycentric weights in the source triangle.
fn setup_snapped(
    mut fixed: [[i64; 2]; 3],
    mut q: [f32; 3],
    mut weights: [[f32; 3]; 3],
    source: u32,
    width: u32,
    height: u32,
) -> Option<ScreenTriangle> {
    let area = (fixed[1][0] - fixed[0][0]) * (fixed[2][1] - fixed[0][1])
        - (fixed[1][1] - fixed[0][1]) * (fixed[2][0] - fixed[0][0]);
    if area == 0 {
        return None;
    }
    // Image y points down, so a world-counter-clockwise front face has negative area here.
    let front = area < 0;
    if area < 0 {
        fixed.swap(1, 2);
        q.swap(1, 2);
        weights.swap(1, 2);
    }
    let (a, b, c) = edge_functions(&fixed);
    let (x0, x1) = (
        fixed.iter().map(|p| p[0]).min().unwrap(),
        fixed.iter().map(|p| p[0]).max().unwrap(),
    );
    let (y0, y1) = (
        fixed.iter().map(|p| p[1]).min().unwrap(),
        fixed.iter().map(|p| p[1]).max().unwrap(),
    );
    // Pixels whose square meets the bounding box.
    let rows = (
        y0.div_euclid(SUBPIXEL).max(0),
        y1.div_euclid(SUBPIXEL).min(height as i64 - 1),
    );
    let columns = (
        x0.div_euclid(SUBPIXEL).max(0),
        x1.div_euclid(SUBPIXEL).min(width as i64 - 1),
    );
    if rows.0 > rows.1 || columns.0 > columns.1 {
        return None;
    }
    Some(ScreenTriangle {
        fixed,
        a,
        b,
        c,
        q,
        weights,
        source,
        front,
        rows,
        columns,
    })
}

/// The edge functions `(a, b, c)` of a triangle wound to positive area, the fill rule folded into
/// `c` ([`ScreenTriangle::a`]).
#[inline(always)]
fn edge_functions(fixed: &[[i64; 2]; 3]) -> ([i64; 3], [i64; 3], [i64; 3]) {
    let mut a = [0i64; 3];
    let mut b = [0i64; 3];
    let mut c = [0i64; 3];
    for k in 0..3 {
        let (p, q) = (fixed[k], fixed[(k + 1) % 3]);
        let (dx, dy) = (q[0] - p[0], q[1] - p[1]);
        a[k] = -dy;
        b[k] = dx;
        let top_left = dy < 0 || (dy == 0 && dx > 0);
        c[k] = dy * p[0] - dx * p[1] + i64::from(top_left);
    }
    (a, b, c)
}

/// Barycentric weights of a corner's place in the source triangle, corner by corner.
pub type CornerWeights = [[f32; 3]; 3];

/// The corners of an unclipped triangle: each its own corner of the source.
const UNIT: CornerWeights = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

/// The same, with corners 1 and 2 swapped (a front face, wound to positive area on the image).
const UNIT_SWAPPED: CornerWeights = [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]];

/// A [`ScreenTriangle`] as a view's set-up keeps it, in one 64-byte line instead of 208 bytes: its
/// snapped corners, 1 / view depths, source and pixel box; the edge functions are found again
/// from the corners where it is drawn ([`PackedTriangle::unpack`], exactly the same triangle).
/// Most triangles of a detailed mesh cover a few samples, and their set-up, binning and drawing
/// read and write them once each: at 300K vertices a 512² view sets up 450,000 of them, 94 MB
/// unpacked.
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C, align(64))]
pub struct PackedTriangle {
    /// [`ScreenTriangle::fixed`]: within ±2³⁰ (the guard band).
    fixed: [[i32; 2]; 3],
    /// [`ScreenTriangle::q`].
    pub q: [f32; 3],
    /// [`ScreenTriangle::tag`]: the mesh triangle, the top bit set for a back face.
    pub tag: u32,
    /// The corners' weights: [`UNIT`] (0), [`UNIT_SWAPPED`] (1), or entry `weights − 2` of the
    /// clipped triangles' weights kept beside (a clipped piece's).
    weights: u32,
    /// [`ScreenTriangle::rows`] and [`ScreenTriangle::columns`] (image sides fit in 16 bits).
    rows: [u16; 2],
    columns: [u16; 2],
}

impl PackedTriangle {
    /// `t` packed, its corners' weights pushed onto `clipped` unless they are a unit case.
    ///
    /// # Panics
    /// When a pixel row or column is past 16 bits (an image side over 65,536).
    pub fn pack(t: &ScreenTriangle, clipped: &mut Vec<CornerWeights>) -> Self {
        let weights = if t.weights == UNIT {
            0
        } else if t.weights == UNIT_SWAPPED {
            1
        } else {
            clipped.push(t.weights);
            clipped.len() as u32 + 1
        };
        let side = |v: i64| u16::try_from(v).expect("a pixel of an image side under 65,536");
        debug_assert!(t.fixed.iter().flatten().all(|x| x.abs() < 1 << 31));
        Self {
            fixed: t.fixed.map(|p| p.map(|x| x as i32)),
            q: t.q,
            tag: t.tag(),
            weights,
            rows: [side(t.rows.0), side(t.rows.1)],
            columns: [side(t.columns.0), side(t.columns.1)],
        }
    }

    /// Whether it is the front face of its mesh triangle.
    #[inline(always)]
    pub fn front(&self) -> bool {
        self.tag >> 31 == 0
    }

    /// [`ScreenTriangle::rows`].
    #[inline(always)]
    pub fn rows(&self) -> (i64, i64) {
        (self.rows[0] as i64, self.rows[1] as i64)
    }

    /// [`ScreenTriangle::columns`].
    #[inline(always)]
    pub fn columns(&self) -> (i64, i64) {
        (self.columns[0] as i64, self.columns[1] as i64)
    }

    /// The screen triangle it packs, with `clipped` the weights [`Self::pack`] pushed.
    #[inline(always)]
    pub fn unpack(&self, clipped: &[CornerWeights]) -> ScreenTriangle {
        let fixed = self.fixed.map(|p| p.map(i64::from));
        let (a, b, c) = edge_functions(&fixed);
        ScreenTriangle {
            fixed,
            a,
            b,
            c,
            q: self.q,
            weights: match self.weights {
                0 => UNIT,
                1 => UNIT_SWAPPED,
                k => clipped[k as usize - 2],
            },
            source: self.tag & !(1 << 31),
            front: self.front(),
            rows: self.rows(),
            columns: self.columns(),
        }
    }
}

/// The screen triangles of mesh triangle `source` with corners `corners` (in mesh order): none
/// (culled), one, or, when it had to be clipped, the fan of the clipped polygon.
pub fn screen_triangles(
    corners: [&ProjectedVertex; 3],
    source: u32,
    width: u32,
    height: u32,
    out: &mut impl Extend<ScreenTriangle>,
) {
    let codes = corners.map(|v| v.code);
    if codes[0] & codes[1] & codes[2] != 0 {
        return;
    }
    if codes[0] | codes[1] | codes[2] == 0 {
        let (fixed, q) = (corners.map(|v| v.fixed), corners.map(|v| v.q));
        out.extend(setup_snapped(fixed, q, UNIT, source, width, height));
        return;
    }
    let v: [ClipVertex; 3] = std::array::from_fn(|k| ClipVertex {
        weights: UNIT[k],
        ..corners[k].clip
    });
    // Sutherland–Hodgman against each plane the triangle crosses.
    let mut poly: Vec<ClipVertex> = v.to_vec();
    for plane in 0..PLANES {
        if (codes[0] | codes[1] | codes[2]) & (1 << plane) == 0 {
            continue;
        }
        let mut next = Vec::with_capacity(poly.len() + 1);
        for i in 0..poly.len() {
            let (p, q) = (poly[i], poly[(i + 1) % poly.len()]);
            let (dp, dq) = (plane_distance(&p, plane), plane_distance(&q, plane));
            if dp >= 0.0 {
                next.push(p);
            }
            if (dp >= 0.0) != (dq >= 0.0) {
                next.push(cut(&p, &q, plane));
            }
        }
        poly = next;
        if poly.len() < 3 {
            return;
        }
    }
    for i in 1..poly.len() - 1 {
        out.extend(setup(
            [poly[0], poly[i], poly[i + 1]],
            source,
            width,
            height,
        ));
    }
}
