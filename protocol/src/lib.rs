//! The Relight protocol: the one place where the lighting basis and the wire types are defined.
//!
//! Every other part of Relight (the baker, the evaluators, the browser client) agrees with this crate
//! bit for bit. The conventions, stated once:
//!
//! * **World frame**: right-handed, **+Y up**. Directions point *from the scene towards the light*.
//! * **Cubemap** ([`cubemap`]): six faces of N×N texels in the order +X, −X, +Y, −Y, +Z, −Z, with the
//!   OpenGL/Vulkan face orientation, so a browser can upload a face straight into a cube texture.
//! * **Haar basis** ([`haar`]): the orthonormal 2D non-standard Haar transform of each face, with a
//!   documented `u32` index for every basis function.
//! * **Lighting coefficients are the Haar transform of texel radiance** (W·sr⁻¹·m⁻², in the environment
//!   map's units). The texel's solid angle is *not* in the lighting: it belongs to the light transport,
//!   which is the Haar transform of `transport(texel) = ∫_texel f · V · cos θ dω`. With an orthonormal
//!   transform, `Σ_texel L_t T_t = Σ_i L̂_i T̂_i` (Parseval), which is what relighting evaluates.
//! * **Spherical harmonics** ([`sh`]), the SH mode's basis: real, orthonormal, without the
//!   Condon–Shortley phase, polar axis world +Z, index `l² + l + m`; unlike Haar, SH lighting
//!   coefficients carry the solid angle (`∫ L Y dω`), and transfer coefficients are
//!   `∫ f V cos Y dω`, so exit radiance is again their dot product.
//! * **Lat-long environments** ([`environment`]): Mitsuba's `envmap` mapping, written out in
//!   [`environment::LatLongImage`].
//! * **Cameras** ([`camera`]): pinhole, horizontal field of view, pixel (0, 0) top-left.

pub mod api;
pub mod camera;
pub mod cubemap;
pub mod environment;
pub mod haar;
pub mod lighting;
pub mod sh;
pub mod stream;

pub use camera::Camera;
pub use cubemap::{CubeFace, CubemapLayout, HaarCubemap};
pub use environment::LatLongImage;
pub use haar::{BasisFunction, HaarKind};
pub use lighting::{LightingError, LightingTerm, SparseLighting, Weighting};

/// Version of the wire protocol. Bumped on every incompatible change of a wire type.
pub const PROTOCOL_VERSION: u32 = 1;
