//! Relight scenes: manifests, geometry and environment loading, BRDFs, the ray-traced precompute
//! baker, and each relighting mode's precomputed data and its versioned file.
//!
//! Data flow: [`manifest::SceneManifest`] → [`mesh::Scene`] (world-space geometry) → [`bake`] (the
//! shared ray tracer: texel-domain transport rows of vertex or pixel receivers) → one folder per
//! mode, each its own bake and file (written atomically, checksummed, in the container of
//! [`transport`]): [`wavelet`] (Haar-transformed, truncated, quantized matrices), [`triple`]
//! (visibility rows), [`sh`] (SH transfer), [`inout`] (factor rows, clustered) → the server's
//! evaluators. [`shard`] cuts any mode's bake into parts and merges them.

pub mod bake;
pub mod brdf;
pub mod environment;
pub mod inout;
pub mod manifest;
pub mod mesh;
pub mod sh;
pub mod shard;
pub mod transport;
pub mod triple;
pub mod wavelet;

pub use bake::{BakeSettings, ReceiverSpec};
pub use brdf::{Brdf, Material};
pub use environment::{load_environment, LoadedEnvironment};
pub use manifest::SceneManifest;
pub use mesh::{Scene, SceneMesh};
pub use transport::SparseTransport;
pub use wavelet::{bake_wavelet, WaveletTransportFile};

#[cfg(test)]
mod test_scenes;
