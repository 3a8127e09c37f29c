//! The frame side of Relight: from per-receiver radiance (linear RGB, the evaluators' output) to
//! image bytes, with no knowledge of lighting bases or transport.
//!
//! - [`raster`]: antialiased rasterization of per-vertex radiance into a [`raster::Frame`]
//!   (radiance and coverage per pixel), the fast band rasterizer beside its brute-force reference;
//! - [`background`]: what shows where the coverage is partial or zero (an environment, its
//!   approximation, black or transparent);
//! - [`tonemap`]: exposure and tone curves (AgX, clamp) to display values;
//! - [`encode`]: PNG, JPEG and linear EXR.
//!
//! A crate of its own so that it compiles as one codegen unit (the frame's hot loops lose about
//! 40% split across units without LTO) while the rest of the server compiles in parallel.

pub mod background;
pub mod encode;
pub mod raster;
pub mod tonemap;
