//! The triple-product mode on the GPU: the gather of [`super::relight`] as a wgpu compute kernel
//! (`gather.wgsl`), writing the per-vertex radiance buffer of a [`crate::gpu::GpuScene`] frame, which
//! the shared rasterizer, display stages and readback then take as they take the wavelet mode's.
//!
//! What lives on the device, per scene:
//! - the visibility rows, row-major as in the file, in chunks of whole rows that each fit the
//!   device's largest storage binding (one dispatch per chunk): per entry one word, the 16-bit
//!   coefficient index and the 16-bit code; per vertex its range and scale;
//! - the dense lighting (RGB and a zero lane per coefficient) of the frame last rendered;
//! - the lighting in the texel domain, and the lobe tables of the materials last rendered (up to
//!   [`MAX_TABLES`], the least recently used dropped first);
//! - a pool of product slots: each holds one lighting × BRDF-row product `P̂_r` (a dense Haar vector)
//!   for the lighting the pool was filled for, made on the device from the table's row by
//!   `products.wgsl` (faces up to 32²; on the CPU by [`super::LightingProducts::prepare`] and
//!   uploaded otherwise). A view change makes only the products its new reflection directions
//!   need; a lighting change remakes what the view reads;
//! - per vertex its [`Lobe`]: four slots, their bilinear weights, the lobe scale and diffuse weight,
//!   and its vertex: the lobes of a chunk are uploaded in the CPU gather's order (grouped by
//!   reflection cell, [`super::relight_for`]), so that neighbouring threads read the same products.
//!
//! The pool is shared by the sessions of a scene: sessions with different lighting take turns, each
//! refilling what it needs. Frames are ordered on the device's queue, and a frame holds the pool's
//! lock from its uploads to its submission, so no frame reads a slot another frame refilled.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, MutexGuard};

use scenes::brdf::table::LobeTable;
use scenes::triple::VisibilityRows;

use super::{
    gather_order_within, has_lobe, LightingProducts, RowKey, RowSpace, TripleMaterial, VertexLobe,
    MAX_KEPT_PRODUCTS,
};
use crate::gpu::{
    bind_buffers, buffer_init, uniform_and_storage_pipeline, GpuContext, GpuError, MeshBuffers,
};

/// `struct Params` in gather.wgsl: one per chunk, fixed at upload.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    first_vertex: u32,
    vertices: u32,
    texels: u32,
    slots_per_binding: u32,
}

/// `struct Row` in gather.wgsl.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Row {
    start: u32,
    end: u32,
    scale: f32,
    _pad: u32,
}

/// `struct Lobe` in gather.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
struct Lobe {
    slots: [u32; 4],
    weights: [f32; 4],
    lobe_scale: [f32; 4],
    diffuse: [f32; 3],
    vertex: u32,
}

/// `struct Params` in products.wgsl: fixed at upload.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct ProductParams {
    n: u32,
    levels: u32,
    texels: u32,
    slots_per_binding: u32,
}

/// The largest face products.wgsl transforms (its workgroup arrays).
const MAX_PRODUCT_FACE: u32 = 32;

/// Lobe tables kept on the device (a frame's materials, and those of frames before).
pub const MAX_TABLES: usize = 8;

/// A lobe table on the device, for products.wgsl.
struct GpuTable {
    /// Kept so that its address, the cache's key, stays its own.
    _table: Arc<LobeTable>,
    offsets: wgpu::Buffer,
    entries: wgpu::Buffer,
    bytes: u64,
    /// The frame count when last used.
    used: u64,
}

/// The tables on the device, by the address of their [`LobeTable`].
#[derive(Default)]
struct Tables {
    held: HashMap<usize, GpuTable>,
    frames: u64,
}

/// The product dispatches of one frame, recorded before its gather: per table, its bind group and
/// jobs (a job: one face of one row's product).
pub(crate) struct ProductDispatches(Vec<(wgpu::BindGroup, u32)>);

/// Threads per workgroup of the gather (gather.wgsl's `@workgroup_size`).
const WORKGROUP: u32 = 64;

/// Storage bindings the product pool may span (gather.wgsl's `products0` to `products3`).
const PRODUCT_BINDINGS: u64 = 4;

/// Workgroups one dispatch may launch along x (WebGPU's guaranteed minimum).
const MAX_WORKGROUPS: u32 = 65_535;

/// One chunk of whole rows.
struct Chunk {
    params: wgpu::Buffer,
    rows: wgpu::Buffer,
    entries: wgpu::Buffer,
    /// The chunk's vertices: `first..first + vertices`.
    first: u32,
    vertices: u32,
}

/// The inputs of one frame, made on the CPU: the lobe selection of its view and the products of its
/// lighting, last prepared ([`LightingProducts::prepare`]) for this selection, identified by
/// `lighting_key` (equal keys, equal lighting and materials).
pub struct TripleInputs<'a> {
    /// Per scene material (the indices of the selection), with its lobe table.
    pub materials: &'a [TripleMaterial],
    /// Per vertex.
    pub selection: &'a [VertexLobe],
    /// The lighting and its products.
    pub products: &'a LightingProducts,
    /// Identifies the lighting and materials the products are of.
    pub lighting_key: u64,
}

/// What the device's product pool holds.
struct Pool {
    /// The lighting and materials the slots' products are of.
    lighting_key: Option<u64>,
    /// Slot of each product held.
    slot_of: HashMap<RowKey, u32>,
    /// Slots holding nothing.
    free: Vec<u32>,
}

impl Pool {
    /// Frees every slot.
    fn empty(&mut self) {
        self.free.extend(self.slot_of.drain().map(|(_, s)| s));
    }
}

/// A frame's hold on the pool, from its uploads to its submission.
pub(crate) struct PoolGuard<'a>(MutexGuard<'a, Pool>);

impl PoolGuard<'_> {
    /// Forgets what the pool holds (after a refused frame, whose uploads may be partial).
    pub(crate) fn forget(&mut self) {
        self.0.lighting_key = None;
        self.0.empty();
    }
}

/// A triple-product transport on the GPU.
pub struct GpuTriple {
    ctx: Arc<GpuContext>,
    /// The mode's own mesh (the wavelet transport's may be refined differently), rasterized by the
    /// shared raster pipeline.
    pub(crate) mesh: MeshBuffers,
    /// Per vertex RGB radiance (and a zero lane), written by the gather. One buffer serves every
    /// frame: frames run in submission order, each gather after the previous frame's rasterization.
    pub(crate) radiance: wgpu::Buffer,
    chunks: Vec<Chunk>,
    vertices: u32,
    texels: u32,
    lobes: wgpu::Buffer,
    lighting: wgpu::Buffer,
    /// The lighting in the texel domain (RGB and a zero lane), for products.wgsl.
    lighting_texels: wgpu::Buffer,
    product_params: wgpu::Buffer,
    /// The face resolution of the lighting basis.
    face: u32,
    tables: Mutex<Tables>,
    /// The pool's slots, `slots_per_binding` in each buffer (unused buffers are one word).
    products: [wgpu::Buffer; PRODUCT_BINDINGS as usize],
    slots_per_binding: u32,
    capacity: u32,
    pool: Mutex<Pool>,
    bytes: u64,
}

impl std::fmt::Debug for GpuTriple {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuTriple")
            .field("vertices", &self.vertices)
            .field("chunks", &self.chunks.len())
            .field("product_slots", &self.capacity)
            .field("bytes", &self.bytes)
            .finish()
    }
}

/// The gather's and the products' pipelines and bind group layouts (built once per device, with
/// the other kernels).
pub(crate) fn pipelines(
    device: &wgpu::Device,
) -> [(wgpu::ComputePipeline, wgpu::BindGroupLayout); 2] {
    // Binding 5, the radiance, is written; the rest are read.
    let mut writable = [false; 9];
    writable[4] = true;
    let gather = uniform_and_storage_pipeline(
        device,
        "triple gather",
        include_str!("gather.wgsl"),
        "gather",
        &writable,
    );
    // Bindings 5 to 8, the product pool, are written.
    let products = uniform_and_storage_pipeline(
        device,
        "triple products",
        include_str!("products.wgsl"),
        "products",
        &[false, false, false, false, true, true, true, true],
    );
    [gather, products]
}

impl GpuTriple {
    /// Uploads `visibility` and the mesh it was baked on (`positions` per vertex, world space;
    /// counter-clockwise `triangles`), and sizes the product pool: as many slots as [`MAX_KEPT_PRODUCTS`],
    /// [`PRODUCT_BINDINGS`] of the device's largest storage bindings and the memory budget allow
    /// (at least one).
    pub fn upload(
        ctx: &Arc<GpuContext>,
        visibility: &VisibilityRows,
        positions: &[[f32; 3]],
        triangles: &[[u32; 3]],
    ) -> Result<Self, GpuError> {
        let binding = ctx.largest_binding()?;
        if positions.len() != visibility.vertices() {
            return Err(GpuError::Failed(format!(
                "{} positions for {} visibility rows",
                positions.len(),
                visibility.vertices()
            )));
        }
        let vertices = visibility.vertices();
        let texels = visibility.layout.texel_count() as u64;
        let slot_bytes = texels * 16;
        if vertices as u64 * 64 > binding {
            return Err(GpuError::Failed(format!(
                "{vertices} vertices' lobes exceed the device's largest storage binding ({binding} bytes)"
            )));
        }
        // Chunks of whole rows, each within one binding and one dispatch.
        let max_entries = (binding / 4) as usize;
        let max_vertices = (MAX_WORKGROUPS * WORKGROUP) as usize;
        let mut ranges = Vec::new();
        let mut first = 0;
        while first < vertices {
            let start = visibility.offsets[first] as usize;
            let mut end = first;
            while end < vertices
                && end - first < max_vertices
                && visibility.offsets[end + 1] as usize - start <= max_entries
            {
                end += 1;
            }
            if end == first {
                return Err(GpuError::Failed(format!(
                    "vertex {first}'s visibility row exceeds the device's largest storage binding"
                )));
            }
            ranges.push(first..end);
            first = end;
        }
        // Entries; per vertex its row, lobe, radiance and position; triangles; the lighting.
        let fixed = visibility.entries() as u64 * 4
            + vertices as u64 * (16 + 64 + 16 + 12)
            + triangles.len() as u64 * 12
            + 2 * slot_bytes;
        let affordable = ctx
            .budget()
            .saturating_sub(ctx.allocated())
            .saturating_sub(fixed)
            / slot_bytes;
        let slots_per_binding = (binding / slot_bytes).max(1);
        let capacity = (MAX_KEPT_PRODUCTS as u64)
            .min(PRODUCT_BINDINGS * slots_per_binding)
            .min(affordable)
            .max(1);
        let slots_per_binding = slots_per_binding.min(capacity);
        if slot_bytes > binding {
            return Err(GpuError::Failed(format!(
                "a {slot_bytes}-byte lighting product exceeds the device's largest storage binding"
            )));
        }
        let bytes = fixed + capacity * slot_bytes;
        ctx.reserve(bytes)?;
        let device = &ctx.device;
        let storage = wgpu::BufferUsages::STORAGE;
        let init =
            |label: &str, contents: &[u8], usage| buffer_init(device, label, contents, usage);
        let empty = |label: &str, size: u64| {
            device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size: size.max(16),
                usage: storage | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            })
        };
        let chunks = ranges
            .into_iter()
            .map(|range| {
                let base = visibility.offsets[range.start];
                let rows: Vec<Row> = range
                    .clone()
                    .map(|v| Row {
                        start: (visibility.offsets[v] - base) as u32,
                        end: (visibility.offsets[v + 1] - base) as u32,
                        scale: visibility.scales[v],
                        _pad: 0,
                    })
                    .collect();
                let span = base as usize..visibility.offsets[range.end] as usize;
                let entries: Vec<u32> = visibility.indices[span.clone()]
                    .iter()
                    .zip(&visibility.codes[span])
                    .map(|(&i, &c)| i as u32 | (c as u16 as u32) << 16)
                    .collect();
                let params = Params {
                    first_vertex: range.start as u32,
                    vertices: range.len() as u32,
                    texels: texels as u32,
                    slots_per_binding: slots_per_binding as u32,
                };
                Chunk {
                    params: init(
                        "triple params",
                        bytemuck::bytes_of(&params),
                        wgpu::BufferUsages::UNIFORM,
                    ),
                    rows: init("triple rows", bytemuck::cast_slice(&rows), storage),
                    entries: init("triple entries", bytemuck::cast_slice(&entries), storage),
                    first: range.start as u32,
                    vertices: range.len() as u32,
                }
            })
            .collect();
        Ok(Self {
            ctx: ctx.clone(),
            mesh: MeshBuffers::upload(device, positions, triangles),
            radiance: device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("triple radiance"),
                size: (vertices as u64 * 16).max(16),
                usage: storage | wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_SRC,
                mapped_at_creation: false,
            }),
            chunks,
            vertices: vertices as u32,
            texels: texels as u32,
            lobes: empty("triple lobes", vertices as u64 * 64),
            lighting: empty("triple lighting", slot_bytes),
            lighting_texels: empty("triple lighting texels", slot_bytes),
            product_params: init(
                "triple product params",
                bytemuck::bytes_of(&ProductParams {
                    n: visibility.layout.resolution(),
                    levels: visibility.layout.resolution().trailing_zeros(),
                    texels: texels as u32,
                    slots_per_binding: slots_per_binding as u32,
                }),
                wgpu::BufferUsages::UNIFORM,
            ),
            face: visibility.layout.resolution(),
            tables: Mutex::new(Tables::default()),
            products: std::array::from_fn(|b| {
                let slots = capacity
                    .saturating_sub(b as u64 * slots_per_binding)
                    .min(slots_per_binding);
                empty("triple products", slots * slot_bytes)
            }),
            slots_per_binding: slots_per_binding as u32,
            capacity: capacity as u32,
            pool: Mutex::new(Pool {
                lighting_key: None,
                slot_of: HashMap::new(),
                free: (0..capacity as u32).rev().collect(),
            }),
            bytes,
        })
    }

    /// Device memory held, bytes.
    pub fn bytes(&self) -> u64 {
        self.bytes
    }

    /// Product slots in the pool.
    pub fn capacity(&self) -> u32 {
        self.capacity
    }

    /// Chunks (dispatches) the visibility is split into.
    pub fn chunks(&self) -> usize {
        self.chunks.len()
    }

    /// Vertices.
    pub fn vertices(&self) -> u32 {
        self.vertices
    }

    /// Whether this device makes the products of `table`'s rows (products.wgsl): faces up to
    /// 32², and the table within one storage binding. The CPU makes the others.
    pub fn makes_products(&self, table: &LobeTable) -> bool {
        let binding = self.ctx.largest_binding().unwrap_or(0);
        self.face <= MAX_PRODUCT_FACE
            && table.layout.resolution() == self.face
            && table.indices.len() as u64 * 8 <= binding
            && table.offsets.len() as u64 * 4 <= binding
    }

    /// Whether a frame should have this device make `table`'s products: where it can
    /// ([`Self::makes_products`]) and is a hardware GPU. On a software adapter (lavapipe, the
    /// CPU's own cores) the CPU's products are faster: a lighting change's 1,527 products took 416
    /// ms on lavapipe against 30 ms on the CPU, 11K vertices, 2026-12-24 (docs/BENCHMARKS.md).
    pub fn prefers_device_products(&self, table: &LobeTable) -> bool {
        !self.ctx.adapter().software && self.makes_products(table)
    }

    /// `table` on the device, uploaded when it is not (dropping the least recently used tables
    /// past [`MAX_TABLES`], or to make room in the memory budget).
    fn table<'t>(
        &self,
        tables: &'t mut Tables,
        table: &Arc<LobeTable>,
    ) -> Result<&'t GpuTable, GpuError> {
        let key = Arc::as_ptr(table) as usize;
        let frames = tables.frames;
        if !tables.held.contains_key(&key) {
            let bytes = table.offsets.len() as u64 * 4 + table.indices.len() as u64 * 8;
            loop {
                let full = tables.held.len() >= MAX_TABLES;
                if !full && self.ctx.reserve(bytes).is_ok() {
                    break;
                }
                let Some(&oldest) = tables
                    .held
                    .iter()
                    .min_by_key(|(_, t)| t.used)
                    .map(|(k, _)| k)
                else {
                    // Nothing left to drop: the budget itself refuses it.
                    self.ctx.reserve(bytes)?;
                    break;
                };
                let dropped = tables.held.remove(&oldest).expect("a held key");
                self.ctx.release(dropped.bytes);
            }
            let entries: Vec<[u32; 2]> = table
                .indices
                .iter()
                .zip(&table.values)
                .map(|(&i, v)| [i, v.to_bits()])
                .collect();
            let device = &self.ctx.device;
            let storage = wgpu::BufferUsages::STORAGE;
            tables.held.insert(
                key,
                GpuTable {
                    _table: table.clone(),
                    offsets: buffer_init(
                        device,
                        "lobe table offsets",
                        bytemuck::cast_slice(&table.offsets),
                        storage,
                    ),
                    entries: buffer_init(
                        device,
                        "lobe table entries",
                        bytemuck::cast_slice(&entries),
                        storage,
                    ),
                    bytes,
                    used: frames,
                },
            );
        }
        let held = tables.held.get_mut(&key).expect("just made");
        held.used = frames;
        Ok(held)
    }

    /// Takes the pool for one frame.
    pub(crate) fn lock(&self) -> PoolGuard<'_> {
        PoolGuard(self.pool.lock().unwrap())
    }

    /// Writes what `inputs` needs that the device lacks: the lighting and every product of a new
    /// lighting, or the products a new view reads (those the CPU made, uploaded; the others made
    /// by the dispatches returned, to record before the gather); then every vertex's lobe.
    /// Returns the products written and the dispatches.
    pub(crate) fn upload_inputs(
        &self,
        guard: &mut PoolGuard,
        inputs: &TripleInputs,
    ) -> Result<(usize, ProductDispatches), GpuError> {
        let pool = &mut *guard.0;
        if inputs.selection.len() != self.vertices as usize
            || inputs.products.coefficients.len() != self.texels as usize
        {
            return Err(GpuError::Failed(format!(
                "triple inputs for {} vertices and {} coefficients; the device holds {} and {}",
                inputs.selection.len(),
                inputs.products.coefficients.len(),
                self.vertices,
                self.texels
            )));
        }
        let queue = &self.ctx.queue;
        if pool.lighting_key != Some(inputs.lighting_key) {
            queue.write_buffer(
                &self.lighting,
                0,
                bytemuck::cast_slice(&inputs.products.coefficients),
            );
            let texels: Vec<[f32; 4]> = inputs
                .products
                .texels()
                .iter()
                .map(|&c| super::pad(c))
                .collect();
            queue.write_buffer(&self.lighting_texels, 0, bytemuck::cast_slice(&texels));
            pool.empty();
            pool.lighting_key = Some(inputs.lighting_key);
        }
        // Sorted, without repeats: what `prepare` made the products for, this selection's rows.
        let wanted = inputs.products.rows_read();
        if wanted.len() > self.capacity as usize {
            return Err(GpuError::Failed(format!(
                "the view reads {} lighting × BRDF products; the device's pool holds {}",
                wanted.len(),
                self.capacity
            )));
        }
        let missing: Vec<RowKey> = wanted
            .iter()
            .copied()
            .filter(|k| !pool.slot_of.contains_key(k))
            .collect();
        if missing.len() > pool.free.len() {
            // Evict what this frame does not read.
            let unread: Vec<RowKey> = pool
                .slot_of
                .keys()
                .copied()
                .filter(|k| wanted.binary_search(k).is_err())
                .collect();
            for k in unread {
                let slot = pool.slot_of.remove(&k).expect("a held key");
                pool.free.push(slot);
            }
        }
        let slot_bytes = self.texels as u64 * 16;
        // Per material, the jobs of the products the device makes.
        let mut jobs: Vec<Vec<[u32; 4]>> = vec![Vec::new(); inputs.materials.len()];
        let per_face = self.face * self.face;
        for key in &missing {
            let slot = pool.free.pop().expect("room was made above");
            pool.slot_of.insert(*key, slot);
            if let Some(product) = inputs.products.product(*key) {
                let (b, local) = (slot / self.slots_per_binding, slot % self.slots_per_binding);
                queue.write_buffer(
                    &self.products[b as usize],
                    local as u64 * slot_bytes,
                    bytemuck::cast_slice(product),
                );
                continue;
            }
            let material = inputs.materials.get(key.0 as usize).ok_or_else(|| {
                GpuError::Failed(format!("material {} of {}", key.0, inputs.materials.len()))
            })?;
            if !self.makes_products(&material.table) {
                return Err(GpuError::Failed(format!(
                    "product of material {} row {} was not prepared",
                    key.0, key.1
                )));
            }
            let (indices, _) = material.table.row(key.1 as usize);
            let mut faces = [0u32; 6];
            for &i in indices {
                faces[(i / per_face) as usize] = 1;
            }
            jobs[key.0 as usize].extend((0..6).map(|f| [key.1, slot, f, faces[f as usize]]));
        }
        let mut dispatches = Vec::new();
        let mut tables = self.tables.lock().unwrap_or_else(|e| e.into_inner());
        tables.frames += 1;
        for (m, jobs) in jobs.iter().enumerate() {
            if jobs.is_empty() {
                continue;
            }
            let table = self.table(&mut tables, &inputs.materials[m].table)?;
            let [p0, p1, p2, p3] = &self.products;
            for part in jobs.chunks(MAX_WORKGROUPS as usize) {
                let job_buffer = buffer_init(
                    &self.ctx.device,
                    "triple product jobs",
                    bytemuck::cast_slice(part),
                    wgpu::BufferUsages::STORAGE,
                );
                let buffers = [
                    &self.product_params,
                    &job_buffer,
                    &table.offsets,
                    &table.entries,
                    &self.lighting_texels,
                    p0,
                    p1,
                    p2,
                    p3,
                ];
                let group = bind_buffers(
                    &self.ctx.device,
                    "triple products",
                    &self.ctx.pipelines.triple_products_layout,
                    &buffers,
                );
                dispatches.push((group, part.len() as u32));
            }
        }
        // The slots by dense (material, row) number: four hash lookups a vertex took about 30 ms
        // of a 300K-vertex frame's CPU time.
        let space = RowSpace::of(inputs.selection);
        let mut slot_of = vec![None; space.len()];
        for (&(m, row), &slot) in &pool.slot_of {
            if let Some(k) = space.find(m, row) {
                slot_of[k] = Some(slot);
            }
        }
        // In the gather's order within each chunk (grouped by reflection cell, so that a
        // workgroup's threads read the same four products, and the vertices without a lobe, those
        // a view does not face among them, fill whole workgroups at the end), each naming its vertex.
        let ranges: Vec<std::ops::Range<usize>> = (self.chunks.iter())
            .map(|c| c.first as usize..(c.first + c.vertices) as usize)
            .collect();
        let order = gather_order_within(&space, inputs.selection, &ranges);
        let lobes: Vec<Lobe> = order
            .iter()
            .map(|&vertex| {
                let v = &inputs.selection[vertex as usize];
                let specular = has_lobe(v);
                let mut slots = [0u32; 4];
                for k in 0..4 {
                    if specular && v.weights[k] != 0.0 {
                        slots[k] = slot_of[space.key(v.material, v.rows[k])].ok_or_else(|| {
                            GpuError::Failed(format!(
                                "no product slot for material {} row {}",
                                v.material, v.rows[k]
                            ))
                        })?;
                    }
                }
                Ok(Lobe {
                    slots,
                    weights: std::array::from_fn(|k| if specular { v.weights[k] } else { 0.0 }),
                    lobe_scale: [v.lobe_scale[0], v.lobe_scale[1], v.lobe_scale[2], 0.0],
                    diffuse: v.diffuse,
                    vertex,
                })
            })
            .collect::<Result<_, GpuError>>()?;
        if !lobes.is_empty() {
            queue.write_buffer(&self.lobes, 0, bytemuck::cast_slice(&lobes));
        }
        Ok((missing.len(), ProductDispatches(dispatches)))
    }

    /// Records `products` (the frame's product dispatches), then the gather of every chunk, into
    /// `pass`, writing [`GpuTriple::radiance`].
    pub(crate) fn record(&self, pass: &mut wgpu::ComputePass, products: &ProductDispatches) {
        let radiance = &self.radiance;
        let pipelines = &self.ctx.pipelines;
        if !products.0.is_empty() {
            pass.set_pipeline(&pipelines.triple_products);
            for (group, jobs) in &products.0 {
                pass.set_bind_group(0, group, &[]);
                pass.dispatch_workgroups(*jobs, 1, 1);
            }
        }
        pass.set_pipeline(&pipelines.triple);
        for chunk in &self.chunks {
            let [p0, p1, p2, p3] = &self.products;
            let buffers = [
                &chunk.params,
                &chunk.rows,
                &chunk.entries,
                &self.lobes,
                &self.lighting,
                radiance,
                p0,
                p1,
                p2,
                p3,
            ];
            let group = bind_buffers(
                &self.ctx.device,
                "triple gather",
                &pipelines.triple_layout,
                &buffers,
            );
            pass.set_bind_group(0, &group, &[]);
            pass.dispatch_workgroups(chunk.vertices.div_ceil(WORKGROUP), 1, 1);
        }
    }
}

impl Drop for GpuTriple {
    fn drop(&mut self) {
        let tables = self.tables.get_mut().unwrap_or_else(|e| e.into_inner());
        let held: u64 = tables.held.values().map(|t| t.bytes).sum();
        self.ctx.release(self.bytes + held);
    }
}
