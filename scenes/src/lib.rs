//! Relight scenes: manifests, geometry and environment loading, BRDFs, the precompute baker and the
//! versioned transport file format.
//!
//! Data flow: [`manifest::SceneManifest`] → [`mesh::Scene`] (world-space geometry) →
//! [`bake::bake`] (ray-traced, Haar-transformed, truncated, quantized) → [`transport::TransportFile`]
//! (written atomically, checksummed) → the server's evaluators.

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

pub use bake::{bake, BakeSettings, ReceiverSpec};
pub use brdf::{Brdf, Material};
pub use environment::{load_environment, LoadedEnvironment};
pub use manifest::SceneManifest;
pub use mesh::{Scene, SceneMesh};
pub use transport::{SparseTransport, TransportFile};

#[cfg(test)]
mod test_scenes;
