// The lighting basis, exactly as the Rust `protocol` crate defines it: cubemap layout, Haar
// transforms and indexing, lat-long projection, the non-linear approximation; spherical harmonics.
export * from "./cubemap";
export * from "./environment";
export * from "./haar";
export * from "./lighting";
export * from "./sh";
