//! The SH mode's glossy path on the GPU: the glossy transfer matrices in device buffers, cut into
//! chunks of whole workgroups that fit one storage binding and one dispatch, and the kernel
//! (`glossy.wgsl`) that computes each vertex's exit radiance towards the camera in one pass over
//! its packed matrix, as [`super::glossy::exit`] of [`super::glossy::transferred`] does on the
//! CPU. The mode rasterizes its own mesh (the SH bake's vertices, which may be a refinement of the
//! wavelet bake's), like the triple-product and in–out modes.
//!
//! Per frame the device gets the lighting at the matrices' order (`(L+1)²` RGB values), the
//! materials' view tables and Funk–Hecke coefficients (a few hundred floats each) and the eye, in
//! buffers of the frame's own; the matrices, the mesh and the vertices stay. One radiance buffer
//! serves every frame: a frame's kernel and its rasterization are in one submission, and
//! submissions run in order.

use std::sync::Arc;

use glam::Vec3;
use protocol::sh::ShLighting;
use scenes::brdf::lobe::{ReflectionBrdf, VIEW_BINS};
use scenes::sh::glossy::{packed_len, MAX_GLOSSY_ORDER};
use scenes::sh::GlossyTransfer;

use super::glossy::GlossyMaterial;
use crate::gpu::{
    bind_buffers, buffer_init, uniform_and_storage_pipeline, GpuContext, GpuError, MeshBuffers,
};

/// Vertices a workgroup evaluates, and the stride of the matrices' grouped layout.
const WORKGROUP: u32 = 64;
/// Workgroups one dispatch may have in x.
const MAX_WORKGROUPS: u32 = 65_535;

/// `struct Params` in glossy.wgsl.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    eye: [f32; 4],
    first: u32,
    vertices: u32,
    order: u32,
    packed: u32,
}

/// `struct Material` in glossy.wgsl.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct MaterialEntry {
    tables: u32,
    lambda: u32,
    lobe: u32,
    _pad: u32,
}

/// One dispatch's vertices: `first .. first + vertices`, a multiple of [`WORKGROUP`] from the
/// start.
struct Chunk {
    first: u32,
    vertices: u32,
    matrices: wgpu::Buffer,
}

/// The inputs of one frame.
pub struct GlossyInputs<'a> {
    /// The lighting, of the matrices' order.
    pub lighting: &'a ShLighting,
    /// Every scene material, name order ([`super::ShScene::glossy_materials`]).
    pub materials: &'a [Arc<GlossyMaterial>],
    /// The eye, world space.
    pub eye: Vec3,
}

/// A scene's glossy transfer matrices, mesh and vertices on the device.
pub struct GpuShGlossy {
    ctx: Arc<GpuContext>,
    /// The SH bake's mesh, rasterized by the shared raster pipeline.
    pub(crate) mesh: MeshBuffers,
    /// Per vertex RGB radiance and a zero lane, written by the kernel.
    pub(crate) radiance: wgpu::Buffer,
    chunks: Vec<Chunk>,
    /// Per vertex: position, then normal (`vec4` each, world space).
    geometry: wgpu::Buffer,
    vertex_material: wgpu::Buffer,
    order: u32,
    vertices: u32,
    /// Materials the vertices name (one more than the largest index).
    materials: usize,
    bytes: u64,
}

impl std::fmt::Debug for GpuShGlossy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuShGlossy")
            .field("order", &self.order)
            .field("vertices", &self.vertices)
            .field("chunks", &self.chunks.len())
            .field("bytes", &self.bytes)
            .finish()
    }
}

/// The kernel's source, with the Rust constants it shares.
fn source() -> String {
    let bands = MAX_GLOSSY_ORDER + 1;
    format!(
        "const WORKGROUP: u32 = {WORKGROUP}u;\nconst VIEW_BINS: u32 = {VIEW_BINS}u;\nconst MIN_VIEW_COS: f32 = {:?};\nconst MAX_BANDS: u32 = {bands}u;\nconst MAX_TERMS: u32 = {}u;\n{}",
        scenes::brdf::MIN_VIEW_COS,
        bands * bands,
        include_str!("glossy.wgsl")
    )
}

/// The kernel and its bind group layout, built with the other pipelines: the parameters, then
/// the lighting, matrices, geometry, vertex materials, materials and weights (read) and the
/// radiance (written).
pub(crate) fn pipeline(device: &wgpu::Device) -> (wgpu::ComputePipeline, wgpu::BindGroupLayout) {
    uniform_and_storage_pipeline(
        device,
        "sh glossy",
        &source(),
        "exit",
        &[false, false, false, false, false, false, true],
    )
}

impl GpuShGlossy {
    /// Uploads `glossy` with the SH bake's vertices and mesh, if they fit the device's budget and
    /// limits.
    pub fn upload(
        ctx: &Arc<GpuContext>,
        glossy: &GlossyTransfer,
        positions: &[[f32; 3]],
        normals: &[[f32; 3]],
        triangles: &[[u32; 3]],
    ) -> Result<Self, GpuError> {
        let n = glossy.vertices();
        if positions.len() != n || normals.len() != n {
            return Err(GpuError::Failed(format!(
                "glossy matrices of {n} vertices for a mesh of {}",
                positions.len()
            )));
        }
        let binding = ctx.largest_binding()?;
        let packed = packed_len(glossy.order);
        let group_bytes = (WORKGROUP as usize * packed * 4) as u64;
        if group_bytes > binding || n as u64 * 32 > binding {
            return Err(GpuError::Failed(format!(
                "glossy matrices of order {} ({group_bytes} bytes a workgroup of {WORKGROUP} vertices) exceed the device's largest storage binding ({binding} bytes)",
                glossy.order
            )));
        }
        let groups = n.div_ceil(WORKGROUP as usize);
        let bytes = (groups * WORKGROUP as usize * packed * 4 + n * (16 + 32 + 4 + 12)) as u64
            + triangles.len() as u64 * 12;
        ctx.reserve(bytes)?;
        let device = &ctx.device;
        let storage = wgpu::BufferUsages::STORAGE;
        // Whole workgroups per dispatch, as many as the binding and the dispatch allow.
        let per_chunk = ((binding / group_bytes) as usize).min(MAX_WORKGROUPS as usize);
        let mut chunks = Vec::new();
        let mut group = 0;
        while group < groups {
            let end = (group + per_chunk).min(groups);
            let mut values = vec![0f32; (end - group) * WORKGROUP as usize * packed];
            for g in group..end {
                let base = (g - group) * WORKGROUP as usize * packed;
                for lane in 0..WORKGROUP as usize {
                    let v = g * WORKGROUP as usize + lane;
                    if v >= n {
                        break;
                    }
                    for (k, &x) in glossy.packed(v).iter().enumerate() {
                        values[base + k * WORKGROUP as usize + lane] = x;
                    }
                }
            }
            let first = group * WORKGROUP as usize;
            chunks.push(Chunk {
                first: first as u32,
                vertices: ((end * WORKGROUP as usize).min(n) - first) as u32,
                matrices: buffer_init(
                    device,
                    "sh glossy matrices",
                    bytemuck::cast_slice(&values),
                    storage,
                ),
            });
            group = end;
        }
        let geometry: Vec<[f32; 4]> = positions
            .iter()
            .zip(normals)
            .flat_map(|(p, nr)| [[p[0], p[1], p[2], 1.0], [nr[0], nr[1], nr[2], 0.0]])
            .collect();
        let vertex_material: Vec<u32> = glossy.vertex_material.iter().map(|&m| m as u32).collect();
        Ok(Self {
            ctx: ctx.clone(),
            mesh: MeshBuffers::upload(device, positions, triangles),
            radiance: device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("sh glossy radiance"),
                size: (n as u64 * 16).max(16),
                usage: storage | wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_SRC,
                mapped_at_creation: false,
            }),
            chunks,
            geometry: buffer_init(
                device,
                "sh glossy geometry",
                bytemuck::cast_slice(&geometry),
                storage,
            ),
            vertex_material: buffer_init(
                device,
                "sh glossy vertex materials",
                bytemuck::cast_slice(&vertex_material),
                storage,
            ),
            order: glossy.order,
            vertices: n as u32,
            materials: glossy
                .vertex_material
                .iter()
                .map(|&m| m as usize + 1)
                .max()
                .unwrap_or(0),
            bytes,
        })
    }

    /// Device bytes held.
    pub fn bytes(&self) -> u64 {
        self.bytes
    }

    /// Vertices.
    pub fn vertices(&self) -> u32 {
        self.vertices
    }

    /// The matrices' order.
    pub fn order(&self) -> u32 {
        self.order
    }

    /// Dispatches in one frame.
    pub fn chunks(&self) -> usize {
        self.chunks.len()
    }

    /// The bind groups of one frame, each with its workgroup count: the inputs written to buffers
    /// of the frame's own.
    pub(crate) fn bind(
        &self,
        inputs: &GlossyInputs,
    ) -> Result<Vec<(wgpu::BindGroup, u32)>, GpuError> {
        let lighting = inputs.lighting;
        if lighting.order != self.order {
            return Err(GpuError::Failed(format!(
                "SH lighting of order {} for glossy matrices of order {}",
                lighting.order, self.order
            )));
        }
        if inputs.materials.len() < self.materials {
            return Err(GpuError::Failed(format!(
                "{} materials for vertices of {}",
                inputs.materials.len(),
                self.materials
            )));
        }
        let (materials, weights) = material_tables(inputs.materials, self.order)?;
        let device = &self.ctx.device;
        let storage = wgpu::BufferUsages::STORAGE;
        let light = super::gpu::lighting_buffer(device, lighting);
        let materials = buffer_init(
            device,
            "sh glossy materials",
            bytemuck::cast_slice(&materials),
            storage,
        );
        let weights = buffer_init(
            device,
            "sh glossy weights",
            bytemuck::cast_slice(&weights),
            storage,
        );
        let layout = &self.ctx.pipelines.sh_glossy_layout;
        let eye = inputs.eye.extend(1.0).to_array();
        Ok(self
            .chunks
            .iter()
            .map(|c| {
                let params = Params {
                    eye,
                    first: c.first,
                    vertices: c.vertices,
                    order: self.order,
                    packed: packed_len(self.order) as u32,
                };
                let params = buffer_init(
                    device,
                    "sh glossy params",
                    bytemuck::bytes_of(&params),
                    wgpu::BufferUsages::UNIFORM,
                );
                let group = bind_buffers(
                    device,
                    "sh glossy",
                    layout,
                    &[
                        &params,
                        &light,
                        &c.matrices,
                        &self.geometry,
                        &self.vertex_material,
                        &materials,
                        &weights,
                        &self.radiance,
                    ],
                );
                (group, c.vertices.div_ceil(WORKGROUP))
            })
            .collect())
    }
}

/// The kernel's `materials` and `weights`: per material its `s(μ)`, `d(μ)` and `t(μ)` tables
/// ([`ReflectionBrdf::weights`], [`ReflectionBrdf::axis`]) and its Funk–Hecke coefficients at
/// `order`.
fn material_tables(
    materials: &[Arc<GlossyMaterial>],
    order: u32,
) -> Result<(Vec<MaterialEntry>, Vec<f32>), GpuError> {
    let mut entries = Vec::with_capacity(materials.len());
    let mut weights = Vec::new();
    for m in materials {
        let ReflectionBrdf {
            lobe_tilt,
            lobe_scale,
            diffuse,
            ..
        } = &m.brdf;
        if lobe_scale.len() != VIEW_BINS
            || diffuse.len() != VIEW_BINS
            || lobe_tilt.len() != VIEW_BINS
        {
            return Err(GpuError::Failed(format!(
                "a material's view tables have {}, {} and {} bins, not {VIEW_BINS}",
                lobe_scale.len(),
                diffuse.len(),
                lobe_tilt.len()
            )));
        }
        let lobe = !m.lambda.is_empty();
        if lobe && m.lambda.len() != order as usize + 1 {
            return Err(GpuError::Failed(format!(
                "a material's lobe has {} bands for matrices of order {order}",
                m.lambda.len()
            )));
        }
        let tables = weights.len() as u32;
        weights.extend(lobe_scale.iter().chain(diffuse).flatten());
        weights.extend(lobe_tilt);
        let lambda = weights.len() as u32;
        weights.extend(&m.lambda);
        entries.push(MaterialEntry {
            tables,
            lambda,
            lobe: lobe as u32,
            _pad: 0,
        });
    }
    Ok((entries, weights))
}

impl Drop for GpuShGlossy {
    fn drop(&mut self) {
        self.ctx.release(self.bytes);
    }
}
