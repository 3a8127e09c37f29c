//! The triple-product mode on the CPU: lighting × visibility × BRDF per vertex, for any view and any
//! material of a family, without rebaking (Ng, Ramamoorthi and Hanrahan 2004).
//!
//! Per vertex `v` with lobe axis `r_v` (the view mirrored about its normal, leaned by the material's
//! `t(μ_v)`, [`ReflectionBrdf::axis`]) and view cosine `μ_v`, the exit radiance is (see [`scenes::brdf::lobe`] for the BRDF's form and
//! [`scenes::visibility`] for the rows)
//!
//! ```text
//! B_v = s(μ_v) ⊙ Σ_t L(t) V_v(t) ρ_{r_v}(t)  +  d(μ_v) ⊙ Σ_t L(t) V_v(t)
//!     = s(μ_v) ⊙ Σ_jkl C_jkl L̂_j V̂_vk ρ̂_l     +  d(μ_v) ⊙ Σ_k L̂_k V̂_vk
//! ```
//!
//! with `ρ_{r_v}` the bilinear blend of the four lobe-table rows around `r_v`. Three evaluations sit
//! side by side, and the tests hold them together:
//!
//! * [`relight_lazy`], the paper's: per vertex and table row, the lazy sparse triple product of
//!   [`protocol::haar::triple`], whose time follows the coefficients present in the three rows.
//! * [`relight`], the fast one: the triple product regrouped as `Σ_k V̂_vk P̂_{r,k}` with
//!   `P_r = L ⊙ ρ_r` (the product of lighting and one table row, computed once per lighting in the
//!   texel domain, `O(6N²)`, and shared by every vertex whose reflection falls near `r`): a vertex
//!   then costs a sparse dot product of its visibility row, as in the wavelet mode. The products are
//!   the cache of one-thing-at-a-time edits: a view change reuses every product already made
//!   ([`LightingProducts`]); a lighting change reuses the view's lobe selection ([`select`]).
//! * [`relight_reference`], brute force in the texel domain, for the tests.

use std::collections::HashMap;
use std::sync::Arc;

use glam::Vec3;
use protocol::haar::{forward_face, inverse_cubemap, inverse_face};
use protocol::{CubemapLayout, SparseLighting};
use rayon::prelude::*;
use scenes::brdf::lobe::ReflectionBrdf;
use scenes::brdf::table::LobeTable;
use scenes::brdf::view_above_horizon;
use scenes::triple::VisibilityRows;

/// A material ready for the triple product: its reflection parameterization and lobe table.
#[derive(Clone, Debug)]
pub struct TripleMaterial {
    /// Lobe scale and diffuse weight by view elevation.
    pub brdf: Arc<ReflectionBrdf>,
    /// The lobe on the reflection grid (shared by every material of the same family member).
    pub table: Arc<LobeTable>,
}

impl TripleMaterial {
    /// `material`'s parameterization with a table of its own (tests and benchmarks; the service
    /// takes tables from its [`materials::FamilyLibrary`]), on the reflection grid its lobe asks
    /// for, at least 6×`min_grid`².
    pub fn tabulated(
        material: &scenes::Material,
        layout: CubemapLayout,
        min_grid: u32,
        tolerance: f32,
    ) -> Self {
        let brdf = ReflectionBrdf::new(material);
        let reflections = CubemapLayout::new(brdf.shape.reflection_grid(min_grid))
            .expect("a power of two in 8..=64");
        let table = LobeTable::build(brdf.shape, layout, reflections, tolerance);
        Self {
            brdf: Arc::new(brdf),
            table: Arc::new(table),
        }
    }
}

/// What one vertex reads for the current view: four table rows with bilinear weights, and the lobe
/// scale and diffuse weight at its view elevation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VertexLobe {
    /// Material index.
    pub material: u16,
    /// Rows of the material's table (texels of its reflection grid).
    pub rows: [u32; 4],
    /// Bilinear weights of the rows (sum 1).
    pub weights: [f32; 4],
    /// `s(μ_o)` (RGB).
    pub lobe_scale: [f32; 3],
    /// `d(μ_o)` (RGB, sr⁻¹).
    pub diffuse: [f32; 3],
}

/// The lobe selection for a camera at `eye` (world space): per vertex, its reflection direction's
/// table rows and weights, with `ω_o` read above the vertex's horizon
/// ([`scenes::brdf::view_above_horizon`]: a vertex whose normal turns from the camera at a
/// silhouette reflects as at grazing view, not zero).
pub fn select(
    positions: &[[f32; 3]],
    normals: &[[f32; 3]],
    material_of: &[u16],
    materials: &[TripleMaterial],
    eye: Vec3,
) -> Vec<VertexLobe> {
    select_for(positions, normals, material_of, materials, eye, None)
}

/// [`select`] for the vertices `read` marks (all with `None`); the others read nothing (no rows,
/// zero weights and scales), which [`relight_for`] with the same `read` never looks at.
pub fn select_for(
    positions: &[[f32; 3]],
    normals: &[[f32; 3]],
    material_of: &[u16],
    materials: &[TripleMaterial],
    eye: Vec3,
    read: Option<&[bool]>,
) -> Vec<VertexLobe> {
    positions
        .par_iter()
        .zip(normals.par_iter())
        .zip(material_of.par_iter())
        .enumerate()
        .map(|(v, ((&p, &n), &m))| {
            if read.is_some_and(|r| !r[v]) {
                return VertexLobe {
                    material: m,
                    rows: [0; 4],
                    weights: [0.0; 4],
                    lobe_scale: [0.0; 3],
                    diffuse: [0.0; 3],
                };
            }
            let n = Vec3::from(n);
            let wo = view_above_horizon(n, (eye - Vec3::from(p)).normalize_or_zero());
            let mu = n.dot(wo);
            let material = &materials[m as usize];
            let taps = material
                .table
                .reflections
                .bilinear_texels(material.brdf.axis(n, wo, mu));
            let (lobe_scale, diffuse) = material.brdf.weights(mu);
            VertexLobe {
                material: m,
                rows: taps.map(|t| t.0 as u32),
                weights: taps.map(|t| t.1),
                lobe_scale,
                diffuse,
            }
        })
        .collect()
}

/// The dense lighting of one frame and its products with the table rows in use.
pub struct LightingProducts {
    layout: CubemapLayout,
    /// Dense Haar coefficients of the lighting (RGB, and a zero lane: four lanes make one vector
    /// load and one vector multiply-add in the kernel).
    coefficients: Vec<[f32; 4]>,
    /// The lighting in the texel domain.
    texels: Vec<[f32; 3]>,
    /// Per (material, table row): the Haar coefficients of `L ⊙ ρ_row` (RGB and a zero lane).
    products: HashMap<RowKey, Vec<[f32; 4]>>,
    /// Buffers of products dropped (by a new lighting, or past [`MAX_KEPT_PRODUCTS`]), reused by
    /// the next [`Self::prepare`]: a lighting change replaces a thousand or more 96 KiB products,
    /// and freeing and allocating them anew cost about as much again in page faults as computing
    /// them (2026-12-20).
    spare: Vec<Vec<[f32; 4]>>,
    /// The rows the selection last prepared for reads, sorted (the GPU pool fills from it).
    read: Vec<RowKey>,
}

/// Products kept across view changes before unused ones are dropped (each `6N²` RGB floats: 72 KiB
/// at 6×32²).
pub const MAX_KEPT_PRODUCTS: usize = 2048;

/// A table row of a material: (material index, row).
type RowKey = (u16, u32);

impl LightingProducts {
    /// The lighting, dense; no products yet.
    pub fn new(layout: CubemapLayout, lighting: &SparseLighting) -> Self {
        let mut products = Self {
            layout,
            coefficients: Vec::new(),
            texels: Vec::new(),
            products: HashMap::new(),
            spare: Vec::new(),
            read: Vec::new(),
        };
        products.set_lighting(lighting);
        products
    }

    /// Replaces the lighting (in the same layout): every product is dropped, and its buffer kept
    /// for the products of the new lighting.
    pub fn set_lighting(&mut self, lighting: &SparseLighting) {
        let mut coefficients = vec![[0.0f32; 3]; self.layout.texel_count()];
        for t in &lighting.terms {
            coefficients[t.index as usize] = t.rgb;
        }
        self.texels = inverse_cubemap(self.layout, &coefficients);
        self.coefficients = coefficients.iter().map(|&c| pad(c)).collect();
        self.spare
            .extend(self.products.drain().map(|(_, buffer)| buffer));
        self.read.clear();
    }

    /// Products made so far.
    pub fn len(&self) -> usize {
        self.products.len()
    }

    /// Whether no product was made yet.
    pub fn is_empty(&self) -> bool {
        self.products.is_empty()
    }

    /// The product of the lighting with `row` of material `material`'s table, if made.
    pub fn product(&self, (material, row): RowKey) -> Option<&[[f32; 4]]> {
        self.products.get(&(material, row)).map(Vec::as_slice)
    }

    /// The lighting in the texel domain, in texel order.
    pub(crate) fn texels(&self) -> &[[f32; 3]] {
        &self.texels
    }

    /// The rows the selection of the last [`Self::prepare`] reads, sorted, without repeats.
    pub(crate) fn rows_read(&self) -> &[RowKey] {
        &self.read
    }

    /// Makes the products `selection` reads that are not made yet; returns how many it made. Past
    /// [`MAX_KEPT_PRODUCTS`], products the selection does not read are dropped first.
    pub fn prepare(&mut self, materials: &[TripleMaterial], selection: &[VertexLobe]) -> usize {
        self.prepare_for(materials, selection, None)
    }

    /// [`Self::prepare`] for the vertices `read` marks only (all with `None`): what a frame whose
    /// cached view reads those vertices needs ([`relight_for`]).
    pub fn prepare_for(
        &mut self,
        materials: &[TripleMaterial],
        selection: &[VertexLobe],
        read: Option<&[bool]>,
    ) -> usize {
        self.prepare_rows(materials, selection, read, |_| true)
    }

    /// [`Self::prepare_for`], making the products of the materials `make` names only: the GPU makes
    /// the others from its copy of their tables ([`gpu::GpuTriple::makes_products`]). The rows
    /// read are listed for every material.
    pub fn prepare_rows(
        &mut self,
        materials: &[TripleMaterial],
        selection: &[VertexLobe],
        read: Option<&[bool]>,
        make: impl Fn(u16) -> bool,
    ) -> usize {
        self.read = rows_read(selection, read);
        let read = &self.read;
        if self.products.len() + read.len() > MAX_KEPT_PRODUCTS {
            let unread: Vec<RowKey> = self
                .products
                .keys()
                .copied()
                .filter(|key| read.binary_search(key).is_err())
                .collect();
            for key in unread {
                let buffer = self.products.remove(&key).expect("a key just listed");
                self.spare.push(buffer);
            }
        }
        let wanted: Vec<RowKey> = read
            .iter()
            .copied()
            .filter(|key| make(key.0) && !self.products.contains_key(key))
            .collect();
        let n = self.layout.texel_count();
        let mut buffers: Vec<Vec<[f32; 4]>> = (0..wanted.len())
            .map(|_| self.spare.pop().unwrap_or_else(|| vec![[0.0; 4]; n]))
            .collect();
        self.spare
            .truncate(MAX_KEPT_PRODUCTS.saturating_sub(self.products.len() + wanted.len()));
        let (layout, texels) = (self.layout, &self.texels);
        wanted.par_iter().zip(buffers.par_iter_mut()).for_each_init(
            || ProductScratch::new(layout),
            |scratch, (&(m, row), out)| {
                let table = &materials[m as usize].table;
                lighting_times_row(layout, texels, table.row(row as usize), out, scratch);
            },
        );
        let count = wanted.len();
        self.products.extend(wanted.into_iter().zip(buffers));
        count
    }
}

/// One thread's buffers for [`lighting_times_row`].
struct ProductScratch {
    /// A table row's coefficients, dense (zero between rows).
    row: Vec<f32>,
    /// One face of the row in the texel domain, and the inverse transform's scratch.
    lobe: Vec<f32>,
    lobe_scratch: Vec<f32>,
    /// One face of the product in the texel domain, and the forward transform's scratch.
    product: Vec<[f32; 4]>,
    product_scratch: Vec<[f32; 4]>,
    /// One face of the product's coefficients, before they are streamed out.
    coefficients: Vec<[f32; 4]>,
}

impl ProductScratch {
    fn new(layout: CubemapLayout) -> Self {
        let face = (layout.resolution() * layout.resolution()) as usize;
        Self {
            row: vec![0.0; layout.texel_count()],
            lobe: vec![0.0; face],
            lobe_scratch: vec![0.0; face],
            product: vec![[0.0; 4]; face],
            product_scratch: vec![[0.0; 4]; face],
            coefficients: vec![[0.0; 4]; face],
        }
    }
}

/// `out` = the Haar coefficients of `texels ⊙ row` (RGB and a zero lane), face by face. A face
/// the row has no coefficient on is zero in the texel domain, and so is the product: its
/// coefficients are zero without a transform (a Phong row touches 1.7-2.7 faces of six, a GGX
/// row 5-6, measured on the service's tables at 6×32², 2026-12-20).
///
/// Compiled for AVX2 as well, and that copy taken where the CPU has it (the release build targets
/// baseline x86-64, whose vectors are SSE2's four lanes): the transforms then do two texels an
/// instruction, and a lighting change's 1,536 products at 6×64² took about a quarter less time
/// (docs/BENCHMARKS.md). Neither copy fuses a multiply and an add, so both give the same bits.
fn lighting_times_row(
    layout: CubemapLayout,
    texels: &[[f32; 3]],
    row: (&[u32], &[f32]),
    out: &mut [[f32; 4]],
    scratch: &mut ProductScratch,
) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: this CPU has AVX2, just detected.
        return unsafe { lighting_times_row_avx2(layout, texels, row, out, scratch) };
    }
    lighting_times_row_portable(layout, texels, row, out, scratch)
}

/// [`lighting_times_row_portable`] compiled for AVX2 (it and the transforms are inlined here).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn lighting_times_row_avx2(
    layout: CubemapLayout,
    texels: &[[f32; 3]],
    row: (&[u32], &[f32]),
    out: &mut [[f32; 4]],
    scratch: &mut ProductScratch,
) {
    lighting_times_row_portable(layout, texels, row, out, scratch)
}

/// [`lighting_times_row`] for whichever instruction set its caller is compiled for.
#[inline(always)]
fn lighting_times_row_portable(
    layout: CubemapLayout,
    texels: &[[f32; 3]],
    (indices, values): (&[u32], &[f32]),
    out: &mut [[f32; 4]],
    scratch: &mut ProductScratch,
) {
    let n = layout.resolution() as usize;
    let face = n * n;
    let mut faces = 0u8;
    for (&i, &v) in indices.iter().zip(values) {
        scratch.row[i as usize] = v;
        faces |= 1 << (i as usize / face);
    }
    for f in 0..6 {
        let range = f * face..(f + 1) * face;
        if faces & (1 << f) == 0 {
            scratch.coefficients.fill([0.0; 4]);
            stream_copy(&mut out[range], &scratch.coefficients);
            continue;
        }
        inverse_face(
            n,
            &scratch.row[range.clone()],
            &mut scratch.lobe,
            &mut scratch.lobe_scratch,
        );
        for ((p, l), &x) in scratch
            .product
            .iter_mut()
            .zip(&texels[range.clone()])
            .zip(&scratch.lobe)
        {
            *p = [l[0] * x, l[1] * x, l[2] * x, 0.0];
        }
        // Four lanes through the transform: the kernel's layout, and one vector operation a step.
        forward_face(
            n,
            &scratch.product,
            &mut scratch.coefficients,
            &mut scratch.product_scratch,
        );
        stream_copy(&mut out[range], &scratch.coefficients);
    }
    for &i in indices {
        scratch.row[i as usize] = 0.0;
    }
}

/// `dst = src`, with stores that bypass the caches where the target allows: a lighting change
/// writes a thousand or more products of 96-384 KiB, far more than the caches hold, and a plain
/// store first reads each line it writes.
fn stream_copy(dst: &mut [[f32; 4]], src: &[[f32; 4]]) {
    assert_eq!(dst.len(), src.len());
    #[cfg(target_arch = "x86_64")]
    if (dst.as_ptr() as usize).is_multiple_of(16) {
        use std::arch::x86_64::{_mm_loadu_ps, _mm_sfence, _mm_stream_ps};
        // SAFETY: SSE is part of x86-64; `dst` is 16-byte aligned and as long as `src`, so every
        // store is an aligned one inside `dst`, and every load inside `src`.
        unsafe {
            for (d, s) in dst.iter_mut().zip(src) {
                _mm_stream_ps(d.as_mut_ptr(), _mm_loadu_ps(s.as_ptr()));
            }
            // Streaming stores are weakly ordered: fence them before another thread reads them.
            _mm_sfence();
        }
        return;
    }
    dst.copy_from_slice(src);
}

/// The table rows `selection` reads (with a non-zero weight, for vertices with a lobe, of those
/// `read` marks), sorted and without repeats: marked in a dense [`RowSpace`] and listed in its
/// order, `O(vertices + rows)` (a sort of every vertex's four keys took about 15 ms at 300K
/// vertices, 2026-12-25).
fn rows_read(selection: &[VertexLobe], read: Option<&[bool]>) -> Vec<RowKey> {
    let space = RowSpace::of(selection);
    let mut marked = vec![false; space.len()];
    for (v, lobe) in selection.iter().enumerate() {
        if read.is_some_and(|r| !r[v]) || !has_lobe(lobe) {
            continue;
        }
        for k in 0..4 {
            if lobe.weights[k] != 0.0 {
                marked[space.key(lobe.material, lobe.rows[k])] = true;
            }
        }
    }
    space.keys_marked(&marked)
}

/// Whether a vertex's lobe is scaled above zero (it reads table rows).
fn has_lobe(lobe: &VertexLobe) -> bool {
    lobe.lobe_scale.iter().any(|&s| s != 0.0)
}

/// The (material, row) keys a selection can name, numbered densely: material `m`'s rows
/// `0..=max_m` (the largest row any vertex of `m` names) from `starts[m]` on, in key order.
struct RowSpace {
    starts: Vec<usize>,
}

impl RowSpace {
    fn of(selection: &[VertexLobe]) -> Self {
        let mut ends: Vec<usize> = Vec::new();
        for lobe in selection {
            let m = lobe.material as usize;
            if m >= ends.len() {
                ends.resize(m + 1, 0);
            }
            let top = lobe.rows.iter().max().map_or(0, |&r| r as usize + 1);
            ends[m] = ends[m].max(top);
        }
        let mut starts = Vec::with_capacity(ends.len() + 1);
        starts.push(0);
        for end in ends {
            starts.push(starts.last().copied().unwrap_or(0) + end);
        }
        Self { starts }
    }

    /// Keys in all.
    fn len(&self) -> usize {
        self.starts.last().copied().unwrap_or(0)
    }

    /// The dense number of `(material, row)`, which the selection names.
    #[inline]
    fn key(&self, material: u16, row: u32) -> usize {
        self.starts[material as usize] + row as usize
    }

    /// The gather's group of a vertex ([`gather_order`]): its first row's dense number (the cell
    /// of the reflection grid its lobe falls in), or [`Self::len`] without a lobe.
    fn cell(&self, lobe: &VertexLobe) -> usize {
        match has_lobe(lobe) {
            true => self.key(lobe.material, lobe.rows[0]),
            false => self.len(),
        }
    }

    /// The dense number of `(material, row)`, if the selection can name it.
    fn find(&self, material: u16, row: u32) -> Option<usize> {
        let m = material as usize;
        let k = self.starts.get(m)? + row as usize;
        (k < *self.starts.get(m + 1)?).then_some(k)
    }

    /// The keys `marked` holds, in key order.
    fn keys_marked(&self, marked: &[bool]) -> Vec<RowKey> {
        let mut keys = Vec::new();
        for m in 0..self.starts.len() - 1 {
            let start = self.starts[m];
            for (row, _) in marked[start..self.starts[m + 1]]
                .iter()
                .enumerate()
                .filter(|(_, &x)| x)
            {
                keys.push((m as u16, row as u32));
            }
        }
        keys
    }
}

/// RGB with a zero fourth lane.
fn pad([r, g, b]: [f32; 3]) -> [f32; 4] {
    [r, g, b, 0.0]
}

/// Per vertex RGB exit radiance, the fast way: one pass over each vertex's visibility row, gathering
/// the lighting and the products of its four rows (which [`LightingProducts::prepare`] must have
/// made for `selection`) at each of its coefficients.
pub fn relight(
    visibility: &VisibilityRows,
    selection: &[VertexLobe],
    products: &LightingProducts,
) -> Vec<[f32; 3]> {
    relight_for(visibility, selection, products, None)
}

/// [`relight`] at the vertices `read` marks (every vertex with `None`), zero at the others: a
/// lighting or material edit under a still camera evaluates only what the cached view reads
/// ([`crate::raster::RasterCache::read_vertices`]); [`LightingProducts::prepare_for`] with the
/// same `read` must have made their products.
pub fn relight_for(
    visibility: &VisibilityRows,
    selection: &[VertexLobe],
    products: &LightingProducts,
    read: Option<&[bool]>,
) -> Vec<[f32; 3]> {
    relight_in_order(visibility, selection, products, read, GatherOrder::ByCell)
}

/// The order a gather visits the vertices in. Each vertex's sum is the same in any order, and so is
/// the radiance, bit for bit; the time is not.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GatherOrder {
    /// Mesh order (the benchmark's yardstick).
    Mesh,
    /// Grouped by the cell of the reflection grid the lobe falls in ([`relight_for`]'s).
    ByCell,
}

/// [`relight_for`], visiting the vertices in `order`.
pub fn relight_in_order(
    visibility: &VisibilityRows,
    selection: &[VertexLobe],
    products: &LightingProducts,
    read: Option<&[bool]>,
    order: GatherOrder,
) -> Vec<[f32; 3]> {
    let zero = vec![[0.0f32; 4]; products.layout.texel_count()];
    // The products by dense key, found once a frame rather than hashed four times a vertex.
    let space = RowSpace::of(selection);
    let mut made: Vec<Option<&[[f32; 4]]>> = vec![None; space.len()];
    for (&(m, row), product) in &products.products {
        if let Some(k) = space.find(m, row) {
            made[k] = Some(product.as_slice());
        }
    }
    let radiance = |v: usize| {
        let row = visibility.row(v);
        let lobe = &selection[v];
        let light = products.coefficients.as_slice();
        let specular = has_lobe(lobe);
        let rows: [&[[f32; 4]]; 4] = std::array::from_fn(|k| {
            if specular && lobe.weights[k] != 0.0 {
                made[space.key(lobe.material, lobe.rows[k])].unwrap_or_else(|| {
                    panic!(
                        "no product of material {} row {}: prepare the selection first",
                        lobe.material, lobe.rows[k]
                    )
                })
            } else {
                zero.as_slice()
            }
        });
        let sums = (row.indices, row.codes, light, rows, lobe.weights);
        // A conductor has no diffuse part and a Lambertian surface no lobe: each loop loads
        // only what its vertex's terms read (five loads an entry, four, or one).
        let (diffuse, spec) = match (specular, lobe.diffuse.iter().any(|&d| d != 0.0)) {
            (true, true) => gather_fastest::<true, true>(sums),
            (true, false) => gather_fastest::<true, false>(sums),
            (false, true) => gather_fastest::<false, true>(sums),
            (false, false) => return [0.0; 3],
        };
        [0, 1, 2].map(|c| row.scale * (lobe.lobe_scale[c] * spec[c] + lobe.diffuse[c] * diffuse[c]))
    };
    let order = match order {
        GatherOrder::ByCell => gather_order(&space, selection, read),
        GatherOrder::Mesh => (0..visibility.vertices() as u32)
            .filter(|&v| read.is_none_or(|r| r[v as usize]))
            .collect(),
    };
    let found: Vec<[f32; 3]> = order.par_iter().map(|&v| radiance(v as usize)).collect();
    let mut out = vec![[0.0f32; 3]; visibility.vertices()];
    for (&v, c) in order.iter().zip(found) {
        out[v as usize] = c;
    }
    out
}

/// The vertices `read` marks (every vertex with `None`), grouped by the cell of the reflection
/// grid their lobe falls in (its first row, [`protocol::CubemapLayout::bilinear_texels`]), in mesh
/// order within a group; vertices without a lobe last. Consecutive vertices then read the same four
/// products, which stay in cache: in mesh order, 64 consecutive vertices of the 100K-vertex demo
/// read 28 products, grouped 6, and the gather at 6×64² took about a third less time
/// (2026-12-25). A counting sort, `O(vertices + rows)`; the threads split the list, not the mesh.
fn gather_order(space: &RowSpace, selection: &[VertexLobe], read: Option<&[bool]>) -> Vec<u32> {
    let lobeless = space.len();
    let bucket = |lobe: &VertexLobe| space.cell(lobe);
    let listed = |v: usize| read.is_none_or(|r| r[v]);
    let mut starts = vec![0u32; lobeless + 2];
    for (v, lobe) in selection.iter().enumerate() {
        if listed(v) {
            starts[bucket(lobe) + 1] += 1;
        }
    }
    for k in 1..starts.len() {
        starts[k] += starts[k - 1];
    }
    let mut order = vec![0u32; starts[lobeless + 1] as usize];
    for (v, lobe) in selection.iter().enumerate() {
        if listed(v) {
            let slot = &mut starts[bucket(lobe)];
            order[*slot as usize] = v as u32;
            *slot += 1;
        }
    }
    order
}

/// A vertex's visibility entries, the dense lighting, its four rows' products and their weights.
type GatherInputs<'a> = (
    &'a [u16],
    &'a [i16],
    &'a [[f32; 4]],
    [&'a [[f32; 4]]; 4],
    [f32; 4],
);

/// [`gather`], compiled for AVX2 as well and that copy taken where the CPU has it, as
/// [`lighting_times_row`] is: the same arithmetic and bits, about 8% less time at 300K vertices
/// under 6×64² (docs/BENCHMARKS.md).
fn gather_fastest<const SPECULAR: bool, const DIFFUSE: bool>(
    inputs: GatherInputs,
) -> ([f32; 4], [f32; 4]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: this CPU has AVX2, just detected.
        return unsafe { gather_avx2::<SPECULAR, DIFFUSE>(inputs) };
    }
    gather::<SPECULAR, DIFFUSE>(inputs)
}

/// [`gather`] compiled for AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn gather_avx2<const SPECULAR: bool, const DIFFUSE: bool>(
    inputs: GatherInputs,
) -> ([f32; 4], [f32; 4]) {
    gather::<SPECULAR, DIFFUSE>(inputs)
}

/// One vertex's sums over its visibility entries `(i, x)`: `Σ x L̂_i` (with `DIFFUSE`, else zero)
/// and `Σ x Σ_k w_k P̂_{k,i}` (with `SPECULAR`, else zero), RGB and the zero lane.
#[inline(always)]
fn gather<const SPECULAR: bool, const DIFFUSE: bool>(
    (indices, codes, light, rows, w): GatherInputs,
) -> ([f32; 4], [f32; 4]) {
    let (mut diffuse, mut spec) = ([0.0f32; 4], [0.0f32; 4]);
    // Indexing, not `rows.map(..)`: without LTO the closure's `array::map` stays a call of its own
    // per coefficient (the loop ran 2-3x slower, 2026-12-20).
    for (&i, &code) in indices.iter().zip(codes) {
        let (i, x) = (i as usize, code as f32);
        if DIFFUSE {
            let l = light[i];
            for c in 0..4 {
                diffuse[c] += x * l[c];
            }
        }
        if SPECULAR {
            let (p0, p1, p2, p3) = (rows[0][i], rows[1][i], rows[2][i], rows[3][i]);
            for c in 0..4 {
                spec[c] += x * ((w[0] * p0[c] + w[1] * p1[c]) + (w[2] * p2[c] + w[3] * p3[c]));
            }
        }
    }
    // The zero lane kept live: with only three lanes read after the loop, LLVM narrows the
    // four-lane loads and multiply-adds to two lanes plus one, with shuffles between (the loop
    // ran about 25% slower, 2026-12-20).
    std::hint::black_box((diffuse, spec))
}

/// [`gather_order`] within each of `ranges` (consecutive ranges of vertices from 0, covering the
/// selection): each range's vertices, grouped by reflection cell, range after range (the GPU's
/// chunks of rows, one dispatch each).
fn gather_order_within(
    space: &RowSpace,
    selection: &[VertexLobe],
    ranges: &[std::ops::Range<usize>],
) -> Vec<u32> {
    let mut within: Vec<Vec<u32>> = ranges.iter().map(|r| Vec::with_capacity(r.len())).collect();
    for v in gather_order(space, selection, None) {
        let range = ranges.partition_point(|r| r.end <= v as usize);
        within[range].push(v);
    }
    within.concat()
}

/// Per vertex RGB exit radiance, the paper's way: the lazy triple product of the lighting, the
/// vertex's visibility row and each of its table rows, per channel.
pub fn relight_lazy(
    visibility: &VisibilityRows,
    selection: &[VertexLobe],
    materials: &[TripleMaterial],
    lighting: &SparseLighting,
) -> Vec<[f32; 3]> {
    let layout = visibility.layout;
    let mut channels: [Vec<(u32, f32)>; 3] = Default::default();
    for (c, row) in channels.iter_mut().enumerate() {
        *row = lighting
            .terms
            .iter()
            .filter(|t| t.rgb[c] != 0.0)
            .map(|t| (t.index, t.rgb[c]))
            .collect();
        row.sort_unstable_by_key(|e| e.0);
    }
    (0..visibility.vertices())
        .into_par_iter()
        .map(|v| {
            let vis: Vec<(u32, f32)> = visibility.row(v).entries().collect();
            let lobe = &selection[v];
            let table = &materials[lobe.material as usize].table;
            let mut spec = [0.0f64; 3];
            if lobe.lobe_scale.iter().any(|&s| s != 0.0) {
                for k in 0..4 {
                    if lobe.weights[k] == 0.0 {
                        continue;
                    }
                    let (ri, rv) = table.row(lobe.rows[k] as usize);
                    let rho: Vec<(u32, f32)> = ri.iter().copied().zip(rv.iter().copied()).collect();
                    for c in 0..3 {
                        spec[c] += lobe.weights[k] as f64
                            * protocol::haar::triple::triple_product(
                                layout,
                                &channels[c],
                                &vis,
                                &rho,
                            );
                    }
                }
            }
            // The diffuse part: a double product (the third function is the constant 1).
            let mut diffuse = [0.0f64; 3];
            for c in 0..3 {
                let l = &channels[c];
                diffuse[c] = vis
                    .iter()
                    .filter_map(|&(i, x)| {
                        l.binary_search_by_key(&i, |e| e.0)
                            .ok()
                            .map(|k| x as f64 * l[k].1 as f64)
                    })
                    .sum();
            }
            std::array::from_fn(|c| {
                (lobe.lobe_scale[c] as f64 * spec[c] + lobe.diffuse[c] as f64 * diffuse[c]) as f32
            })
        })
        .collect()
}

/// Per vertex RGB exit radiance by brute force in the texel domain: `Σ_t L(t) V_v(t) (s ρ(t) + d)`
/// with every function rebuilt on the texels. `O(6N²)` per vertex; for tests.
pub fn relight_reference(
    visibility: &VisibilityRows,
    selection: &[VertexLobe],
    materials: &[TripleMaterial],
    lighting: &SparseLighting,
) -> Vec<[f64; 3]> {
    let layout = visibility.layout;
    let mut coefficients = vec![[0.0f64; 3]; layout.texel_count()];
    for t in &lighting.terms {
        coefficients[t.index as usize] = t.rgb.map(|c| c as f64);
    }
    let light: Vec<[f64; 3]> = inverse_cubemap(
        layout,
        &coefficients
            .iter()
            .map(|c| c.map(|x| x as f32))
            .collect::<Vec<_>>(),
    )
    .iter()
    .map(|c| c.map(|x| x as f64))
    .collect();
    (0..visibility.vertices())
        .map(|v| {
            let mut vc = vec![0.0f64; layout.texel_count()];
            for (i, x) in visibility.row(v).entries() {
                vc[i as usize] = x as f64;
            }
            let vis = inverse_cubemap(layout, &vc);
            let lobe = &selection[v];
            let table = &materials[lobe.material as usize].table;
            let mut rho = vec![0.0f64; layout.texel_count()];
            for k in 0..4 {
                let mut rc = vec![0.0f64; layout.texel_count()];
                let (ri, rv) = table.row(lobe.rows[k] as usize);
                for (&i, &x) in ri.iter().zip(rv) {
                    rc[i as usize] = x as f64;
                }
                for (acc, x) in rho.iter_mut().zip(inverse_cubemap(layout, &rc)) {
                    *acc += lobe.weights[k] as f64 * x;
                }
            }
            let mut out = [0.0f64; 3];
            for t in 0..layout.texel_count() {
                for c in 0..3 {
                    out[c] += light[t][c]
                        * vis[t]
                        * (lobe.lobe_scale[c] as f64 * rho[t] + lobe.diffuse[c] as f64);
                }
            }
            out
        })
        .collect()
}

pub mod gpu;
pub mod materials;
pub mod scene;

#[cfg(test)]
mod tests;
