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
    gpu_frames: AtomicU64,
    gpu_fallbacks: AtomicU64,
    gpu_coefficients_uploaded: AtomicU64,
    pub(super) sessions: std::sync::atomic::AtomicI64,
    /// BRDF families being read or built in the background (`AppState::warm_families`).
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
    let mut text = format!(
        "# TYPE relight_requests_total counter\nrelight_requests_total {}\n\
         # TYPE relight_request_errors_total counter\nrelight_request_errors_total {}\n\
         # TYPE relight_frames_total counter\nrelight_frames_total {}\n\
         # TYPE relight_dropped_frames_total counter\nrelight_dropped_frames_total {}\n\
         # TYPE relight_sessions gauge\nrelight_sessions {}\n\
         # TYPE relight_scenes gauge\nrelight_scenes {}\n\
         # HELP relight_brdf_families_warming BRDF families still being read or built at start\n\
         # TYPE relight_brdf_families_warming gauge\nrelight_brdf_families_warming {}\n",
        g(&m.requests),
        g(&m.errors),
        g(&m.frames),
        g(&m.dropped_frames),
        m.sessions.load(Ordering::Relaxed),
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
        let _ = writeln!(text, "# TYPE relight_scene_gpu_bytes gauge");
        for (id, scene) in s.scenes.read().unwrap().iter() {
            let bytes = scene.gpu.as_ref().map_or(0, |g| g.reserved_bytes());
            // Label values escape backslash, quote and newline (Prometheus text format).
            let id = id
                .replace('\\', "\\\\")
                .replace('"', "\\\"")
                .replace('\n', "\\n");
            let _ = writeln!(text, "relight_scene_gpu_bytes{{scene=\"{id}\"}} {bytes}");
        }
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
    ([(header::CONTENT_TYPE, "text/plain; version=0.0.4")], text)
}
