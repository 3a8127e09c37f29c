//! Turning an environment into sparse lighting for a transport.

use protocol::environment::{CubemapSampling, EnvironmentTransform, PaddedImage};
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
        Self::from_cubemap(env.to_cubemap(layout, transform))
    }

    /// Projects `env` with precomputed `sampling` (made for its size) under `transform`: the same
    /// result as [`Self::new`], without recomputing sample directions.
    pub fn with_sampling(
        env: &PaddedImage,
        sampling: &CubemapSampling,
        transform: EnvironmentTransform,
    ) -> Self {
        Self::from_cubemap(sampling.project(env, transform))
    }

    fn from_cubemap(cubemap: protocol::HaarCubemap) -> Self {
        let coefficients = haar::forward_cubemap(cubemap.layout, &cubemap.texels);
        Self {
            layout: cubemap.layout,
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

/// `lighting` with every coefficient times `scale` (an exposure change: the transform is linear and
/// every weighting ranks coefficients by magnitude, so scaling after the approximation gives the
/// approximation of the scaled environment).
pub fn scaled(mut lighting: SparseLighting, scale: f32) -> SparseLighting {
    if scale != 1.0 {
        for t in &mut lighting.terms {
            t.rgb = t.rgb.map(|c| c * scale);
        }
    }
    lighting
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_exposure_change_is_a_scale_of_the_approximation() {
        let env = LatLongImage {
            width: 64,
            height: 32,
            texels: (0..64 * 32)
                .map(|i| [(i % 7) as f32, (i % 13) as f32 * 0.5, ((i / 64) % 5) as f32])
                .collect(),
        };
        let layout = CubemapLayout::new(8).unwrap();
        let at = |exposure_ev| {
            ProjectedEnvironment::new(
                &env,
                layout,
                EnvironmentTransform {
                    rotation_deg: 21.0,
                    exposure_ev,
                },
            )
        };
        for weighting in [Weighting::Magnitude, Weighting::Area] {
            let direct = at(1.5).approximate(40, weighting, None).unwrap();
            let via_scale = scaled(
                at(0.0).approximate(40, weighting, None).unwrap(),
                2f32.powf(1.5),
            );
            assert_eq!(direct.terms.len(), via_scale.terms.len());
            for (a, b) in direct.terms.iter().zip(&via_scale.terms) {
                assert_eq!(a.index, b.index);
                for c in 0..3 {
                    assert!((a.rgb[c] - b.rgb[c]).abs() <= 1e-5 * a.rgb[c].abs().max(1.0));
                }
            }
        }
    }
}
