//! The capacity search behind `relight load --capacity`: the most steady sessions a server gives
//! their whole edit rate within a latency target, found by runs at doubling session counts and
//! then by bisection between the last that met the target and the first that did not.

use serde::Serialize;

use crate::Report;

/// What a run must show for its session count to be within capacity.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct CapacityTarget {
    /// Every measured session gets at least this many frames a second.
    pub frames_per_session: f64,
    /// The edit → frame p99, ms, at most.
    pub p99_ms: f64,
}

impl CapacityTarget {
    /// Sessions editing at `rate_hz` each get a frame per edit, less 3% (a run's first and last
    /// edits fall at its edges), within `p99_ms`.
    pub fn new(rate_hz: f64, p99_ms: f64) -> Self {
        Self {
            frames_per_session: 0.97 * rate_hz,
            p99_ms,
        }
    }

    /// Whether `report` meets the target: no errors, no edit lost, every session's rate and the
    /// p99.
    pub fn met_by(&self, report: &Report) -> bool {
        report.errors.total == 0
            && report.edits.unreflected == 0
            && report.frames.per_session_min >= self.frames_per_session
            && report.latency_ms.p99 <= self.p99_ms
    }
}

/// Where the search stands: the most sessions known to meet the target and the fewest known not
/// to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CapacitySearch {
    /// Known to meet it (0: none yet).
    met: usize,
    /// Known not to (`None`: none yet).
    missed: Option<usize>,
    /// Sessions tried at most.
    most: usize,
}

impl CapacitySearch {
    /// A search over 1 to `most` sessions.
    pub fn new(most: usize) -> Self {
        Self {
            met: 0,
            missed: None,
            most: most.max(1),
        }
    }

    /// The session count to run next, `None` once the capacity is known: double the last that met
    /// the target until one misses (or `most` is reached), then halve the gap between them.
    pub fn next(&self) -> Option<usize> {
        match self.missed {
            None if self.met >= self.most => None,
            None => Some((self.met * 2).clamp(1, self.most)),
            Some(missed) if missed <= self.met + 1 => None,
            Some(missed) => Some(self.met + (missed - self.met) / 2),
        }
    }

    /// Records whether `sessions` met the target.
    pub fn record(&mut self, sessions: usize, met: bool) {
        if met {
            self.met = self.met.max(sessions);
        } else {
            self.missed = Some(self.missed.map_or(sessions, |m| m.min(sessions)));
        }
    }

    /// The capacity found so far: the most sessions that met the target (0: not even one).
    pub fn capacity(&self) -> usize {
        self.met
    }

    /// Whether the capacity is at least the search's `most` (every count tried met the target).
    pub fn reached_most(&self) -> bool {
        self.missed.is_none() && self.met >= self.most
    }
}

/// A capacity search's result, as `relight load --capacity --json` prints it.
#[derive(Clone, Debug, Serialize)]
pub struct CapacityReport {
    /// The most sessions that met the target (0: not even one).
    pub capacity: usize,
    /// Whether that is the most sessions the search would try (so the capacity may be higher).
    pub at_most: bool,
    /// What a run had to show.
    pub target: CapacityTarget,
    /// Every run, in the order made.
    pub runs: Vec<Report>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::tests::{config, outcome};
    use crate::session::Behaviour;

    /// The counts a search runs against a server whose capacity is `capacity`, and what it finds.
    fn search(capacity: usize, most: usize) -> (Vec<usize>, usize, bool) {
        let mut s = CapacitySearch::new(most);
        let mut runs = Vec::new();
        while let Some(n) = s.next() {
            assert!(!runs.contains(&n), "{n} twice: {runs:?}");
            runs.push(n);
            s.record(n, n <= capacity);
        }
        (runs, s.capacity(), s.reached_most())
    }

    #[test]
    fn the_search_doubles_then_bisects_to_the_exact_capacity() {
        assert_eq!(search(5, 256), (vec![1, 2, 4, 8, 6, 5], 5, false));
        assert_eq!(search(8, 256), (vec![1, 2, 4, 8, 16, 12, 10, 9], 8, false));
        assert_eq!(search(0, 256), (vec![1], 0, false));
        assert_eq!(search(1, 256), (vec![1, 2], 1, false));
        assert_eq!(
            search(300, 256),
            (vec![1, 2, 4, 8, 16, 32, 64, 128, 256], 256, true)
        );
        assert_eq!(
            search(100, 100),
            (vec![1, 2, 4, 8, 16, 32, 64, 100], 100, true)
        );
        for capacity in 0..=70 {
            let (runs, found, _) = search(capacity, 64);
            assert_eq!(found, capacity.min(64), "{runs:?}");
            assert!(runs.len() <= 13, "{capacity}: {runs:?}");
        }
    }

    #[test]
    fn a_run_meets_the_target_only_with_every_rate_the_p99_and_no_error() {
        let target = CapacityTarget::new(30.0, 50.0);
        let report = |frames: [u64; 2], latency_ms: u64, errors: &[(&str, u64)]| {
            let outcomes = frames
                .iter()
                .map(|&f| (Behaviour::Steady, outcome(f, &[latency_ms; 10], errors)))
                .collect();
            Report::new(&config(2), &[], outcomes, None, &[], 1.0)
        };
        // `outcome` makes sessions 10 s long: 300 frames is 30 a second.
        assert!(target.met_by(&report([300, 292], 40, &[])));
        assert!(
            !target.met_by(&report([300, 290], 40, &[])),
            "one session short"
        );
        assert!(!target.met_by(&report([300, 300], 51, &[])), "p99 over");
        assert!(!target.met_by(&report([300, 300], 40, &[("bad_frame", 1)])));
        let mut lost = report([300, 300], 40, &[]);
        lost.edits.unreflected = 1;
        assert!(!target.met_by(&lost), "an edit lost");
    }
}
