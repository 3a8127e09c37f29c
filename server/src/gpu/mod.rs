//! The wgpu backend: transport in GPU storage buffers, relit by a compute kernel, rasterized
//! (antialiased), composited over the background and tone mapped on the GPU, read back for encoding.
//!
//! - [`GpuContext`]: one device and queue, the compiled pipelines every scene shares, the memory
//!   budget and the device-loss flag.
//! - [`layout`]: how a transport is laid out in buffers (tiles, chunks), with a CPU replica of the
//!   kernel's arithmetic.
//! - [`GpuScene`]: one scene's buffers and its frame slots (double buffering).
//!
//! A relighting mode adds its own kernel to `Pipelines` and its own buffer layout beside
//! [`layout::TiledTransport`]; frame slots, rasterization, tone mapping and readback are shared.

pub mod layout;
pub(crate) mod matrix;
mod scene;

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

pub use scene::{GpuFrame, GpuPixels, GpuScene};

/// Which evaluator the server uses (`--backend`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BackendChoice {
    /// A hardware GPU when one is present, otherwise the CPU.
    Auto,
    /// The CPU evaluator only.
    Cpu,
    /// A GPU, hardware or software (lavapipe); an error when there is none.
    Gpu,
}

impl std::str::FromStr for BackendChoice {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "auto" => Ok(Self::Auto),
            "cpu" => Ok(Self::Cpu),
            "gpu" => Ok(Self::Gpu),
            other => Err(format!(
                "unknown backend {other:?}: expected auto, cpu or gpu"
            )),
        }
    }
}

/// GPU failures. None is fatal to the server: scenes fall back to the CPU evaluator.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GpuError {
    /// No adapter of the kind asked for.
    #[error("no GPU adapter: {0}")]
    NoAdapter(String),
    /// The adapter refused a device.
    #[error("the GPU adapter refused a device: {0}")]
    RequestDevice(String),
    /// The scene does not fit the GPU memory budget.
    #[error("scene needs {needed} bytes of GPU memory, {available} of the {budget}-byte budget are free")]
    OutOfMemory {
        needed: u64,
        available: u64,
        budget: u64,
    },
    /// The transport cannot be laid out within the device's limits.
    #[error(transparent)]
    Layout(#[from] layout::LayoutError),
    /// The device was lost (driver reset, destroyed); the CPU path takes over.
    #[error("GPU device lost: {0}")]
    DeviceLost(String),
    /// A GPU operation failed (validation, allocation, readback).
    #[error("GPU operation failed: {0}")]
    Failed(String),
}

/// The adapter in use, as `GET /v1/scenes` and the logs report it.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct AdapterSummary {
    /// Adapter name, e.g. "NVIDIA H100 80GB HBM3" or "llvmpipe (LLVM 15.0.6, 256 bits)".
    pub name: String,
    /// Driver name and version.
    pub driver: String,
    /// Whether this is a software rasterizer (lavapipe).
    pub software: bool,
}

/// Compiled pipelines, shared by every scene on the device.
pub(crate) struct Pipelines {
    /// The relight kernel's variants, see [`Pipelines::relight_for`].
    pub relight: [wgpu::ComputePipeline; 6],
    /// What an untinted matrix binds for relight.wgsl's `tints` (16 bytes, never read).
    pub no_tints: wgpu::Buffer,
    pub relight_layout: wgpu::BindGroupLayout,
    pub scatter: wgpu::ComputePipeline,
    pub scatter_layout: wgpu::BindGroupLayout,
    pub raster: wgpu::RenderPipeline,
    pub raster_layout: wgpu::BindGroupLayout,
    /// display.wgsl's entry points, sharing `display_layout`.
    pub resolve_vertices: wgpu::ComputePipeline,
    pub resolve_pixels: wgpu::ComputePipeline,
    pub reduce: wgpu::ComputePipeline,
    pub display: wgpu::ComputePipeline,
    pub display_layout: wgpu::BindGroupLayout,
    /// The triple-product mode's gather (crate::triple::gpu).
    pub triple: wgpu::ComputePipeline,
    pub triple_layout: wgpu::BindGroupLayout,
    /// The triple-product mode's lighting × BRDF-row products (crate::triple::gpu).
    pub triple_products: wgpu::ComputePipeline,
    pub triple_products_layout: wgpu::BindGroupLayout,
    /// The SH mode's dot products (crate::sh::gpu).
    pub sh: wgpu::ComputePipeline,
    pub sh_layout: wgpu::BindGroupLayout,
    /// The SH mode's glossy path (crate::sh::glossy_gpu).
    pub sh_glossy: wgpu::ComputePipeline,
    pub sh_glossy_layout: wgpu::BindGroupLayout,
    /// The in–out mode's clustered combine and view step (crate::inout::gpu).
    pub inout_combine: (wgpu::ComputePipeline, wgpu::BindGroupLayout),
    pub inout_exit: (wgpu::ComputePipeline, wgpu::BindGroupLayout),
}

impl Pipelines {
    /// The relight kernel for a matrix of `channels` values per entry (1 or 3), quantized (i16) or
    /// f32, and (scalar matrices) tinted or not.
    pub fn relight_for(
        &self,
        channels: u32,
        quantized: bool,
        tinted: bool,
    ) -> &wgpu::ComputePipeline {
        debug_assert!(tinted || channels == 1, "RGB matrices are never tinted");
        let variant = match (channels == 3, tinted) {
            (false, true) => 0,
            (true, _) => 1,
            (false, false) => 2,
        };
        &self.relight[variant * 2 + usize::from(!quantized)]
    }
}

/// A triangle mesh for the rasterizer: world-space positions (12 bytes a vertex) and
/// counter-clockwise triangles, one per mode that rasterizes vertices of its own.
pub(crate) struct MeshBuffers {
    pub positions: wgpu::Buffer,
    pub indices: wgpu::Buffer,
    pub index_count: u32,
}

impl MeshBuffers {
    pub fn upload(device: &wgpu::Device, positions: &[[f32; 3]], triangles: &[[u32; 3]]) -> Self {
        Self {
            positions: buffer_init(
                device,
                "positions",
                bytemuck::cast_slice(positions),
                wgpu::BufferUsages::VERTEX,
            ),
            indices: buffer_init(
                device,
                "indices",
                bytemuck::cast_slice(triangles),
                wgpu::BufferUsages::INDEX,
            ),
            index_count: triangles.len() as u32 * 3,
        }
    }
}

/// A buffer holding `contents`; an empty one holds 16 zero bytes instead (zero-sized bindings are
/// invalid).
pub(crate) fn buffer_init(
    device: &wgpu::Device,
    label: &str,
    contents: &[u8],
    usage: wgpu::BufferUsages,
) -> wgpu::Buffer {
    use wgpu::util::DeviceExt;
    device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some(label),
        contents: if contents.is_empty() {
            &[0u8; 16]
        } else {
            contents
        },
        usage,
    })
}

/// A bind group of `layout` binding each of `buffers` whole, at bindings 0, 1, … in order.
pub(crate) fn bind_buffers(
    device: &wgpu::Device,
    label: &str,
    layout: &wgpu::BindGroupLayout,
    buffers: &[&wgpu::Buffer],
) -> wgpu::BindGroup {
    let entries: Vec<wgpu::BindGroupEntry> = buffers
        .iter()
        .enumerate()
        .map(|(i, b)| wgpu::BindGroupEntry {
            binding: i as u32,
            resource: b.as_entire_binding(),
        })
        .collect();
    device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some(label),
        layout,
        entries: &entries,
    })
}

/// A compute pipeline of `entry` in WGSL `source`, over one bind group of layout `bgl`, with
/// pipeline-overridable `constants`.
pub(crate) fn compute_pipeline(
    device: &wgpu::Device,
    label: &str,
    source: &str,
    entry: &str,
    bgl: &wgpu::BindGroupLayout,
    constants: &[(&str, f64)],
) -> wgpu::ComputePipeline {
    let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some(label),
        source: wgpu::ShaderSource::Wgsl(source.into()),
    });
    let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some(label),
        bind_group_layouts: &[Some(bgl)],
        immediate_size: 0,
    });
    device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
        label: Some(label),
        layout: Some(&layout),
        module: &module,
        entry_point: Some(entry),
        compilation_options: wgpu::PipelineCompilationOptions {
            constants,
            ..Default::default()
        },
        cache: None,
    })
}

/// A compute pipeline of `entry` in WGSL `source` over one bind group whose binding 0 is a
/// uniform buffer and bindings 1, 2, … storage buffers, read-write where `writable` says so: the
/// shape of the modes' kernels.
pub(crate) fn uniform_and_storage_pipeline(
    device: &wgpu::Device,
    label: &str,
    source: &str,
    entry: &str,
    writable: &[bool],
) -> (wgpu::ComputePipeline, wgpu::BindGroupLayout) {
    let buffer = |binding: u32, ty: wgpu::BufferBindingType| wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer {
            ty,
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    };
    let entries: Vec<wgpu::BindGroupLayoutEntry> =
        std::iter::once(buffer(0, wgpu::BufferBindingType::Uniform))
            .chain(writable.iter().enumerate().map(|(i, &w)| {
                buffer(
                    i as u32 + 1,
                    wgpu::BufferBindingType::Storage { read_only: !w },
                )
            }))
            .collect();
    let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some(label),
        entries: &entries,
    });
    let pipeline = compute_pipeline(device, label, source, entry, &layout, &[]);
    (pipeline, layout)
}

/// Colour target of the vertex rasterizer: linear radiance.
pub(crate) const COLOR_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba32Float;
/// Depth target (reversed: near/depth, greater is nearer).
pub(crate) const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;

/// One GPU device with its queue, pipelines and memory budget.
pub struct GpuContext {
    pub(crate) device: wgpu::Device,
    pub(crate) queue: wgpu::Queue,
    pub(crate) pipelines: Pipelines,
    pub(crate) limits: wgpu::Limits,
    summary: AdapterSummary,
    budget: u64,
    allocated: AtomicU64,
    lost: Arc<Mutex<Option<String>>>,
    /// Lat-long backgrounds on the device, most recently used last (see
    /// [`GpuContext::environment_buffer`]).
    environments: Mutex<Vec<(Arc<protocol::LatLongImage>, Arc<wgpu::Buffer>)>>,
    /// Bound where a frame has no texture or buffer of that kind (one layer, one word).
    pub(crate) empty_texture: wgpu::Texture,
    pub(crate) empty_buffer: wgpu::Buffer,
}

/// Lat-long backgrounds kept on the device.
const ENVIRONMENTS_KEPT: usize = 4;

impl std::fmt::Debug for GpuContext {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuContext")
            .field("adapter", &self.summary)
            .field("budget", &self.budget)
            .finish()
    }
}

impl GpuContext {
    /// Opens a Vulkan device. `allow_software` admits CPU adapters (lavapipe); otherwise only
    /// discrete, integrated or virtual GPUs are taken. `budget_bytes` caps the memory scenes may use.
    pub fn new(allow_software: bool, budget_bytes: u64) -> Result<Self, GpuError> {
        let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
        desc.backends = wgpu::Backends::VULKAN;
        // Fail allocations (rather than lose the device) close to the driver's memory budget.
        desc.memory_budget_thresholds = wgpu::MemoryBudgetThresholds {
            for_resource_creation: Some(90),
            for_device_loss: Some(97),
        };
        let instance = wgpu::Instance::new(desc);
        let adapters = pollster::block_on(instance.enumerate_adapters(wgpu::Backends::VULKAN));
        let rank = |t: wgpu::DeviceType| match t {
            wgpu::DeviceType::DiscreteGpu => Some(0),
            wgpu::DeviceType::IntegratedGpu => Some(1),
            wgpu::DeviceType::VirtualGpu => Some(2),
            wgpu::DeviceType::Other => Some(3),
            wgpu::DeviceType::Cpu => allow_software.then_some(4),
        };
        let seen: Vec<String> = adapters
            .iter()
            .map(|a| {
                let i = a.get_info();
                format!("{} ({:?})", i.name, i.device_type)
            })
            .collect();
        let adapter = adapters
            .into_iter()
            .filter_map(|a| rank(a.get_info().device_type).map(|r| (r, a)))
            .min_by_key(|(r, _)| *r)
            .map(|(_, a)| a)
            .ok_or_else(|| {
                GpuError::NoAdapter(if seen.is_empty() {
                    "no Vulkan adapter (install a driver; for software rendering, Debian's mesa-vulkan-drivers)".into()
                } else {
                    format!(
                        "only {} found{}",
                        seen.join(", "),
                        if allow_software {
                            ""
                        } else {
                            "; software adapters need --backend gpu"
                        }
                    )
                })
            })?;
        let info = adapter.get_info();
        // Ask for what the adapter offers: real GPUs bind far more than the 128 MiB default.
        let limits = adapter.limits();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("relight"),
            // Timestamps split a frame's GPU time into evaluation and rasterization where offered.
            required_features: adapter.features() & wgpu::Features::TIMESTAMP_QUERY,
            required_limits: limits.clone(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|e| GpuError::RequestDevice(e.to_string()))?;
        let lost = Arc::new(Mutex::new(None::<String>));
        {
            let lost = lost.clone();
            device.set_device_lost_callback(move |reason, message| {
                tracing::error!(?reason, %message, "GPU device lost; scenes fall back to the CPU");
                *lost.lock().unwrap() = Some(format!("{reason:?}: {message}"));
            });
        }
        {
            // wgpu's default handler panics; an error here is reported on the frame that caused it.
            let lost = lost.clone();
            device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
                tracing::error!(error = %e, "GPU error; scenes fall back to the CPU");
                let mut l = lost.lock().unwrap();
                if l.is_none() {
                    *l = Some(e.to_string());
                }
            }));
        }
        // A shader the device refuses fails here, not as a lost device on the first frame.
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let pipelines = Pipelines::new(&device);
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(GpuError::Failed(format!("compiling the kernels: {e}")));
        }
        let summary = AdapterSummary {
            name: info.name.clone(),
            driver: format!("{} {}", info.driver, info.driver_info),
            software: info.device_type == wgpu::DeviceType::Cpu,
        };
        tracing::info!(adapter = %summary.name, driver = %summary.driver, max_binding = limits.max_storage_buffer_binding_size, "GPU backend ready");
        let empty_texture = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("empty samples"),
            size: wgpu::Extent3d {
                width: 1,
                height: 1,
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: COLOR_FORMAT,
            usage: wgpu::TextureUsages::TEXTURE_BINDING,
            view_formats: &[],
        });
        let empty_buffer = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("empty"),
            size: 16,
            usage: wgpu::BufferUsages::STORAGE,
            mapped_at_creation: false,
        });
        Ok(Self {
            device,
            queue,
            pipelines,
            limits,
            summary,
            budget: budget_bytes,
            allocated: AtomicU64::new(0),
            lost,
            environments: Mutex::new(Vec::new()),
            empty_texture,
            empty_buffer,
        })
    }

    /// `image` as RGBA texels in a device buffer, uploaded on first use and kept for the next
    /// frames (the last [`ENVIRONMENTS_KEPT`] maps, counted in the memory budget).
    pub(crate) fn environment_buffer(
        &self,
        image: &Arc<protocol::LatLongImage>,
    ) -> Result<Arc<wgpu::Buffer>, GpuError> {
        use wgpu::util::DeviceExt;
        let mut kept = self.environments.lock().unwrap();
        if let Some(i) = kept.iter().position(|(k, _)| Arc::ptr_eq(k, image)) {
            let entry = kept.remove(i);
            let buffer = entry.1.clone();
            kept.push(entry);
            return Ok(buffer);
        }
        let bytes = image.texels.len() as u64 * 16;
        if bytes > self.limits.max_storage_buffer_binding_size {
            return Err(GpuError::Failed(format!(
                "a {}x{} background exceeds the device's largest storage binding",
                image.width, image.height
            )));
        }
        if kept.len() >= ENVIRONMENTS_KEPT {
            let (old, _) = kept.remove(0);
            self.release(old.texels.len() as u64 * 16);
        }
        self.reserve(bytes)?;
        let texels: Vec<[f32; 4]> = image
            .texels
            .iter()
            .map(|t| [t[0], t[1], t[2], 0.0])
            .collect();
        let buffer = Arc::new(
            self.device
                .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                    label: Some("background"),
                    contents: bytemuck::cast_slice(&texels),
                    usage: wgpu::BufferUsages::STORAGE,
                }),
        );
        kept.push((image.clone(), buffer.clone()));
        Ok(buffer)
    }

    /// The backend `choice` asks for: `Ok(None)` means the CPU path (chosen, or `auto` found no
    /// hardware GPU); `Err` only for `gpu` without any adapter.
    pub fn for_choice(choice: BackendChoice, budget_bytes: u64) -> Result<Option<Self>, GpuError> {
        match choice {
            BackendChoice::Cpu => Ok(None),
            BackendChoice::Gpu => Self::new(true, budget_bytes).map(Some),
            BackendChoice::Auto => match Self::new(false, budget_bytes) {
                Ok(c) => Ok(Some(c)),
                Err(e) => {
                    tracing::info!(reason = %e, "no hardware GPU; using the CPU evaluator");
                    Ok(None)
                }
            },
        }
    }

    /// Lowers the largest storage binding scenes are laid out for (never raises it): tests use it to
    /// split small transports into several chunks, as large ones are on any device.
    pub fn limit_binding_size(&mut self, bytes: u64) {
        let l = &mut self.limits.max_storage_buffer_binding_size;
        *l = (*l).min(bytes);
    }

    /// The largest buffer a kernel may bind whole (the smaller of the storage-binding and buffer
    /// limits), or why the device is unusable: what a mode's upload checks first.
    pub(crate) fn largest_binding(&self) -> Result<u64, GpuError> {
        if let Some(reason) = self.lost() {
            return Err(GpuError::DeviceLost(reason));
        }
        let limits = &self.limits;
        Ok(limits
            .max_storage_buffer_binding_size
            .min(limits.max_buffer_size))
    }

    /// The adapter.
    pub fn adapter(&self) -> &AdapterSummary {
        &self.summary
    }

    /// Why the device is unusable, if it is.
    pub fn lost(&self) -> Option<String> {
        self.lost.lock().unwrap().clone()
    }

    /// Destroys the device, as a driver reset would: every later frame falls back to the CPU. For
    /// tests of the fallback and for operators (`relight serve` never calls it on its own).
    pub fn destroy_device(&self) {
        self.device.destroy();
        let mut l = self.lost.lock().unwrap();
        if l.is_none() {
            *l = Some("device destroyed".into());
        }
    }

    /// Device copy bandwidth, bytes read plus written per second: the best of five copies of
    /// `bytes` (capped at half the largest buffer) between two device buffers. The yardstick the GPU
    /// benchmarks divide by.
    pub fn copy_bandwidth(&self, bytes: u64) -> Result<f64, GpuError> {
        let size = bytes.min(self.limits.max_buffer_size / 2) & !3;
        let buffer = |usage| {
            self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("bandwidth"),
                size,
                usage,
                mapped_at_creation: false,
            })
        };
        let (src, dst) = (
            buffer(wgpu::BufferUsages::COPY_SRC),
            buffer(wgpu::BufferUsages::COPY_DST),
        );
        let mut best = f64::MAX;
        for round in 0..6 {
            let start = std::time::Instant::now();
            let mut encoder = self.device.create_command_encoder(&Default::default());
            encoder.copy_buffer_to_buffer(&src, 0, &dst, 0, size);
            let index = self.queue.submit([encoder.finish()]);
            self.wait(Some(index))?;
            // The first round pays for first-touch allocation.
            if round > 0 {
                best = best.min(start.elapsed().as_secs_f64());
            }
        }
        Ok(2.0 * size as f64 / best)
    }

    /// Bytes of the memory budget in use by scenes.
    pub fn allocated(&self) -> u64 {
        self.allocated.load(Ordering::Relaxed)
    }

    /// The memory budget, bytes.
    pub fn budget(&self) -> u64 {
        self.budget
    }

    /// Reserves `bytes` of the budget, or says how much is free.
    pub(crate) fn reserve(&self, bytes: u64) -> Result<(), GpuError> {
        self.allocated
            .fetch_update(Ordering::AcqRel, Ordering::Acquire, |used| {
                (used + bytes <= self.budget).then_some(used + bytes)
            })
            .map(|_| ())
            .map_err(|used| GpuError::OutOfMemory {
                needed: bytes,
                available: self.budget.saturating_sub(used),
                budget: self.budget,
            })
    }

    pub(crate) fn release(&self, bytes: u64) {
        self.allocated.fetch_sub(bytes, Ordering::AcqRel);
    }

    /// Waits for submission `index` (or everything submitted); a lost device is an error.
    pub(crate) fn wait(&self, index: Option<wgpu::SubmissionIndex>) -> Result<(), GpuError> {
        self.device
            .poll(wgpu::PollType::Wait {
                submission_index: index,
                timeout: None,
            })
            .map_err(|e| GpuError::Failed(e.to_string()))?;
        match self.lost() {
            Some(reason) => Err(GpuError::DeviceLost(reason)),
            None => Ok(()),
        }
    }
}

fn storage(
    binding: u32,
    read_only: bool,
    visibility: wgpu::ShaderStages,
) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Storage { read_only },
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    }
}

fn uniform(binding: u32, visibility: wgpu::ShaderStages) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Uniform,
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    }
}

impl Pipelines {
    fn new(device: &wgpu::Device) -> Self {
        let compute = wgpu::ShaderStages::COMPUTE;
        let layout = |label: &str, entries: &[wgpu::BindGroupLayoutEntry]| {
            device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
                label: Some(label),
                entries,
            })
        };
        let relight_layout = layout(
            "relight",
            &[
                uniform(0, compute),
                storage(1, true, compute),
                storage(2, true, compute),
                storage(3, true, compute),
                storage(4, true, compute),
                storage(5, true, compute),
                storage(6, true, compute),
                storage(7, true, compute),
                storage(8, false, compute),
            ],
        );
        let scatter_layout = layout(
            "scatter",
            &[
                uniform(0, compute),
                storage(1, true, compute),
                storage(2, false, compute),
            ],
        );
        let display_layout = layout(
            "display",
            &[
                uniform(0, compute),
                wgpu::BindGroupLayoutEntry {
                    binding: 1,
                    visibility: compute,
                    ty: wgpu::BindingType::Texture {
                        sample_type: wgpu::TextureSampleType::Float { filterable: false },
                        view_dimension: wgpu::TextureViewDimension::D2Array,
                        multisampled: false,
                    },
                    count: None,
                },
                storage(2, true, compute),
                storage(3, true, compute),
                storage(4, false, compute),
                storage(5, false, compute),
                storage(6, false, compute),
                storage(7, true, compute),
                storage(8, false, compute),
            ],
        );
        let raster_layout = layout("raster", &[uniform(0, wgpu::ShaderStages::VERTEX)]);
        // Variants in `relight_for`'s order: (scalar, tinted), RGB, (scalar, untinted); each
        // quantized, then f32.
        let relight_variant = |k: usize| {
            let (channels, tinted) = [(1.0, true), (3.0, true), (1.0, false)][k / 2];
            let quantized = k.is_multiple_of(2);
            compute_pipeline(
                device,
                "relight",
                include_str!("shaders/relight.wgsl"),
                "relight",
                &relight_layout,
                &[
                    ("QUANTIZED", if quantized { 1.0 } else { 0.0 }),
                    ("CHANNELS", channels),
                    ("TINTED", if tinted { 1.0 } else { 0.0 }),
                ],
            )
        };
        let relight = std::array::from_fn(relight_variant);
        let scatter = compute_pipeline(
            device,
            "scatter",
            include_str!("shaders/scatter.wgsl"),
            "scatter",
            &scatter_layout,
            &[],
        );
        let display_stage = |entry: &str| {
            compute_pipeline(
                device,
                entry,
                include_str!("shaders/display.wgsl"),
                entry,
                &display_layout,
                &[],
            )
        };
        let (resolve_vertices, resolve_pixels, reduce, display) = (
            display_stage("resolve_vertices"),
            display_stage("resolve_pixels"),
            display_stage("reduce"),
            display_stage("display_pixels"),
        );
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("raster"),
            source: wgpu::ShaderSource::Wgsl(include_str!("shaders/raster.wgsl").into()),
        });
        let raster_pipeline_layout =
            device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some("raster"),
                bind_group_layouts: &[Some(&raster_layout)],
                immediate_size: 0,
            });
        let raster = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("raster"),
            layout: Some(&raster_pipeline_layout),
            vertex: wgpu::VertexState {
                module: &module,
                entry_point: Some("vs"),
                compilation_options: Default::default(),
                buffers: &[
                    Some(wgpu::VertexBufferLayout {
                        array_stride: 12,
                        step_mode: wgpu::VertexStepMode::Vertex,
                        attributes: &wgpu::vertex_attr_array![0 => Float32x3],
                    }),
                    Some(wgpu::VertexBufferLayout {
                        array_stride: 16,
                        step_mode: wgpu::VertexStepMode::Vertex,
                        attributes: &wgpu::vertex_attr_array![1 => Float32x4],
                    }),
                ],
            },
            primitive: wgpu::PrimitiveState {
                topology: wgpu::PrimitiveTopology::TriangleList,
                front_face: wgpu::FrontFace::Ccw,
                cull_mode: None,
                ..Default::default()
            },
            depth_stencil: Some(wgpu::DepthStencilState {
                format: DEPTH_FORMAT,
                depth_write_enabled: Some(true),
                depth_compare: Some(wgpu::CompareFunction::Greater),
                stencil: Default::default(),
                bias: Default::default(),
            }),
            multisample: Default::default(),
            fragment: Some(wgpu::FragmentState {
                module: &module,
                entry_point: Some("fs"),
                compilation_options: Default::default(),
                targets: &[Some(wgpu::ColorTargetState {
                    format: COLOR_FORMAT,
                    blend: None,
                    write_mask: wgpu::ColorWrites::ALL,
                })],
            }),
            multiview_mask: None,
            cache: None,
        });
        let [(triple, triple_layout), (triple_products, triple_products_layout)] =
            crate::triple::gpu::pipelines(device);
        let (sh, sh_layout) = crate::sh::gpu::pipeline(device);
        let (sh_glossy, sh_glossy_layout) = crate::sh::glossy_gpu::pipeline(device);
        let [inout_combine, inout_exit] = crate::inout::gpu::pipelines(device);
        Self {
            relight,
            no_tints: device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("no tints"),
                size: 16,
                usage: wgpu::BufferUsages::STORAGE,
                mapped_at_creation: false,
            }),
            relight_layout,
            scatter,
            scatter_layout,
            raster,
            raster_layout,
            resolve_vertices,
            resolve_pixels,
            reduce,
            display,
            display_layout,
            triple,
            triple_layout,
            triple_products,
            triple_products_layout,
            sh,
            sh_layout,
            sh_glossy,
            sh_glossy_layout,
            inout_combine,
            inout_exit,
        }
    }
}
