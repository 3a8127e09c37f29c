//! The triple-product mode's precomputed data: per-vertex visibility rows ([`visibility`]) and
//! their transport file ([`file`]). Its BRDF tables are scene-independent and live with the BRDFs
//! ([`crate::brdf::table`]).

pub mod bake;
pub mod file;
pub mod visibility;

pub use bake::bake_triple;
pub use file::TripleTransportFile;
pub use visibility::VisibilityRows;
