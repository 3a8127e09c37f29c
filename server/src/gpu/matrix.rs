//! One tiled transport matrix on the device ([`super::layout::TiledTransport`]): its chunks' buffers
//! and the relight kernel's dispatches over them. The wavelet mode's scalar and RGB matrices and the
//! in–out mode's factor matrix are all of this kind; each frame binds the slot's lighting and the
//! output it writes.

use super::layout::TiledTransport;
use super::{bind_buffers, buffer_init, Pipelines};

/// A chunk's buffers (kept alive by its bind groups, counted in the owner's bytes).
struct ChunkBuffers {
    tiles: wgpu::Buffer,
    records: wgpu::Buffer,
    values: wgpu::Buffer,
    workgroups: u32,
}

/// A matrix's chunks, one dispatch each, in receiver order.
pub(crate) struct GpuMatrix {
    chunks: Vec<ChunkBuffers>,
    scales: wgpu::Buffer,
    pub channels: u32,
    pub quantized: bool,
    /// Whether the (scalar) result is tinted per receiver; see [`GpuMatrix::untinted`].
    pub tinted: bool,
}

/// What one frame's dispatches of a matrix read and write, besides the matrix: the frame's
/// parameters, lit coefficient indices and dense lighting (a frame slot's), the per-receiver tints
/// (`None` for an untinted matrix) and the radiance written (`vec4` per receiver).
pub(crate) struct RelightBindings<'a> {
    pub params: &'a wgpu::Buffer,
    pub terms: &'a wgpu::Buffer,
    pub lighting: &'a wgpu::Buffer,
    pub tints: Option<&'a wgpu::Buffer>,
    pub radiance: &'a wgpu::Buffer,
}

impl GpuMatrix {
    /// Uploads `tiled`'s chunks and scales.
    pub fn upload(device: &wgpu::Device, tiled: &TiledTransport) -> Self {
        let storage = wgpu::BufferUsages::STORAGE;
        let init = |label: &str, contents: &[u8]| buffer_init(device, label, contents, storage);
        Self {
            chunks: tiled
                .chunks
                .iter()
                .map(|c| ChunkBuffers {
                    tiles: init("tiles", bytemuck::cast_slice(&c.tiles)),
                    records: init("records", bytemuck::cast_slice(&c.records)),
                    values: init("values", bytemuck::cast_slice(&c.values)),
                    workgroups: c.tiles.len() as u32,
                })
                .collect(),
            scales: init("scales", bytemuck::cast_slice(&tiled.scales)),
            channels: tiled.channels,
            quantized: tiled.entry_words == 1,
            tinted: true,
        }
    }

    /// The same matrix relit without tints (rows that are factors of a receiver's radiance).
    pub fn untinted(mut self) -> Self {
        assert_eq!(self.channels, 1, "only scalar matrices are tinted");
        self.tinted = false;
        self
    }

    /// Dispatches (chunks).
    pub fn chunks(&self) -> usize {
        self.chunks.len()
    }

    /// One bind group per chunk, in the order of relight.wgsl's declarations.
    pub fn bind(
        &self,
        device: &wgpu::Device,
        pipelines: &Pipelines,
        b: &RelightBindings,
    ) -> Vec<wgpu::BindGroup> {
        assert_eq!(
            b.tints.is_some(),
            self.tinted,
            "tints bound as the matrix is"
        );
        self.chunks
            .iter()
            .map(|c| {
                bind_buffers(
                    device,
                    "relight",
                    &pipelines.relight_layout,
                    &[
                        b.params,
                        &c.tiles,
                        &c.records,
                        &c.values,
                        &self.scales,
                        b.terms,
                        b.lighting,
                        b.tints.unwrap_or(&pipelines.no_tints),
                        b.radiance,
                    ],
                )
            })
            .collect()
    }

    /// Records the matrix's dispatches with `groups` (of [`GpuMatrix::bind`]).
    pub fn record(
        &self,
        pass: &mut wgpu::ComputePass,
        pipelines: &Pipelines,
        groups: &[wgpu::BindGroup],
    ) {
        pass.set_pipeline(pipelines.relight_for(self.channels, self.quantized, self.tinted));
        for (chunk, group) in self.chunks.iter().zip(groups) {
            pass.set_bind_group(0, group, &[]);
            pass.dispatch_workgroups(chunk.workgroups, 1, 1);
        }
    }
}
