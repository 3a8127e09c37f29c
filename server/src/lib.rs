//! The Relight server library: relighting evaluators, the brute-force reference, frame
//! rasterization and image encoding. The `relight` binary (src/main.rs) drives it.
//!
//! Flow of one frame: a [`protocol::SparseLighting`] (validated against the transport's basis) →
//! [`wavelet::relight`] (sparse lighting × sparse transport, per receiver RGB radiance; each mode
//! has its folder: [`wavelet`], [`triple`], [`sh`], [`inout`]) →
//! [`raster::rasterize`] for vertex receivers (antialiased, with coverage), or the pixels themselves
//! for pixel receivers → [`background`] composited under the coverage → [`tonemap`] (exposure and
//! tone curve) → [`encode`] (PNG, JPEG, or linear EXR). The last four are the `relight-frame`
//! crate's (server/frame), re-exported here.

pub use frame::{background, encode, raster, tonemap};

pub mod auth;
pub mod evaluate;
pub mod gpu;
pub mod http;
pub mod idle;
pub mod inout;
pub mod lighting;
pub mod modes;
pub mod reference;
pub mod render;
pub mod session;
pub mod sh;
pub mod shard;
pub mod triple;
pub mod wavelet;
pub mod workers;

pub use evaluate::RelightError;
pub use raster::{Frame, RasterMesh};
pub use wavelet::relight;
