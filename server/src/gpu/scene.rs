//! One scene on the GPU: its transport and geometry in buffers, and two frame slots.
//!
//! A frame takes a free slot (there are two, so one frame's evaluation runs while another's readback
//! is mapped and copied out), brings the slot's dense lighting vector up to date with a delta upload
//! (only the coefficients that differ from what the slot last held), relights every tile, then either
//! rasterizes the vertex radiance into an offscreen target or takes the pixel radiance as the image,
//! tone maps on the GPU for 8-bit output, and reads the result back.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use protocol::api::{ImageFormat, OutputSpec, ToneCurve};
use protocol::lighting::MAX_LIGHTING_TERMS;
use protocol::sh::ShLighting;
use protocol::{Camera, SparseLighting};
use scenes::transport::ReceiverGeometry;
use scenes::wavelet::WaveletTransportFile;

use super::{
    bind_buffers, buffer_init, GpuContext, GpuError, MeshBuffers, COLOR_FORMAT, DEPTH_FORMAT,
};
use crate::background::Backdrop;
use crate::inout::gpu::{GpuInOut, InOutGuard, InOutInputs, SlotLighting};
use crate::raster::setup::NEAR;
use crate::raster::{Frame, Samples};
use crate::sh::glossy_gpu::{GlossyInputs, GpuShGlossy};
use crate::sh::gpu::GpuSh;
use crate::tonemap;
use crate::triple::gpu::{GpuTriple, PoolGuard, TripleInputs};
use crate::wavelet::gpu::{GpuWavelet, SlotBuffers};

/// What fills a frame's radiance buffer: the wavelet mode's matrices under a lighting, or the
/// triple-product mode's gather.
enum Evaluation<'a> {
    Wavelet(&'a SparseLighting),
    Triple(&'a GpuTriple, &'a TripleInputs<'a>),
    /// The SH mode: its transfer (of this scene's receivers) and the frame's lighting.
    Sh(&'a GpuSh, &'a ShLighting),
    /// The SH mode's glossy path: its matrices and mesh, and the frame's inputs.
    ShGlossy(&'a GpuShGlossy, &'a GlossyInputs<'a>),
    /// The in–out mode: its transport (on this scene's basis) and the frame's inputs.
    InOut(&'a GpuInOut, &'a InOutInputs<'a>),
}

/// A mode's hold on its device state, from a frame's uploads to its submission.
enum FrameGuard<'a> {
    Triple(PoolGuard<'a>),
    InOut(InOutGuard<'a>),
}

impl FrameGuard<'_> {
    /// Forgets what the device holds (after a refused frame, whose uploads may be partial).
    fn forget(&mut self) {
        match self {
            FrameGuard::Triple(g) => g.forget(),
            FrameGuard::InOut(g) => g.forget(),
        }
    }
}

/// What a frame is rendered for: the view, the output and the background.
struct View<'a> {
    camera: Camera,
    output: &'a OutputSpec,
    backdrop: &'a Backdrop,
}

/// Pixels read back from the GPU, rows top to bottom.
#[derive(Clone, Debug, PartialEq)]
pub enum GpuPixels {
    /// Linear radiance over the background, with coverage (EXR).
    Linear(Frame),
    /// 8-bit sRGB RGBA bytes, straight alpha (255 unless the background is transparent).
    Srgb8(Vec<u8>),
}

/// One frame from the GPU.
#[derive(Clone, Debug)]
pub struct GpuFrame {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// The image.
    pub pixels: GpuPixels,
    /// What the frame wrote to the device: lighting coefficients (the delta against the slot) in
    /// the wavelet mode, lighting × BRDF products in the triple-product mode.
    pub coefficients_uploaded: usize,
    /// GPU time of the delta upload and relighting (timestamp queries; wall time without them).
    pub evaluate: Duration,
    /// GPU time of rasterization and tone mapping (zero without timestamp queries).
    pub rasterize: Duration,
}

/// Where the receivers are.
enum Receivers {
    Vertices(MeshBuffers),
    Pixels { camera: Camera },
}

/// `struct FrameParams` in the shaders.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct FrameParams {
    term_count: u32,
    entry_words: u32,
    change_count: u32,
    _pad: u32,
}

/// `struct Change` in scatter.wgsl.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Change {
    index: u32,
    rgb: [f32; 3],
}

/// `struct CameraUniform` in raster.wgsl.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct CameraUniform {
    origin: [f32; 4],
    right: [f32; 4],
    up: [f32; 4],
    forward: [f32; 4],
    jitter: [f32; 4],
}

/// `struct DisplayParams` in display.wgsl.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct DisplayParams {
    width: u32,
    height: u32,
    samples: u32,
    mode: u32,
    exposure: [f32; 4],
    forward: [f32; 4],
    right: [f32; 4],
    up: [f32; 4],
    sizes: [u32; 4],
    environment: [f32; 4],
    inset: [[f32; 4]; 3],
    outset: [[f32; 4]; 3],
    sigmoid: [[f32; 4]; 2],
    ev_range: [f32; 4],
    luminance: [f32; 4],
}

/// Samples per pixel at most (raster::Samples::Four): one camera uniform and layer each.
const MAX_SAMPLES: usize = 4;

/// Per-size render targets of a slot.
struct Targets {
    width: u32,
    height: u32,
    samples: u32,
    /// One layer per sample, and the depth buffer (vertex receivers only).
    color: Option<(wgpu::Texture, wgpu::Texture)>,
    /// Premultiplied radiance and coverage per pixel, then the composited radiance.
    linear: wgpu::Buffer,
    /// Per workgroup of the resolve: (Σ α, Σ α log2 Y).
    partials: wgpu::Buffer,
    /// The exposure multiplier (and the key's sums), written by the reduce.
    exposure: wgpu::Buffer,
    /// Packed RGBA8.
    display: wgpu::Buffer,
    readback: wgpu::Buffer,
    bytes: u64,
}

/// One frame's resources.
struct FrameSlot {
    params: wgpu::Buffer,
    terms: wgpu::Buffer,
    changes: wgpu::Buffer,
    /// The dense lighting vector (`vec4` per coefficient).
    lighting: wgpu::Buffer,
    radiance: wgpu::Buffer,
    /// One camera uniform per sample, each with its raster bind group.
    cameras: Vec<(wgpu::Buffer, wgpu::BindGroup)>,
    display_params: wgpu::Buffer,
    /// The approximation background's texels (6N² RGBA).
    cubemap: wgpu::Buffer,
    /// Per matrix, per chunk.
    relight_groups: Vec<Vec<wgpu::BindGroup>>,
    scatter_group: wgpu::BindGroup,
    targets: Option<Targets>,
    timestamps: Option<(wgpu::QuerySet, wgpu::Buffer, wgpu::Buffer)>,
    /// What the device's dense lighting vector holds, and which indices the terms list has.
    mirror: Vec<[f32; 3]>,
    mirror_terms: Vec<u32>,
}

/// A scene's transport and geometry on the GPU.
pub struct GpuScene {
    ctx: Arc<GpuContext>,
    receivers: Receivers,
    /// Pixel receivers' coverage (one word for vertex receivers).
    coverage: wgpu::Buffer,
    receiver_count: u32,
    columns: u32,
    resolution: u32,
    entry_words: u32,
    /// The wavelet mode's matrices (the scene's own transport).
    wavelet: GpuWavelet,
    slots: Vec<Mutex<FrameSlot>>,
    last_slot: AtomicUsize,
    bytes: u64,
    /// Budget bytes held, including render targets grown since upload.
    reserved: Mutex<u64>,
}

impl std::fmt::Debug for GpuScene {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuScene")
            .field("bytes", &self.bytes)
            .field("matrices", &self.wavelet.matrices())
            .finish()
    }
}

/// Frame slots per scene: two, so that evaluation and readback overlap.
const SLOTS: usize = 2;

impl GpuScene {
    /// Uploads `file`'s transport and geometry, if they fit the device's budget and limits.
    pub fn upload(ctx: &Arc<GpuContext>, file: &WaveletTransportFile) -> Result<Self, GpuError> {
        if let Some(reason) = ctx.lost() {
            return Err(GpuError::DeviceLost(reason));
        }
        let tiled = GpuWavelet::tile(file, ctx.limits.max_storage_buffer_binding_size)?;
        let receivers = file.transport.receivers as u64;
        let columns = tiled[0].columns as u64;
        let geometry_bytes = match &file.geometry {
            ReceiverGeometry::Vertices {
                positions,
                triangles,
                ..
            } => positions.len() as u64 * 12 + triangles.len() as u64 * 12,
            ReceiverGeometry::Pixels { .. } => receivers * 4,
        };
        let slot_bytes = 16
            + columns * 16
            + MAX_LIGHTING_TERMS as u64 * 4
            + 2 * MAX_LIGHTING_TERMS as u64 * 16
            + receivers * 16
            + MAX_SAMPLES as u64 * 80
            + 256
            + columns * 16;
        let transport_bytes: u64 = tiled.iter().map(|t| t.bytes()).sum();
        let bytes = transport_bytes + receivers * 16 + geometry_bytes + SLOTS as u64 * slot_bytes;
        let largest = tiled
            .iter()
            .flat_map(|t| &t.chunks)
            .map(|c| (c.values.len().max(c.records.len()) * 4) as u64)
            .max()
            .unwrap_or(0)
            .max(receivers * 16);
        if receivers * 16 > ctx.limits.max_storage_buffer_binding_size {
            return Err(GpuError::Failed(format!(
                "{receivers} receivers' radiance exceeds the device's largest storage binding ({} bytes)",
                ctx.limits.max_storage_buffer_binding_size
            )));
        }
        if largest > ctx.limits.max_buffer_size {
            return Err(GpuError::Failed(format!(
                "a {largest}-byte buffer exceeds the device's maximum buffer size {}",
                ctx.limits.max_buffer_size
            )));
        }
        ctx.reserve(bytes)?;
        let scope = ctx.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let built = Self::build(ctx, file, &tiled, bytes);
        let oom = pollster::block_on(scope.pop());
        match (built, oom) {
            (Ok(scene), None) => Ok(scene),
            (Ok(scene), Some(e)) => {
                drop(scene);
                Err(GpuError::Failed(format!("allocating the scene: {e}")))
            }
            (Err(e), _) => {
                ctx.release(bytes);
                Err(e)
            }
        }
    }

    fn build(
        ctx: &Arc<GpuContext>,
        file: &WaveletTransportFile,
        tiled: &[crate::gpu::layout::TiledTransport],
        bytes: u64,
    ) -> Result<Self, GpuError> {
        let device = &ctx.device;
        let init = |label: &str, contents: &[u8], usage: wgpu::BufferUsages| {
            buffer_init(device, label, contents, usage)
        };
        let storage = wgpu::BufferUsages::STORAGE;
        let wavelet = GpuWavelet::upload(device, file, tiled);
        let tiled = &tiled[0];
        let receivers = match &file.geometry {
            ReceiverGeometry::Vertices {
                positions,
                triangles,
                ..
            } => Receivers::Vertices(MeshBuffers::upload(device, positions, triangles)),
            ReceiverGeometry::Pixels { camera, .. } => Receivers::Pixels { camera: *camera },
        };
        let coverage = match &file.geometry {
            ReceiverGeometry::Pixels { coverage, .. } => {
                init("coverage", bytemuck::cast_slice(coverage), storage)
            }
            ReceiverGeometry::Vertices { .. } => init("coverage", &[], storage),
        };
        let columns = tiled.columns as usize;
        let timestamps = device.features().contains(wgpu::Features::TIMESTAMP_QUERY);
        let slots = (0..SLOTS)
            .map(|_| {
                let buffer = |label: &str, size: u64, usage: wgpu::BufferUsages| {
                    device.create_buffer(&wgpu::BufferDescriptor {
                        label: Some(label),
                        size: size.max(16),
                        usage,
                        mapped_at_creation: false,
                    })
                };
                let dst = wgpu::BufferUsages::COPY_DST;
                let params = buffer("params", 16, wgpu::BufferUsages::UNIFORM | dst);
                let lighting = buffer("lighting", columns as u64 * 16, storage | dst);
                let terms = buffer("terms", MAX_LIGHTING_TERMS as u64 * 4, storage | dst);
                let changes = buffer("changes", 2 * MAX_LIGHTING_TERMS as u64 * 16, storage | dst);
                let radiance = buffer(
                    "radiance",
                    tiled.receivers as u64 * 16,
                    storage | wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_SRC,
                );
                let display_params = buffer(
                    "display params",
                    std::mem::size_of::<DisplayParams>() as u64,
                    wgpu::BufferUsages::UNIFORM | dst,
                );
                let cubemap = buffer(
                    "approximation background",
                    columns as u64 * 16,
                    storage | dst,
                );
                let group =
                    |label: &str, layout: &wgpu::BindGroupLayout, buffers: &[&wgpu::Buffer]| {
                        bind_buffers(device, label, layout, buffers)
                    };
                let relight_groups = wavelet.bind(
                    device,
                    &ctx.pipelines,
                    &SlotBuffers {
                        params: &params,
                        terms: &terms,
                        lighting: &lighting,
                        radiance: &radiance,
                    },
                );
                let scatter_group = group(
                    "scatter",
                    &ctx.pipelines.scatter_layout,
                    &[&params, &changes, &lighting],
                );
                let cameras = (0..MAX_SAMPLES)
                    .map(|_| {
                        let camera = buffer(
                            "camera",
                            std::mem::size_of::<CameraUniform>() as u64,
                            wgpu::BufferUsages::UNIFORM | dst,
                        );
                        let group = group("raster", &ctx.pipelines.raster_layout, &[&camera]);
                        (camera, group)
                    })
                    .collect();
                let timestamps = timestamps.then(|| {
                    let set = device.create_query_set(&wgpu::QuerySetDescriptor {
                        label: Some("frame timestamps"),
                        ty: wgpu::QueryType::Timestamp,
                        count: 4,
                    });
                    let resolve = buffer(
                        "timestamps",
                        32,
                        wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
                    );
                    let read = buffer(
                        "timestamps readback",
                        32,
                        wgpu::BufferUsages::MAP_READ | dst,
                    );
                    (set, resolve, read)
                });
                Mutex::new(FrameSlot {
                    params,

                    terms,
                    changes,
                    lighting,
                    radiance,
                    cameras,
                    display_params,
                    cubemap,
                    relight_groups,
                    scatter_group,
                    targets: None,
                    timestamps,
                    mirror: vec![[0.0; 3]; columns],
                    mirror_terms: Vec::new(),
                })
            })
            .collect();
        Ok(Self {
            ctx: ctx.clone(),
            receivers,
            coverage,
            receiver_count: tiled.receivers,
            columns: tiled.columns,
            resolution: file.transport.layout.resolution(),
            entry_words: tiled.entry_words,
            wavelet,
            slots,
            last_slot: AtomicUsize::new(0),
            bytes,
            reserved: Mutex::new(bytes),
        })
    }

    /// Device memory the scene's transport, geometry and frame slots occupy, bytes (render targets,
    /// which depend on the image size, come on top: see [`GpuScene::reserved_bytes`]).
    pub fn bytes(&self) -> u64 {
        self.bytes
    }

    /// Budget bytes the scene holds now, render targets included.
    pub fn reserved_bytes(&self) -> u64 {
        *self.reserved.lock().unwrap()
    }

    /// The device the scene lives on.
    pub fn context(&self) -> &Arc<GpuContext> {
        &self.ctx
    }

    /// Renders one frame: `lighting` must be valid for the scene's basis; `camera` is the view for
    /// vertex receivers (ignored for pixel receivers, whose camera is baked); `output` says the
    /// samples, the display settings and whether the result is linear (EXR) or 8-bit, and
    /// `backdrop` what shows behind.
    pub fn render(
        &self,
        lighting: &SparseLighting,
        camera: &Camera,
        output: &OutputSpec,
        backdrop: &Backdrop,
    ) -> Result<GpuFrame, GpuError> {
        self.frame(
            Evaluation::Wavelet(lighting),
            Some(View {
                camera: *camera,
                output,
                backdrop,
            }),
        )
    }

    /// Renders one frame of the triple-product mode: `triple` must be this scene's vertices'
    /// visibility, and `inputs` the frame's lobe selection and lighting products (see
    /// [`GpuScene::render`] for the rest).
    pub fn render_triple(
        &self,
        triple: &GpuTriple,
        inputs: &TripleInputs,
        camera: &Camera,
        output: &OutputSpec,
        backdrop: &Backdrop,
    ) -> Result<GpuFrame, GpuError> {
        self.frame(
            Evaluation::Triple(triple, inputs),
            Some(View {
                camera: *camera,
                output,
                backdrop,
            }),
        )
    }

    /// Renders one frame of the SH mode: `sh` must be this scene's receivers' transfer and
    /// `lighting` of its order (see [`GpuScene::render`] for the rest).
    pub fn render_sh(
        &self,
        sh: &GpuSh,
        lighting: &ShLighting,
        camera: &Camera,
        output: &OutputSpec,
        backdrop: &Backdrop,
    ) -> Result<GpuFrame, GpuError> {
        self.frame(
            Evaluation::Sh(sh, lighting),
            Some(View {
                camera: *camera,
                output,
                backdrop,
            }),
        )
    }

    /// Renders one frame of the SH mode's glossy path, which rasterizes `glossy`'s own mesh (see
    /// [`GpuScene::render`] for the rest).
    pub fn render_sh_glossy(
        &self,
        glossy: &GpuShGlossy,
        inputs: &GlossyInputs,
        camera: &Camera,
        output: &OutputSpec,
        backdrop: &Backdrop,
    ) -> Result<GpuFrame, GpuError> {
        self.frame(
            Evaluation::ShGlossy(glossy, inputs),
            Some(View {
                camera: *camera,
                output,
                backdrop,
            }),
        )
    }

    /// The SH glossy path's radiance of every vertex (RGB), read back: for tests against
    /// [`crate::sh::glossy::exit`].
    pub fn sh_glossy_radiance(
        &self,
        glossy: &GpuShGlossy,
        inputs: &GlossyInputs,
    ) -> Result<Vec<[f32; 3]>, GpuError> {
        self.read_radiance(Evaluation::ShGlossy(glossy, inputs))
    }

    /// The SH glossy path's evaluation only, waiting for the GPU: for benchmarks.
    pub fn evaluate_sh_glossy(
        &self,
        glossy: &GpuShGlossy,
        inputs: &GlossyInputs,
    ) -> Result<GpuFrame, GpuError> {
        self.frame(Evaluation::ShGlossy(glossy, inputs), None)
    }

    /// The SH mode's evaluation only, waiting for the GPU: for benchmarks.
    pub fn evaluate_sh(&self, sh: &GpuSh, lighting: &ShLighting) -> Result<GpuFrame, GpuError> {
        self.frame(Evaluation::Sh(sh, lighting), None)
    }

    /// The SH mode's radiance of every receiver (RGB), read back: for tests against
    /// [`crate::sh::relight`].
    pub fn sh_radiance(
        &self,
        sh: &GpuSh,
        lighting: &ShLighting,
    ) -> Result<Vec<[f32; 3]>, GpuError> {
        self.read_radiance(Evaluation::Sh(sh, lighting))
    }

    /// Relights only (no rasterization or readback) and waits for the GPU: for benchmarks.
    pub fn evaluate(&self, lighting: &SparseLighting) -> Result<GpuFrame, GpuError> {
        self.frame(Evaluation::Wavelet(lighting), None)
    }

    /// Renders one frame of the in–out mode: `inout` must be on this scene's basis (see
    /// [`GpuScene::render`] for the rest). A frame under the lighting of the one before costs the
    /// view step only.
    pub fn render_inout(
        &self,
        inout: &GpuInOut,
        inputs: &InOutInputs,
        camera: &Camera,
        output: &OutputSpec,
        backdrop: &Backdrop,
    ) -> Result<GpuFrame, GpuError> {
        self.frame(
            Evaluation::InOut(inout, inputs),
            Some(View {
                camera: *camera,
                output,
                backdrop,
            }),
        )
    }

    /// The in–out mode's evaluation only, waiting for the GPU: for benchmarks.
    pub fn evaluate_inout(
        &self,
        inout: &GpuInOut,
        inputs: &InOutInputs,
    ) -> Result<GpuFrame, GpuError> {
        self.frame(Evaluation::InOut(inout, inputs), None)
    }

    /// The in–out mode's radiance of every vertex (RGB), read back: for tests against
    /// [`crate::inout::InOutScene::radiance`].
    pub fn inout_radiance(
        &self,
        inout: &GpuInOut,
        inputs: &InOutInputs,
    ) -> Result<Vec<[f32; 3]>, GpuError> {
        self.read_radiance(Evaluation::InOut(inout, inputs))
    }

    /// The triple-product mode's gather only, waiting for the GPU: for benchmarks.
    pub fn evaluate_triple(
        &self,
        triple: &GpuTriple,
        inputs: &TripleInputs,
    ) -> Result<GpuFrame, GpuError> {
        self.frame(Evaluation::Triple(triple, inputs), None)
    }

    /// The radiance of every receiver (RGB), read back: for tests against the CPU evaluator.
    pub fn radiance(&self, lighting: &SparseLighting) -> Result<Vec<[f32; 3]>, GpuError> {
        self.read_radiance(Evaluation::Wavelet(lighting))
    }

    /// The triple-product mode's radiance of every vertex (RGB), read back: for tests against
    /// [`crate::triple::relight`].
    pub fn triple_radiance(
        &self,
        triple: &GpuTriple,
        inputs: &TripleInputs,
    ) -> Result<Vec<[f32; 3]>, GpuError> {
        self.read_radiance(Evaluation::Triple(triple, inputs))
    }

    fn read_radiance(&self, evaluation: Evaluation) -> Result<Vec<[f32; 3]>, GpuError> {
        let mut slot = self.acquire();
        let mut guard = evaluation.lock();
        let frame = self.encode_frame(&mut slot, &evaluation, guard.as_mut(), None)?;
        let (radiance, size) = match &evaluation {
            Evaluation::Wavelet(_) | Evaluation::Sh(..) => {
                (&slot.radiance, self.receiver_count as u64 * 16)
            }
            Evaluation::Triple(t, _) => (&t.radiance, t.vertices() as u64 * 16),
            Evaluation::InOut(t, _) => (&t.radiance, t.vertices() as u64 * 16),
            Evaluation::ShGlossy(g, _) => (&g.radiance, g.vertices() as u64 * 16),
        };
        let read = self.ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("radiance readback"),
            size: size.max(16),
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut encoder = frame.0;
        encoder.copy_buffer_to_buffer(radiance, 0, &read, 0, size.max(16));
        let index = self.ctx.queue.submit([encoder.finish()]);
        drop(guard);
        let bytes = self.map(&read, size, index)?;
        let rgba: &[[f32; 4]] = bytemuck::cast_slice(&bytes);
        Ok(rgba.iter().map(|p| [p[0], p[1], p[2]]).collect())
    }

    /// Takes the slot the previous frame used when it is free (its lighting is the nearest to the
    /// next frame's, so the delta is smallest), else the other one, else waits for the former.
    fn acquire(&self) -> std::sync::MutexGuard<'_, FrameSlot> {
        let last = self.last_slot.load(Ordering::Relaxed);
        for k in 0..SLOTS {
            let i = (last + k) % SLOTS;
            if let Ok(slot) = self.slots[i].try_lock() {
                self.last_slot.store(i, Ordering::Relaxed);
                return slot;
            }
        }
        self.slots[last].lock().unwrap()
    }

    /// Writes the delta between `slot`'s lighting and `lighting`; returns the changes written.
    fn upload_lighting(
        &self,
        slot: &mut FrameSlot,
        lighting: &SparseLighting,
    ) -> Result<usize, GpuError> {
        if lighting.resolution != self.resolution || lighting.terms.len() > MAX_LIGHTING_TERMS {
            return Err(GpuError::Failed(format!(
                "lighting for {}² with {} terms does not fit this scene's {}² basis and {} terms",
                lighting.resolution,
                lighting.terms.len(),
                self.resolution,
                MAX_LIGHTING_TERMS
            )));
        }
        let mut terms: Vec<(u32, [f32; 3])> =
            lighting.terms.iter().map(|t| (t.index, t.rgb)).collect();
        terms.sort_unstable_by_key(|t| t.0);
        if terms.iter().any(|t| t.0 >= self.columns) {
            return Err(GpuError::Failed("lighting index out of range".into()));
        }
        let mut changes = Vec::new();
        let (mut a, mut b) = (0, 0);
        // Merge the old index list with the new one: removed indices become zero.
        while a < slot.mirror_terms.len() || b < terms.len() {
            let old = slot.mirror_terms.get(a).copied().unwrap_or(u32::MAX);
            let new = terms.get(b).map_or(u32::MAX, |t| t.0);
            if old < new {
                changes.push(Change {
                    index: old,
                    rgb: [0.0; 3],
                });
                a += 1;
            } else {
                let rgb = terms[b].1;
                if slot.mirror[new as usize] != rgb || old != new {
                    changes.push(Change { index: new, rgb });
                }
                if old == new {
                    a += 1;
                }
                b += 1;
            }
        }
        for c in &changes {
            slot.mirror[c.index as usize] = c.rgb;
        }
        let indices: Vec<u32> = terms.iter().map(|t| t.0).collect();
        if indices != slot.mirror_terms {
            if !indices.is_empty() {
                self.ctx
                    .queue
                    .write_buffer(&slot.terms, 0, bytemuck::cast_slice(&indices));
            }
            slot.mirror_terms = indices;
        }
        if !changes.is_empty() {
            self.ctx
                .queue
                .write_buffer(&slot.changes, 0, bytemuck::cast_slice(&changes));
        }
        let params = FrameParams {
            term_count: slot.mirror_terms.len() as u32,
            entry_words: self.entry_words,
            change_count: changes.len() as u32,
            _pad: 0,
        };
        self.ctx
            .queue
            .write_buffer(&slot.params, 0, bytemuck::bytes_of(&params));
        Ok(changes.len())
    }

    /// Records the delta upload and relighting (and, with a view, rasterization, the display stages
    /// and the copy to the slot's readback buffer). Returns the encoder and the changes written.
    fn encode_frame(
        &self,
        slot: &mut FrameSlot,
        evaluation: &Evaluation,
        guard: Option<&mut FrameGuard>,
        view: Option<&View>,
    ) -> Result<(wgpu::CommandEncoder, usize), GpuError> {
        if let Some(reason) = self.ctx.lost() {
            return Err(GpuError::DeviceLost(reason));
        }
        let vertices = matches!(self.receivers, Receivers::Vertices(_));
        let mut inout_dispatches = None;
        let mut triple_dispatches = None;
        let changes = match (evaluation, guard) {
            (Evaluation::Wavelet(lighting), _) => self.upload_lighting(slot, lighting)?,
            (Evaluation::Triple(triple, inputs), Some(FrameGuard::Triple(guard))) => {
                if !vertices {
                    return Err(GpuError::Failed(
                        "the triple-product mode on a pixel-receiver scene".into(),
                    ));
                }
                let (changes, dispatches) = triple.upload_inputs(guard, inputs)?;
                triple_dispatches = Some(dispatches);
                changes
            }
            (Evaluation::InOut(inout, inputs), Some(FrameGuard::InOut(guard))) => {
                if !vertices {
                    return Err(GpuError::Failed(
                        "the in–out mode on a pixel-receiver scene".into(),
                    ));
                }
                let relight = inout.lighting_changed(guard, inputs.lighting);
                let changes = match relight {
                    true => self.upload_lighting(slot, inputs.lighting)?,
                    false => 0,
                };
                let lighting = relight.then_some(SlotLighting {
                    params: &slot.params,
                    terms: &slot.terms,
                    lighting: &slot.lighting,
                });
                inout_dispatches = Some(inout.prepare(guard, inputs, lighting)?);
                changes
            }
            (Evaluation::Triple(..) | Evaluation::InOut(..), _) => {
                unreachable!("a triple or in–out frame holds its mode's state")
            }
            (Evaluation::Sh(sh, lighting), _) => {
                if sh.receivers() != self.receiver_count {
                    return Err(GpuError::Failed(format!(
                        "SH transfer of {} receivers for a scene of {}",
                        sh.receivers(),
                        self.receiver_count
                    )));
                }
                lighting.coefficients.len()
            }
            (Evaluation::ShGlossy(_, inputs), _) => {
                if !vertices {
                    return Err(GpuError::Failed(
                        "the SH glossy path on a pixel-receiver scene".into(),
                    ));
                }
                inputs.lighting.coefficients.len()
            }
        };
        // The SH mode's bind groups, alive until the pass is recorded.
        let sh_groups = match evaluation {
            Evaluation::Sh(sh, lighting) => sh.bind(lighting, &slot.radiance)?,
            Evaluation::ShGlossy(glossy, inputs) => glossy.bind(inputs)?,
            _ => Vec::new(),
        };
        // The camera of the pixels: the baked one for pixel receivers.
        let camera = match (&self.receivers, view) {
            (_, None) => None,
            (Receivers::Pixels { camera }, Some(_)) => Some(*camera),
            (Receivers::Vertices(_), Some(v)) => Some(v.camera),
        };
        let samples = match view {
            Some(v) if vertices && v.output.antialias => Samples::Four,
            _ => Samples::One,
        };
        if let Some(c) = &camera {
            self.ensure_targets(slot, c.width, c.height, samples.count() as u32)?;
        }
        let device = &self.ctx.device;
        let pipelines = &self.ctx.pipelines;
        let mut encoder = device.create_command_encoder(&Default::default());
        let ts = slot.timestamps.as_ref().map(|t| &t.0);
        {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("relight"),
                timestamp_writes: ts.map(|set| wgpu::ComputePassTimestampWrites {
                    query_set: set,
                    beginning_of_pass_write_index: Some(0),
                    end_of_pass_write_index: Some(1),
                }),
            });
            match evaluation {
                Evaluation::InOut(inout, _) => {
                    if changes > 0 {
                        pass.set_pipeline(&pipelines.scatter);
                        pass.set_bind_group(0, &slot.scatter_group, &[]);
                        pass.dispatch_workgroups((changes as u32).div_ceil(64), 1, 1);
                    }
                    let dispatches = inout_dispatches.as_ref().expect("prepared above");
                    inout.record(&mut pass, pipelines, dispatches);
                }
                Evaluation::Wavelet(_) => {
                    if changes > 0 {
                        pass.set_pipeline(&pipelines.scatter);
                        pass.set_bind_group(0, &slot.scatter_group, &[]);
                        pass.dispatch_workgroups((changes as u32).div_ceil(64), 1, 1);
                    }
                    self.wavelet
                        .record(&mut pass, pipelines, &slot.relight_groups);
                }
                Evaluation::Triple(triple, _) => triple.record(
                    &mut pass,
                    triple_dispatches.as_ref().expect("uploaded above"),
                ),
                Evaluation::Sh(..) => crate::sh::gpu::record(&mut pass, &pipelines.sh, &sh_groups),
                Evaluation::ShGlossy(..) => {
                    crate::sh::gpu::record(&mut pass, &pipelines.sh_glossy, &sh_groups)
                }
            }
        }
        let (Some(view), Some(camera)) = (view, camera) else {
            return Ok((encoder, changes));
        };
        let targets = slot.targets.as_ref().expect("targets were just made");
        let (w, h) = (camera.width, camera.height);
        let f = camera.frame();
        let t = f.tan_half_fov;
        let aspect = h as f32 / w as f32;
        // The mesh and radiance to rasterize: the mode's.
        let mesh = match (evaluation, &self.receivers) {
            (Evaluation::Triple(t, _), _) => Some((&t.mesh, &t.radiance)),
            (Evaluation::InOut(t, _), _) => Some((&t.mesh, &t.radiance)),
            (Evaluation::ShGlossy(g, _), _) => Some((&g.mesh, &g.radiance)),
            (Evaluation::Wavelet(_) | Evaluation::Sh(..), Receivers::Vertices(mesh)) => {
                Some((mesh, &slot.radiance))
            }
            (Evaluation::Wavelet(_) | Evaluation::Sh(..), Receivers::Pixels { .. }) => None,
        };
        if let Some((mesh, radiance)) = mesh {
            let (color, depth) = targets.color.as_ref().expect("vertex targets have colour");
            let depth_view = depth.create_view(&Default::default());
            let count = samples.count();
            for (s, &[ox, oy]) in samples.positions().iter().enumerate() {
                // The pixel centre sees film point (i + ox, j + oy): shift by (½ − ox, ½ − oy)
                // pixels, y down on film and up in NDC.
                let uniform = CameraUniform {
                    origin: f.origin.extend(0.0).into(),
                    right: (f.right / t).extend(0.0).into(),
                    up: (f.image_up / (t * aspect)).extend(0.0).into(),
                    forward: f.forward.extend(NEAR).into(),
                    jitter: [
                        2.0 * (0.5 - ox) / w as f32,
                        -2.0 * (0.5 - oy) / h as f32,
                        0.0,
                        0.0,
                    ],
                };
                let (camera_buffer, group) = &slot.cameras[s];
                self.ctx
                    .queue
                    .write_buffer(camera_buffer, 0, bytemuck::bytes_of(&uniform));
                let layer = color.create_view(&wgpu::TextureViewDescriptor {
                    dimension: Some(wgpu::TextureViewDimension::D2),
                    base_array_layer: s as u32,
                    array_layer_count: Some(1),
                    ..Default::default()
                });
                let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                    label: Some("raster"),
                    color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                        view: &layer,
                        depth_slice: None,
                        resolve_target: None,
                        ops: wgpu::Operations {
                            load: wgpu::LoadOp::Clear(wgpu::Color::TRANSPARENT),
                            store: wgpu::StoreOp::Store,
                        },
                    })],
                    depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                        view: &depth_view,
                        depth_ops: Some(wgpu::Operations {
                            load: wgpu::LoadOp::Clear(0.0),
                            store: wgpu::StoreOp::Discard,
                        }),
                        stencil_ops: None,
                    }),
                    timestamp_writes: ts.filter(|_| s == 0).map(|set| {
                        wgpu::RenderPassTimestampWrites {
                            query_set: set,
                            beginning_of_pass_write_index: Some(2),
                            end_of_pass_write_index: None,
                        }
                    }),
                    occlusion_query_set: None,
                    multiview_mask: None,
                });
                pass.set_pipeline(&pipelines.raster);
                pass.set_bind_group(0, group, &[]);
                pass.set_vertex_buffer(0, mesh.positions.slice(..));
                pass.set_vertex_buffer(1, radiance.slice(..));
                pass.set_index_buffer(mesh.indices.slice(..), wgpu::IndexFormat::Uint32);
                pass.draw_indexed(0..mesh.index_count, 0, 0..1);
                debug_assert!(s < count);
            }
        }
        // The display stages.
        let output = view.output;
        let linear_out = output.format == ImageFormat::Exr;
        let (background_kind, background) = match view.backdrop {
            Backdrop::Transparent => (0u32, None),
            Backdrop::Black => (1, None),
            Backdrop::Environment { image, .. } => (2, Some(self.ctx.environment_buffer(image)?)),
            Backdrop::Cubemap { texels, .. } => {
                let rgba: Vec<[f32; 4]> = texels.iter().map(|t| [t[0], t[1], t[2], 0.0]).collect();
                self.ctx
                    .queue
                    .write_buffer(&slot.cubemap, 0, bytemuck::cast_slice(&rgba));
                (3, None)
            }
        };
        let (env_size, env_params) = match view.backdrop {
            Backdrop::Environment {
                image,
                rotation_deg,
                scale,
            } => (
                [image.width, image.height],
                [
                    (*rotation_deg as f64 / 360.0).rem_euclid(1.0) as f32,
                    *scale,
                    0.0,
                    0.0,
                ],
            ),
            Backdrop::Cubemap { layout, .. } => ([layout.resolution(), 0], [0.0; 4]),
            _ => ([1, 2], [0.0; 4]),
        };
        let groups = (w.div_ceil(16), h.div_ceil(16));
        let mode = background_kind
            | (u32::from(output.tonemap == ToneCurve::Clamp) << 2)
            | (u32::from(linear_out) << 3)
            | (u32::from(output.auto_exposure()) << 4)
            | (u32::from(output.background == protocol::api::Background::Transparent) << 5);
        let row = |r: [f32; 3]| [r[0], r[1], r[2], 0.0];
        let outset = tonemap::agx_outset();
        let sigmoid = tonemap::AGX_SIGMOID;
        let params = DisplayParams {
            width: w,
            height: h,
            samples: samples.count() as u32,
            mode,
            exposure: [
                2f32.powf(output.exposure_ev),
                tonemap::MIDDLE_GREY,
                0.0,
                0.0,
            ],
            forward: f.forward.extend(0.0).into(),
            right: (f.right * t).extend(0.0).into(),
            up: (f.image_up * (t * aspect)).extend(0.0).into(),
            sizes: [env_size[0], env_size[1], groups.0, groups.0 * groups.1],
            environment: env_params,
            inset: tonemap::AGX_INSET.map(row),
            outset: outset.map(row),
            sigmoid: [
                [sigmoid[0], sigmoid[1], sigmoid[2], sigmoid[3]],
                [sigmoid[4], sigmoid[5], sigmoid[6], 0.0],
            ],
            ev_range: [tonemap::AGX_MIN_EV, tonemap::AGX_MAX_EV, 0.0, 0.0],
            luminance: row(tonemap::LUMINANCE),
        };
        self.ctx
            .queue
            .write_buffer(&slot.display_params, 0, bytemuck::bytes_of(&params));
        let samples_view = match &targets.color {
            Some((color, _)) => color.create_view(&wgpu::TextureViewDescriptor {
                dimension: Some(wgpu::TextureViewDimension::D2Array),
                ..Default::default()
            }),
            None => self
                .ctx
                .empty_texture
                .create_view(&wgpu::TextureViewDescriptor {
                    dimension: Some(wgpu::TextureViewDimension::D2Array),
                    ..Default::default()
                }),
        };
        let background_buffer = match (&background, background_kind) {
            (Some(b), _) => b.as_ref(),
            (None, 3) => &slot.cubemap,
            (None, _) => &self.ctx.empty_buffer,
        };
        fn buffer_entry(binding: u32, buffer: &wgpu::Buffer) -> wgpu::BindGroupEntry<'_> {
            wgpu::BindGroupEntry {
                binding,
                resource: buffer.as_entire_binding(),
            }
        }
        let display_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("display"),
            layout: &pipelines.display_layout,
            entries: &[
                buffer_entry(0, &slot.display_params),
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: wgpu::BindingResource::TextureView(&samples_view),
                },
                buffer_entry(2, &slot.radiance),
                buffer_entry(3, &self.coverage),
                buffer_entry(4, &targets.linear),
                buffer_entry(5, &targets.partials),
                buffer_entry(6, &targets.exposure),
                buffer_entry(7, background_buffer),
                buffer_entry(8, &targets.display),
            ],
        });
        {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("display"),
                timestamp_writes: ts.map(|set| wgpu::ComputePassTimestampWrites {
                    query_set: set,
                    beginning_of_pass_write_index: if vertices { None } else { Some(2) },
                    end_of_pass_write_index: Some(3),
                }),
            });
            pass.set_bind_group(0, &display_group, &[]);
            pass.set_pipeline(if vertices {
                &pipelines.resolve_vertices
            } else {
                &pipelines.resolve_pixels
            });
            pass.dispatch_workgroups(groups.0, groups.1, 1);
            pass.set_pipeline(&pipelines.reduce);
            pass.dispatch_workgroups(1, 1, 1);
            pass.set_pipeline(&pipelines.display);
            pass.dispatch_workgroups(groups.0, groups.1, 1);
        }
        let pixels = w as u64 * h as u64;
        if linear_out {
            encoder.copy_buffer_to_buffer(&targets.linear, 0, &targets.readback, 0, pixels * 16);
        } else {
            encoder.copy_buffer_to_buffer(&targets.display, 0, &targets.readback, 0, pixels * 4);
        }
        Ok((encoder, changes))
    }

    fn frame(&self, evaluation: Evaluation, view: Option<View>) -> Result<GpuFrame, GpuError> {
        let start = Instant::now();
        let mut slot = self.acquire();
        let mut guard = evaluation.lock();
        // A frame the device refuses fails alone (and the CPU renders it); it does not count as a
        // lost device.
        let scope = self
            .ctx
            .device
            .push_error_scope(wgpu::ErrorFilter::Validation);
        let encoded = self.encode_frame(&mut slot, &evaluation, guard.as_mut(), view.as_ref());
        let encoded = encoded.map(|(mut encoder, changes)| {
            if let Some((set, resolve, read)) = &slot.timestamps {
                encoder.resolve_query_set(set, 0..4, resolve, 0);
                encoder.copy_buffer_to_buffer(resolve, 0, read, 0, 32);
            }
            (encoder.finish(), changes)
        });
        let refused = pollster::block_on(scope.pop());
        let (commands, changes) = match encoded {
            Ok(e) => e,
            Err(e) => {
                // What the mode's state says the device holds may not have been recorded.
                if let Some(g) = guard.as_mut() {
                    g.forget();
                }
                return Err(e);
            }
        };
        if let Some(e) = refused {
            // The slot's lighting state may not match its mirror any more: start it afresh.
            slot.mirror.iter_mut().for_each(|m| *m = [f32::NAN; 3]);
            slot.mirror_terms.clear();
            if let Some(g) = guard.as_mut() {
                g.forget();
            }
            return Err(GpuError::Failed(format!(
                "the device refused the frame: {e}"
            )));
        }
        let index = self.ctx.queue.submit([commands]);
        drop(guard);
        let (width, height, pixels) = match (&view, &slot.targets) {
            (Some(view), Some(t)) => {
                let (w, h) = (t.width, t.height);
                let n = w as u64 * h as u64;
                let pixels = if view.output.format == ImageFormat::Exr {
                    let bytes = self.map(&t.readback, n * 16, index.clone())?;
                    let rgba: &[[f32; 4]] = bytemuck::cast_slice(&bytes);
                    GpuPixels::Linear(Frame {
                        width: w,
                        height: h,
                        rgb: rgba.iter().map(|p| [p[0], p[1], p[2]]).collect(),
                        alpha: rgba.iter().map(|p| p[3]).collect(),
                    })
                } else {
                    GpuPixels::Srgb8(self.map(&t.readback, n * 4, index.clone())?)
                };
                (w, h, pixels)
            }
            _ => {
                self.ctx.wait(Some(index.clone()))?;
                (0, 0, GpuPixels::Srgb8(Vec::new()))
            }
        };
        let wall = start.elapsed();
        let (evaluate, rasterize) = match &slot.timestamps {
            Some((_, _, read)) => {
                let bytes = self.map(read, 32, index)?;
                let t: &[u64] = bytemuck::cast_slice(&bytes);
                let period = self.ctx.queue.get_timestamp_period() as f64;
                let span = |a: u64, b: u64| {
                    Duration::from_nanos((b.saturating_sub(a) as f64 * period) as u64)
                };
                let raster = if view.is_some() {
                    span(t[2], t[3])
                } else {
                    Duration::ZERO
                };
                (span(t[0], t[1]), raster)
            }
            None => (wall, Duration::ZERO),
        };
        Ok(GpuFrame {
            width,
            height,
            pixels,
            coefficients_uploaded: changes,
            evaluate,
            rasterize,
        })
    }

    /// Maps `buffer`'s first `size` bytes once `index` has completed, copies them out and unmaps.
    fn map(
        &self,
        buffer: &wgpu::Buffer,
        size: u64,
        index: wgpu::SubmissionIndex,
    ) -> Result<Vec<u8>, GpuError> {
        let (tx, rx) = std::sync::mpsc::channel();
        buffer.map_async(wgpu::MapMode::Read, ..size, move |r| {
            let _ = tx.send(r);
        });
        self.ctx.wait(Some(index))?;
        rx.recv()
            .map_err(|_| GpuError::Failed("readback callback dropped".into()))?
            .map_err(|e| GpuError::Failed(format!("readback: {e}")))?;
        let bytes = buffer
            .get_mapped_range(..size)
            .map_err(|e| GpuError::Failed(format!("readback: {e}")))?
            .to_vec();
        buffer.unmap();
        Ok(bytes)
    }

    /// Makes `slot`'s targets `width × height` with `samples` layers, reserving their memory.
    fn ensure_targets(
        &self,
        slot: &mut FrameSlot,
        width: u32,
        height: u32,
        samples: u32,
    ) -> Result<(), GpuError> {
        if slot
            .targets
            .as_ref()
            .is_some_and(|t| t.width == width && t.height == height && t.samples == samples)
        {
            return Ok(());
        }
        let vertices = matches!(self.receivers, Receivers::Vertices(_));
        let pixels = width as u64 * height as u64;
        let linear_bytes = pixels * 16;
        let groups = width.div_ceil(16) as u64 * height.div_ceil(16) as u64;
        // The display stages bind the linear rows whole; the rasterizer needs textures this size.
        let limits = &self.ctx.limits;
        if linear_bytes > limits.max_storage_buffer_binding_size
            || linear_bytes > limits.max_buffer_size
            || width.max(height) > limits.max_texture_dimension_2d
        {
            return Err(GpuError::Failed(format!(
                "a {width}x{height} frame exceeds the device's limits (binding {} bytes, texture side {})",
                limits.max_storage_buffer_binding_size, limits.max_texture_dimension_2d
            )));
        }
        let bytes = if vertices {
            pixels * (16 * samples as u64 + 4)
        } else {
            0
        } + 2 * linear_bytes
            + pixels * 4
            + groups * 8
            + 16;
        let old = slot.targets.take().map_or(0, |t| t.bytes);
        self.ctx.release(old);
        *self.reserved.lock().unwrap() -= old;
        self.ctx.reserve(bytes)?;
        *self.reserved.lock().unwrap() += bytes;
        let device = &self.ctx.device;
        let texture = |format, layers, usage| {
            device.create_texture(&wgpu::TextureDescriptor {
                label: None,
                size: wgpu::Extent3d {
                    width,
                    height,
                    depth_or_array_layers: layers,
                },
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format,
                usage,
                view_formats: &[],
            })
        };
        let buffer = |size: u64, usage| {
            device.create_buffer(&wgpu::BufferDescriptor {
                label: None,
                size: size.max(16),
                usage,
                mapped_at_creation: false,
            })
        };
        let color = vertices.then(|| {
            (
                texture(
                    COLOR_FORMAT,
                    samples,
                    wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::TEXTURE_BINDING,
                ),
                texture(DEPTH_FORMAT, 1, wgpu::TextureUsages::RENDER_ATTACHMENT),
            )
        });
        let storage = wgpu::BufferUsages::STORAGE;
        let copy = wgpu::BufferUsages::COPY_SRC;
        slot.targets = Some(Targets {
            width,
            height,
            samples,
            color,
            linear: buffer(linear_bytes, storage | copy),
            partials: buffer(groups * 8, storage),
            exposure: buffer(16, storage | copy),
            display: buffer(pixels * 4, storage | copy),
            readback: buffer(
                linear_bytes,
                wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            ),
            bytes,
        });
        Ok(())
    }
}

impl Evaluation<'_> {
    /// The triple-product pool's lock, held by a frame from its uploads to its submission.
    fn lock(&self) -> Option<FrameGuard<'_>> {
        match self {
            Evaluation::Wavelet(_) | Evaluation::Sh(..) | Evaluation::ShGlossy(..) => None,
            Evaluation::Triple(triple, _) => Some(FrameGuard::Triple(triple.lock())),
            Evaluation::InOut(inout, _) => Some(FrameGuard::InOut(inout.lock())),
        }
    }
}

impl Drop for GpuScene {
    fn drop(&mut self) {
        self.ctx.release(*self.reserved.lock().unwrap());
    }
}
