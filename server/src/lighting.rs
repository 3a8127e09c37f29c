//! Turning an environment into sparse lighting for a transport.

use protocol::environment::EnvironmentTransform;
use protocol::lighting::{approximate, ApproximationError};
use protocol::{haar, CubemapLayout, LatLongImage, SparseLighting, Weighting};

/// An environment projected onto a basis: the exact dense coefficients, ready to approximate.
#[derive(Clone, Debug)]
pub struct ProjectedEnvironment {
    /// Basis.
    pub layout: CubemapLayout,
    /// Texel radiance.
    pub cubemap: protocol::HaarCubemap,
    /// All `6N²` Haar coefficients.
    pub coefficients: Vec<[f32; 3]>,
}

impl ProjectedEnvironment {
    /// Projects `env` (area-correct, supersampled) and transforms it.
    pub fn new(env: &LatLongImage, layout: CubemapLayout, transform: EnvironmentTransform) -> Self {
        let cubemap = env.to_cubemap(layout, transform);
        let coefficients = haar::forward_cubemap(layout, &cubemap.texels);
        Self {
            layout,
            cubemap,
            coefficients,
        }
    }

    /// The `terms` largest coefficients under `weighting` (`column_weights` from the transport for
    /// transport weighting).
    pub fn approximate(
        &self,
        terms: usize,
        weighting: Weighting,
        column_weights: Option<&[f32]>,
    ) -> Result<SparseLighting, ApproximationError> {
        approximate(
            self.layout,
            &self.coefficients,
            terms,
            weighting,
            column_weights,
        )
    }

    /// Every coefficient (no approximation).
    pub fn exact(&self) -> SparseLighting {
        SparseLighting::from_dense(self.layout, &self.coefficients)
    }
}
