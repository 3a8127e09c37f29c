//! Sparse lighting: the message a client sends, and the non-linear approximation that makes it.
//!
//! A [`SparseLighting`] is a list of Haar coefficients of texel radiance (see the crate docs): each
//! [`LightingTerm`] is a coefficient index ([`crate::haar`]) and its RGB value. Terms missing from the
//! list are zero.

use serde::{Deserialize, Serialize};

use crate::cubemap::CubemapLayout;
use crate::haar::support_fractions;

/// Most terms one lighting message may carry (a quarter of the coefficients of a 128² cubemap).
pub const MAX_LIGHTING_TERMS: usize = 24_576;

/// One Haar coefficient of the lighting, RGB.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LightingTerm {
    /// Coefficient index, `< 6 N²` ([`crate::haar`]).
    pub index: u32,
    /// Coefficient value per channel, in radiance units (W·sr⁻¹·m⁻² times the orthonormal basis scale).
    pub rgb: [f32; 3],
}

/// Lighting as a sparse set of Haar coefficients over a cubemap of `resolution`.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SparseLighting {
    /// Face resolution N of the basis the indices refer to.
    pub resolution: u32,
    /// The non-zero coefficients, in any order, each index at most once.
    pub terms: Vec<LightingTerm>,
}

/// Why a lighting message was refused. Each case is its own error for the client.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LightingError {
    /// The resolution is not a supported power of two.
    #[error("unsupported basis resolution {0}: must be a power of two in 8..=128")]
    UnsupportedResolution(u32),
    /// The resolution is valid but not the one the scene was baked with.
    #[error("basis resolution {got} does not match the scene's {expected}")]
    ResolutionMismatch { expected: u32, got: u32 },
    /// More than [`MAX_LIGHTING_TERMS`] terms.
    #[error("{count} lighting terms exceed the maximum of {max}")]
    TooManyTerms { count: usize, max: usize },
    /// An index `≥ 6 N²`.
    #[error(
        "term {position}: index {index} is out of range for resolution {resolution} (< {limit})"
    )]
    IndexOutOfRange {
        position: usize,
        index: u32,
        resolution: u32,
        limit: u32,
    },
    /// A NaN or infinite value.
    #[error("term {position} (index {index}): value is not finite")]
    NonFinite { position: usize, index: u32 },
    /// The same index twice.
    #[error("index {index} appears more than once (terms {first} and {second})")]
    DuplicateIndex {
        index: u32,
        first: usize,
        second: usize,
    },
}

impl SparseLighting {
    /// Checks every rule of the message: resolution, count, index range, finiteness, uniqueness.
    /// Returns the layout on success.
    pub fn validate(&self) -> Result<CubemapLayout, LightingError> {
        let layout = CubemapLayout::new(self.resolution)
            .map_err(|_| LightingError::UnsupportedResolution(self.resolution))?;
        if self.terms.len() > MAX_LIGHTING_TERMS {
            return Err(LightingError::TooManyTerms {
                count: self.terms.len(),
                max: MAX_LIGHTING_TERMS,
            });
        }
        let limit = layout.texel_count() as u32;
        let mut seen = std::collections::HashMap::with_capacity(self.terms.len());
        for (position, t) in self.terms.iter().enumerate() {
            if t.index >= limit {
                return Err(LightingError::IndexOutOfRange {
                    position,
                    index: t.index,
                    resolution: self.resolution,
                    limit,
                });
            }
            if !t.rgb.iter().all(|v| v.is_finite()) {
                return Err(LightingError::NonFinite {
                    position,
                    index: t.index,
                });
            }
            if let Some(first) = seen.insert(t.index, position) {
                return Err(LightingError::DuplicateIndex {
                    index: t.index,
                    first,
                    second: position,
                });
            }
        }
        Ok(layout)
    }

    /// Validates and also requires the scene's basis resolution.
    pub fn validate_for(&self, resolution: u32) -> Result<CubemapLayout, LightingError> {
        let layout = self.validate()?;
        if self.resolution != resolution {
            return Err(LightingError::ResolutionMismatch {
                expected: resolution,
                got: self.resolution,
            });
        }
        Ok(layout)
    }

    /// All `6 N²` coefficients, dense, in index order (missing terms are zero).
    pub fn to_dense(&self, layout: CubemapLayout) -> Vec<[f32; 3]> {
        let mut dense = vec![[0.0; 3]; layout.texel_count()];
        for t in &self.terms {
            dense[t.index as usize] = t.rgb;
        }
        dense
    }

    /// Every non-zero coefficient of a dense transform (no approximation).
    pub fn from_dense(layout: CubemapLayout, coeffs: &[[f32; 3]]) -> Self {
        Self {
            resolution: layout.resolution(),
            terms: coeffs
                .iter()
                .enumerate()
                .filter(|(_, c)| c.iter().any(|&v| v != 0.0))
                .map(|(i, &rgb)| LightingTerm {
                    index: i as u32,
                    rgb,
                })
                .collect(),
        }
    }
}

/// How the non-linear approximation ranks coefficients. RGB triples are ranked (and kept) together, by
/// the Euclidean norm of the triple times the weight.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Weighting {
    /// Plain magnitude: L2-optimal for the environment itself.
    Magnitude,
    /// Magnitude times the fraction of the face the function's support covers (Ng 2003): favours
    /// broad, low-frequency light.
    Area,
    /// Magnitude times the scene's mean absolute transport coefficient for that index (Ng 2003), which
    /// the transport supplies.
    Transport,
}

impl Weighting {
    /// All weightings, for reports.
    pub const ALL: [Weighting; 3] = [Weighting::Magnitude, Weighting::Area, Weighting::Transport];

    /// The lower-case name used on the command line and the wire.
    pub fn name(self) -> &'static str {
        match self {
            Weighting::Magnitude => "magnitude",
            Weighting::Area => "area",
            Weighting::Transport => "transport",
        }
    }
}

impl std::str::FromStr for Weighting {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Weighting::ALL
            .into_iter()
            .find(|w| w.name() == s)
            .ok_or_else(|| {
                format!("unknown weighting {s:?}: expected magnitude, area or transport")
            })
    }
}

/// Error of [`approximate`] when transport weighting is asked for without weights.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ApproximationError {
    /// Transport weighting needs one weight per coefficient.
    #[error("transport weighting needs {expected} per-coefficient transport weights, got {got}")]
    TransportWeights { expected: usize, got: usize },
}

/// Non-linear approximation: keeps the `terms` coefficients of `coeffs` (dense, index order) that rank
/// highest under `weighting`. `transport_weights` (one per index) is required for
/// [`Weighting::Transport`] and ignored otherwise. Ties break towards the lower index, so the result
/// is deterministic. Returned terms are sorted by index.
pub fn approximate(
    layout: CubemapLayout,
    coeffs: &[[f32; 3]],
    terms: usize,
    weighting: Weighting,
    transport_weights: Option<&[f32]>,
) -> Result<SparseLighting, ApproximationError> {
    assert_eq!(coeffs.len(), layout.texel_count());
    let weights: Vec<f32> = match weighting {
        Weighting::Magnitude => vec![1.0; coeffs.len()],
        Weighting::Area => support_fractions(layout),
        Weighting::Transport => {
            let w = transport_weights.unwrap_or(&[]);
            if w.len() != coeffs.len() {
                return Err(ApproximationError::TransportWeights {
                    expected: coeffs.len(),
                    got: w.len(),
                });
            }
            w.to_vec()
        }
    };
    let mut ranked: Vec<(f32, u32)> = coeffs
        .iter()
        .zip(&weights)
        .enumerate()
        .filter(|(_, (c, _))| c.iter().any(|&v| v != 0.0))
        .map(|(i, (c, w))| {
            let norm = (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt();
            (norm * w, i as u32)
        })
        .collect();
    let keep = terms.min(ranked.len());
    if keep < ranked.len() {
        ranked.select_nth_unstable_by(keep, |a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        ranked.truncate(keep);
    }
    let mut kept: Vec<u32> = ranked.into_iter().map(|(_, i)| i).collect();
    kept.sort_unstable();
    Ok(SparseLighting {
        resolution: layout.resolution(),
        terms: kept
            .into_iter()
            .map(|i| LightingTerm {
                index: i,
                rgb: coeffs[i as usize],
            })
            .collect(),
    })
}

/// Relative L2 error `‖approx − exact‖ / ‖exact‖` over all coefficients and channels. By Parseval this
/// is also the relative L2 error of the reconstructed cubemap in the texel domain.
pub fn relative_error(exact: &[[f32; 3]], approx: &SparseLighting) -> f64 {
    let mut residual: Vec<[f32; 3]> = exact.to_vec();
    for t in &approx.terms {
        let r = &mut residual[t.index as usize];
        for c in 0..3 {
            r[c] -= t.rgb[c];
        }
    }
    let sq = |v: &[[f32; 3]]| -> f64 {
        v.iter()
            .flat_map(|c| c.iter())
            .map(|&x| (x as f64) * (x as f64))
            .sum()
    };
    let denom = sq(exact);
    if denom == 0.0 {
        0.0
    } else {
        (sq(&residual) / denom).sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn msg(resolution: u32, terms: &[(u32, f32)]) -> SparseLighting {
        SparseLighting {
            resolution,
            terms: terms
                .iter()
                .map(|&(index, v)| LightingTerm {
                    index,
                    rgb: [v, v, v],
                })
                .collect(),
        }
    }

    #[test]
    fn validation_errors_are_specific() {
        assert!(msg(8, &[(0, 1.0), (383, 2.0)]).validate().is_ok());
        assert_eq!(
            msg(12, &[]).validate(),
            Err(LightingError::UnsupportedResolution(12))
        );
        assert!(matches!(
            msg(8, &[(384, 1.0)]).validate(),
            Err(LightingError::IndexOutOfRange {
                index: 384,
                limit: 384,
                ..
            })
        ));
        assert_eq!(
            msg(8, &[(3, f32::NAN)]).validate(),
            Err(LightingError::NonFinite {
                position: 0,
                index: 3
            })
        );
        assert_eq!(
            msg(8, &[(3, f32::INFINITY)]).validate(),
            Err(LightingError::NonFinite {
                position: 0,
                index: 3
            })
        );
        assert_eq!(
            msg(8, &[(3, 1.0), (4, 1.0), (3, 2.0)]).validate(),
            Err(LightingError::DuplicateIndex {
                index: 3,
                first: 0,
                second: 2
            })
        );
        let many: Vec<(u32, f32)> = (0..(MAX_LIGHTING_TERMS as u32 + 1))
            .map(|i| (i, 1.0))
            .collect();
        assert!(matches!(
            msg(128, &many).validate(),
            Err(LightingError::TooManyTerms { .. })
        ));
        assert_eq!(
            msg(8, &[]).validate_for(16),
            Err(LightingError::ResolutionMismatch {
                expected: 16,
                got: 8
            })
        );
    }

    #[test]
    fn json_round_trip_and_unknown_fields() {
        let m = msg(16, &[(5, 0.25), (1000, -3.5)]);
        let text = serde_json::to_string(&m).unwrap();
        assert_eq!(serde_json::from_str::<SparseLighting>(&text).unwrap(), m);
        assert!(
            serde_json::from_str::<SparseLighting>(r#"{"resolution":16,"terms":[],"x":1}"#)
                .is_err()
        );
        assert!(serde_json::from_str::<SparseLighting>(
            r#"{"resolution":16,"terms":[{"index":1}]}"#
        )
        .is_err());
    }

    #[test]
    fn approximation_ranks_by_weighting() {
        let layout = CubemapLayout::new(8).unwrap();
        let mut coeffs = vec![[0.0f32; 3]; layout.texel_count()];
        coeffs[0] = [1.0, 1.0, 1.0]; // scaling of +X: area 1
        coeffs[20] = [3.0, 3.0, 3.0]; // level 2: area 1/16
        coeffs[5] = [1.0, 1.0, 1.0]; // level 1: area 1/4
        let top = |w, n| -> Vec<u32> {
            approximate(layout, &coeffs, n, w, None)
                .unwrap()
                .terms
                .iter()
                .map(|t| t.index)
                .collect()
        };
        assert_eq!(top(Weighting::Magnitude, 1), vec![20]);
        assert_eq!(top(Weighting::Area, 1), vec![0]);
        assert_eq!(top(Weighting::Area, 2), vec![0, 5]);
        assert_eq!(top(Weighting::Magnitude, 10), vec![0, 5, 20]);
        let mut tw = vec![0.0; layout.texel_count()];
        tw[5] = 10.0;
        let t = approximate(layout, &coeffs, 1, Weighting::Transport, Some(&tw)).unwrap();
        assert_eq!(t.terms[0].index, 5);
        assert!(approximate(layout, &coeffs, 1, Weighting::Transport, None).is_err());
        let all = approximate(layout, &coeffs, 3, Weighting::Magnitude, None).unwrap();
        assert_eq!(relative_error(&coeffs, &all), 0.0);
        let one = approximate(layout, &coeffs, 1, Weighting::Magnitude, None).unwrap();
        let expected = (2.0f64 / 11.0).sqrt();
        assert!((relative_error(&coeffs, &one) - expected).abs() < 1e-6);
    }
}
