//! WebSocket relighting sessions: latest-wins rendering with bounded frames in flight.
//!
//! A session holds the current lighting (as sparse coefficients, so that deltas apply to it), view and
//! output. Each control message updates that state and marks it dirty; whenever the session is dirty,
//! no frame is rendering or waiting for the encoder, and fewer than `max_in_flight` frames are in
//! flight (unacknowledged, or still in the pipeline), the current state is rendered. Frames pass two
//! stages, render then encode, so that one frame's encoding overlaps the next one's rendering; they
//! are sent in order. Updates that arrive during a render are coalesced into the next frame, and a
//! slow client holds back only its own frames: nothing queues without bound.
//!
//! Rate limits never drop an update: one over the session's limit is held and coalesced
//! ([`pending`]), and acks do not count against it.

mod pending;

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Duration;

use axum::extract::ws::{Message, WebSocket};
use protocol::api::{LightingSpec, OutputSpec, ViewSpec};
use protocol::stream::{ControlMessage, FrameHeader, ServerMessage};
use protocol::{LightingTerm, SparseLighting, PROTOCOL_VERSION};

use self::pending::{Pending, TokenBucket};
use crate::auth::{AuthError, Scope};
use crate::http::{ApiError, AppState};
use crate::render::{
    backdrop_rebuilds_lighting, render_pixels, resolve_backdrop, resolve_lighting,
    resolve_sh_lighting, validate_backdrop, validate_output, EnvironmentLibrary, FrameCache,
    FrameLimits, FrameMode, FramePixels, LoadedScene, NamedEnvironment, RenderError, Timings,
};

/// The Haar form of SH lighting (its reconstruction at the texel centres, every coefficient:
/// [`crate::render::sh_on_cubemap`], 3 ms at order 10 on 6×32², 19 ms at order 30), made on first
/// use and shared by the session's snapshots. The SH mode's frames lit by the SH coefficients
/// themselves, over a named backdrop or none, never need it; another mode, a delta or the
/// `approximation` background makes it once.
#[derive(Clone)]
struct HaarOfSh {
    sh: Arc<protocol::sh::ShLighting>,
    layout: protocol::CubemapLayout,
    haar: Arc<std::sync::OnceLock<BTreeMap<u32, [f32; 3]>>>,
}

impl HaarOfSh {
    fn new(sh: &protocol::sh::ShLighting, layout: protocol::CubemapLayout) -> Self {
        Self {
            sh: Arc::new(sh.clone()),
            layout,
            haar: Arc::default(),
        }
    }

    fn get(&self) -> &BTreeMap<u32, [f32; 3]> {
        self.haar.get_or_init(|| {
            crate::render::sh_on_cubemap(&self.sh, self.layout)
                .terms
                .iter()
                .map(|t| (t.index, t.rgb))
                .collect()
        })
    }
}

/// What a session renders.
#[derive(Clone)]
struct SessionState {
    /// The Haar lighting (index → RGB), unless `haar_of_sh` stands for it.
    lighting: BTreeMap<u32, [f32; 3]>,
    /// SH coefficients whose Haar form is the session's Haar lighting, made on first use (`None`
    /// once Haar coefficients replaced or edited it).
    haar_of_sh: Option<HaarOfSh>,
    resolution: u32,
    view: Option<ViewSpec>,
    output: OutputSpec,
    /// The environment the last `set_lighting` named (deltas are edits on top of it), or the
    /// backdrop `set_backdrop` set since: what the `environment` background shows. `None` after
    /// coefficients replaced the lighting, until a `set_backdrop`.
    environment: Option<NamedEnvironment>,
    /// The SH mode's lighting from the last `set_lighting` when it named an environment or gave SH
    /// coefficients (the environment in full, or the coefficients as given); `None` once Haar
    /// coefficients replaced or edited the lighting, which the SH mode then projects.
    sh_lighting: Option<Arc<protocol::sh::ShLighting>>,
    /// Time spent projecting and approximating environments since the last frame started.
    lighting_time: Duration,
    /// The relighting mode and its materials (`set_mode`, `set_material`).
    mode: FrameMode,
    /// The mode name and material overrides the mode was resolved from.
    mode_name: String,
    material: Option<serde_json::Value>,
    control_seq: u32,
    /// What the session's frames reuse (its last visibility and background lookups); shared by
    /// the snapshots, which
    /// render one at a time. The session's scene outlives it, as [`RasterCache`] requires.
    ///
    /// [`RasterCache`]: crate::raster::RasterCache
    cache: Arc<FrameCache>,
}

impl SessionState {
    /// The Haar lighting, made from the SH coefficients it stands for on first use.
    fn haar(&self) -> &BTreeMap<u32, [f32; 3]> {
        match &self.haar_of_sh {
            Some(h) => h.get(),
            None => &self.lighting,
        }
    }

    /// Whether a frame needs the Haar lighting: every mode but the SH mode lit by SH coefficients
    /// of its own, and the backgrounds that show what the lighting rebuilds.
    fn frame_needs_haar(&self) -> bool {
        let own_sh = matches!(self.mode, FrameMode::Sh { .. }) && self.sh_lighting.is_some();
        !own_sh || backdrop_rebuilds_lighting(&self.output, self.environment.is_some())
    }

    fn sparse(&self) -> SparseLighting {
        SparseLighting {
            resolution: self.resolution,
            terms: self
                .haar()
                .iter()
                .map(|(&index, &rgb)| LightingTerm { index, rgb })
                .collect(),
        }
    }
}

/// Who is on the other end: greeted yet, under which key, and how far it has acknowledged.
#[derive(Default)]
struct Peer {
    greeted: bool,
    key: Option<String>,
    acked: Option<u32>,
}

/// A frame out of the render stage, waiting for the encoder: its pixels, timings so far, the control
/// sequence number it reflects and the output settings it was rendered for.
struct RenderedPixels {
    pixels: FramePixels,
    timings: Timings,
    control_seq: u32,
    output: OutputSpec,
}

/// A frame out of the encode stage, ready to send.
struct EncodedFrame {
    bytes: Vec<u8>,
    width: u32,
    height: u32,
    timings: Timings,
    control_seq: u32,
    format: protocol::api::ImageFormat,
}

/// A session's wait for a worker: its place in the line of session renders, then the permit; or,
/// for a background frame, the background permit.
type RenderTurn = std::pin::Pin<
    Box<dyn std::future::Future<Output = Option<(tokio::sync::OwnedSemaphorePermit, Lane)>> + Send>,
>;

/// Where a session's frame runs: on a worker, or, while the session floods, in the background.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Lane {
    /// A worker permit and its pool, at the server's priority.
    Interactive,
    /// The background permit and the `SCHED_IDLE` pool ([`crate::workers`]).
    Background,
}

/// How long after it last sent faster than its update limit a session's frames stay in the
/// background lane: long enough that a steady flood never leaves it between two of its bursts.
const FLOODING_LASTS: Duration = Duration::from_secs(1);

impl Lane {
    /// The lane for a session that last sent faster than its update limit at `flooded_at`.
    fn for_session(flooded_at: Option<std::time::Instant>) -> Self {
        match flooded_at {
            Some(t) if t.elapsed() < FLOODING_LASTS => Lane::Background,
            _ => Lane::Interactive,
        }
    }

    /// Waits for this lane's permit; a render in the interactive lane waits in the line of
    /// session renders first (`in_line`), an encode does not (rendered frames go first).
    fn turn(self, state: &AppState, in_line: bool) -> RenderTurn {
        match self {
            Lane::Interactive => {
                let (turns, workers) = (state.session_render_turns.clone(), state.workers.clone());
                Box::pin(async move {
                    let _line = match in_line {
                        true => Some(turns.acquire_owned().await.ok()?),
                        false => None,
                    };
                    Some((workers.acquire_owned().await.ok()?, Lane::Interactive))
                })
            }
            Lane::Background => {
                let background = state.background_frames.clone();
                Box::pin(
                    async move { Some((background.acquire_owned().await.ok()?, Lane::Background)) },
                )
            }
        }
    }

    /// Runs a frame's `work` on this lane's pool.
    fn run<R: Send>(self, state: &AppState, work: impl FnOnce() -> R + Send) -> R {
        match self {
            Lane::Interactive => state.frame_pools.run(work),
            Lane::Background => state.frame_pools.run_background(work),
        }
    }
}

/// Runs one session until the client closes it or the server shuts down.
pub async fn run(mut socket: WebSocket, state: Arc<AppState>, id: String, scene: Arc<LoadedScene>) {
    let max_in_flight = state.limits.max_in_flight.max(1);
    let mut peer = Peer::default();
    let rate = state.limits.max_messages_per_second.max(1) as f64;
    let mut updates = TokenBucket::new(rate, 2.0 * rate);
    let mut reads = TokenBucket::new(10.0 * rate, 20.0 * rate);
    let mut held = Pending::default();
    // Whether the session floods: its updates arriving faster than the update limit's sustained
    // rate, over a tenth of a second (the update bucket itself lets twice the rate through for a
    // second before it holds anything back, long enough for a flood to take the workers). While
    // it floods, and for `FLOODING_LASTS` after, its frames go to the background lane.
    let mut flood = TokenBucket::new(rate, (0.1 * rate).max(4.0));
    let mut flooded_at: Option<std::time::Instant> = None;
    // While it floods, the session reads its socket at most twice as fast as it applies updates:
    // what it reads beyond that would only be merged, and parsing it costs the cores the other
    // sessions' frames need. The rest waits in the socket (TCP back-pressure), nothing is lost.
    let mut flood_reads = TokenBucket::new(2.0 * rate, (0.2 * rate).max(4.0));
    // The scene's default mode: the wavelet mode, or a scene baked without it, its first.
    let mode_name = scene.default_mode();
    let mode = match mode_name {
        crate::render::WAVELET => FrameMode::Wavelet,
        name => match resolve_mode(&state, &scene, &FrameMode::Wavelet, name, None, 0).await {
            Ok(mode) => mode,
            Err((code, message, _)) => {
                let _ = send_error(&mut socket, &code, message, None).await;
                return;
            }
        },
    };
    let mut session = SessionState {
        lighting: BTreeMap::new(),
        haar_of_sh: None,
        resolution: scene.file.meta.resolution,
        view: None,
        output: OutputSpec::default(),
        environment: None,
        sh_lighting: None,
        lighting_time: Duration::ZERO,
        mode,
        mode_name: mode_name.into(),
        material: None,
        control_seq: 0,
        cache: Arc::default(),
    };
    let mut dirty = false;
    let mut next_frame = 0u32;
    // What the session's frame cache held when /metrics was last told.
    let mut cache_bytes = 0i64;
    // Two stages, so that one frame encodes while the next renders (on the GPU, evaluation and
    // readback are then busy while the CPU encodes): `rendering` -> `pending` -> `encoding` -> sent.
    let mut rendering: Option<tokio::task::JoinHandle<Result<RenderedPixels, RenderError>>> = None;
    // A worker permit on its way for the next render (see `AppState::session_render_turns`).
    let mut turn: Option<RenderTurn> = None;
    let mut pending: Option<RenderedPixels> = None;
    let mut encoding: Option<tokio::task::JoinHandle<Result<EncodedFrame, RenderError>>> = None;
    state.sessions_changed(1);
    let mut shutdown = state.shutdown.subscribe();
    loop {
        // Apply what the update limit held back, all at once, as soon as it allows.
        if !held.is_empty() && updates.ready() {
            let coalesced = std::mem::take(&mut held.coalesced);
            state
                .metrics
                .coalesced_updates
                .fetch_add(coalesced, std::sync::atomic::Ordering::Relaxed);
            let (latest, changes) = held.take().expect("not empty");
            updates.take(changes.len() as f64);
            let mut applied = false;
            for control in changes {
                match handle(control, &mut peer, &mut session, &state, &id, &scene).await {
                    Ok(_) => applied = true,
                    Err((code, message, seq)) => {
                        if send_error(&mut socket, &code, message, seq).await.is_err() {
                            break;
                        }
                    }
                }
            }
            if applied {
                // The frame reflects every message up to the latest held (a failed one changed
                // nothing).
                session.control_seq = latest;
                if dirty {
                    state
                        .metrics
                        .dropped_frames
                        .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                }
                dirty = true;
            }
        }
        let unacked = match peer.acked {
            Some(a) => next_frame.saturating_sub(a + 1),
            None => next_frame,
        };
        // Frames in the pipeline count as in flight: the client's window bounds them too.
        let in_flight = unacked
            + u32::from(rendering.is_some())
            + u32::from(pending.is_some())
            + u32::from(encoding.is_some());
        if encoding.is_none() {
            if let Some(p) = pending.take() {
                let st = state.clone();
                let lane = Lane::for_session(flooded_at);
                encoding = Some(tokio::spawn(async move {
                    let (permit, lane) = lane
                        .turn(&st, false)
                        .await
                        .ok_or_else(|| RenderError::InvalidView("server shutting down".into()))?;
                    tokio::task::spawn_blocking(move || {
                        let _permit = permit;
                        lane.run(&st, || encode_pixels(p))
                    })
                    .await
                    .unwrap_or_else(|e| {
                        Err(RenderError::InvalidView(format!("encode failed: {e}")))
                    })
                }));
            }
        }
        if peer.greeted
            && dirty
            && rendering.is_none()
            && pending.is_none()
            && in_flight < max_in_flight
            && turn.is_none()
        {
            // Join the line for a worker (or wait for the background permit); the state is taken
            // when the turn comes.
            turn = Some(Lane::for_session(flooded_at).turn(&state, true));
        }
        // Read while the read limit and the held changes leave room; otherwise wake when they do.
        let flooding = Lane::for_session(flooded_at) == Lane::Background;
        let reading = reads.ready() && (!flooding || flood_reads.ready()) && held.has_room();
        let reads_at = match flooding {
            true => reads.ready_at().max(flood_reads.ready_at()),
            false => reads.ready_at(),
        };
        let wake = match (reading, held.is_empty()) {
            (true, true) => None,
            (true, false) => Some(updates.ready_at()),
            (false, true) => Some(reads_at),
            (false, false) => Some(updates.ready_at().min(reads_at)),
        };
        // Biased, in this order: a finished render or encode moves on at once, and a message
        // already read off the socket is applied before the next render starts, so that control
        // messages sent together (an update and its backdrop) get one frame, not one each. The read
        // limit bounds how long messages can hold a render back.
        tokio::select! {
            biased;
            _ = shutdown.changed() => {
                // Let the frames in progress finish, then say why the session ends.
                if let Some(task) = rendering.take() {
                    let _ = task.await;
                }
                if let Some(task) = encoding.take() {
                    let _ = task.await;
                }
                let _ = socket.send(Message::Close(Some(axum::extract::ws::CloseFrame { code: 1001, reason: "server shutting down".into() }))).await;
                break;
            }
            result = async { rendering.as_mut().unwrap().await }, if rendering.is_some() => {
                rendering = None;
                cache_bytes = account_cache(&state, &session.cache, cache_bytes);
                match result {
                    Ok(Ok(p)) => pending = Some(p),
                    Ok(Err(e)) => {
                        let err = ApiError::from(e);
                        if send_error(&mut socket, err.code(), err.message().to_string(), Some(session.control_seq)).await.is_err() { break; }
                    }
                    Err(e) => { tracing::error!(error = %e, "render task failed"); }
                }
            }
            result = async { encoding.as_mut().unwrap().await }, if encoding.is_some() => {
                encoding = None;
                match result {
                    Ok(Ok(f)) => {
                        let t = &f.timings;
                        let header = FrameHeader {
                            frame: next_frame, control_seq: f.control_seq, width: f.width, height: f.height, format: f.format,
                            evaluate_us: t.evaluate.as_micros() as u32, rasterize_us: t.rasterize.as_micros() as u32, encode_us: t.encode.as_micros() as u32, lighting_us: t.lighting.as_micros() as u32,
                        };
                        let mut msg = header.encode().to_vec();
                        msg.extend_from_slice(&f.bytes);
                        next_frame += 1;
                        state.metrics.record_frame(t);
                        if socket.send(Message::Binary(msg.into())).await.is_err() { break; }
                    }
                    Ok(Err(e)) => {
                        let err = ApiError::from(e);
                        if send_error(&mut socket, err.code(), err.message().to_string(), Some(session.control_seq)).await.is_err() { break; }
                    }
                    Err(e) => { tracing::error!(error = %e, "encode task failed"); }
                }
            }
            msg = tokio::time::timeout(Duration::from_secs(300), socket.recv()), if reading => {
                let msg = match msg {
                    Err(_) => { let _ = send_error(&mut socket, "idle_timeout", "no message for 300 s".into(), None).await; break; }
                    Ok(None) | Ok(Some(Err(_))) => break,
                    Ok(Some(Ok(m))) => m,
                };
                let text = match msg {
                    Message::Text(t) => t,
                    Message::Close(_) => break,
                    Message::Binary(_) => { let _ = send_error(&mut socket, "binary_not_accepted", "control messages are JSON text".into(), None).await; continue; }
                    _ => continue,
                };
                reads.take(1.0);
                if flooding {
                    flood_reads.take(1.0);
                }
                if text.len() > state.limits.max_body_bytes {
                    let _ = send_error(&mut socket, "message_too_large", format!("{} bytes exceed {}", text.len(), state.limits.max_body_bytes), None).await;
                    continue;
                }
                let control = match ControlMessage::parse(&text) {
                    Ok(c) => c,
                    Err(e) => { let _ = send_error(&mut socket, if e.is_syntax() || e.is_eof() { "invalid_json" } else { "invalid_message" }, e.to_string(), None).await; continue; }
                };
                let changes_frame = !matches!(control, ControlMessage::Ack { .. } | ControlMessage::Hello { .. });
                if changes_frame {
                    if let Err((code, message, seq)) = precheck(&control, &peer, &state, &scene) {
                        if send_error(&mut socket, &code, message, seq).await.is_err() { break; }
                        continue;
                    }
                    if flood.ready() {
                        flood.take(1.0);
                    } else {
                        flooded_at = Some(std::time::Instant::now());
                    }
                    if !held.is_empty() || !updates.ready() {
                        // Over the update limit: held, and applied with what follows it.
                        state.metrics.deferred_updates.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        held.push(control);
                        continue;
                    }
                    updates.take(1.0);
                }
                let handling = std::time::Instant::now();
                let handled = handle(control, &mut peer, &mut session, &state, &id, &scene).await;
                // While a message holds the session up (a material's first use takes half a
                // second), what the client sends waits in the socket and then arrives at once: it
                // was sent at the client's pace, not in a burst. The flood bucket gets back what
                // its rate allows over that time beyond this message's own token, so a steady
                // client does not read as a flood, and no message earns more than it spends.
                if changes_frame {
                    flood.credit((rate * handling.elapsed().as_secs_f64() - 1.0).max(0.0));
                }
                match handled {
                    Ok(reply) => {
                        if let Some(reply) = reply {
                            if send_json(&mut socket, &reply).await.is_err() { break; }
                        }
                        if changes_frame {
                            if dirty {
                                // The previous update never got a frame of its own: coalesced.
                                state.metrics.dropped_frames.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                            }
                            dirty = true;
                        }
                    }
                    Err((code, message, seq)) => {
                        let fatal = matches!(code.as_str(), "unauthorized" | "forbidden" | "too_many_sessions");
                        if send_error(&mut socket, &code, message, seq).await.is_err() || fatal {
                            if fatal {
                                let _ = socket.send(Message::Close(Some(axum::extract::ws::CloseFrame { code: 1008, reason: code.into() }))).await;
                            }
                            break;
                        }
                    }
                }
            }
            permit = async { turn.as_mut().unwrap().await }, if turn.is_some() => {
                turn = None;
                // `None`: the pool is closed, the server is going down.
                if let Some((permit, lane)) = permit {
                    dirty = false;
                    if lane == Lane::Background {
                        state.metrics.background_frames.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    }
                    let (st, sc, snapshot) = (state.clone(), scene.clone(), session.clone());
                    session.lighting_time = Duration::ZERO;
                    rendering = Some(tokio::task::spawn_blocking(move || {
                        let _permit = permit;
                        lane.run(&st, || {
                            render_snapshot(&sc, &snapshot, &st.environments, &st.limits.frame())
                        })
                    }));
                }
            }
            _ = tokio::time::sleep_until(wake.unwrap_or_else(std::time::Instant::now).into()), if wake.is_some() => {}
        }
    }
    state
        .metrics
        .session_cache_bytes
        .fetch_sub(cache_bytes, std::sync::atomic::Ordering::Relaxed);
    state.sessions_changed(-1);
    if let (Some(auth), Some(name)) = (&state.auth, &peer.key) {
        auth.close_session(name);
    }
}

/// Tells /metrics what `cache` holds now, given what it was last told (`told`); returns the
/// new figure.
fn account_cache(state: &AppState, cache: &FrameCache, told: i64) -> i64 {
    let now = cache.bytes() as i64;
    state
        .metrics
        .session_cache_bytes
        .fetch_add(now - told, std::sync::atomic::Ordering::Relaxed);
    now
}

/// How many terms `lighting` has after `changes` (no index twice; an all-zero change removes its
/// term).
fn terms_after(lighting: &BTreeMap<u32, [f32; 3]>, changes: &[LightingTerm]) -> usize {
    changes.iter().fold(lighting.len(), |n, t| {
        match (lighting.contains_key(&t.index), t.rgb == [0.0; 3]) {
            (true, true) => n - 1,
            (false, false) => n + 1,
            _ => n,
        }
    })
}

/// Applies `changes` to `lighting`: an all-zero change removes its term, any other sets it.
fn apply_changes(lighting: &mut BTreeMap<u32, [f32; 3]>, changes: &[LightingTerm]) {
    for t in changes {
        if t.rgb == [0.0; 3] {
            lighting.remove(&t.index);
        } else {
            lighting.insert(t.index, t.rgb);
        }
    }
}

fn render_snapshot(
    scene: &LoadedScene,
    s: &SessionState,
    environments: &EnvironmentLibrary,
    limits: &FrameLimits,
) -> Result<RenderedPixels, RenderError> {
    let mut timings = Timings::default();
    let lighting = if s.frame_needs_haar() {
        s.sparse()
    } else {
        SparseLighting {
            resolution: s.resolution,
            terms: Vec::new(),
        }
    };
    let start = std::time::Instant::now();
    let backdrop = resolve_backdrop(&s.output, s.environment.as_ref(), &lighting, environments)?;
    timings.lighting = s.lighting_time + start.elapsed();
    let mode = s.mode.with_sh_lighting(s.sh_lighting.clone());
    let pixels = render_pixels(
        scene,
        &mode,
        &lighting,
        s.view.as_ref(),
        &s.output,
        &backdrop,
        limits,
        Some(&s.cache),
        &mut timings,
    )?;
    Ok(RenderedPixels {
        pixels,
        timings,
        control_seq: s.control_seq,
        output: s.output,
    })
}

fn encode_pixels(p: RenderedPixels) -> Result<EncodedFrame, RenderError> {
    let start = std::time::Instant::now();
    let bytes = p.pixels.encode(&p.output)?;
    let mut timings = p.timings;
    timings.encode = start.elapsed();
    let (width, height) = p.pixels.size();
    Ok(EncodedFrame {
        bytes,
        width,
        height,
        timings,
        control_seq: p.control_seq,
        format: p.output.format,
    })
}

type HandleError = (String, String, Option<u32>);

/// The checks of a state change that need no session state and cost little, made when it
/// arrives, so that a change the update limit holds back still gets its error at once: the
/// hello comes first, a lighting delta is valid as a message of its own, a view names a camera
/// the scene has, an output is one the server encodes. [`handle`] makes the rest when it applies
/// the change. Every state change passes here before [`handle`], held or not, so `handle` does
/// not repeat these checks.
fn precheck(
    msg: &ControlMessage,
    peer: &Peer,
    state: &AppState,
    scene: &LoadedScene,
) -> Result<(), HandleError> {
    if !peer.greeted {
        return Err(("hello_required".into(), "send hello first".into(), None));
    }
    match msg {
        ControlMessage::UpdateLighting {
            seq,
            resolution,
            changes,
            backdrop,
        } => {
            SparseLighting {
                resolution: *resolution,
                terms: changes.clone(),
            }
            .validate_for(scene.file.meta.resolution)
            .map_err(|e| error_of(RenderError::Lighting(e.into()), *seq))?;
            match backdrop {
                Some(b) => validate_backdrop(b, &state.environments).map_err(|e| error_of(e, *seq)),
                None => Ok(()),
            }
        }
        ControlMessage::SetView { seq, view } => {
            crate::render::resolve_camera(&scene.file, Some(view), state.limits.max_image_side)
                .map(|_| ())
                .map_err(|e| error_of(e, *seq))
        }
        ControlMessage::SetOutput { seq, output } => {
            validate_output(output).map_err(|e| error_of(e, *seq))
        }
        ControlMessage::SetBackdrop {
            seq,
            backdrop: Some(b),
        } => validate_backdrop(b, &state.environments).map_err(|e| error_of(e, *seq)),
        _ => Ok(()),
    }
}

async fn handle(
    msg: ControlMessage,
    peer: &mut Peer,
    session: &mut SessionState,
    state: &Arc<AppState>,
    id: &str,
    scene: &Arc<LoadedScene>,
) -> Result<Option<ServerMessage>, HandleError> {
    if !peer.greeted && !matches!(msg, ControlMessage::Hello { .. }) {
        return Err(("hello_required".into(), "send hello first".into(), None));
    }
    match msg {
        ControlMessage::Hello {
            protocol_version,
            token,
        } => {
            if peer.greeted {
                return Err((
                    "already_greeted".into(),
                    "hello was already received".into(),
                    None,
                ));
            }
            if protocol_version != PROTOCOL_VERSION {
                return Err((
                    "protocol_version".into(),
                    format!("server speaks protocol {PROTOCOL_VERSION}, client {protocol_version}"),
                    None,
                ));
            }
            if let Some(auth) = &state.auth {
                let deny = |e: AuthError| {
                    let api = ApiError::from(e);
                    (api.code().to_string(), api.message().to_string(), None)
                };
                let name = auth
                    .authorize(token.as_deref(), Scope::Render, Some(id))
                    .map_err(deny)?;
                auth.open_session(&name).map_err(deny)?;
                peer.key = Some(name);
            }
            peer.greeted = true;
            Ok(Some(ServerMessage::Welcome {
                scene: Box::new(state.info(id, scene)),
                max_in_flight: state.limits.max_in_flight.max(1),
            }))
        }
        ControlMessage::SetLighting { seq, lighting } => {
            let named = NamedEnvironment::of(&lighting);
            let (st, sc) = (state.clone(), scene.clone());
            let start = std::time::Instant::now();
            // SH coefficients for a scene with the SH mode: their Haar form waits for a frame
            // that needs it (`HaarOfSh`).
            let deferred = match (&lighting, &scene.sh) {
                (LightingSpec::Sh { lighting, backdrop }, Some(_)) => {
                    lighting.validate().map_err(|e| error_of(e.into(), seq))?;
                    if let Some(b) = backdrop {
                        validate_backdrop(b, &state.environments).map_err(|e| error_of(e, seq))?;
                    }
                    Some(HaarOfSh::new(lighting, scene.file.transport.layout))
                }
                _ => None,
            };
            let resolved = tokio::task::spawn_blocking(move || {
                let haar = match deferred {
                    Some(_) => None,
                    None => Some(resolve_lighting(&sc.file, &lighting, &st.environments)?),
                };
                let sh = resolve_sh_lighting(&sc, &lighting, &st.environments)?;
                Ok::<_, RenderError>((haar, sh, deferred))
            })
            .await
            .map_err(|e| ("internal".to_string(), e.to_string(), Some(seq)))?
            .map_err(|e| error_of(e, seq))?;
            let (resolved, sh, deferred) = resolved;
            if let Some(resolved) = &resolved {
                resolved
                    .validate_for(scene.file.meta.resolution)
                    .map_err(|e| error_of(RenderError::Lighting(e.into()), seq))?;
            }
            session.lighting = resolved
                .map(|r| r.terms.iter().map(|t| (t.index, t.rgb)).collect())
                .unwrap_or_default();
            session.haar_of_sh = deferred;
            session.environment = named;
            session.sh_lighting = sh;
            session.lighting_time += start.elapsed();
            session.control_seq = seq;
            Ok(None)
        }
        ControlMessage::UpdateLighting {
            seq,
            changes,
            backdrop,
            ..
        } => {
            // `precheck` validated the delta as a message of its own (resolution, range,
            // finiteness, duplicates); what is left is the whole lighting's size, counted before
            // anything changes, so that a refused delta leaves the lighting as it was. The
            // lighting is edited in place: copying and dropping it for every message was about 2%
            // of the server's CPU under 128 sessions editing 30 times a second (2026-12-25).
            let haar_of_sh = match session.haar_of_sh.clone() {
                Some(h) => Some(
                    tokio::task::spawn_blocking(move || h.get().clone())
                        .await
                        .map_err(|e| ("internal".to_string(), e.to_string(), Some(seq)))?,
                ),
                None => None,
            };
            let count = terms_after(haar_of_sh.as_ref().unwrap_or(&session.lighting), &changes);
            if count > protocol::lighting::MAX_LIGHTING_TERMS {
                return Err(error_of(
                    RenderError::Lighting(
                        protocol::LightingError::TooManyTerms {
                            count,
                            max: protocol::lighting::MAX_LIGHTING_TERMS,
                        }
                        .into(),
                    ),
                    seq,
                ));
            }
            if let Some(haar) = haar_of_sh {
                session.lighting = haar;
                session.haar_of_sh = None;
            }
            apply_changes(&mut session.lighting, &changes);
            if let Some(b) = backdrop {
                // `precheck` validated it, as `set_backdrop`'s.
                session.environment = Some(NamedEnvironment {
                    name: b.name,
                    rotation_deg: b.rotation_deg,
                    exposure_ev: b.exposure_ev,
                });
            }
            session.sh_lighting = None;
            session.control_seq = seq;
            Ok(None)
        }
        ControlMessage::SetView { seq, view } => {
            // `precheck` resolved the camera.
            session.view = Some(view);
            session.control_seq = seq;
            Ok(None)
        }
        ControlMessage::SetOutput { seq, output } => {
            // `precheck` validated the output.
            session.output = output;
            session.control_seq = seq;
            Ok(None)
        }
        ControlMessage::SetBackdrop { seq, backdrop } => {
            // `precheck` validated the parameters and found the environment; loading its map (the
            // first use of a bundled one reads its file) is the frame's.
            session.environment = backdrop.map(|b| NamedEnvironment {
                name: b.name,
                rotation_deg: b.rotation_deg,
                exposure_ev: b.exposure_ev,
            });
            session.control_seq = seq;
            Ok(None)
        }
        ControlMessage::SetMaterial { seq, material } => {
            // Materials apply to the session's mode; the wavelet mode refuses them.
            let mode = resolve_mode(
                state,
                scene,
                &session.mode,
                &session.mode_name,
                Some(&material),
                seq,
            )
            .await?;
            session.mode = mode;
            session.material = Some(material);
            session.control_seq = seq;
            Ok(None)
        }
        ControlMessage::SetMode { seq, mode: name } => {
            // A mode without swappable materials drops the overrides; the triple mode keeps them.
            let material = if name == crate::render::WAVELET {
                None
            } else {
                session.material.clone()
            };
            let mode =
                resolve_mode(state, scene, &session.mode, &name, material.as_ref(), seq).await?;
            session.mode = mode;
            session.mode_name = name;
            session.material = material;
            session.control_seq = seq;
            Ok(None)
        }
        ControlMessage::Ack { frame } => {
            peer.acked = Some(peer.acked.map_or(frame, |a| a.max(frame)));
            Ok(None)
        }
    }
}

/// The mode `name` with `material`, resolved on a blocking thread (the first use of a BRDF family
/// reads or builds its tables); the session's triple-product cache carries over when the mode was
/// already the triple mode.
async fn resolve_mode(
    state: &Arc<AppState>,
    scene: &Arc<LoadedScene>,
    current: &FrameMode,
    name: &str,
    material: Option<&serde_json::Value>,
    seq: u32,
) -> Result<FrameMode, HandleError> {
    let cache = match current {
        FrameMode::Triple { cache, .. } => Some(cache.clone()),
        FrameMode::Wavelet | FrameMode::Sh { .. } | FrameMode::InOut { .. } => None,
    };
    let (st, sc, name, material) = (
        state.clone(),
        scene.clone(),
        name.to_string(),
        material.cloned(),
    );
    tokio::task::spawn_blocking(move || {
        sc.frame_mode(Some(&name), material.as_ref(), &st.families, cache)
    })
    .await
    .map_err(|e| ("internal".to_string(), e.to_string(), Some(seq)))?
    .map_err(|e| error_of(e, seq))
}

fn error_of(e: RenderError, seq: u32) -> HandleError {
    let api = ApiError::from(e);
    (api.code().to_string(), api.message().to_string(), Some(seq))
}

async fn send_json(socket: &mut WebSocket, msg: &ServerMessage) -> Result<(), axum::Error> {
    socket
        .send(Message::Text(serde_json::to_string(msg).unwrap().into()))
        .await
}

async fn send_error(
    socket: &mut WebSocket,
    code: &str,
    message: String,
    seq: Option<u32>,
) -> Result<(), axum::Error> {
    send_json(
        socket,
        &ServerMessage::Error {
            code: code.to_string(),
            message,
            seq,
        },
    )
    .await
}
