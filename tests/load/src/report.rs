//! A run's report: as JSON (`--json`, the names below) and as a table.

use std::collections::BTreeMap;
use std::fmt::Write;

use protocol::api::SceneInfo;
use serde::Serialize;

use crate::http_load::HttpOutcome;
use crate::server_metrics::{Sample, ServerUsage};
use crate::session::{Behaviour, FrameTime, Outcome, SlowestEdit};
use crate::stats::{jain_fairness, queueing_bound_ms, Percentiles};
use crate::{Config, Scenario};

/// Everything a run measured.
#[derive(Clone, Debug, Serialize)]
pub struct Report {
    /// The scenario.
    pub scenario: Scenario,
    /// The server's base URL.
    pub server: String,
    /// The scenes loaded.
    pub scenes: Vec<String>,
    /// Sessions measured (the disruptive client of burst and slow reader is reported apart).
    pub sessions: usize,
    /// Seconds of load after ramp-up.
    pub duration_s: f64,
    /// Ramp-up, seconds.
    pub ramp_up_s: f64,
    /// Edits a second per steady session.
    pub rate_hz: f64,
    /// Every n-th edit orbits the camera (0: never).
    pub orbit_every: u32,
    /// Frame side, pixels, and encoding.
    pub size: u32,
    /// `png` or `jpeg`.
    pub format: String,
    /// The measured sessions' frames.
    pub frames: Frames,
    /// Edit → first frame reflecting it, over the measured sessions.
    pub latency_ms: Percentiles,
    /// `(sessions + 1) / frames per second`, ms: what a saturated fair server cannot beat.
    pub queueing_bound_ms: f64,
    /// Edits.
    pub edits: Edits,
    /// The server's time per frame, mean over the measured sessions' frames, ms.
    pub frame_time_ms: FrameTimeMs,
    /// The measured sessions' slowest edit: its latency, when it was sent and its frame's server
    /// time, ms (none without edits).
    pub slowest_edit: Option<SlowestEditMs>,
    /// Frame bytes received a second, all measured sessions.
    pub bytes_per_second: f64,
    /// Errors of every client, the disruptive one included.
    pub errors: Errors,
    /// Each behaviour's sessions on their own.
    pub groups: BTreeMap<String, Group>,
    /// HTTP clients (mixed scenario).
    pub http: Option<Http>,
    /// The server's own figures from `/metrics`.
    pub server_usage: ServerUsage,
}

/// Frames delivered.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Frames {
    /// All measured sessions.
    pub total: u64,
    /// All measured sessions, a second.
    pub per_second: f64,
    /// Per session, a second: the least.
    pub per_session_min: f64,
    /// Per session, a second: the mean.
    pub per_session_mean: f64,
    /// Per session, a second: the most.
    pub per_session_max: f64,
    /// Jain's fairness index of the per-session rates.
    pub fairness: f64,
    /// Of `total`, the frames that found a new view (the first to reflect an orbit; the others
    /// reuse their session's visibility): a frame's cost depends on it, and beyond capacity,
    /// where a frame reflects several edits, more frames carry an orbit.
    pub new_views: u64,
}

impl Frames {
    /// The share of frames that found a new view, per cent (0 without frames).
    pub fn new_view_percent(&self) -> f64 {
        100.0 * self.new_views as f64 / self.total.max(1) as f64
    }
}

/// Edits sent and what became of them.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Edits {
    /// Sent by the measured sessions.
    pub sent: u64,
    /// That no frame reflected by the end of the run (lost).
    pub unreflected: u64,
}

/// Mean server time per frame by stage, ms (from the frame headers).
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct FrameTimeMs {
    /// Projecting and approximating environments.
    pub lighting: f64,
    /// Relighting.
    pub evaluate: f64,
    /// Rasterizing.
    pub rasterize: f64,
    /// Encoding.
    pub encode: f64,
}

/// The slowest edit ([`SlowestEdit`]) in milliseconds: a latency far above its frame's server
/// time was spent in a queue (other frames, other sessions, the client), one close to it on that
/// frame's work.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct SlowestEditMs {
    /// Edit → frame.
    pub latency: f64,
    /// Sent this many seconds after its session began (a session begins at its turn in the
    /// ramp-up).
    pub sent_at_s: f64,
    /// Its frame's server time by stage.
    pub frame: FrameTimeMs,
}

impl FrameTimeMs {
    /// `time`'s stages over its frames, ms.
    fn mean_of(time: &FrameTime) -> Self {
        let mean = |us: u64| us as f64 / time.frames.max(1) as f64 / 1000.0;
        Self {
            lighting: mean(time.lighting_us),
            evaluate: mean(time.evaluate_us),
            rasterize: mean(time.rasterize_us),
            encode: mean(time.encode_us),
        }
    }
}

/// How often sessions orbit the camera, in words ([`Config::orbit_every`]): "no orbits", "every
/// edit an orbit" or "an orbit every N", for the table and the sweep's plot.
pub fn orbit_mix(orbit_every: u32) -> String {
    match orbit_every {
        0 => "no orbits".to_string(),
        1 => "every edit an orbit".to_string(),
        n => format!("an orbit every {n}"),
    }
}

/// Errors by code.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Errors {
    /// All of them.
    pub total: u64,
    /// By code.
    pub by_code: BTreeMap<String, u64>,
}

/// One behaviour's sessions.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Group {
    /// Sessions.
    pub sessions: usize,
    /// Connections they made.
    pub connections: u64,
    /// Tries to connect again after a connection was lost before the end.
    pub reconnects: u64,
    /// Frames a second, all of them.
    pub frames_per_second: f64,
    /// Their latency.
    pub latency_ms: Percentiles,
    /// Edits sent.
    pub edits: u64,
}

/// The HTTP clients.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Http {
    /// Clients.
    pub clients: usize,
    /// Requests answered 200 (a batch counts once).
    pub ok: u64,
    /// Requests a second.
    pub per_second: f64,
    /// Request → response.
    pub latency_ms: Percentiles,
}

impl Report {
    /// Summarizes a run.
    pub fn new(
        config: &Config,
        scenes: &[SceneInfo],
        outcomes: Vec<(Behaviour, Outcome)>,
        http: Option<Vec<HttpOutcome>>,
        samples: &[Sample],
        ramp_up_s: f64,
    ) -> Self {
        let measured: Vec<&Outcome> = outcomes
            .iter()
            .filter(|(b, _)| !matches!(b, Behaviour::Flooder | Behaviour::SlowReader))
            .map(|(_, o)| o)
            .collect();
        let rates: Vec<f64> = measured.iter().map(|o| o.per_second(o.frames)).collect();
        let total: u64 = measured.iter().map(|o| o.frames).sum();
        let per_second: f64 = rates.iter().sum();
        let frames = Frames {
            total,
            per_second,
            per_session_min: rates
                .iter()
                .copied()
                .fold(f64::INFINITY, f64::min)
                .min(per_second),
            per_session_mean: per_second / rates.len().max(1) as f64,
            per_session_max: rates.iter().copied().fold(0.0, f64::max),
            fairness: jain_fairness(&rates),
            new_views: measured.iter().map(|o| o.new_views).sum(),
        };
        let latency_ms = Percentiles::of_micros(
            measured
                .iter()
                .flat_map(|o| o.latencies_us.iter().copied())
                .collect(),
        );
        let edits = Edits {
            sent: measured.iter().map(|o| o.edits).sum(),
            unreflected: measured.iter().map(|o| o.unreflected).sum(),
        };
        let mut time = FrameTime::default();
        for o in &measured {
            time.merge(&o.server_time);
        }
        let frame_time_ms = FrameTimeMs::mean_of(&time);
        let slowest_edit = measured
            .iter()
            .fold(None, |a, o| SlowestEdit::slower(a, o.slowest))
            .map(|s| SlowestEditMs {
                latency: s.latency_us as f64 / 1000.0,
                sent_at_s: s.sent_at_s,
                frame: FrameTimeMs::mean_of(&s.frame),
            });
        let bytes_per_second = measured.iter().map(|o| o.per_second(o.bytes)).sum();
        let mut errors = Errors::default();
        let mut add = |code: &str, n: u64| {
            errors.total += n;
            *errors.by_code.entry(code.to_string()).or_default() += n;
        };
        for (_, o) in &outcomes {
            for (code, n) in &o.errors {
                add(code, *n);
            }
        }
        let http = http.map(|clients| {
            for c in &clients {
                for (code, n) in &c.errors {
                    add(code, *n);
                }
            }
            let ok: u64 = clients.iter().map(|c| c.ok).sum();
            Http {
                clients: clients.len(),
                ok,
                per_second: ok as f64 / config.duration_s,
                latency_ms: Percentiles::of_micros(
                    clients
                        .iter()
                        .flat_map(|c| c.latencies_us.iter().copied())
                        .collect(),
                ),
            }
        });
        let mut groups: BTreeMap<String, Group> = BTreeMap::new();
        let mut latencies: BTreeMap<String, Vec<u64>> = BTreeMap::new();
        for (b, o) in &outcomes {
            let name = serde_json::to_value(b)
                .unwrap()
                .as_str()
                .unwrap()
                .to_string();
            let g = groups.entry(name.clone()).or_default();
            g.sessions += 1;
            g.connections += o.connections;
            g.reconnects += o.reconnects;
            g.edits += o.edits;
            g.frames_per_second += o.per_second(o.frames);
            latencies.entry(name).or_default().extend(&o.latencies_us);
        }
        for (name, l) in latencies {
            groups.get_mut(&name).unwrap().latency_ms = Percentiles::of_micros(l);
        }
        Self {
            scenario: config.scenario,
            server: config.server.clone(),
            scenes: scenes.iter().map(|s| s.id.clone()).collect(),
            sessions: measured.len(),
            duration_s: config.duration_s,
            ramp_up_s,
            rate_hz: config.rate_hz,
            orbit_every: config.orbit_every,
            size: config.size,
            format: config.format.clone(),
            queueing_bound_ms: queueing_bound_ms(measured.len(), per_second),
            frames,
            latency_ms,
            edits,
            frame_time_ms,
            slowest_edit,
            bytes_per_second,
            errors,
            groups,
            http,
            server_usage: ServerUsage::from_samples(samples, ramp_up_s),
        }
    }

    /// The report as a table for people.
    pub fn table(&self) -> String {
        let mut t = String::new();
        let f = &self.frames;
        let l = &self.latency_ms;
        let u = &self.server_usage;
        let mib = |b: f64| b / (1024.0 * 1024.0);
        let _ = writeln!(
            t,
            "relight load: {}, {} sessions on {} for {:.0} s (+{:.1} s ramp-up), {} Hz edits ({}), {}² {}",
            self.scenario.name(),
            self.sessions,
            self.scenes.join(", "),
            self.duration_s,
            self.ramp_up_s,
            self.rate_hz,
            orbit_mix(self.orbit_every),
            self.size,
            self.format
        );
        let _ = writeln!(t, "  frames        {:>10} total, {:.1}/s, {} with a new view ({:.0}%); per session {:.1} min, {:.1} mean, {:.1} max; fairness {:.3}",
            f.total, f.per_second, f.new_views, f.new_view_percent(),
            f.per_session_min, f.per_session_mean, f.per_session_max, f.fairness);
        let _ = writeln!(
            t,
            "  edit → frame  p50 {:.1} ms, p95 {:.1} ms, p99 {:.1} ms, max {:.1} ms over {} edits (queueing bound {:.1} ms)",
            l.p50, l.p95, l.p99, l.max, l.count, self.queueing_bound_ms
        );
        let _ = writeln!(
            t,
            "  edits         {} sent, {} never reflected; server: {} held back by its rate limit, {} merged, {} without a frame of their own; {} frames in the background (flooding)",
            self.edits.sent, self.edits.unreflected, u.updates_deferred, u.updates_coalesced, u.updates_superseded, u.background_frames
        );
        let ft = &self.frame_time_ms;
        let _ = writeln!(
            t,
            "  server frame  lighting {:.1} ms, evaluate {:.1} ms, rasterize {:.1} ms, encode {:.1} ms (mean); {:.1} MB/s of frames",
            ft.lighting, ft.evaluate, ft.rasterize, ft.encode, self.bytes_per_second / 1e6
        );
        if let Some(s) = &self.slowest_edit {
            let f = &s.frame;
            let _ = writeln!(
                t,
                "  slowest edit  {:.1} ms, sent {:.2} s in; its frame: lighting {:.1} ms, evaluate {:.1} ms, rasterize {:.1} ms, encode {:.1} ms",
                s.latency, s.sent_at_s, f.lighting, f.evaluate, f.rasterize, f.encode
            );
        }
        for (name, g) in &self.groups {
            let _ = writeln!(
                t,
                "  {name:<13} {} sessions, {} connections ({} tries to reconnect), {:.1} frames/s, p99 {:.1} ms",
                g.sessions, g.connections, g.reconnects, g.frames_per_second, g.latency_ms.p99
            );
        }
        if let Some(h) = &self.http {
            let _ = writeln!(
                t,
                "  http          {} clients, {} ok ({:.1}/s), p50 {:.1} ms, p99 {:.1} ms",
                h.clients, h.ok, h.per_second, h.latency_ms.p50, h.latency_ms.p99
            );
        }
        let codes: Vec<String> = self
            .errors
            .by_code
            .iter()
            .map(|(c, n)| format!("{c} {n}"))
            .collect();
        let _ = writeln!(
            t,
            "  errors        {}{}",
            self.errors.total,
            if codes.is_empty() {
                String::new()
            } else {
                format!(" ({})", codes.join(", "))
            }
        );
        let _ = writeln!(
            t,
            "  server        {:.2} cores mean, {:.2} max; resident {:.0} MiB → {:.0} MiB (max {:.0}), {:+.2} MiB/s over {} samples",
            u.cpu_cores_mean,
            u.cpu_cores_max,
            mib(u.resident_bytes_start),
            mib(u.resident_bytes_end),
            mib(u.resident_bytes_max),
            mib(u.resident_bytes_per_s),
            u.samples
        );
        if let Some(b) = &u.build {
            let _ = writeln!(
                t,
                "  build         relight {} (commit {}), up {:.0} s at the first reading{}",
                b.version,
                b.commit,
                u.uptime_at_start_s,
                match u.restarts {
                    0 => String::new(),
                    n => format!("; its process changed {n} times during the run"),
                }
            );
        }
        t
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    pub(crate) fn config(sessions: usize) -> Config {
        Config {
            server: "http://127.0.0.1:8080".into(),
            allow_host: None,
            scene: None,
            sessions,
            duration_s: 10.0,
            rate_hz: 30.0,
            orbit_every: 5,
            ramp_up_s: 1.0,
            scenario: Scenario::Burst,
            size: 512,
            format: "jpeg".into(),
            token: None,
        }
    }

    pub(crate) fn outcome(frames: u64, latencies_ms: &[u64], errors: &[(&str, u64)]) -> Outcome {
        Outcome {
            frames,
            active_s: 10.0,
            latencies_us: latencies_ms.iter().map(|ms| ms * 1000).collect(),
            edits: latencies_ms.len() as u64,
            errors: errors.iter().map(|&(c, n)| (c.to_string(), n)).collect(),
            connections: 1,
            ..Outcome::default()
        }
    }

    #[test]
    fn the_measured_sessions_exclude_the_disruptive_client_and_errors_include_it() {
        let outcomes = vec![
            (Behaviour::Steady, outcome(300, &[10, 20, 30], &[])),
            (
                Behaviour::Steady,
                outcome(100, &[40], &[("rate_limited", 2)]),
            ),
            (
                Behaviour::Flooder,
                outcome(900, &[500; 50], &[("send_timeout", 1)]),
            ),
        ];
        let r = Report::new(&config(2), &[], outcomes, None, &[], 1.0);
        assert_eq!(r.sessions, 2);
        assert_eq!((r.frames.total, r.frames.per_second), (400, 40.0));
        assert_eq!(
            (r.frames.per_session_min, r.frames.per_session_max),
            (10.0, 30.0)
        );
        assert!(
            (r.frames.fairness - 0.8).abs() < 1e-12,
            "{}",
            r.frames.fairness
        );
        assert_eq!(
            (r.latency_ms.count, r.latency_ms.p50, r.latency_ms.max),
            (4, 20.0, 40.0)
        );
        assert_eq!(r.queueing_bound_ms, 3.0 / 40.0 * 1000.0);
        assert_eq!(r.errors.total, 3);
        assert_eq!(r.errors.by_code["rate_limited"], 2);
        assert_eq!(r.groups["flooder"].latency_ms.p99, 500.0);
        assert_eq!(r.groups["steady"].sessions, 2);
        let json = serde_json::to_value(&r).unwrap();
        for key in ["p50", "p95", "p99", "max"] {
            assert!(json["latency_ms"][key].is_number(), "{key}");
        }
        assert_eq!(json["errors"]["total"], 3);
        assert!(
            r.table()
                .contains("errors        3 (rate_limited 2, send_timeout 1)"),
            "{}",
            r.table()
        );
    }

    #[test]
    fn the_slowest_edit_is_the_measured_sessions_slowest_with_its_frame_time() {
        let slowest = |latency_ms: u64, evaluate_us: u64| {
            Some(SlowestEdit {
                latency_us: latency_ms * 1000,
                sent_at_s: latency_ms as f64 / 100.0,
                frame: FrameTime {
                    frames: 1,
                    lighting_us: 500,
                    evaluate_us,
                    rasterize_us: 2_000,
                    encode_us: 1_500,
                },
            })
        };
        let mut a = outcome(300, &[10, 120], &[]);
        a.slowest = slowest(120, 90_000);
        let mut b = outcome(300, &[10, 80], &[]);
        b.slowest = slowest(80, 4_000);
        // The disruptive client's slower edit is not the measured sessions'.
        let mut flooder = outcome(300, &[900], &[]);
        flooder.slowest = slowest(900, 1_000);
        let outcomes = vec![
            (Behaviour::Steady, b),
            (Behaviour::Steady, a),
            (Behaviour::Flooder, flooder),
        ];
        let r = Report::new(&config(2), &[], outcomes, None, &[], 1.0);
        let s = r.slowest_edit.unwrap();
        assert_eq!((s.latency, s.sent_at_s), (120.0, 1.2));
        assert_eq!(
            (
                s.frame.lighting,
                s.frame.evaluate,
                s.frame.rasterize,
                s.frame.encode
            ),
            (0.5, 90.0, 2.0, 1.5)
        );
        assert!(
            r.table().contains("slowest edit  120.0 ms, sent 1.20 s in; its frame: lighting 0.5 ms, evaluate 90.0 ms, rasterize 2.0 ms, encode 1.5 ms"),
            "{}",
            r.table()
        );
        let json = serde_json::to_value(&r).unwrap();
        assert_eq!(json["slowest_edit"]["latency"], 120.0);
        assert_eq!(json["slowest_edit"]["frame"]["evaluate"], 90.0);
    }
}
