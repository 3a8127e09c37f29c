//! The in–out mode on the GPU: both of its steps as compute kernels, writing a per-vertex radiance
//! buffer that the shared rasterizer, display stages and readback of a [`crate::gpu::GpuScene`]
//! frame then take as they take the other modes'.
//!
//! - **A lighting change**: the relight kernel (`relight.wgsl`, the wavelet mode's) over the factor
//!   matrix, reading the frame slot's dense lighting, writes the rows' dot products; for a
//!   clustered transport `combine.wgsl` then adds each vertex's weighted cluster vectors. The
//!   result is the factor light `C_k(v)`, factor-major (`[k · V + v]`), as
//!   [`super::factor_light`] makes it on the CPU.
//! - **A view change**: `exit.wgsl`, per vertex the eye direction in its local frame and
//!   `Σ_k h_k(ω_o) ⊙ C_k(v)` ([`super::ViewFactors::reflect`]). A frame whose lighting is the one
//!   the device's factor light was made for runs this kernel only.
//!
//! The device keeps the factor light of one lighting (the CPU path keeps
//! [`super::scene::KEPT_LIGHTINGS`]): sessions of a scene under different lightings take turns, each
//! relighting on the device, which costs one relight dispatch. Frames are ordered on the queue, and
//! a frame holds the scene's [`InOutGuard`] from its uploads to its submission, so what the state
//! says the device holds is what the frame's kernels read.

use std::sync::{Arc, Mutex, MutexGuard};

use glam::Vec3;
use protocol::SparseLighting;
use scenes::inout::{InOutTransport, InOutTransportFile};

use super::{lighting_key, ViewFactors};
use crate::gpu::layout::TiledTransport;
use crate::gpu::matrix::{GpuMatrix, RelightBindings};
use crate::gpu::{
    bind_buffers, buffer_init, uniform_and_storage_pipeline, GpuContext, GpuError, MeshBuffers,
    Pipelines,
};

/// Threads per workgroup of `combine` and `exit`.
const WORKGROUP: u32 = 64;
/// Workgroups one dispatch may launch along x (WebGPU's guaranteed minimum).
const MAX_WORKGROUPS: u32 = 65_535;

/// `struct Params` in combine.wgsl.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct CombineParams {
    vertices: u32,
    factors: u32,
    vectors: u32,
    _pad: u32,
}

/// `struct Params` in exit.wgsl.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct ExitParams {
    eye: [f32; 4],
    vertices: u32,
    _pad: [u32; 3],
}

/// `struct Material` in exit.wgsl.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct MaterialDesc {
    cells: u32,
    factors: u32,
    modes: u32,
    _pad: u32,
}

/// The kernels' pipelines and layouts, built with the other pipelines: `combine` (parameters; the
/// projected rows, clusters and weights read; the factor light written) and `exit` (parameters;
/// frames, materials, modes, cells and factor light read; the radiance written).
pub(crate) fn pipelines(
    device: &wgpu::Device,
) -> [(wgpu::ComputePipeline, wgpu::BindGroupLayout); 2] {
    [
        uniform_and_storage_pipeline(
            device,
            "inout combine",
            include_str!("combine.wgsl"),
            "combine",
            &[false, false, false, true],
        ),
        uniform_and_storage_pipeline(
            device,
            "inout exit",
            &exit_source(),
            "exit",
            &[false, false, false, false, false, false, true],
        ),
    ]
}

/// exit.wgsl with the constants it shares with the CPU view step, written from theirs.
fn exit_source() -> String {
    format!(
        "const RADIAL_CELLS: u32 = {}u;\nconst MIN_VIEW_COS: f32 = {:?};\n{}",
        scenes::brdf::factor::RADIAL_CELLS,
        scenes::brdf::MIN_VIEW_COS,
        include_str!("exit.wgsl")
    )
}

/// The inputs of one frame.
pub struct InOutInputs<'a> {
    /// The lighting (of the scene's basis).
    pub lighting: &'a SparseLighting,
    /// Every material's outgoing factors, name order ([`super::InOutScene::materials`]).
    pub materials: &'a Arc<Vec<Arc<ViewFactors>>>,
    /// The eye, world space.
    pub eye: Vec3,
}

/// The materials' tables on the device, and the view step's bind group over them.
struct MaterialTables {
    of: Arc<Vec<Arc<ViewFactors>>>,
    exit: wgpu::BindGroup,
}

/// What the device holds.
#[derive(Default)]
struct State {
    /// The lighting (terms as bits, sorted) the factor light is of.
    lighting: Option<Vec<(u32, [u32; 3])>>,
    materials: Option<MaterialTables>,
}

/// A frame's hold on the device state, from its uploads to its submission.
pub(crate) struct InOutGuard<'a>(MutexGuard<'a, State>);

impl InOutGuard<'_> {
    /// Forgets what the device holds (after a refused frame, whose uploads may be partial).
    pub(crate) fn forget(&mut self) {
        *self.0 = State::default();
    }
}

/// One frame's dispatches, made by [`GpuInOut::prepare`].
pub(crate) struct InOutDispatches {
    /// The relight kernel's groups over the factor matrix: a lighting change only.
    relight: Option<Vec<wgpu::BindGroup>>,
    exit: wgpu::BindGroup,
}

/// The frame slot's lighting buffers the relight kernel reads.
pub(crate) struct SlotLighting<'a> {
    pub params: &'a wgpu::Buffer,
    pub terms: &'a wgpu::Buffer,
    pub lighting: &'a wgpu::Buffer,
}

/// An in–out transport on the GPU.
pub struct GpuInOut {
    ctx: Arc<GpuContext>,
    /// The mode's own mesh, rasterized by the shared raster pipeline.
    pub(crate) mesh: MeshBuffers,
    /// Per vertex RGB radiance and a zero lane, written by `exit`. One buffer serves every frame:
    /// frames run in submission order.
    pub(crate) radiance: wgpu::Buffer,
    /// The factor rows, relit untinted.
    matrix: GpuMatrix,
    /// The matrix rows' dot products with the lighting; for a plain transport, the factor light.
    projected: wgpu::Buffer,
    /// A clustered transport's combine step: its bind group (writing `light`) and the factor light.
    combine: Option<(wgpu::BindGroup, wgpu::Buffer)>,
    exit_params: wgpu::Buffer,
    /// Per vertex: position, tangent, bitangent, normal (`vec4` each).
    frames: wgpu::Buffer,
    vertex_material: wgpu::Buffer,
    vertices: u32,
    factors: u32,
    materials: usize,
    state: Mutex<State>,
    bytes: u64,
}

impl std::fmt::Debug for GpuInOut {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuInOut")
            .field("vertices", &self.vertices)
            .field("factors", &self.factors)
            .field("clustered", &self.combine.is_some())
            .field("bytes", &self.bytes)
            .finish()
    }
}

impl GpuInOut {
    /// Uploads `file`'s factor transport, mesh and vertex frames, if they fit the device's budget
    /// and limits.
    pub fn upload(ctx: &Arc<GpuContext>, file: &InOutTransportFile) -> Result<Self, GpuError> {
        let binding = ctx.largest_binding()?;
        let limits = &ctx.limits;
        let matrix = file.transport.matrix();
        if matrix.channels() != 1 {
            return Err(GpuError::Failed(format!(
                "an in–out factor matrix of {} channels (expected 1)",
                matrix.channels()
            )));
        }
        let n = file.positions.len() as u64;
        let k = file.transport.factors() as u64;
        let receivers = matrix.receivers as u64;
        let clustered = match &file.transport {
            InOutTransport::Plain { .. } => None,
            InOutTransport::Clustered(c) => Some(c),
        };
        let light_bytes = k * n * 16;
        for (what, bytes) in [
            ("the factor rows' products", receivers * 16),
            ("the factor light", light_bytes),
            ("the vertex frames", n * 64),
        ] {
            if bytes > binding {
                return Err(GpuError::Failed(format!(
                    "{what} ({bytes} bytes) exceed the device's largest storage binding ({binding} bytes)"
                )));
            }
        }
        if n > (MAX_WORKGROUPS * WORKGROUP) as u64 {
            return Err(GpuError::Failed(format!(
                "{n} vertices exceed one dispatch ({} at most)",
                MAX_WORKGROUPS * WORKGROUP
            )));
        }
        let tiled = TiledTransport::new(matrix, limits.max_storage_buffer_binding_size)?;
        let weights = clustered.map_or(0, |c| c.weights.len() as u64 * 4);
        let bytes = tiled.bytes()
            + receivers * 16
            + clustered.map_or(0, |_| light_bytes + n * 4)
            + weights
            + n * (64 + 4 + 16 + 12)
            + file.triangles.len() as u64 * 12;
        ctx.reserve(bytes)?;
        let device = &ctx.device;
        let storage = wgpu::BufferUsages::STORAGE;
        let init =
            |label: &str, contents: &[u8], usage| buffer_init(device, label, contents, usage);
        let empty = |label: &str, size: u64, usage| {
            device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size: size.max(16),
                usage,
                mapped_at_creation: false,
            })
        };
        let projected = empty("inout projected", receivers * 16, storage);
        let combine = clustered.map(|c| {
            let params = CombineParams {
                vertices: n as u32,
                factors: c.factors,
                vectors: c.vectors,
                _pad: 0,
            };
            let light = empty("inout light", light_bytes, storage);
            let group = bind_buffers(
                device,
                "inout combine",
                &ctx.pipelines.inout_combine.1,
                &[
                    &init(
                        "inout combine params",
                        bytemuck::bytes_of(&params),
                        wgpu::BufferUsages::UNIFORM,
                    ),
                    &projected,
                    &init(
                        "inout clusters",
                        bytemuck::cast_slice(&c.cluster_of),
                        storage,
                    ),
                    &init("inout weights", bytemuck::cast_slice(&c.weights), storage),
                    &light,
                ],
            );
            (group, light)
        });
        let vertex_frames = super::VertexFrames::new(&file.positions, &file.normals);
        let frames: Vec<[f32; 4]> = (0..vertex_frames.len())
            .flat_map(|v| {
                let [p, t, b, n] = vertex_frames.frame(v);
                [p.extend(1.0), t.extend(0.0), b.extend(0.0), n.extend(0.0)]
            })
            .map(|v| v.to_array())
            .collect();
        let vertex_material: Vec<u32> = file.vertex_material.iter().map(|&m| m as u32).collect();
        Ok(Self {
            mesh: MeshBuffers::upload(device, &file.positions, &file.triangles),
            radiance: empty(
                "inout radiance",
                n * 16,
                storage | wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_SRC,
            ),
            matrix: GpuMatrix::upload(device, &tiled).untinted(),
            projected,
            combine,
            exit_params: empty(
                "inout exit params",
                std::mem::size_of::<ExitParams>() as u64,
                wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            ),
            frames: init("inout frames", bytemuck::cast_slice(&frames), storage),
            vertex_material: init(
                "inout vertex materials",
                bytemuck::cast_slice(&vertex_material),
                storage,
            ),
            vertices: n as u32,
            factors: k as u32,
            materials: file.materials.len(),
            state: Mutex::default(),
            bytes,
            ctx: ctx.clone(),
        })
    }

    /// Device memory held, bytes.
    pub fn bytes(&self) -> u64 {
        self.bytes
    }

    /// Dispatches of the relight kernel over the factor matrix.
    pub fn relight_dispatches(&self) -> usize {
        self.matrix.chunks()
    }

    /// Vertices.
    pub fn vertices(&self) -> u32 {
        self.vertices
    }

    /// Takes the device state for one frame.
    pub(crate) fn lock(&self) -> InOutGuard<'_> {
        InOutGuard(self.state.lock().unwrap())
    }

    /// Whether `lighting` is not the one the device's factor light is of.
    pub(crate) fn lighting_changed(&self, guard: &InOutGuard, lighting: &SparseLighting) -> bool {
        guard.0.lighting.as_ref() != Some(&lighting_key(lighting))
    }

    /// Writes what the frame needs that the device lacks (the materials' tables, the eye) and
    /// makes its dispatches; `relight`, on a lighting change, is the frame slot's lighting (its
    /// delta already uploaded), and the device's factor light is then of `inputs.lighting`.
    pub(crate) fn prepare(
        &self,
        guard: &mut InOutGuard,
        inputs: &InOutInputs,
        relight: Option<SlotLighting>,
    ) -> Result<InOutDispatches, GpuError> {
        let state = &mut *guard.0;
        let device = &self.ctx.device;
        let pipelines = &self.ctx.pipelines;
        let same = state.materials.as_ref().is_some_and(|t| {
            Arc::ptr_eq(&t.of, inputs.materials)
                || (t.of.len() == inputs.materials.len()
                    && t.of
                        .iter()
                        .zip(inputs.materials.iter())
                        .all(|(a, b)| Arc::ptr_eq(a, b) || a == b))
        });
        if !same {
            state.materials = None;
            state.materials = Some(self.upload_materials(inputs.materials)?);
        }
        let params = ExitParams {
            eye: inputs.eye.extend(1.0).to_array(),
            vertices: self.vertices,
            _pad: [0; 3],
        };
        self.ctx
            .queue
            .write_buffer(&self.exit_params, 0, bytemuck::bytes_of(&params));
        let relight = relight.map(|slot| {
            state.lighting = Some(lighting_key(inputs.lighting));
            self.matrix.bind(
                device,
                pipelines,
                &RelightBindings {
                    params: slot.params,
                    terms: slot.terms,
                    lighting: slot.lighting,
                    tints: None,
                    radiance: &self.projected,
                },
            )
        });
        Ok(InOutDispatches {
            relight,
            exit: state.materials.as_ref().expect("just made").exit.clone(),
        })
    }

    /// The materials' tables in buffers, and the view step's bind group over them.
    fn upload_materials(
        &self,
        materials: &Arc<Vec<Arc<ViewFactors>>>,
    ) -> Result<MaterialTables, GpuError> {
        if materials.len() != self.materials {
            return Err(GpuError::Failed(format!(
                "{} materials' factors for a transport of {}",
                materials.len(),
                self.materials
            )));
        }
        let (mut descs, mut modes, mut cells) = (Vec::new(), Vec::new(), Vec::new());
        for m in materials.iter() {
            if m.len() > self.factors as usize {
                return Err(GpuError::Failed(format!(
                    "a material of {} factors for a transport of {}",
                    m.len(),
                    self.factors
                )));
            }
            descs.push(MaterialDesc {
                cells: cells.len() as u32,
                factors: m.len() as u32,
                modes: modes.len() as u32,
                _pad: 0,
            });
            // By ascending frequency, so that the kernel's recurrence steps forward only.
            modes.extend(
                m.order()
                    .iter()
                    .map(|&(f, sine, plane)| plane | f << 16 | u32::from(sine) << 31),
            );
            cells.extend_from_slice(m.cells());
        }
        let device = &self.ctx.device;
        let storage = wgpu::BufferUsages::STORAGE;
        let light = self.combine.as_ref().map_or(&self.projected, |c| &c.1);
        let exit = bind_buffers(
            device,
            "inout exit",
            &self.ctx.pipelines.inout_exit.1,
            &[
                &self.exit_params,
                &self.frames,
                &self.vertex_material,
                &buffer_init(
                    device,
                    "inout materials",
                    bytemuck::cast_slice(&descs),
                    storage,
                ),
                &buffer_init(device, "inout modes", bytemuck::cast_slice(&modes), storage),
                &buffer_init(device, "inout cells", bytemuck::cast_slice(&cells), storage),
                light,
                &self.radiance,
            ],
        );
        Ok(MaterialTables {
            of: materials.clone(),
            exit,
        })
    }

    /// Records a frame's dispatches (after the slot's lighting scatter, if any).
    pub(crate) fn record(
        &self,
        pass: &mut wgpu::ComputePass,
        pipelines: &Pipelines,
        dispatches: &InOutDispatches,
    ) {
        let groups = self.vertices.div_ceil(WORKGROUP);
        if let Some(relight) = &dispatches.relight {
            self.matrix.record(pass, pipelines, relight);
            if let Some((combine, _)) = &self.combine {
                pass.set_pipeline(&pipelines.inout_combine.0);
                pass.set_bind_group(0, combine, &[]);
                pass.dispatch_workgroups(groups, 1, 1);
            }
        }
        pass.set_pipeline(&pipelines.inout_exit.0);
        pass.set_bind_group(0, &dispatches.exit, &[]);
        pass.dispatch_workgroups(groups, 1, 1);
    }
}

impl Drop for GpuInOut {
    fn drop(&mut self) {
        self.ctx.release(self.bytes);
    }
}
