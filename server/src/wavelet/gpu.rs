//! The wavelet mode on the GPU: the file's scalar matrix (tinted per receiver) and its RGB indirect
//! matrix, if any, tiled ([`crate::gpu::layout`]) into storage buffers. A frame binds a slot's
//! lighting and radiance ([`crate::gpu::GpuScene`]'s frame slots, which every mode shares) and
//! dispatches the scalar matrix, which writes every receiver's radiance, then the RGB one, which
//! adds to it.

use scenes::wavelet::WaveletTransportFile;

use crate::gpu::layout::TiledTransport;
use crate::gpu::matrix::{GpuMatrix, RelightBindings};
use crate::gpu::{buffer_init, GpuError, Pipelines};

/// A wavelet transport's matrices and tints on the device.
pub(crate) struct GpuWavelet {
    matrices: Vec<GpuMatrix>,
    tints: wgpu::Buffer,
}

/// What a frame slot lends the wavelet matrices' dispatches: its parameters, lit indices, dense
/// lighting and the radiance they write.
pub(crate) struct SlotBuffers<'a> {
    pub params: &'a wgpu::Buffer,
    pub terms: &'a wgpu::Buffer,
    pub lighting: &'a wgpu::Buffer,
    pub radiance: &'a wgpu::Buffer,
}

impl GpuWavelet {
    /// The file's matrices in tiles, each chunk within `binding` bytes: the scalar matrix first,
    /// then the indirect one. What [`GpuWavelet::upload`] uploads, and what a budget counts.
    pub fn tile(
        file: &WaveletTransportFile,
        binding: u64,
    ) -> Result<Vec<TiledTransport>, GpuError> {
        let mut tiled = vec![TiledTransport::new(&file.transport, binding)?];
        if let Some(indirect) = &file.indirect {
            tiled.push(TiledTransport::new(indirect, binding)?);
        }
        Ok(tiled)
    }

    /// Uploads `tiled` (of [`GpuWavelet::tile`]) and `file`'s tints.
    pub fn upload(
        device: &wgpu::Device,
        file: &WaveletTransportFile,
        tiled: &[TiledTransport],
    ) -> Self {
        let tints: Vec<[f32; 4]> = file.tints.iter().map(|t| [t[0], t[1], t[2], 0.0]).collect();
        Self {
            matrices: tiled.iter().map(|t| GpuMatrix::upload(device, t)).collect(),
            tints: buffer_init(
                device,
                "tints",
                bytemuck::cast_slice(&tints),
                wgpu::BufferUsages::STORAGE,
            ),
        }
    }

    /// Matrices on the device: 1, or 2 with an indirect matrix.
    pub fn matrices(&self) -> usize {
        self.matrices.len()
    }

    /// Per matrix, its chunks' bind groups over `slot` (in the order of relight.wgsl's
    /// declarations).
    pub fn bind(
        &self,
        device: &wgpu::Device,
        pipelines: &Pipelines,
        slot: &SlotBuffers,
    ) -> Vec<Vec<wgpu::BindGroup>> {
        self.matrices
            .iter()
            .map(|m| {
                m.bind(
                    device,
                    pipelines,
                    &RelightBindings {
                        params: slot.params,
                        terms: slot.terms,
                        lighting: slot.lighting,
                        tints: Some(&self.tints),
                        radiance: slot.radiance,
                    },
                )
            })
            .collect()
    }

    /// Records the frame's dispatches with `groups` (of [`GpuWavelet::bind`]): the scalar matrix
    /// writes every receiver's radiance, an RGB matrix after it adds to it (wgpu orders the
    /// dispatches' storage accesses).
    pub fn record(
        &self,
        pass: &mut wgpu::ComputePass,
        pipelines: &Pipelines,
        groups: &[Vec<wgpu::BindGroup>],
    ) {
        for (matrix, groups) in self.matrices.iter().zip(groups) {
            matrix.record(pass, pipelines, groups);
        }
    }
}
