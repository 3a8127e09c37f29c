//! Counters and latency histograms, and their Prometheus text at `GET /metrics`.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use axum::extract::State;
use axum::http::header;
use axum::response::IntoResponse;

use super::AppState;

/// Counters for `/metrics`.
#[derive(Debug, Default)]
pub struct Metrics {
    pub(crate) requests: AtomicU64,
    pub(crate) errors: AtomicU64,
    pub(crate) frames: AtomicU64,
    pub(crate) dropped_frames: AtomicU64,
    /// Session updates the update limit held back before applying them.
    pub(crate) deferred_updates: AtomicU64,
    /// Held session updates merged into a later one (latest wins).
    pub(crate) coalesced_updates: AtomicU64,
    /// Session frames rendered at background priority (the session was flooding).
    pub(crate) background_frames: AtomicU64,
    gpu_frames: AtomicU64,
    gpu_fallbacks: AtomicU64,
    gpu_coefficients_uploaded: AtomicU64,
    pub(super) sessions: std::sync::atomic::AtomicI64,
    /// Bytes the open sessions' frame caches hold (their last visibilities).
    pub(crate) session_cache_bytes: std::sync::atomic::AtomicI64,
    /// BRDF families being read or built in the background, or their members' parameterizations
    /// integrated (`AppState::warm_families`).
    pub(super) families_warming: std::sync::atomic::AtomicI64,
    evaluate: Histogram,
    rasterize: Histogram,
    encode: Histogram,
}

/// A Prometheus histogram of durations with fixed buckets.
#[derive(Debug, Default)]
pub struct Histogram {
    /// Observations per bucket (not cumulative), the last for +Inf.
    counts: [AtomicU64; Histogram::BOUNDS.len() + 1],
    sum_us: AtomicU64,
}

impl Histogram {
    /// Bucket upper bounds, seconds.
    const BOUNDS: [f64; 12] = [
        0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 5.0,
    ];

    fn observe(&self, d: std::time::Duration) {
        let secs = d.as_secs_f64();
        let i = Self::BOUNDS
            .iter()
            .position(|&b| secs <= b)
            .unwrap_or(Self::BOUNDS.len());
        self.counts[i].fetch_add(1, Ordering::Relaxed);
        self.sum_us
            .fetch_add(d.as_micros() as u64, Ordering::Relaxed);
    }

    fn render(&self, name: &str, help: &str, out: &mut String) {
        use std::fmt::Write;
        let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} histogram");
        let mut cumulative = 0;
        for (i, c) in self.counts.iter().enumerate() {
            cumulative += c.load(Ordering::Relaxed);
            let le = Self::BOUNDS
                .get(i)
                .map_or("+Inf".to_string(), |b| b.to_string());
            let _ = writeln!(out, "{name}_bucket{{le=\"{le}\"}} {cumulative}");
        }
        let _ = writeln!(
            out,
            "{name}_sum {}",
            self.sum_us.load(Ordering::Relaxed) as f64 / 1e6
        );
        let _ = writeln!(out, "{name}_count {cumulative}");
    }
}

impl Metrics {
    /// Counts a rendered frame and its timings.
    pub(crate) fn record_frame(&self, t: &crate::render::Timings) {
        self.frames.fetch_add(1, Ordering::Relaxed);
        if t.gpu {
            self.gpu_frames.fetch_add(1, Ordering::Relaxed);
            self.gpu_coefficients_uploaded
                .fetch_add(t.gpu_coefficients_uploaded as u64, Ordering::Relaxed);
        }
        if t.gpu_fallback.is_some() {
            self.gpu_fallbacks.fetch_add(1, Ordering::Relaxed);
        }
        self.evaluate.observe(t.evaluate);
        self.rasterize.observe(t.rasterize);
        self.encode.observe(t.encode);
    }
}

#[utoipa::path(get, path = "/metrics", responses((status = 200, description = "Prometheus text exposition", content_type = "text/plain")))]
pub(super) async fn metrics(State(s): State<Arc<AppState>>) -> impl IntoResponse {
    let m = &s.metrics;
    let g = |a: &AtomicU64| a.load(Ordering::Relaxed);
    // Label values escape backslash, quote and newline (Prometheus text format).
    let label = |v: &str| {
        v.replace('\\', "\\\\")
            .replace('"', "\\\"")
            .replace('\n', "\\n")
    };
    let mut text = format!(
        "# HELP relight_build_info the build serving: its version and commit\n\
         # TYPE relight_build_info gauge\nrelight_build_info{{version=\"{}\",commit=\"{}\"}} 1\n",
        label(&s.build.version),
        label(&s.build.commit),
    );
    text += &format!(
        "# TYPE relight_requests_total counter\nrelight_requests_total {}\n\
         # TYPE relight_request_errors_total counter\nrelight_request_errors_total {}\n\
         # TYPE relight_frames_total counter\nrelight_frames_total {}\n\
         # TYPE relight_dropped_frames_total counter\nrelight_dropped_frames_total {}\n\
         # HELP relight_session_updates_deferred_total session updates held back by the update limit, then applied\n\
         # TYPE relight_session_updates_deferred_total counter\nrelight_session_updates_deferred_total {}\n\
         # HELP relight_session_updates_coalesced_total held session updates merged into a later one\n\
         # TYPE relight_session_updates_coalesced_total counter\nrelight_session_updates_coalesced_total {}\n\
         # HELP relight_background_frames_total session frames rendered at background priority, their session flooding its update limit\n\
         # TYPE relight_background_frames_total counter\nrelight_background_frames_total {}\n\
         # TYPE relight_sessions gauge\nrelight_sessions {}\n\
         # HELP relight_session_cache_bytes bytes the open sessions keep between frames (the last visibility of each, when not a shared view)\n\
         # TYPE relight_session_cache_bytes gauge\nrelight_session_cache_bytes {}\n\
         # TYPE relight_scenes gauge\nrelight_scenes {}\n\
         # HELP relight_brdf_families_warming BRDF families still being read or built at start, or their members' reflection parameterizations integrated\n\
         # TYPE relight_brdf_families_warming gauge\nrelight_brdf_families_warming {}\n",
        g(&m.requests),
        g(&m.errors),
        g(&m.frames),
        g(&m.dropped_frames),
        g(&m.deferred_updates),
        g(&m.coalesced_updates),
        g(&m.background_frames),
        m.sessions.load(Ordering::Relaxed),
        m.session_cache_bytes.load(Ordering::Relaxed),
        s.scenes.read().unwrap().len(),
        m.families_warming.load(Ordering::Relaxed)
    );
    {
        use std::fmt::Write;
        let _ = write!(
            text,
            "# TYPE relight_gpu_frames_total counter\nrelight_gpu_frames_total {}\n\
             # HELP relight_gpu_fallbacks_total frames the GPU failed and the CPU rendered\n\
             # TYPE relight_gpu_fallbacks_total counter\nrelight_gpu_fallbacks_total {}\n\
             # HELP relight_gpu_coefficients_uploaded_total lighting coefficients written to the GPU (deltas)\n\
             # TYPE relight_gpu_coefficients_uploaded_total counter\nrelight_gpu_coefficients_uploaded_total {}\n",
            g(&m.gpu_frames),
            g(&m.gpu_fallbacks),
            g(&m.gpu_coefficients_uploaded)
        );
        if let Some(gpu) = &s.gpu {
            let _ = write!(
                text,
                "# TYPE relight_gpu_budget_bytes gauge\nrelight_gpu_budget_bytes {}\n\
                 # TYPE relight_gpu_allocated_bytes gauge\nrelight_gpu_allocated_bytes {}\n\
                 # TYPE relight_gpu_device_lost gauge\nrelight_gpu_device_lost {}\n",
                gpu.budget(),
                gpu.allocated(),
                u8::from(gpu.lost().is_some())
            );
        }
        // One look at the scenes for the per-scene figures and the shared views' totals.
        let scenes = s.scenes.read().unwrap();
        let _ = writeln!(text, "# TYPE relight_scene_gpu_bytes gauge");
        for (id, scene) in scenes.iter() {
            let bytes = scene.gpu.as_ref().map_or(0, |g| g.reserved_bytes());
            let _ = writeln!(
                text,
                "relight_scene_gpu_bytes{{scene=\"{}\"}} {bytes}",
                label(id)
            );
        }
        let _ = write!(
            text,
            "# HELP relight_shared_view_bytes bytes of the views the scenes' clients share (visibility kept once for all)\n\
             # TYPE relight_shared_view_bytes gauge\nrelight_shared_view_bytes {}\n\
             # HELP relight_shared_view_hits_total frames shaded from a shared view instead of rasterized\n\
             # TYPE relight_shared_view_hits_total counter\nrelight_shared_view_hits_total {}\n",
            scenes.values().map(|s| s.views.bytes()).sum::<usize>(),
            scenes.values().map(|s| s.views.hits()).sum::<u64>(),
        );
    }
    m.evaluate.render(
        "relight_evaluate_seconds",
        "time to relight one frame (sparse transport × lighting)",
        &mut text,
    );
    m.rasterize.render(
        "relight_rasterize_seconds",
        "time to rasterize one frame",
        &mut text,
    );
    m.encode.render(
        "relight_encode_seconds",
        "time to tone map and encode one frame",
        &mut text,
    );
    if let Some(process) = ProcessUsage::read() {
        use std::fmt::Write;
        let _ = write!(
            text,
            "# HELP process_cpu_seconds_total user and system CPU time of the server process\n\
             # TYPE process_cpu_seconds_total counter\nprocess_cpu_seconds_total {}\n\
             # HELP process_resident_memory_bytes resident memory of the server process\n\
             # TYPE process_resident_memory_bytes gauge\nprocess_resident_memory_bytes {}\n",
            process.cpu_seconds, process.resident_bytes
        );
        if let Some(started) = process.start_time_seconds {
            let _ = write!(
                text,
                "# HELP process_start_time_seconds start time of the server process since the Unix epoch\n\
                 # TYPE process_start_time_seconds gauge\nprocess_start_time_seconds {started:.2}\n",
            );
        }
    }
    ([(header::CONTENT_TYPE, "text/plain; version=0.0.4")], text)
}

/// The process's own CPU time, resident memory and start time, as Prometheus's standard
/// `process_*` metrics name them, from Linux's `/proc` (`None` elsewhere).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ProcessUsage {
    /// User plus system CPU time, seconds (a hundredth's resolution).
    pub cpu_seconds: f64,
    /// Resident set size, bytes.
    pub resident_bytes: u64,
    /// When the process started, seconds since the Unix epoch (a hundredth's resolution; `None`
    /// without the boot time).
    pub start_time_seconds: Option<f64>,
}

impl ProcessUsage {
    /// Reads `/proc/self/stat` (fields 14 and 15, utime and stime, and 22, the start time after
    /// boot, in clock ticks of `USER_HZ`, which Linux fixes at 100 for user space),
    /// `/proc/self/status` (`VmRSS`, in kB) and `/proc/stat` (`btime`, the boot time in Unix
    /// seconds).
    pub fn read() -> Option<Self> {
        let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
        let status = std::fs::read_to_string("/proc/self/status").ok()?;
        let boot = std::fs::read_to_string("/proc/stat").ok();
        Self::parse(&stat, &status, boot.as_deref())
    }

    fn parse(stat: &str, status: &str, boot: Option<&str>) -> Option<Self> {
        // The command name (field 2) is in parentheses and may hold spaces: count after its end.
        let after_name = &stat[stat.rfind(')')? + 1..];
        let fields: Vec<&str> = after_name.split_whitespace().collect();
        // after_name starts at field 3 (state), so utime (14) and stime (15) are at 11 and 12,
        // starttime (22) at 19.
        let ticks: u64 =
            fields.get(11)?.parse::<u64>().ok()? + fields.get(12)?.parse::<u64>().ok()?;
        let started_ticks: Option<u64> = fields.get(19).and_then(|f| f.parse().ok());
        let boot_s: Option<u64> = boot.and_then(|b| {
            b.lines()
                .find_map(|l| l.strip_prefix("btime "))
                .and_then(|v| v.trim().parse().ok())
        });
        let rss_kb: u64 = status
            .lines()
            .find_map(|l| l.strip_prefix("VmRSS:"))?
            .trim()
            .strip_suffix("kB")?
            .trim()
            .parse()
            .ok()?;
        Some(Self {
            cpu_seconds: ticks as f64 / 100.0,
            resident_bytes: rss_kb * 1024,
            start_time_seconds: boot_s
                .zip(started_ticks)
                .map(|(b, t)| b as f64 + t as f64 / 100.0),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::ProcessUsage;

    #[test]
    fn process_usage_parses_proc_self_with_a_spaced_command_name() {
        let stat = "4242 (relight (x) y) S 1 4242 4242 0 -1 4194560 1234 0 0 0 250 75 0 0 20 0 9 0 100 1000 2000";
        let status = "Name:\trelight\nVmPeak:\t  9000 kB\nVmRSS:\t  51200 kB\nThreads:\t9\n";
        let boot = "cpu  1 2 3\nbtime 1766000000\nprocesses 42\n";
        assert_eq!(
            ProcessUsage::parse(stat, status, Some(boot)),
            Some(ProcessUsage {
                cpu_seconds: 3.25,
                resident_bytes: 51200 * 1024,
                start_time_seconds: Some(1_766_000_001.0),
            })
        );
        assert_eq!(
            ProcessUsage::parse(stat, status, None).map(|p| p.start_time_seconds),
            Some(None)
        );
        assert_eq!(ProcessUsage::parse("garbage", status, Some(boot)), None);
        let now = ProcessUsage::read().expect("this test runs on Linux");
        assert!(now.resident_bytes > 1 << 20 && now.cpu_seconds >= 0.0);
        // This process started within the last day, and not in the future.
        let unix_now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_secs_f64();
        let started = now.start_time_seconds.expect("Linux has a boot time");
        assert!(
            started <= unix_now + 1.0 && started > unix_now - 86_400.0,
            "{started} {unix_now}"
        );
    }
}
