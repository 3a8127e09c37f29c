//! The SH mode on the GPU: the transfer vectors in device buffers, cut into chunks of whole blocks
//! that fit one storage binding and one dispatch, and the kernel (`transfer.wgsl`) that writes the
//! frame slot's radiance buffer, which the shared rasterizer and display stages then read. The
//! frame's lighting, `(L+1)²` RGB values (15 KB at order 30), is written with each frame.

use std::sync::Arc;

use protocol::sh::ShLighting;
use scenes::sh::{ShTransfer, ShTransportFile};

use crate::gpu::{bind_buffers, buffer_init, uniform_and_storage_pipeline, GpuContext, GpuError};

/// Receivers a workgroup evaluates.
const WORKGROUP: u32 = 64;
/// Workgroups one dispatch may have in x.
const MAX_WORKGROUPS: u32 = 65_535;

/// `struct Params` in transfer.wgsl.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    first: u32,
    receivers: u32,
    terms: u32,
    block_size: u32,
    indirect: u32,
    _pad: [u32; 3],
}

/// One dispatch's blocks.
struct Chunk {
    params: wgpu::Buffer,
    transfer: wgpu::Buffer,
    indirect: wgpu::Buffer,
    workgroups: u32,
}

/// A scene's SH transfer on the device.
pub struct GpuSh {
    ctx: Arc<GpuContext>,
    chunks: Vec<Chunk>,
    tints: wgpu::Buffer,
    order: u32,
    receivers: u32,
    bytes: u64,
}

impl std::fmt::Debug for GpuSh {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuSh")
            .field("order", &self.order)
            .field("chunks", &self.chunks.len())
            .field("bytes", &self.bytes)
            .finish()
    }
}

/// The kernel and its bind group layout, built with the other pipelines: the parameters, then
/// the lighting, transfer, indirect transfer and tints (read) and the radiance (written).
pub(crate) fn pipeline(device: &wgpu::Device) -> (wgpu::ComputePipeline, wgpu::BindGroupLayout) {
    uniform_and_storage_pipeline(
        device,
        "sh transfer",
        include_str!("transfer.wgsl"),
        "evaluate",
        &[false, false, false, false, true],
    )
}

impl GpuSh {
    /// Uploads `file`'s transfer and tints, if they fit the device's budget and limits.
    pub fn upload(ctx: &Arc<GpuContext>, file: &ShTransportFile) -> Result<Self, GpuError> {
        let binding = ctx.largest_binding()?;
        let t = &file.transfer;
        let n = t.receivers as usize;
        let terms = t.terms();
        let block = t.block_size as usize;
        // Bytes a block of `count` receivers takes in the largest of the two buffers.
        let per_receiver = terms as u64 * 4 * if file.indirect.is_some() { 3 } else { 1 };
        if block as u64 * per_receiver > binding || n as u64 * 16 > binding {
            return Err(GpuError::Failed(format!(
                "SH transfer blocks of {block} receivers at {terms} terms exceed the device's largest storage binding ({binding} bytes)"
            )));
        }
        let bytes = file.bytes() as u64 + n as u64 * 16;
        ctx.reserve(bytes)?;
        let device = &ctx.device;
        let blocks: Vec<(usize, usize)> =
            t.blocks().map(|(first, count, _)| (first, count)).collect();
        let max_receivers = (MAX_WORKGROUPS * WORKGROUP) as usize;
        let mut chunks = Vec::new();
        let mut b = 0;
        while b < blocks.len() {
            let first = blocks[b].0;
            let mut end = b;
            let mut receivers = 0;
            while end < blocks.len()
                && (receivers + blocks[end].1) as u64 * per_receiver <= binding
                && receivers + blocks[end].1 <= max_receivers
            {
                receivers += blocks[end].1;
                end += 1;
            }
            let slice = |tr: &ShTransfer| {
                let per = tr.channels as usize * terms;
                bytemuck::cast_slice::<f32, u8>(&tr.values[first * per..(first + receivers) * per])
                    .to_vec()
            };
            let storage = wgpu::BufferUsages::STORAGE;
            let params = Params {
                first: first as u32,
                receivers: receivers as u32,
                terms: terms as u32,
                block_size: t.block_size,
                indirect: file.indirect.is_some() as u32,
                _pad: [0; 3],
            };
            chunks.push(Chunk {
                params: buffer_init(
                    device,
                    "sh params",
                    bytemuck::bytes_of(&params),
                    wgpu::BufferUsages::UNIFORM,
                ),
                transfer: buffer_init(device, "sh transfer", &slice(t), storage),
                indirect: match &file.indirect {
                    Some(i) => buffer_init(device, "sh indirect", &slice(i), storage),
                    None => buffer_init(device, "sh indirect", &[], storage),
                },
                workgroups: (receivers as u32).div_ceil(WORKGROUP),
            });
            b = end;
        }
        let tints: Vec<[f32; 4]> = file.tints.iter().map(|c| [c[0], c[1], c[2], 0.0]).collect();
        Ok(Self {
            ctx: ctx.clone(),
            chunks,
            tints: buffer_init(
                device,
                "sh tints",
                bytemuck::cast_slice(&tints),
                wgpu::BufferUsages::STORAGE,
            ),
            order: file.order,
            receivers: n as u32,
            bytes,
        })
    }

    /// Device bytes held.
    pub fn bytes(&self) -> u64 {
        self.bytes
    }

    /// Receivers.
    pub fn receivers(&self) -> u32 {
        self.receivers
    }

    /// Dispatches in one frame.
    pub fn chunks(&self) -> usize {
        self.chunks.len()
    }

    /// The bind groups of one frame: `lighting` (the scene's order) written to a buffer of its
    /// own, so frames in flight never share it, and `radiance` the frame slot's output.
    pub(crate) fn bind(
        &self,
        lighting: &ShLighting,
        radiance: &wgpu::Buffer,
    ) -> Result<Vec<(wgpu::BindGroup, u32)>, GpuError> {
        if lighting.order != self.order {
            return Err(GpuError::Failed(format!(
                "SH lighting of order {} for a transfer of order {}",
                lighting.order, self.order
            )));
        }
        let device = &self.ctx.device;
        let light = lighting_buffer(device, lighting);
        let layout = &self.ctx.pipelines.sh_layout;
        Ok(self
            .chunks
            .iter()
            .map(|c| {
                let group = bind_buffers(
                    device,
                    "sh transfer",
                    layout,
                    &[
                        &c.params,
                        &light,
                        &c.transfer,
                        &c.indirect,
                        &self.tints,
                        radiance,
                    ],
                );
                (group, c.workgroups)
            })
            .collect())
    }
}

/// A frame's SH lighting in a storage buffer of its own: RGB and a zero lane per coefficient.
pub(crate) fn lighting_buffer(device: &wgpu::Device, lighting: &ShLighting) -> wgpu::Buffer {
    let values: Vec<[f32; 4]> = lighting
        .coefficients
        .iter()
        .map(|c| [c[0], c[1], c[2], 0.0])
        .collect();
    buffer_init(
        device,
        "sh lighting",
        bytemuck::cast_slice(&values),
        wgpu::BufferUsages::STORAGE,
    )
}

/// Records one frame's dispatches (the groups of [`GpuSh::bind`] or
/// [`super::glossy_gpu::GpuShGlossy::bind`]).
pub(crate) fn record(
    pass: &mut wgpu::ComputePass,
    pipeline: &wgpu::ComputePipeline,
    groups: &[(wgpu::BindGroup, u32)],
) {
    pass.set_pipeline(pipeline);
    for (group, workgroups) in groups {
        pass.set_bind_group(0, group, &[]);
        pass.dispatch_workgroups(*workgroups, 1, 1);
    }
}

impl Drop for GpuSh {
    fn drop(&mut self) {
        self.ctx.release(self.bytes);
    }
}
