//! The SH mode's precomputed data (Sloan, Kautz and Snyder 2002): per receiver, a dense vector of
//! spherical-harmonic transfer coefficients ([`transfer`]), its bake ([`bake`], the wavelet bake's
//! rays and texel rows, projected onto SH) and its transport file ([`file`]). The basis itself is
//! [`protocol::sh`].

pub mod bake;
pub mod file;
pub mod glossy;
pub mod transfer;

pub use bake::bake_sh;
pub use file::ShTransportFile;
pub use glossy::GlossyTransfer;
pub use transfer::ShTransfer;

#[cfg(test)]
mod tests;
