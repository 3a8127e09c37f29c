//! The wavelet mode's precomputed data (Ng 2003): per receiver, the Haar transform of its
//! texel-domain transport, truncated and quantized into sparse matrices that a frame multiplies by
//! the sparse lighting ([`bake`]), and their transport file ([`mod@file`]). Materials are baked in:
//! vertex receivers are diffuse (any view), pixel receivers take any BRDF towards their one camera.

pub mod bake;
pub mod file;
mod refine;

pub use bake::{bake_range, bake_wavelet};
pub use file::WaveletTransportFile;
