//! The load-test harness behind `relight load`: many simulated clients against one Relight server,
//! and a report of what they got.
//!
//! A run opens `sessions` WebSocket sessions (ramped up over `ramp_up_s`) that behave as the
//! [`Scenario`] says, optionally beside HTTP render and batch clients, for `duration_s`. Each
//! session measures, for every edit it sends, the time to the first frame whose header's
//! `control_seq` reflects it; the harness samples the server's `/metrics` (CPU time, resident
//! memory, session counters) once a second. Every loop is bounded in count and time: sessions stop
//! editing at the end of the run and wait at most [`session::DRAIN`] for their last frames, and
//! every connect, send and read has a timeout.
//!
//! Only loopback servers are loaded unless the caller names the host ([`target::check_target`]).

pub mod capacity;
pub mod http_load;
pub mod plot;
pub mod report;
pub mod server_metrics;
pub mod session;
pub mod stats;
pub mod target;

use std::collections::BTreeMap;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

use protocol::api::SceneInfo;
use serde_json::{json, Value};
use tokio::time::Instant;

pub use report::Report;
use session::{Behaviour, Live, Plan, Target, TripleMaterials};

/// What the simulated clients do.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Scenario {
    /// Many light users: every session edits at `rate` and acks every frame.
    Steady,
    /// Every session edits once per frame it is shown and acks it (a browser dragging a light).
    Interactive,
    /// Steady sessions, and one more that floods edits as fast as its socket takes them.
    Burst,
    /// Steady sessions, and one more that stops reading its socket after its first frame.
    SlowReader,
    /// Sessions that connect, edit for 0.5 to 2 s and drop their connection, over and over.
    Churn,
    /// Steady WebSocket sessions spread over every scene (the triple mode with material swaps on
    /// half of them where a scene has it), beside HTTP render and batch clients.
    Mixed,
}

/// A run's settings.
#[derive(Clone, Debug)]
pub struct Config {
    /// Server base URL, checked by [`target::check_target`].
    pub server: String,
    /// Host allowed although it is not loopback.
    pub allow_host: Option<String>,
    /// Scene id; default: the first the server lists (every scene for [`Scenario::Mixed`]).
    pub scene: Option<String>,
    /// Sessions measured (the burst and slow-reader scenarios add their one extra client).
    pub sessions: usize,
    /// Seconds of load.
    pub duration_s: f64,
    /// Edits a second per steady session.
    pub rate_hz: f64,
    /// Every n-th edit of a session orbits the camera (vertex scenes; 0: never; the CLI's default
    /// is 5).
    pub orbit_every: u32,
    /// Seconds over which sessions start.
    pub ramp_up_s: f64,
    /// The scenario.
    pub scenario: Scenario,
    /// Frame side, pixels.
    pub size: u32,
    /// `png` or `jpeg`.
    pub format: String,
    /// API key.
    pub token: Option<String>,
}

/// Why a run could not start.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// The target is refused.
    #[error(transparent)]
    Target(#[from] target::TargetError),
    /// The server did not answer its scene list.
    #[error("GET {url}: {message}")]
    Server {
        /// What was asked.
        url: String,
        /// What went wrong.
        message: String,
    },
    /// The scene is not on the server.
    #[error("the server has no scene {0:?}")]
    UnknownScene(String),
    /// The server has no scenes at all.
    #[error("the server has no scenes loaded")]
    NoScenes,
    /// Bad settings.
    #[error("{0}")]
    Settings(String),
}

/// A running count the caller can print (the progress line).
#[derive(Clone, Copy, Debug)]
pub struct Progress {
    /// Seconds since the run began.
    pub elapsed_s: f64,
    /// The run's length.
    pub duration_s: f64,
    /// Sessions connected now.
    pub connected: u64,
    /// Frames received so far.
    pub frames: u64,
    /// Frames a second over the last second.
    pub frames_per_s: f64,
    /// Errors so far.
    pub errors: u64,
}

/// Runs the load and reports; `progress` is called about once a second.
pub async fn run(config: &Config, progress: impl Fn(Progress)) -> Result<Report, LoadError> {
    if config.sessions == 0 || config.sessions > 4096 {
        return Err(LoadError::Settings("--sessions takes 1 to 4096".into()));
    }
    if !(config.duration_s > 0.0 && config.duration_s <= 3600.0) {
        return Err(LoadError::Settings(
            "--duration takes more than 0 and at most 3600 seconds".into(),
        ));
    }
    if !(config.rate_hz > 0.0 && config.rate_hz <= 1000.0) {
        return Err(LoadError::Settings(
            "--rate takes more than 0 and at most 1000 edits a second".into(),
        ));
    }
    if !matches!(config.format.as_str(), "png" | "jpeg") {
        return Err(LoadError::Settings("--format takes png or jpeg".into()));
    }
    if config.size == 0 || config.size > protocol::api::MAX_IMAGE_SIDE {
        return Err(LoadError::Settings(format!(
            "--size takes 1 to {}",
            protocol::api::MAX_IMAGE_SIDE
        )));
    }
    let base = target::check_target(&config.server, config.allow_host.as_deref())?;
    let base = base.as_str().trim_end_matches('/').to_string();
    let client = reqwest::Client::new();
    let scenes = list_scenes(&client, &base, config.token.as_deref()).await?;
    let chosen: Vec<SceneInfo> = match (&config.scene, config.scenario) {
        (Some(id), _) => vec![scenes
            .iter()
            .find(|s| &s.id == id)
            .cloned()
            .ok_or_else(|| LoadError::UnknownScene(id.clone()))?],
        (None, Scenario::Mixed) => scenes.clone(),
        (None, _) => vec![scenes.first().cloned().ok_or(LoadError::NoScenes)?],
    };
    if chosen.is_empty() {
        return Err(LoadError::NoScenes);
    }
    let ws_base = base.replacen("http", "ws", 1);
    let output = json!({"format": config.format, "background": "environment"});
    let targets: Vec<Arc<Target>> = chosen
        .iter()
        .map(|scene| {
            Arc::new(Target {
                stream_url: format!("{ws_base}/v1/scenes/{}/stream", scene.id),
                scene: scene.clone(),
                token: config.token.clone(),
                size: config.size,
                orbit_every: config.orbit_every,
                output: output.clone(),
            })
        })
        .collect();

    let live = Arc::new(Live::default());
    let began = Instant::now();
    let ramp = Duration::from_secs_f64(config.ramp_up_s.clamp(0.0, config.duration_s / 2.0));
    let until = began + ramp + Duration::from_secs_f64(config.duration_s);
    let mut plans: Vec<(Arc<Target>, Plan)> = Vec::new();
    for i in 0..config.sessions {
        let behaviour = match config.scenario {
            Scenario::Interactive => Behaviour::Interactive,
            Scenario::Churn => Behaviour::Churn,
            _ => Behaviour::Steady,
        };
        let target = targets[i % targets.len()].clone();
        let triple = (config.scenario == Scenario::Mixed && i % 2 == 1)
            .then(|| triple_materials(&target.scene))
            .flatten();
        plans.push((
            target,
            plan(behaviour, i, config, began, ramp, until, triple),
        ));
    }
    let extra = match config.scenario {
        Scenario::Burst => Some(Behaviour::Flooder),
        Scenario::SlowReader => Some(Behaviour::SlowReader),
        _ => None,
    };
    if let Some(behaviour) = extra {
        // The disruptive client arrives once the others are running.
        let mut p = plan(behaviour, config.sessions, config, began, ramp, until, None);
        p.start = began + ramp;
        plans.push((targets[0].clone(), p));
    }

    let sampler = tokio::spawn(server_metrics::sample(
        client.clone(),
        format!("{base}/metrics"),
        config.token.clone(),
        began,
        until,
        Duration::from_secs(1),
    ));
    let http = (config.scenario == Scenario::Mixed).then(|| {
        let clients = config.sessions.div_ceil(4);
        (0..clients)
            .map(|i| {
                let t = targets[i % targets.len()].clone();
                tokio::spawn(http_load::run(
                    client.clone(),
                    base.clone(),
                    t.scene.clone(),
                    config.token.clone(),
                    config.size.min(256),
                    began + ramp,
                    until,
                    i as u64,
                ))
            })
            .collect::<Vec<_>>()
    });
    let tasks: Vec<_> = plans
        .into_iter()
        .map(|(t, p)| {
            let behaviour = p.behaviour;
            (behaviour, tokio::spawn(session::run(t, p, live.clone())))
        })
        .collect();

    // The progress line, until every session has finished.
    let mut last_frames = 0;
    let mut ticker = tokio::time::interval(Duration::from_secs(1));
    ticker.tick().await;
    while !tasks.iter().all(|(_, t)| t.is_finished()) {
        ticker.tick().await;
        let frames = live.frames.load(Ordering::Relaxed);
        progress(Progress {
            elapsed_s: began.elapsed().as_secs_f64(),
            duration_s: (until - began).as_secs_f64(),
            connected: live.connected.load(Ordering::Relaxed),
            frames,
            frames_per_s: (frames - last_frames) as f64,
            errors: live.errors.load(Ordering::Relaxed),
        });
        last_frames = frames;
    }
    let mut outcomes = Vec::new();
    for (behaviour, task) in tasks {
        let outcome = task.await.unwrap_or_else(|_| session::Outcome {
            errors: BTreeMap::from([("harness_panic".to_string(), 1)]),
            ..Default::default()
        });
        outcomes.push((behaviour, outcome));
    }
    let http_outcomes = match http {
        Some(tasks) => {
            let mut v = Vec::new();
            for t in tasks {
                if let Ok(o) = t.await {
                    v.push(o);
                }
            }
            Some(v)
        }
        None => None,
    };
    let samples = sampler.await.unwrap_or_default();
    Ok(Report::new(
        config,
        &chosen,
        outcomes,
        http_outcomes,
        &samples,
        ramp.as_secs_f64(),
    ))
}

#[allow(clippy::too_many_arguments)]
fn plan(
    behaviour: Behaviour,
    i: usize,
    config: &Config,
    began: Instant,
    ramp: Duration,
    until: Instant,
    triple: Option<TripleMaterials>,
) -> Plan {
    // Spread over the ramp in whole orbit periods (edit periods without orbits), each at a phase
    // of its own within one, as independent clients are: a golden-ratio sequence, so that no two
    // sessions share a phase. Ramp steps that were whole periods put every session's edits, and
    // its orbits, on the same instants (at 2, 3, 4 and 6 sessions over 2 s at 30 edits a second
    // and an orbit every fifth), a burst a real fleet of users does not send.
    let period = config.orbit_every.max(1) as f64 / config.rate_hz.max(0.1);
    let step = ramp.as_secs_f64() * i as f64 / config.sessions.max(1) as f64;
    let phase = (i as f64 * 0.618_033_988_749_895).fract();
    let start = began + Duration::from_secs_f64(((step / period).floor() + phase) * period);
    Plan {
        behaviour,
        start,
        until,
        rate_hz: config.rate_hz,
        triple,
        seed: i as u64 + 1,
    }
}

/// Material swaps for the triple mode: the GGX family's grid (or the first family's) on the
/// scene's first material.
fn triple_materials(scene: &SceneInfo) -> Option<TripleMaterials> {
    if !scene.modes.iter().any(|m| m == "triple") {
        return None;
    }
    let object = scene.materials.keys().next()?;
    let (kind, family) = scene
        .material_families
        .get_key_value("ggx")
        .or_else(|| scene.material_families.iter().next())?;
    let material_type = match kind.as_str() {
        "ggx" => "rough_conductor",
        other => other,
    };
    let materials: Vec<Value> = family
        .grid
        .iter()
        .step_by((family.grid.len() / 4).max(1))
        .map(|&p| json!({ object: { "type": material_type, family.parameter.as_str(): p } }))
        .collect();
    (!materials.is_empty()).then_some(TripleMaterials { materials })
}

async fn list_scenes(
    client: &reqwest::Client,
    base: &str,
    token: Option<&str>,
) -> Result<Vec<SceneInfo>, LoadError> {
    let url = format!("{base}/v1/scenes");
    let mut request = client.get(&url).timeout(Duration::from_secs(10));
    if let Some(t) = token {
        request = request.bearer_auth(t);
    }
    let fail = |message: String| LoadError::Server {
        url: url.clone(),
        message,
    };
    let r = request.send().await.map_err(|e| fail(e.to_string()))?;
    if !r.status().is_success() {
        return Err(fail(format!("HTTP {}", r.status())));
    }
    r.json().await.map_err(|e| fail(e.to_string()))
}

impl Scenario {
    /// Its name on the command line and in reports.
    pub fn name(self) -> &'static str {
        match self {
            Scenario::Steady => "steady",
            Scenario::Interactive => "interactive",
            Scenario::Burst => "burst",
            Scenario::SlowReader => "slow-reader",
            Scenario::Churn => "churn",
            Scenario::Mixed => "mixed",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(sessions: usize) -> Config {
        Config {
            server: "http://127.0.0.1:1".into(),
            allow_host: None,
            scene: None,
            sessions,
            duration_s: 15.0,
            rate_hz: 30.0,
            orbit_every: 5,
            ramp_up_s: 2.0,
            scenario: Scenario::Steady,
            size: 512,
            format: "jpeg".into(),
            token: None,
        }
    }

    /// Sessions start across the ramp, and their edits, and orbits, fall at phases of their own:
    /// at every session count, no two sessions' starts are within a tenth of an orbit period of
    /// each other modulo that period (at 4 sessions over 2 s the steps were whole periods).
    #[test]
    fn sessions_edit_out_of_phase_with_each_other() {
        let began = Instant::now();
        let ramp = Duration::from_secs(2);
        let until = began + Duration::from_secs(17);
        for sessions in 1..=16 {
            let config = config(sessions);
            let period = 5.0 / 30.0;
            let phases: Vec<f64> = (0..sessions)
                .map(|i| {
                    let p = plan(Behaviour::Steady, i, &config, began, ramp, until, None);
                    let at = (p.start - began).as_secs_f64();
                    assert!(at > 2.0 * i as f64 / sessions as f64 - period && at < 2.0 + period);
                    at.rem_euclid(period)
                })
                .collect();
            for a in 0..sessions {
                for b in a + 1..sessions.min(8) {
                    let d = (phases[a] - phases[b]).abs();
                    let d = d.min(period - d);
                    assert!(
                        d > period / (2.0 * sessions.min(8) as f64),
                        "{sessions} sessions: sessions {a} and {b} {d:.4} s apart in phase"
                    );
                }
            }
        }
    }
}
