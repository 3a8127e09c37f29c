//! The in–out mode's precomputed data (Wang, Tran and Luebke 2004; Liu, Sloan, Shum and Snyder
//! 2004): each material's BRDF factored as `ρ ≈ Σ_k h_k(ω_o) g_k(ω_i)`
//! ([`crate::brdf::factor`]), and per vertex and factor the view-independent transport
//! `T_k(x, ω_i) = V(x, ω_i) g_k(ω_i) max(n · ω_i, 0)` in the Haar basis ([`bake`]), stored plain
//! or compressed by clustered PCA across vertices ([`cpca`]), in the mode's transport file
//! ([`file`]).
//!
//! Rendering is then `B(x, ω_o) = Σ_k h_k(ω_o) (T_k(x) · L)`: the dot products change with the
//! lighting only, the view enters through the `K` values `h_k(ω_o)` per vertex.
//!
//! **Layout.** A plain transport is one scalar [`crate::transport::SparseTransport`] whose
//! receivers are `(factor, vertex)` pairs, factor-major (`r = k · V + v`), so that the wavelet
//! mode's kernel evaluates every factor of every vertex in one pass and a block holds one factor
//! of neighbouring vertices. `K` is the largest count any material keeps; a vertex whose material
//! keeps fewer has empty rows for the rest (they cost nothing).

pub mod bake;
pub mod cpca;
pub mod file;

pub use bake::{bake_inout, InOutSettings};
pub use file::{InOutTransport, InOutTransportFile, MaterialFactors};

#[cfg(test)]
mod tests;
