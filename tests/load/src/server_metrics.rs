//! Samples the server's `/metrics` while the load runs: which build it is and when its process
//! started, its CPU time and resident memory, and the session counters that say how it coped
//! (updates held back and merged, frames coalesced, frames of flooding sessions put in the
//! background).

use std::time::Duration;

use serde::Serialize;
use tokio::time::Instant;

/// One reading of `/metrics`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Sample {
    /// Seconds since the run began.
    pub at_s: f64,
    /// `relight_build_info`'s labels: the build that answered.
    pub build: Option<ServerBuild>,
    /// `process_start_time_seconds`: when the server's process started, Unix seconds (0 when not
    /// reported).
    pub started_unix_s: f64,
    /// Seconds the process had been up at this reading (from the harness's clock; 0 when the start
    /// is not reported).
    pub uptime_s: f64,
    /// `process_cpu_seconds_total`.
    pub cpu_seconds: f64,
    /// `process_resident_memory_bytes`.
    pub resident_bytes: f64,
    /// `relight_sessions`.
    pub sessions: f64,
    /// `relight_session_updates_deferred_total`.
    pub deferred: f64,
    /// `relight_session_updates_coalesced_total`.
    pub coalesced: f64,
    /// `relight_dropped_frames_total`: updates that never got a frame of their own.
    pub superseded: f64,
    /// `relight_background_frames_total`: frames of sessions that flooded their update limit.
    pub background_frames: f64,
}

/// A server build as `/metrics` names it (`relight_build_info{version="…",commit="…"} 1`).
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
pub struct ServerBuild {
    pub version: String,
    pub commit: String,
}

impl ServerBuild {
    /// From Prometheus text: the `relight_build_info` line's labels (escaped backslashes, quotes
    /// and newlines undone); `None` without one.
    pub fn parse(text: &str) -> Option<Self> {
        let labels = text
            .lines()
            .find_map(|l| l.strip_prefix("relight_build_info{"))?;
        let label = |name: &str| -> Option<String> {
            let start = labels.find(&format!("{name}=\""))? + name.len() + 2;
            let mut value = String::new();
            let mut chars = labels[start..].chars();
            loop {
                match chars.next()? {
                    '"' => return Some(value),
                    '\\' => match chars.next()? {
                        'n' => value.push('\n'),
                        c => value.push(c),
                    },
                    c => value.push(c),
                }
            }
        };
        Some(Self {
            version: label("version")?,
            commit: label("commit")?,
        })
    }
}

impl Sample {
    /// The metrics it needs from Prometheus text; a missing metric reads as zero (the uptime is
    /// the sampler's to set).
    pub fn parse(text: &str, at_s: f64) -> Self {
        let value = |name: &str| {
            text.lines()
                .find_map(|l| l.strip_prefix(name)?.strip_prefix(' ')?.trim().parse().ok())
                .unwrap_or(0.0)
        };
        Self {
            at_s,
            build: ServerBuild::parse(text),
            started_unix_s: value("process_start_time_seconds"),
            uptime_s: 0.0,
            cpu_seconds: value("process_cpu_seconds_total"),
            resident_bytes: value("process_resident_memory_bytes"),
            sessions: value("relight_sessions"),
            deferred: value("relight_session_updates_deferred_total"),
            coalesced: value("relight_session_updates_coalesced_total"),
            superseded: value("relight_dropped_frames_total"),
            background_frames: value("relight_background_frames_total"),
        }
    }
}

/// What the samples say about the server over the run.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct ServerUsage {
    /// Readings taken.
    pub samples: usize,
    /// CPU cores busy on average (CPU seconds over wall seconds).
    pub cpu_cores_mean: f64,
    /// The busiest interval's cores.
    pub cpu_cores_max: f64,
    /// Resident memory at the first reading after ramp-up, bytes.
    pub resident_bytes_start: f64,
    /// The largest reading, bytes.
    pub resident_bytes_max: f64,
    /// The last reading, bytes.
    pub resident_bytes_end: f64,
    /// Least-squares slope of resident memory after ramp-up, bytes a second (growth, if positive).
    pub resident_bytes_per_s: f64,
    /// Sessions the server reported at most.
    pub sessions_max: f64,
    /// Session updates the server held back over its rate limit, during the run.
    pub updates_deferred: f64,
    /// Held updates merged into later ones, during the run.
    pub updates_coalesced: f64,
    /// Updates that never got a frame of their own (a later one reached the frame first).
    pub updates_superseded: f64,
    /// Frames the server rendered in the background lane (their session flooding), during the run.
    pub background_frames: f64,
    /// The build that answered the first reading (`relight_build_info`), when the server says.
    pub build: Option<ServerBuild>,
    /// How long the server's process had been up at the first reading, seconds: a server that
    /// was meant to be started for the run but reads minutes old is another process answering.
    pub uptime_at_start_s: f64,
    /// Readings whose process start differs from the reading before: the server restarted, or
    /// another process took its address, during the run.
    pub restarts: usize,
}

impl ServerUsage {
    /// From readings in time order; `steady_from_s` is when ramp-up ended.
    pub fn from_samples(samples: &[Sample], steady_from_s: f64) -> Self {
        let (Some(first), Some(last)) = (samples.first(), samples.last()) else {
            return Self::default();
        };
        let steady: Vec<&Sample> = samples.iter().filter(|s| s.at_s >= steady_from_s).collect();
        let cores = |a: &Sample, b: &Sample| {
            let dt = b.at_s - a.at_s;
            if dt > 0.0 {
                (b.cpu_seconds - a.cpu_seconds) / dt
            } else {
                0.0
            }
        };
        let slope = if steady.len() >= 2 {
            let n = steady.len() as f64;
            let mt = steady.iter().map(|s| s.at_s).sum::<f64>() / n;
            let mr = steady.iter().map(|s| s.resident_bytes).sum::<f64>() / n;
            let num: f64 = steady
                .iter()
                .map(|s| (s.at_s - mt) * (s.resident_bytes - mr))
                .sum();
            let den: f64 = steady.iter().map(|s| (s.at_s - mt).powi(2)).sum();
            if den > 0.0 {
                num / den
            } else {
                0.0
            }
        } else {
            0.0
        };
        Self {
            samples: samples.len(),
            cpu_cores_mean: cores(first, last),
            cpu_cores_max: samples
                .windows(2)
                .map(|w| cores(&w[0], &w[1]))
                .fold(0.0, f64::max),
            resident_bytes_start: steady
                .first()
                .map_or(first.resident_bytes, |s| s.resident_bytes),
            resident_bytes_max: samples.iter().map(|s| s.resident_bytes).fold(0.0, f64::max),
            resident_bytes_end: last.resident_bytes,
            resident_bytes_per_s: slope,
            sessions_max: samples.iter().map(|s| s.sessions).fold(0.0, f64::max),
            updates_deferred: last.deferred - first.deferred,
            updates_coalesced: last.coalesced - first.coalesced,
            updates_superseded: last.superseded - first.superseded,
            background_frames: last.background_frames - first.background_frames,
            build: first.build.clone(),
            uptime_at_start_s: first.uptime_s,
            restarts: samples
                .windows(2)
                .filter(|w| {
                    let (a, b) = (w[0].started_unix_s, w[1].started_unix_s);
                    a > 0.0 && b > 0.0 && (a - b).abs() > 0.5
                })
                .count(),
        }
    }
}

/// Reads `/metrics` every `period` until `until`; a failed reading is skipped.
pub async fn sample(
    client: reqwest::Client,
    metrics_url: String,
    token: Option<String>,
    began: Instant,
    until: Instant,
    period: Duration,
) -> Vec<Sample> {
    let mut out = Vec::new();
    let mut ticker = tokio::time::interval(period);
    loop {
        ticker.tick().await;
        let mut request = client.get(&metrics_url).timeout(Duration::from_secs(5));
        if let Some(t) = &token {
            request = request.bearer_auth(t);
        }
        if let Ok(r) = request.send().await {
            if let Ok(text) = r.text().await {
                let mut reading = Sample::parse(&text, began.elapsed().as_secs_f64());
                if reading.started_unix_s > 0.0 {
                    let now = std::time::SystemTime::now()
                        .duration_since(std::time::UNIX_EPOCH)
                        .map_or(0.0, |d| d.as_secs_f64());
                    reading.uptime_s = (now - reading.started_unix_s).max(0.0);
                }
                out.push(reading);
            }
        }
        if Instant::now() >= until {
            return out;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_parse_and_summarize() {
        let text = "# TYPE relight_build_info gauge\n\
                    relight_build_info{version=\"0.1.0\",commit=\"0e72c59a\\\"x\"} 1\n\
                    # TYPE process_cpu_seconds_total counter\nprocess_cpu_seconds_total 12.5\n\
                    process_resident_memory_bytes 1000\nrelight_sessions 8\n\
                    relight_session_updates_coalesced_total 3\n\
                    relight_background_frames_total 7\nprocess_start_time_seconds 1766000000.25\n";
        let s = Sample::parse(text, 1.0);
        assert_eq!(
            s.build,
            Some(ServerBuild {
                version: "0.1.0".into(),
                commit: "0e72c59a\"x".into()
            })
        );
        assert_eq!(s.started_unix_s, 1_766_000_000.25);
        assert_eq!(Sample::parse("relight_sessions 2\n", 0.0).build, None);
        assert_eq!(
            (
                s.cpu_seconds,
                s.resident_bytes,
                s.sessions,
                s.coalesced,
                s.deferred,
                s.background_frames
            ),
            (12.5, 1000.0, 8.0, 3.0, 0.0, 7.0)
        );
        let samples: Vec<Sample> = (0..5)
            .map(|i| Sample {
                at_s: i as f64,
                // The process restarted before the fourth reading.
                started_unix_s: if i < 3 { 1000.0 } else { 1003.5 },
                uptime_s: 40.0 + i as f64,
                cpu_seconds: 1.5 * i as f64 + if i == 3 { 1.0 } else { 0.0 },
                resident_bytes: 100.0 + 10.0 * i as f64,
                sessions: i as f64,
                coalesced: 2.0 * i as f64,
                ..Sample::default()
            })
            .collect();
        let u = ServerUsage::from_samples(&samples, 1.0);
        assert_eq!(u.samples, 5);
        assert!((u.cpu_cores_mean - 1.5).abs() < 1e-12);
        assert!((u.cpu_cores_max - 2.5).abs() < 1e-12);
        assert_eq!(
            (
                u.resident_bytes_start,
                u.resident_bytes_max,
                u.resident_bytes_end
            ),
            (110.0, 140.0, 140.0)
        );
        assert!((u.resident_bytes_per_s - 10.0).abs() < 1e-9);
        assert_eq!((u.sessions_max, u.updates_coalesced), (4.0, 8.0));
        assert_eq!((u.uptime_at_start_s, u.restarts), (40.0, 1));
    }
}
