//! One simulated WebSocket client: it connects, sets its view and lighting, sends edits and acks
//! frames as its [`Behaviour`] says, and measures the time from each edit to the first frame that
//! reflects it (the frame header's `control_seq`).

use std::collections::{BTreeMap, VecDeque};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use futures_util::{SinkExt, StreamExt};
use protocol::api::{SceneInfo, ViewSpec};
use protocol::stream::{ControlMessage, FrameHeader, ServerMessage};
use protocol::{Camera, LightingTerm};
use serde_json::{json, Value};
use tokio::sync::mpsc;
use tokio::time::Instant;
use tokio_tungstenite::tungstenite::Message;

/// How a simulated client behaves.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Behaviour {
    /// Edits at a fixed rate (lighting, and the view every fifth edit on vertex scenes), acks
    /// every frame.
    Steady,
    /// One edit per frame shown, and an ack for it: a browser dragging a light.
    Interactive,
    /// Edits as fast as its socket takes them (at most 1000 a second), acks every frame.
    Flooder,
    /// Reads its first frame, then never reads its socket again while it keeps editing.
    SlowReader,
    /// Steady, but reconnects every 0.5 to 2 s, dropping the connection without a close.
    Churn,
}

/// What a session does and for how long.
#[derive(Clone, Debug)]
pub struct Plan {
    /// Its behaviour.
    pub behaviour: Behaviour,
    /// When it connects (ramp-up).
    pub start: Instant,
    /// When it stops editing; it then waits up to [`DRAIN`] for frames of its last edits.
    pub until: Instant,
    /// Edits a second (steady, churn, slow reader).
    pub rate_hz: f64,
    /// `set_mode` and the material changes to make, when the scene has the triple mode.
    pub triple: Option<TripleMaterials>,
    /// A seed that makes this session's edits its own.
    pub seed: u64,
}

/// The triple mode's material swaps: `set_material` bodies to cycle through.
#[derive(Clone, Debug)]
pub struct TripleMaterials {
    /// Material overrides, each a `set_material` body.
    pub materials: Vec<Value>,
}

/// How long a session waits after its last edit for the frame that reflects it.
pub const DRAIN: Duration = Duration::from_secs(3);

/// What one session measured.
#[derive(Clone, Debug, Default)]
pub struct Outcome {
    /// Frames received before the session stopped editing.
    pub frames: u64,
    /// Of those, the frames that found a new view: the first to reflect an orbit of the camera
    /// (its visibility found again), where the others reuse their session's.
    pub new_views: u64,
    /// Time it was connected and editing, seconds.
    pub active_s: f64,
    /// Edit → first frame reflecting it, microseconds, for every edit that got one.
    pub latencies_us: Vec<u64>,
    /// Edits sent.
    pub edits: u64,
    /// Edits no frame reflected by the end of the drain.
    pub unreflected: u64,
    /// Errors by code: the server's `error` messages, and the harness's own (`connect_failed`,
    /// `welcome_timeout`, `connection_closed`, `send_failed`, `send_timeout`).
    pub errors: BTreeMap<String, u64>,
    /// Connections made (more than one for churn, or after a reconnection).
    pub connections: u64,
    /// Tries to connect again after losing the connection before the end (refused ones included).
    pub reconnects: u64,
    /// The server's time on the frames received, from their headers, microseconds summed.
    pub server_time: FrameTime,
    /// Frame bytes received (headers included).
    pub bytes: u64,
    /// The edit that waited longest for its frame.
    pub slowest: Option<SlowestEdit>,
}

/// The edit that waited longest for a frame reflecting it, and where that frame's time went: was
/// the wait the server's work on that frame, or a queue in front of it?
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct SlowestEdit {
    /// Edit → frame, microseconds.
    pub latency_us: u64,
    /// When the edit was sent, seconds after the session began (its turn in the ramp-up).
    pub sent_at_s: f64,
    /// The server's time on the frame that reflected it (one frame).
    pub frame: FrameTime,
}

impl SlowestEdit {
    /// The slower of two, where there are any.
    pub fn slower(a: Option<Self>, b: Option<Self>) -> Option<Self> {
        match (a, b) {
            (Some(a), Some(b)) => Some(if b.latency_us > a.latency_us { b } else { a }),
            (a, b) => a.or(b),
        }
    }
}

impl Outcome {
    /// `count` over the time the session was active, a second (0 for a session never active).
    pub fn per_second(&self, count: u64) -> f64 {
        if self.active_s > 0.0 {
            count as f64 / self.active_s
        } else {
            0.0
        }
    }
}

/// Where a frame's time went on the server, summed over frames (microseconds), from the frame
/// headers: lighting (projecting and approximating environments), evaluation, rasterization and
/// encoding.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct FrameTime {
    /// Frames summed.
    pub frames: u64,
    /// Lighting, µs.
    pub lighting_us: u64,
    /// Evaluation, µs.
    pub evaluate_us: u64,
    /// Rasterization, µs.
    pub rasterize_us: u64,
    /// Encoding, µs.
    pub encode_us: u64,
}

impl FrameTime {
    fn add(&mut self, h: &FrameHeader) {
        self.frames += 1;
        self.lighting_us += u64::from(h.lighting_us);
        self.evaluate_us += u64::from(h.evaluate_us);
        self.rasterize_us += u64::from(h.rasterize_us);
        self.encode_us += u64::from(h.encode_us);
    }

    /// Sums two.
    pub fn merge(&mut self, other: &FrameTime) {
        self.frames += other.frames;
        self.lighting_us += other.lighting_us;
        self.evaluate_us += other.evaluate_us;
        self.rasterize_us += other.rasterize_us;
        self.encode_us += other.encode_us;
    }
}

/// Counters the progress line reads while sessions run.
#[derive(Debug, Default)]
pub struct Live {
    /// Frames received, all sessions.
    pub frames: AtomicU64,
    /// Errors, all sessions.
    pub errors: AtomicU64,
    /// Sessions connected now.
    pub connected: AtomicU64,
}

/// What every session needs to know about the server and the scene.
#[derive(Clone, Debug)]
pub struct Target {
    /// `ws://host:port/v1/scenes/{id}/stream`.
    pub stream_url: String,
    /// The scene.
    pub scene: SceneInfo,
    /// API key.
    pub token: Option<String>,
    /// Frame side, pixels (vertex scenes).
    pub size: u32,
    /// Every n-th edit orbits the camera (vertex scenes; 0: never).
    pub orbit_every: u32,
    /// `set_output` body.
    pub output: Value,
}

/// Runs a session to its plan's end.
pub async fn run(target: Arc<Target>, plan: Plan, live: Arc<Live>) -> Outcome {
    tokio::time::sleep_until(plan.start).await;
    let mut out = Outcome::default();
    let mut edits = Edits::new(&target.scene, plan.seed);
    let began = Instant::now();
    if plan.behaviour == Behaviour::Churn {
        let mut rng = plan.seed | 1;
        while Instant::now() < plan.until {
            let life = Duration::from_millis(500 + next(&mut rng) % 1500);
            let end = (Instant::now() + life).min(plan.until);
            connection(&target, &plan, end, &mut edits, &mut out, &live, false).await;
        }
    } else {
        // A connection lost before the end (the server restarted, a proxy dropped it) is
        // reconnected with backoff, and the session resumes: it sends its whole state again.
        let mut backoff = Duration::from_millis(100);
        loop {
            connection(
                &target, &plan, plan.until, &mut edits, &mut out, &live, true,
            )
            .await;
            if Instant::now() >= plan.until || plan.behaviour == Behaviour::SlowReader {
                break;
            }
            out.reconnects += 1;
            tokio::time::sleep(backoff.min(plan.until.saturating_duration_since(Instant::now())))
                .await;
            backoff = (backoff * 2).min(Duration::from_secs(2));
        }
    }
    out.active_s = (plan.until.min(Instant::now()) - began).as_secs_f64();
    out
}

fn count(out: &mut Outcome, live: &Live, code: &str) {
    *out.errors.entry(code.to_string()).or_default() += 1;
    live.errors.fetch_add(1, Ordering::Relaxed);
}

/// What the writer half does next.
enum Command {
    Edit,
    Ack(u32),
    Stop,
}

/// One connection: set-up, then edits until `until`, then the drain. With `close` false the
/// connection is dropped without a close handshake (churn).
async fn connection(
    target: &Target,
    plan: &Plan,
    until: Instant,
    edits: &mut Edits,
    out: &mut Outcome,
    live: &Live,
    close: bool,
) {
    // Nagle's algorithm off, as browsers send: otherwise an ack and the edit after it wait for
    // the server's delayed TCP ack (about 40 ms on Linux).
    let connect = tokio::time::timeout(
        Duration::from_secs(10),
        tokio_tungstenite::connect_async_with_config(&target.stream_url, None, true),
    );
    let mut ws = match connect.await {
        Ok(Ok((ws, _))) => ws,
        _ => {
            count(out, live, "connect_failed");
            tokio::time::sleep(Duration::from_millis(200)).await;
            return;
        }
    };
    out.connections += 1;
    let hello = json!({"type": "hello", "protocol_version": protocol::PROTOCOL_VERSION, "token": target.token});
    if ws
        .send(Message::Text(hello.to_string().into()))
        .await
        .is_err()
    {
        count(out, live, "send_failed");
        return;
    }
    let welcome = tokio::time::timeout(Duration::from_secs(10), async {
        while let Some(Ok(m)) = ws.next().await {
            if let Message::Text(t) = m {
                return serde_json::from_str::<ServerMessage>(&t).ok();
            }
        }
        None
    });
    match welcome.await {
        Ok(Some(ServerMessage::Welcome { .. })) => {}
        Ok(Some(ServerMessage::Error { code, .. })) => return count(out, live, &code),
        _ => return count(out, live, "welcome_timeout"),
    }
    live.connected.fetch_add(1, Ordering::Relaxed);
    let (mut sink, mut stream) = ws.split();

    // The session's state, then its edits. Sequence numbers restart per connection.
    let mut seq = 0u32;
    let mut set_up = vec![json!({"type": "set_output", "seq": 0, "output": target.output})];
    if target.scene.receiver_kind == "vertices" {
        set_up.push(json!({"type": "set_view", "seq": 0, "view": edits.view(target.size)}));
    }
    if let Some(triple) = &plan.triple {
        set_up.push(json!({"type": "set_mode", "seq": 0, "mode": "triple"}));
        set_up.push(json!({"type": "set_material", "seq": 0, "material": triple.materials[0]}));
    }
    set_up.push(json!({"type": "set_lighting", "seq": 0, "lighting": edits.environment()}));
    for mut m in set_up {
        seq += 1;
        m["seq"] = seq.into();
        if sink
            .send(Message::Text(m.to_string().into()))
            .await
            .is_err()
        {
            count(out, live, "send_failed");
            live.connected.fetch_sub(1, Ordering::Relaxed);
            return;
        }
    }
    let set_up_seq = seq;

    // Edits sent and not yet reflected by a frame, oldest first: sequence number, when sent,
    // and whether it moved the camera.
    let sent: Arc<Mutex<VecDeque<(u32, Instant, bool)>>> = Arc::default();
    let (tx, mut rx) = mpsc::unbounded_channel::<Command>();
    let behaviour = plan.behaviour;
    let drain_end = until + DRAIN;

    // The reader: frames, acks, latencies, errors.
    let reader = {
        let (sent, tx) = (sent.clone(), tx.clone());
        async move {
            let mut r = ReaderOutcome::default();
            let mut shown_set_up = false;
            loop {
                let now = Instant::now();
                if (now >= until && sent.lock().unwrap().is_empty() && shown_set_up)
                    || now >= drain_end
                {
                    break;
                }
                if behaviour == Behaviour::SlowReader && shown_set_up {
                    // Stops reading: the server may send at most its frames in flight.
                    tokio::time::sleep_until(until).await;
                    break;
                }
                // Wake at the end of editing to see whether anything is still awaited.
                let deadline = if now < until { until } else { drain_end };
                let msg = match tokio::time::timeout_at(deadline, stream.next()).await {
                    Err(_) => continue,
                    Ok(None) | Ok(Some(Err(_))) => {
                        if Instant::now() < until {
                            r.errors.push("connection_closed".into());
                        }
                        break;
                    }
                    Ok(Some(Ok(m))) => m,
                };
                match msg {
                    Message::Binary(b) => {
                        let Ok((h, _)) = FrameHeader::decode(&b) else {
                            r.errors.push("bad_frame".into());
                            continue;
                        };
                        let now = Instant::now();
                        r.server_time.add(&h);
                        let mut frame = FrameTime::default();
                        frame.add(&h);
                        r.bytes += b.len() as u64;
                        shown_set_up |= h.control_seq >= set_up_seq;
                        let mut new_view = false;
                        {
                            let mut sent = sent.lock().unwrap();
                            while sent.front().is_some_and(|&(s, _, _)| s <= h.control_seq) {
                                let (_, at, moved) = sent.pop_front().unwrap();
                                new_view |= moved;
                                let latency_us = (now - at).as_micros() as u64;
                                r.latencies_us.push(latency_us);
                                let edit = SlowestEdit {
                                    latency_us,
                                    sent_at_s: at
                                        .saturating_duration_since(plan.start)
                                        .as_secs_f64(),
                                    frame,
                                };
                                r.slowest = SlowestEdit::slower(r.slowest, Some(edit));
                            }
                        }
                        if now < until {
                            r.frames += 1;
                            r.new_views += u64::from(new_view);
                            live.frames.fetch_add(1, Ordering::Relaxed);
                        }
                        let _ = tx.send(Command::Ack(h.frame));
                        if behaviour == Behaviour::Interactive && shown_set_up {
                            let _ = tx.send(Command::Edit);
                        }
                    }
                    Message::Text(t) => match serde_json::from_str::<ServerMessage>(&t) {
                        Ok(ServerMessage::Error { code, .. }) => r.errors.push(code),
                        Ok(_) => {}
                        Err(_) => r.errors.push("bad_message".into()),
                    },
                    Message::Close(_) => {
                        if Instant::now() < until {
                            r.errors.push("connection_closed".into());
                        }
                        break;
                    }
                    _ => {}
                }
            }
            let _ = tx.send(Command::Stop);
            r
        }
    };

    // The writer: edits on its clock (or on the reader's word), acks, and the close.
    let writer = async {
        let period = match behaviour {
            Behaviour::Flooder => Duration::from_millis(1),
            Behaviour::Interactive => Duration::from_secs(3600),
            _ => Duration::from_secs_f64(1.0 / plan.rate_hz.max(0.1)),
        };
        let mut ticker = tokio::time::interval(period);
        ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        ticker.tick().await;
        let mut sent_edits = 0u64;
        let mut failure = None;
        if behaviour == Behaviour::Interactive {
            let _ = tx.send(Command::Edit);
        }
        loop {
            let command = tokio::select! {
                _ = ticker.tick(), if Instant::now() < until && behaviour != Behaviour::Interactive => Command::Edit,
                c = rx.recv() => c.unwrap_or(Command::Stop),
            };
            // Typed messages, serialized straight to text: 128 sessions send about 4,000 a
            // second, and sending them so instead of building JSON values took about 40% off the
            // harness's CPU time (2026-12-25).
            let message = match command {
                Command::Stop => break,
                Command::Ack(frame) => ControlMessage::Ack { frame },
                Command::Edit => {
                    if Instant::now() >= until {
                        continue;
                    }
                    seq += 1;
                    sent_edits += 1;
                    let edit = edits.next(seq, sent_edits, target, plan);
                    let moved = matches!(edit, ControlMessage::SetView { .. });
                    sent.lock().unwrap().push_back((seq, Instant::now(), moved));
                    edit
                }
            };
            let text = serde_json::to_string(&message).expect("a control message serializes");
            let send = sink.send(Message::Text(text.into()));
            match tokio::time::timeout_at(drain_end, send).await {
                Ok(Ok(())) => {}
                Ok(Err(_)) => {
                    failure = Some("send_failed");
                    break;
                }
                Err(_) => {
                    // Only a client that stopped reading may fill its socket.
                    if behaviour != Behaviour::SlowReader {
                        failure = Some("send_timeout");
                    }
                    break;
                }
            }
        }
        if close {
            let _ = tokio::time::timeout(Duration::from_secs(1), sink.close()).await;
        }
        (sent_edits, failure, sink)
    };
    let (r, (sent_edits, failure, sink)) = tokio::join!(reader, writer);
    // Dropping both halves drops the TCP connection (without a close handshake for churn).
    drop(sink);
    live.connected.fetch_sub(1, Ordering::Relaxed);
    out.frames += r.frames;
    out.new_views += r.new_views;
    out.server_time.merge(&r.server_time);
    out.bytes += r.bytes;
    out.edits += sent_edits;
    out.latencies_us.extend(r.latencies_us);
    out.slowest = SlowestEdit::slower(out.slowest, r.slowest);
    if behaviour != Behaviour::SlowReader && close {
        out.unreflected += sent.lock().unwrap().len() as u64;
    }
    for code in r.errors.iter().map(String::as_str).chain(failure) {
        count(out, live, code);
    }
}

#[derive(Default)]
struct ReaderOutcome {
    server_time: FrameTime,
    bytes: u64,
    frames: u64,
    new_views: u64,
    latencies_us: Vec<u64>,
    slowest: Option<SlowestEdit>,
    errors: Vec<String>,
}

/// A 64-bit linear congruential step (Knuth's MMIX constants), for reproducible edits.
fn next(state: &mut u64) -> u64 {
    *state = state
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    *state >> 33
}

/// The edits a session makes: a small bright light moving over the cubemap (the coefficients
/// it sets, and zeros for the ones it set last time), and now and then an orbit of the camera or
/// a material swap.
struct Edits {
    rng: u64,
    resolution: u32,
    coefficients: u32,
    previous: Vec<u32>,
    camera: Option<Camera>,
    environment: String,
    /// The orbit's angle about the target's vertical (radians): 0, the default view, until the
    /// first orbit.
    angle: f32,
    /// Whether the first orbit was made.
    orbiting: bool,
    /// Where this session's orbit starts (radians), its own: sessions open on the scene's default
    /// view, as browsers do, then each turns its own way, so no two share a view after the first
    /// (a server that keeps views its clients share serves only what real users would share).
    orbit_start: f32,
}

/// Coefficients each lighting edit sets.
const TERMS_PER_EDIT: usize = 16;

impl Edits {
    fn new(scene: &SceneInfo, seed: u64) -> Self {
        let camera = scene
            .default_camera
            .as_ref()
            .and_then(|c| scene.cameras.get(c))
            .or_else(|| scene.cameras.values().next())
            .cloned();
        let environment = scene
            .default_environment
            .clone()
            .or_else(|| scene.environments.first().cloned())
            .unwrap_or_default();
        let mut rng = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        let orbit_start = (next(&mut rng) % 1_000_000) as f32 * (std::f32::consts::TAU / 1e6);
        Self {
            rng,
            resolution: scene.basis_resolution,
            coefficients: 6 * scene.basis_resolution * scene.basis_resolution,
            previous: Vec::new(),
            camera,
            environment,
            angle: 0.0,
            orbiting: false,
            orbit_start,
        }
    }

    fn environment(&self) -> Value {
        json!({"kind": "environment", "name": self.environment, "terms": 200})
    }

    /// The scene's default camera orbited by the current angle about its target's vertical, at
    /// `size`² (the aspect of the preset kept on the longer side).
    fn view(&self, size: u32) -> ViewSpec {
        let Some(c) = &self.camera else {
            return ViewSpec::Preset {
                name: "default".into(),
                width: None,
                height: None,
            };
        };
        let (s, co) = self.angle.sin_cos();
        let d = [c.origin[0] - c.target[0], c.origin[2] - c.target[2]];
        let origin = [
            c.target[0] + co * d[0] + s * d[1],
            c.origin[1],
            c.target[2] - s * d[0] + co * d[1],
        ];
        let (width, height) = if c.width >= c.height {
            (size, (size * c.height / c.width.max(1)).max(1))
        } else {
            ((size * c.width / c.height.max(1)).max(1), size)
        };
        ViewSpec::Camera {
            camera: Camera {
                origin,
                width,
                height,
                ..*c
            },
        }
    }

    /// Edit number `n` (1, 2, …) with sequence number `seq`.
    fn next(&mut self, seq: u32, n: u64, target: &Target, plan: &Plan) -> ControlMessage {
        if let Some(triple) = &plan.triple {
            if n.is_multiple_of(10) {
                let m = &triple.materials[(n / 10) as usize % triple.materials.len()];
                return ControlMessage::SetMaterial {
                    seq,
                    material: m.clone(),
                };
            }
        }
        if target.orbit_every > 0
            && n.is_multiple_of(u64::from(target.orbit_every))
            && target.scene.receiver_kind == "vertices"
            && self.camera.is_some()
        {
            // The first orbit leaves the default view for this session's own path.
            self.angle = match std::mem::replace(&mut self.orbiting, true) {
                false => self.orbit_start + 0.05,
                true => self.angle + 0.05,
            };
            return ControlMessage::SetView {
                seq,
                view: self.view(target.size),
            };
        }
        let mut new: Vec<u32> = (0..TERMS_PER_EDIT)
            .map(|_| (next(&mut self.rng) % self.coefficients as u64) as u32)
            .collect();
        new.sort_unstable();
        new.dedup();
        let mut changes: Vec<LightingTerm> = (self.previous.iter())
            .filter(|i| new.binary_search(i).is_err())
            .map(|&index| LightingTerm {
                index,
                rgb: [0.0; 3],
            })
            .collect();
        let v = 0.05 + (next(&mut self.rng) % 100) as f32 * 0.001;
        changes.extend(new.iter().map(|&index| LightingTerm {
            index,
            rgb: [v, v * 0.9, v * 0.8],
        }));
        self.previous = new;
        ControlMessage::UpdateLighting {
            seq,
            resolution: self.resolution,
            changes,
            backdrop: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scene() -> SceneInfo {
        serde_json::from_value(json!({
            "id": "plane", "name": "plane", "receiver_kind": "vertices", "receivers": 4,
            "basis_resolution": 4, "modes": ["wavelet"], "materials": {},
            "cameras": {"front": {"origin": [0.0, 1.0, 3.0], "target": [0.0, 0.0, 0.0],
                "up": [0.0, 1.0, 0.0], "fov_x_deg": 40.0, "width": 640, "height": 480}},
            "default_camera": "front", "environments": ["sunset"], "default_environment": "sunset",
            "transport_bytes": 0
        }))
        .unwrap()
    }

    /// A target of [`scene`] at 128² whose sessions orbit every `orbit_every` edits.
    fn target(orbit_every: u32) -> Target {
        Target {
            stream_url: String::new(),
            scene: scene(),
            token: None,
            size: 128,
            orbit_every,
            output: json!({}),
        }
    }

    /// A steady session's plan with `seed`.
    fn plan(seed: u64) -> Plan {
        let now = Instant::now();
        Plan {
            behaviour: Behaviour::Steady,
            start: now,
            until: now,
            rate_hz: 30.0,
            triple: None,
            seed,
        }
    }

    /// The kinds of the first `edits` edits a session sends with `orbit_every`.
    fn kinds(orbit_every: u32, edits: u64) -> Vec<String> {
        let (target, plan) = (target(orbit_every), plan(7));
        let mut e = Edits::new(&target.scene, plan.seed);
        (1..=edits)
            .map(|n| {
                let edit = serde_json::to_value(e.next(n as u32, n, &target, &plan)).unwrap();
                edit["type"].as_str().unwrap().to_string()
            })
            .collect()
    }

    #[test]
    fn sessions_open_on_the_default_view_and_then_orbit_views_of_their_own() {
        let target = target(1);
        let views = |seed: u64| {
            let plan = plan(seed);
            let mut e = Edits::new(&target.scene, seed);
            let first = e.view(target.size);
            let orbits: Vec<ViewSpec> = (1..=20)
                .map(|n| match e.next(n as u32, n, &target, &plan) {
                    ControlMessage::SetView { view, .. } => view,
                    other => panic!("an orbit, not {other:?}"),
                })
                .collect();
            (first, orbits)
        };
        let sessions: Vec<(ViewSpec, Vec<ViewSpec>)> = (0..8).map(views).collect();
        for (first, orbits) in &sessions {
            assert_eq!(
                first, &sessions[0].0,
                "every session opens on the default view"
            );
            assert!(orbits.iter().all(|v| v != first));
        }
        for (i, a) in sessions.iter().enumerate() {
            for b in &sessions[i + 1..] {
                assert!(
                    a.1.iter().all(|v| !b.1.contains(v)),
                    "two sessions share a view"
                );
            }
        }
    }

    #[test]
    fn every_nth_edit_orbits_the_camera_and_none_with_zero() {
        let five = kinds(5, 20);
        let orbits: Vec<usize> = (0..five.len()).filter(|&i| five[i] == "set_view").collect();
        assert_eq!(orbits, [4, 9, 14, 19], "{five:?}");
        assert!(five
            .iter()
            .all(|k| k == "set_view" || k == "update_lighting"));
        let never = kinds(0, 20);
        assert!(never.iter().all(|k| k == "update_lighting"), "{never:?}");
        let every = kinds(1, 3);
        assert!(every.iter().all(|k| k == "set_view"), "{every:?}");
    }
}
