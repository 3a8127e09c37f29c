//! The statistics a load report gives: percentiles, Jain's fairness index, the queueing bound.

use serde::Serialize;

/// Latency percentiles, milliseconds, over `count` observations (nearest-rank percentiles).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Percentiles {
    /// Observations.
    pub count: usize,
    /// Median, ms.
    pub p50: f64,
    /// 95th percentile, ms.
    pub p95: f64,
    /// 99th percentile, ms.
    pub p99: f64,
    /// Largest, ms.
    pub max: f64,
}

impl Percentiles {
    /// Of latencies in microseconds (sorted here); all zero when empty.
    pub fn of_micros(mut micros: Vec<u64>) -> Self {
        if micros.is_empty() {
            return Self::default();
        }
        micros.sort_unstable();
        let rank = |p: f64| {
            // Nearest rank: the smallest value with at least p of the observations at or below it.
            let i = ((p * micros.len() as f64).ceil() as usize).clamp(1, micros.len()) - 1;
            micros[i] as f64 / 1000.0
        };
        Self {
            count: micros.len(),
            p50: rank(0.50),
            p95: rank(0.95),
            p99: rank(0.99),
            max: *micros.last().unwrap() as f64 / 1000.0,
        }
    }
}

/// Jain's fairness index of per-client rates, (Σx)² / (n·Σx²): 1 when every client gets the same
/// rate, 1/n when one gets everything. 1 for no clients or all-zero rates (nothing to share).
pub fn jain_fairness(rates: &[f64]) -> f64 {
    let sum: f64 = rates.iter().sum();
    let squares: f64 = rates.iter().map(|x| x * x).sum();
    if rates.is_empty() || squares == 0.0 {
        return 1.0;
    }
    sum * sum / (rates.len() as f64 * squares)
}

/// The latency a fair server cannot beat once it is saturated, ms: with `sessions` sharing
/// `frames_per_second`, an update waits for every other session's frame and then its own,
/// `(sessions + 1) / frames_per_second`.
pub fn queueing_bound_ms(sessions: usize, frames_per_second: f64) -> f64 {
    if frames_per_second <= 0.0 {
        return f64::INFINITY;
    }
    (sessions as f64 + 1.0) / frames_per_second * 1000.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_are_nearest_rank() {
        let p = Percentiles::of_micros((1..=100).rev().map(|ms| ms * 1000).collect());
        assert_eq!(
            (p.count, p.p50, p.p95, p.p99, p.max),
            (100, 50.0, 95.0, 99.0, 100.0)
        );
        let one = Percentiles::of_micros(vec![2500]);
        assert_eq!((one.p50, one.p99, one.max), (2.5, 2.5, 2.5));
        assert_eq!(Percentiles::of_micros(vec![]), Percentiles::default());
    }

    #[test]
    fn fairness_is_one_when_equal_and_one_over_n_when_one_takes_all() {
        assert_eq!(jain_fairness(&[30.0; 8]), 1.0);
        assert!((jain_fairness(&[10.0, 0.0, 0.0, 0.0]) - 0.25).abs() < 1e-12);
        assert!((jain_fairness(&[1.0, 2.0]) - 0.9).abs() < 1e-12);
        assert_eq!(jain_fairness(&[]), 1.0);
    }

    #[test]
    fn the_queueing_bound_counts_every_other_session_and_ones_own_frame() {
        assert_eq!(queueing_bound_ms(9, 100.0), 100.0);
        assert_eq!(queueing_bound_ms(1, 0.0), f64::INFINITY);
    }
}
