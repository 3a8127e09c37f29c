//! HTTP clients beside the sessions (the mixed scenario): one-off renders and batches of four,
//! back to back, each with its latency and its outcome.

use std::collections::BTreeMap;
use std::time::Duration;

use protocol::api::{BatchItem, ErrorBody, SceneInfo};
use serde_json::json;
use tokio::time::Instant;

/// What one HTTP client measured.
#[derive(Clone, Debug, Default)]
pub struct HttpOutcome {
    /// Requests answered 200.
    pub ok: u64,
    /// Request → whole response, microseconds, successes only.
    pub latencies_us: Vec<u64>,
    /// Failures by code: the error body's `code`, or `http_failed` for a request that got no
    /// answer, and each failed item of a batch by its own code.
    pub errors: BTreeMap<String, u64>,
}

/// Renders (every fifth request a batch of four) from `start` until `until`.
#[allow(clippy::too_many_arguments)]
pub async fn run(
    client: reqwest::Client,
    base: String,
    scene: SceneInfo,
    token: Option<String>,
    size: u32,
    start: Instant,
    until: Instant,
    seed: u64,
) -> HttpOutcome {
    tokio::time::sleep_until(start).await;
    let mut out = HttpOutcome::default();
    let environment = scene
        .default_environment
        .clone()
        .or_else(|| scene.environments.first().cloned())
        .unwrap_or_default();
    let view = match (&scene.receiver_kind[..], &scene.default_camera) {
        ("vertices", Some(c)) => {
            json!({"kind": "preset", "name": c, "width": size, "height": size})
        }
        _ => serde_json::Value::Null,
    };
    let mut n = seed * 7;
    while Instant::now() < until {
        n += 1;
        let request = |k: u64| {
            json!({
                "lighting": {"kind": "environment", "name": environment, "rotation_deg": (k * 37 % 360) as f32, "terms": 200},
                "view": view,
                "output": {"format": "jpeg"},
            })
        };
        let batch = n.is_multiple_of(5);
        let (path, body) = if batch {
            (
                format!("{base}/v1/scenes/{}/render-batch", scene.id),
                json!({"requests": (0..4).map(|k| request(n * 4 + k)).collect::<Vec<_>>()}),
            )
        } else {
            (format!("{base}/v1/scenes/{}/render", scene.id), request(n))
        };
        let mut r = client
            .post(&path)
            .timeout(Duration::from_secs(30))
            .header("content-type", "application/json")
            .body(body.to_string());
        if let Some(t) = &token {
            r = r.bearer_auth(t);
        }
        let sent = Instant::now();
        let response = match r.send().await {
            Ok(r) => r,
            Err(_) => {
                *out.errors.entry("http_failed".into()).or_default() += 1;
                tokio::time::sleep(Duration::from_millis(100)).await;
                continue;
            }
        };
        let status = response.status();
        let Ok(bytes) = response.bytes().await else {
            *out.errors.entry("http_failed".into()).or_default() += 1;
            continue;
        };
        if !status.is_success() {
            let code = serde_json::from_slice::<ErrorBody>(&bytes)
                .map_or_else(|_| format!("http_{}", status.as_u16()), |e| e.code);
            *out.errors.entry(code).or_default() += 1;
            continue;
        }
        if batch {
            for line in bytes.split(|&b| b == b'\n').filter(|l| !l.is_empty()) {
                match serde_json::from_slice::<BatchItem>(line) {
                    Ok(item) if item.status == 200 => {}
                    Ok(item) => {
                        let code = item
                            .error
                            .map_or_else(|| format!("http_{}", item.status), |e| e.code);
                        *out.errors.entry(code).or_default() += 1;
                    }
                    Err(_) => *out.errors.entry("bad_batch_line".into()).or_default() += 1,
                }
            }
        }
        out.ok += 1;
        out.latencies_us.push(sent.elapsed().as_micros() as u64);
    }
    out
}
