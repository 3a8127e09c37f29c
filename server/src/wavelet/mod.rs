//! The wavelet mode (Ng 2003): a frame is the sparse lighting times the scene's sparse transport,
//! per receiver, with materials as baked (diffuse vertices for any view, any BRDF for the pixels of
//! one camera). The matrices are [`scenes::wavelet::WaveletTransportFile`]'s; both backends run the
//! sparse-matrix kernels that the in–out mode's factor rows share: [`crate::evaluate`] on the CPU,
//! [`crate::gpu::layout`]'s tiles on the GPU (`wavelet::gpu`).

pub(crate) mod gpu;

use protocol::SparseLighting;
use scenes::wavelet::WaveletTransportFile;

use crate::evaluate::{relight_transport, RelightError};

/// Radiance of every receiver of a wavelet transport file (RGB, the lighting's units) under
/// `lighting`: `out_r = tint_r ⊙ Σ_i T_ri L_i + Σ_i B_ri ⊙ L_i` (see [`scenes::transport`]).
pub fn relight(
    file: &WaveletTransportFile,
    lighting: &SparseLighting,
) -> Result<Vec<[f32; 3]>, RelightError> {
    relight_transport(
        &file.transport,
        &file.tints,
        file.indirect.as_ref(),
        lighting,
    )
}
