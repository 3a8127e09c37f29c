//! The HTTP API (axum): scenes, rendering, health and metrics. Versioned under `/v1`; every error is
//! JSON `{code, message, details}` with a stable `code`.
//!
//! Rendering runs on tokio's blocking pool behind a semaphore sized to the cores, never on the async
//! workers; a request that cannot get a worker in time waits, it is never dropped silently.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, RwLock};
use std::time::{Duration, Instant};

use axum::body::{Body, Bytes, HttpBody};
use axum::extract::ws::rejection::WebSocketUpgradeRejection;
use axum::extract::ws::WebSocketUpgrade;
use axum::extract::{FromRequest, Path as UrlPath, Request, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::{delete, get, post};
use axum::{Json, Router};
use protocol::api::{ErrorBody, RenderRequest, SceneInfo};
use scenes::transport::{ReceiverKind, TransportFile};
use tokio::sync::Semaphore;

use crate::auth::{bearer, Auth, AuthError, Scope};
use crate::gpu::GpuContext;
use crate::render::{render_encoded, EnvironmentLibrary, LoadedScene, RenderError};

/// Configurable limits, each answered with its own error.
#[derive(Clone, Copy, Debug)]
pub struct Limits {
    /// Largest request body, bytes.
    pub max_body_bytes: usize,
    /// Concurrent renders (the worker pool).
    pub render_workers: usize,
    /// Frames a WebSocket session sends ahead of the client's acks.
    pub max_in_flight: u32,
    /// Largest environment upload, bytes.
    pub max_upload_bytes: usize,
    /// Uploaded environments kept at once.
    pub max_uploads: usize,
    /// Control messages a WebSocket session may send per second (sustained; bursts of twice that).
    pub max_messages_per_second: u32,
    /// Lighting terms one frame may use.
    pub max_terms: usize,
    /// Largest image side, pixels.
    pub max_image_side: u32,
    /// Time a request's head, and then its body, may each take to arrive. A head that takes longer
    /// (or an idle keep-alive connection) is closed; a body gets 408 `body_timeout`.
    pub read_timeout: Duration,
}

impl Limits {
    /// The per-frame part.
    pub fn frame(&self) -> crate::render::FrameLimits {
        crate::render::FrameLimits {
            max_terms: self.max_terms,
            max_image_side: self.max_image_side,
        }
    }
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_body_bytes: 1 << 20,
            render_workers: std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(2),
            max_in_flight: 2,
            max_upload_bytes: 64 << 20,
            max_uploads: 64,
            max_messages_per_second: 100,
            max_terms: protocol::lighting::MAX_LIGHTING_TERMS,
            max_image_side: protocol::api::MAX_IMAGE_SIDE,
            read_timeout: Duration::from_secs(30),
        }
    }
}

/// Counters for `/metrics`.
#[derive(Debug, Default)]
pub struct Metrics {
    requests: AtomicU64,
    errors: AtomicU64,
    pub(crate) frames: AtomicU64,
    pub(crate) dropped_frames: AtomicU64,
    gpu_frames: AtomicU64,
    gpu_fallbacks: AtomicU64,
    gpu_coefficients_uploaded: AtomicU64,
    sessions: std::sync::atomic::AtomicI64,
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

/// Everything the handlers share.
pub struct AppState {
    /// Loaded scenes by id.
    pub scenes: RwLock<BTreeMap<String, Arc<LoadedScene>>>,
    /// The GPU scenes are uploaded to; `None` serves everything from the CPU.
    pub gpu: Option<Arc<GpuContext>>,
    /// Environments requests may name.
    pub environments: EnvironmentLibrary,
    /// Limits.
    pub limits: Limits,
    pub(crate) workers: Semaphore,
    pub(crate) metrics: Metrics,
    /// API keys; `None` accepts every request (loopback only).
    pub auth: Option<Auth>,
    /// Origins WebSocket clients may connect from; empty allows only localhost origins.
    pub allowed_origins: Vec<String>,
    /// Directory the admin API loads transport files from.
    pub scenes_dir: Option<std::path::PathBuf>,
    /// Becomes `true` when the server starts shutting down.
    pub(crate) shutdown: tokio::sync::watch::Sender<bool>,
}

impl AppState {
    /// State with no scenes.
    pub fn new(environments: EnvironmentLibrary, limits: Limits) -> Self {
        Self {
            scenes: RwLock::default(),
            gpu: None,
            environments,
            limits,
            workers: Semaphore::new(limits.render_workers.max(1)),
            metrics: Metrics::default(),
            auth: None,
            allowed_origins: Vec::new(),
            scenes_dir: None,
            shutdown: tokio::sync::watch::Sender::new(false),
        }
    }

    /// Checks the request's bearer token for `scope` (and `scene`) when keys are configured.
    pub(crate) fn authorize(
        &self,
        headers: &HeaderMap,
        scope: Scope,
        scene: Option<&str>,
    ) -> Result<(), ApiError> {
        let Some(auth) = &self.auth else {
            return Ok(());
        };
        let token = bearer(
            headers
                .get(header::AUTHORIZATION)
                .and_then(|v| v.to_str().ok()),
        );
        auth.authorize(token, scope, scene)
            .map(|_| ())
            .map_err(ApiError::from)
    }

    /// Whether a WebSocket `Origin` header is acceptable.
    fn origin_allowed(&self, origin: Option<&str>) -> bool {
        let Some(origin) = origin else { return true };
        if !self.allowed_origins.is_empty() {
            return self.allowed_origins.iter().any(|o| o == origin);
        }
        let host = origin
            .strip_prefix("http://")
            .or_else(|| origin.strip_prefix("https://"))
            .unwrap_or("");
        let host = host.rsplit_once(':').map_or(host, |(h, port)| {
            if port.chars().all(|c| c.is_ascii_digit()) {
                h
            } else {
                host
            }
        });
        matches!(host, "localhost" | "127.0.0.1" | "[::1]")
    }

    /// Loads every `.rlt` file in `dir` (id = file stem). Bad files are reported and skipped; returns
    /// the `(file, error)` pairs that failed.
    pub fn load_dir(&self, dir: &Path) -> std::io::Result<Vec<(String, String)>> {
        let mut failed = Vec::new();
        let mut entries: Vec<_> = std::fs::read_dir(dir)?
            .filter_map(|e| e.ok())
            .map(|e| e.path())
            .collect();
        entries.sort();
        for p in entries {
            if p.extension().and_then(|e| e.to_str()) != Some("rlt") {
                continue;
            }
            let Some(id) = p.file_stem().and_then(|s| s.to_str()).map(str::to_string) else {
                continue;
            };
            match TransportFile::read(&p) {
                Ok(f) => {
                    tracing::info!(scene = %id, receivers = f.meta.receivers, mb = f.transport_bytes() as f64 / 1e6, "loaded scene");
                    self.insert_scene(&id, f);
                }
                Err(e) => {
                    tracing::error!(file = %p.display(), error = %e, "skipping unreadable transport file");
                    failed.push((p.display().to_string(), e.to_string()));
                }
            }
        }
        Ok(failed)
    }

    /// Adds (or replaces) scene `id`, on the GPU when the server has one and the scene fits.
    /// Blocking: the upload copies the whole transport.
    pub fn insert_scene(&self, id: &str, file: TransportFile) -> Arc<LoadedScene> {
        let scene = Arc::new(LoadedScene::place(file, self.gpu.as_ref()));
        self.scenes
            .write()
            .unwrap()
            .insert(id.to_string(), scene.clone());
        scene
    }

    pub(crate) fn sessions_changed(&self, by: i64) {
        self.metrics.sessions.fetch_add(by, Ordering::Relaxed);
    }

    fn scene(&self, id: &str) -> Result<Arc<LoadedScene>, ApiError> {
        self.scenes.read().unwrap().get(id).cloned().ok_or_else(|| {
            ApiError::new(
                StatusCode::NOT_FOUND,
                "unknown_scene",
                format!("no scene {id:?}"),
            )
        })
    }

    pub(crate) fn info(&self, id: &str, scene: &LoadedScene) -> SceneInfo {
        let f = &scene.file;
        SceneInfo {
            id: id.to_string(),
            name: f.meta.scene.clone(),
            receiver_kind: match f.meta.receiver_kind {
                ReceiverKind::Vertices => "vertices",
                ReceiverKind::Pixels => "pixels",
            }
            .to_string(),
            receivers: f.meta.receivers,
            basis_resolution: f.meta.resolution,
            modes: vec!["wavelet".into()],
            materials: f
                .meta
                .materials
                .iter()
                .map(|(k, m)| (k.clone(), serde_json::to_value(m).unwrap_or_default()))
                .collect(),
            cameras: f.meta.cameras.clone(),
            default_camera: f.meta.default_camera.clone(),
            environments: self.environments.names(),
            default_environment: f.meta.default_environment.clone(),
            transport_bytes: f.transport_bytes() as u64,
            backend: scene.backend().to_string(),
            gpu_bytes: scene.gpu.as_ref().map_or(0, |g| g.reserved_bytes()),
            backend_note: scene.backend_note(),
        }
    }
}

/// An API error: status plus the JSON body.
#[derive(Debug)]
pub struct ApiError {
    status: StatusCode,
    body: ErrorBody,
}

impl ApiError {
    /// The stable error code.
    pub fn code(&self) -> &str {
        &self.body.code
    }

    /// The message.
    pub fn message(&self) -> &str {
        &self.body.message
    }

    fn new(status: StatusCode, code: &str, message: impl Into<String>) -> Self {
        Self {
            status,
            body: ErrorBody {
                code: code.into(),
                message: message.into(),
                details: serde_json::Value::Null,
            },
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        (self.status, Json(self.body)).into_response()
    }
}

impl From<AuthError> for ApiError {
    fn from(e: AuthError) -> Self {
        let (status, code) = match e {
            AuthError::Unauthorized => (StatusCode::UNAUTHORIZED, "unauthorized"),
            AuthError::Forbidden(_) => (StatusCode::FORBIDDEN, "forbidden"),
            AuthError::TooManySessions { .. } => {
                (StatusCode::TOO_MANY_REQUESTS, "too_many_sessions")
            }
        };
        ApiError::new(status, code, e.to_string())
    }
}

impl From<RenderError> for ApiError {
    fn from(e: RenderError) -> Self {
        use crate::evaluate::RelightError;
        let (status, code) = match &e {
            RenderError::UnknownEnvironment(_) => (StatusCode::NOT_FOUND, "unknown_environment"),
            RenderError::ImageTooLarge { .. } => {
                (StatusCode::UNPROCESSABLE_ENTITY, "image_too_large")
            }
            RenderError::UnsupportedForMode(_) => {
                (StatusCode::UNPROCESSABLE_ENTITY, "unsupported_for_mode")
            }
            RenderError::EnvironmentUnavailable { .. } => {
                (StatusCode::INTERNAL_SERVER_ERROR, "environment_unavailable")
            }
            RenderError::InvalidEnvironmentParameters(_) => (
                StatusCode::UNPROCESSABLE_ENTITY,
                "invalid_environment_parameters",
            ),
            RenderError::UnknownCamera(_) => (StatusCode::NOT_FOUND, "unknown_camera"),
            RenderError::InvalidView(_) => (StatusCode::UNPROCESSABLE_ENTITY, "invalid_view"),
            RenderError::Lighting(RelightError::Lighting(l)) => {
                (StatusCode::UNPROCESSABLE_ENTITY, lighting_code(l))
            }
            RenderError::Lighting(RelightError::Tints { .. } | RelightError::Matrices(_)) => {
                (StatusCode::INTERNAL_SERVER_ERROR, "corrupt_scene")
            }
            RenderError::InvalidOutput(_) => (StatusCode::UNPROCESSABLE_ENTITY, "invalid_output"),
            RenderError::Encode(_) => (StatusCode::INTERNAL_SERVER_ERROR, "encode_failed"),
        };
        ApiError::new(status, code, e.to_string())
    }
}

fn lighting_code(e: &protocol::LightingError) -> &'static str {
    use protocol::LightingError::*;
    match e {
        UnsupportedResolution(_) => "unsupported_resolution",
        ResolutionMismatch { .. } => "resolution_mismatch",
        TooManyTerms { .. } => "too_many_terms",
        IndexOutOfRange { .. } => "index_out_of_range",
        NonFinite { .. } => "non_finite_value",
        DuplicateIndex { .. } => "duplicate_index",
    }
}

/// The OpenAPI document, generated from the handlers' annotations and the wire types.
#[derive(utoipa::OpenApi)]
#[openapi(
    info(
        title = "Relight",
        description = "All-frequency relighting as a service. Errors are JSON {code, message, details}; with API keys configured, send Authorization: Bearer <key>."
    ),
    paths(
        healthz,
        readyz,
        metrics,
        list_scenes,
        get_scene,
        render,
        render_batch,
        stream,
        list_environments,
        upload_environment,
        environment_coefficients,
        admin_load_scene,
        admin_unload_scene
    ),
    components(schemas(
        RenderRequest,
        SceneInfo,
        ErrorBody,
        protocol::SparseLighting,
        protocol::api::BatchRequest,
        protocol::api::BatchItem
    ))
)]
pub struct ApiDoc;

async fn openapi() -> Json<utoipa::openapi::OpenApi> {
    Json(<ApiDoc as utoipa::OpenApi>::openapi())
}

/// The router over `state`.
pub fn router(state: Arc<AppState>) -> Router {
    Router::new()
        .route("/healthz", get(healthz))
        .route("/readyz", get(readyz))
        .route("/metrics", get(metrics))
        .route("/v1/openapi.json", get(openapi))
        .route("/v1/scenes", get(list_scenes))
        .route("/v1/scenes/{id}", get(get_scene))
        .route("/v1/scenes/{id}/render", post(render))
        .route("/v1/scenes/{id}/render-batch", post(render_batch))
        .route("/v1/scenes/{id}/stream", get(stream))
        .route(
            "/v1/environments",
            get(list_environments).post(upload_environment),
        )
        .route(
            "/v1/environments/{id}/coefficients",
            get(environment_coefficients),
        )
        .route("/v1/admin/scenes", post(admin_load_scene))
        .route("/v1/admin/scenes/{id}", delete(admin_unload_scene))
        .fallback(|| async {
            ApiError::new(StatusCode::NOT_FOUND, "not_found", "no such endpoint")
        })
        // One structured log span per request: method, path, status, latency.
        .layer(
            tower_http::trace::TraceLayer::new_for_http()
                .make_span_with(
                    tower_http::trace::DefaultMakeSpan::new().level(tracing::Level::INFO),
                )
                .on_response(
                    tower_http::trace::DefaultOnResponse::new().level(tracing::Level::INFO),
                ),
        )
        .with_state(state)
}

#[utoipa::path(get, path = "/healthz", responses((status = 200, description = "the process serves requests", content_type = "text/plain")))]
async fn healthz() -> &'static str {
    "ok"
}

#[utoipa::path(get, path = "/readyz", responses((status = 200, description = "at least one scene is loaded"), (status = 503, description = "no scene is loaded", body = ErrorBody)))]
async fn readyz(State(s): State<Arc<AppState>>) -> Response {
    let n = s.scenes.read().unwrap().len();
    if n > 0 {
        Json(serde_json::json!({ "scenes": n })).into_response()
    } else {
        ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "no_scenes",
            "no scene is loaded",
        )
        .into_response()
    }
}

#[utoipa::path(get, path = "/v1/scenes", responses((status = 200, description = "the scenes this key may use", body = Vec<SceneInfo>), (status = 401, description = "missing or unknown API key", body = ErrorBody), (status = 403, description = "the key lacks the scope or scene", body = ErrorBody)))]
async fn list_scenes(
    State(s): State<Arc<AppState>>,
    headers: HeaderMap,
) -> Result<Json<Vec<SceneInfo>>, ApiError> {
    s.metrics.requests.fetch_add(1, Ordering::Relaxed);
    s.authorize(&headers, Scope::Render, None)?;
    let scenes = s
        .scenes
        .read()
        .unwrap()
        .iter()
        .map(|(id, f)| (id.clone(), f.clone()))
        .collect::<Vec<_>>();
    // A key limited to some scenes sees only those.
    Ok(Json(
        scenes
            .iter()
            .filter(|(id, _)| s.authorize(&headers, Scope::Render, Some(id)).is_ok())
            .map(|(id, f)| s.info(id, f))
            .collect(),
    ))
}

#[utoipa::path(get, path = "/v1/scenes/{id}", params(("id" = String, Path, description = "scene id")), responses((status = 200, body = SceneInfo), (status = 404, description = "unknown_scene", body = ErrorBody), (status = 401, description = "missing or unknown API key", body = ErrorBody), (status = 403, description = "the key lacks the scope or scene", body = ErrorBody)))]
async fn get_scene(
    State(s): State<Arc<AppState>>,
    UrlPath(id): UrlPath<String>,
    headers: HeaderMap,
) -> Result<Json<SceneInfo>, ApiError> {
    s.metrics.requests.fetch_add(1, Ordering::Relaxed);
    s.authorize(&headers, Scope::Render, Some(&id))?;
    let f = s.scene(&id)?;
    Ok(Json(s.info(&id, &f)))
}

/// How much more than its limit a body may send, and for how long, before its 413 goes out.
///
/// An HTTP/1.1 client sends its whole body before it reads the response. A server that answers
/// and closes its socket with bytes still unread makes the kernel reset the connection, and the
/// client sees a broken pipe instead of the 413. So the rest of an oversized body is read and
/// discarded, within these bounds; a body that declares more (`Content-Length`) is refused at once.
const DRAIN_BYTES: u64 = 64 << 20;
const DRAIN_TIME: Duration = Duration::from_secs(10);

/// Reads `body` whole if it holds at most `limit` bytes and arrives within `time`; otherwise
/// answers 413 with `code`, after discarding the rest as [`DRAIN_BYTES`] describes, or 408
/// `body_timeout`.
async fn read_limited(
    body: Body,
    limit: usize,
    code: &str,
    time: Duration,
) -> Result<Bytes, ApiError> {
    tokio::time::timeout(time, read_within(body, limit, code))
        .await
        .unwrap_or_else(|_| {
            Err(ApiError::new(
                StatusCode::REQUEST_TIMEOUT,
                "body_timeout",
                format!(
                    "the request body did not arrive within {} s",
                    time.as_secs_f64()
                ),
            ))
        })
}

async fn read_within(body: Body, limit: usize, code: &str) -> Result<Bytes, ApiError> {
    use futures_util::StreamExt;
    let too_large = || {
        ApiError::new(
            StatusCode::PAYLOAD_TOO_LARGE,
            code,
            format!("this request's body is limited to {limit} bytes"),
        )
    };
    let declared = body.size_hint().lower();
    if declared > limit as u64 + DRAIN_BYTES {
        return Err(too_large());
    }
    // A declared length is a claim, not bytes: reserve at most 1 MiB for it up front.
    let mut bytes = Vec::with_capacity(declared.min(limit as u64).min(1 << 20) as usize);
    let mut chunks = body.into_data_stream();
    while let Some(chunk) = chunks.next().await {
        let chunk = chunk.map_err(|e| {
            ApiError::new(
                StatusCode::BAD_REQUEST,
                "bad_body",
                format!("reading the request body: {e}"),
            )
        })?;
        if bytes.len() + chunk.len() > limit {
            let mut read = (bytes.len() + chunk.len()) as u64;
            let _ = tokio::time::timeout(DRAIN_TIME, async {
                while read <= limit as u64 + DRAIN_BYTES {
                    match chunks.next().await {
                        Some(Ok(chunk)) => read += chunk.len() as u64,
                        _ => break,
                    }
                }
            })
            .await;
            return Err(too_large());
        }
        bytes.extend_from_slice(&chunk);
    }
    Ok(bytes.into())
}

/// A request body read by [`read_limited`] before the handler runs: an environment upload
/// (`UPLOAD`) within [`Limits::max_upload_bytes`], over it 413 `upload_too_large`; any other body
/// within [`Limits::max_body_bytes`], over it 413 `body_too_large`.
struct LimitedBody<const UPLOAD: bool>(Bytes);

type RequestBody = LimitedBody<false>;
type UploadBody = LimitedBody<true>;

impl<const UPLOAD: bool> FromRequest<Arc<AppState>> for LimitedBody<UPLOAD> {
    type Rejection = ApiError;

    async fn from_request(req: Request, s: &Arc<AppState>) -> Result<Self, ApiError> {
        let (limit, code) = if UPLOAD {
            (s.limits.max_upload_bytes, "upload_too_large")
        } else {
            (s.limits.max_body_bytes, "body_too_large")
        };
        read_limited(req.into_body(), limit, code, s.limits.read_timeout)
            .await
            .map(Self)
    }
}

/// Parses a JSON body into `T`, with our error codes for every failure.
fn parse_json<T: serde::de::DeserializeOwned>(
    body: Result<RequestBody, ApiError>,
) -> Result<T, ApiError> {
    let LimitedBody(body) = body?;
    serde_json::from_slice(&body).map_err(|e| {
        let code = if e.is_syntax() || e.is_eof() {
            "invalid_json"
        } else {
            "invalid_request"
        };
        let mut err = ApiError::new(StatusCode::BAD_REQUEST, code, e.to_string());
        err.body.details = serde_json::json!({ "line": e.line(), "column": e.column() });
        err
    })
}

#[utoipa::path(post, path = "/v1/scenes/{id}/render", params(("id" = String, Path, description = "scene id")), request_body = RenderRequest, responses((status = 200, description = "the image (PNG, JPEG or EXR); x-relight-*-ms headers carry timings", content_type = "image/png"), (status = 400, description = "invalid_json, invalid_request", body = ErrorBody), (status = 404, description = "unknown_scene, unknown_environment, unknown_camera", body = ErrorBody), (status = 413, description = "body_too_large", body = ErrorBody), (status = 422, description = "invalid lighting, view or output", body = ErrorBody), (status = 401, description = "missing or unknown API key", body = ErrorBody), (status = 403, description = "the key lacks the scope or scene", body = ErrorBody), (status = 408, description = "body_timeout: the body did not arrive in time", body = ErrorBody)))]
async fn render(
    State(s): State<Arc<AppState>>,
    UrlPath(id): UrlPath<String>,
    headers: HeaderMap,
    body: Result<RequestBody, ApiError>,
) -> Response {
    s.metrics.requests.fetch_add(1, Ordering::Relaxed);
    let result = match s.authorize(&headers, Scope::Render, Some(&id)) {
        Ok(()) => render_inner(&s, &id, body).await,
        Err(e) => Err(e),
    };
    if result.is_err() {
        s.metrics.errors.fetch_add(1, Ordering::Relaxed);
    }
    result.into_response()
}

/// One finished render.
struct Rendered {
    bytes: Vec<u8>,
    width: u32,
    height: u32,
    format: protocol::api::ImageFormat,
    queued: std::time::Duration,
    timings: crate::render::Timings,
}

/// Renders one request on the worker pool and counts it.
async fn render_one(
    s: &Arc<AppState>,
    scene: Arc<LoadedScene>,
    req: RenderRequest,
) -> Result<Rendered, ApiError> {
    let start = Instant::now();
    let _permit = s.workers.acquire().await.map_err(|_| {
        ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "shutting_down",
            "the server is shutting down",
        )
    })?;
    let queued = start.elapsed();
    if req.material.is_some() {
        return Err(RenderError::UnsupportedForMode("the wavelet mode bakes materials into the transport; no material parameter can change at run time".into()).into());
    }
    let state = s.clone();
    let format = req.output.format;
    let frame = tokio::task::spawn_blocking(move || {
        render_encoded(
            &scene,
            &req.lighting,
            req.view.as_ref(),
            &req.output,
            &state.environments,
            &state.limits.frame(),
        )
    })
    .await
    .map_err(|e| {
        ApiError::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            "render_panicked",
            e.to_string(),
        )
    })??;
    s.metrics.record_frame(&frame.timings);
    Ok(Rendered {
        bytes: frame.bytes,
        width: frame.width,
        height: frame.height,
        format,
        queued,
        timings: frame.timings,
    })
}

async fn render_inner(
    s: &Arc<AppState>,
    id: &str,
    body: Result<RequestBody, ApiError>,
) -> Result<Response, ApiError> {
    let scene = s.scene(id)?;
    let req: RenderRequest = parse_json(body)?;
    let r = render_one(s, scene, req).await?;
    let ms = |d: std::time::Duration| {
        HeaderValue::from_str(&format!("{:.3}", d.as_secs_f64() * 1e3)).unwrap()
    };
    let mut resp = (
        StatusCode::OK,
        [(header::CONTENT_TYPE, r.format.mime())],
        r.bytes,
    )
        .into_response();
    let hm = resp.headers_mut();
    hm.insert("x-relight-queue-ms", ms(r.queued));
    hm.insert("x-relight-lighting-ms", ms(r.timings.lighting));
    hm.insert("x-relight-evaluate-ms", ms(r.timings.evaluate));
    hm.insert("x-relight-rasterize-ms", ms(r.timings.rasterize));
    hm.insert("x-relight-encode-ms", ms(r.timings.encode));
    hm.insert(
        "x-relight-size",
        HeaderValue::from_str(&format!("{}x{}", r.width, r.height)).unwrap(),
    );
    Ok(resp)
}

#[utoipa::path(post, path = "/v1/scenes/{id}/render-batch", params(("id" = String, Path, description = "scene id")), request_body = protocol::api::BatchRequest, responses((status = 200, description = "one BatchItem JSON per line, in the order the renders finish", content_type = "application/x-ndjson", body = protocol::api::BatchItem), (status = 422, description = "invalid_batch_size", body = ErrorBody), (status = 401, description = "missing or unknown API key", body = ErrorBody), (status = 403, description = "the key lacks the scope or scene", body = ErrorBody), (status = 413, description = "body_too_large", body = ErrorBody), (status = 408, description = "body_timeout: the body did not arrive in time", body = ErrorBody)))]
async fn render_batch(
    State(s): State<Arc<AppState>>,
    UrlPath(id): UrlPath<String>,
    headers: HeaderMap,
    body: Result<RequestBody, ApiError>,
) -> Result<Response, ApiError> {
    s.metrics.requests.fetch_add(1, Ordering::Relaxed);
    s.authorize(&headers, Scope::Render, Some(&id))?;
    let scene = s.scene(&id)?;
    let batch: protocol::api::BatchRequest = parse_json(body)?;
    if batch.requests.is_empty() || batch.requests.len() > protocol::api::MAX_BATCH {
        return Err(ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_batch_size",
            format!("a batch holds 1 to {} requests", protocol::api::MAX_BATCH),
        ));
    }
    let (tx, rx) =
        tokio::sync::mpsc::channel::<Result<Bytes, std::convert::Infallible>>(batch.requests.len());
    for (index, req) in batch.requests.into_iter().enumerate() {
        let (s, scene, tx) = (s.clone(), scene.clone(), tx.clone());
        tokio::spawn(async move {
            let item = match render_one(&s, scene, req).await {
                Ok(r) => protocol::api::BatchItem {
                    index,
                    status: 200,
                    content_type: Some(r.format.mime().into()),
                    width: r.width,
                    height: r.height,
                    image_base64: Some(base64::Engine::encode(
                        &base64::engine::general_purpose::STANDARD,
                        &r.bytes,
                    )),
                    error: None,
                },
                Err(e) => protocol::api::BatchItem {
                    index,
                    status: e.status.as_u16(),
                    content_type: None,
                    width: 0,
                    height: 0,
                    image_base64: None,
                    error: Some(e.body),
                },
            };
            let mut line = serde_json::to_vec(&item).expect("batch items serialize");
            line.push(b'\n');
            let _ = tx.send(Ok(Bytes::from(line))).await;
        });
    }
    drop(tx);
    let stream = futures_util::stream::unfold(rx, |mut rx| async move {
        rx.recv().await.map(|item| (item, rx))
    });
    Ok((
        [(header::CONTENT_TYPE, "application/x-ndjson")],
        axum::body::Body::from_stream(stream),
    )
        .into_response())
}

#[utoipa::path(get, path = "/v1/scenes/{id}/stream", params(("id" = String, Path, description = "scene id")), responses((status = 101, description = "WebSocket session; messages in protocol::stream"), (status = 403, description = "origin_not_allowed", body = ErrorBody), (status = 404, description = "unknown_scene", body = ErrorBody)))]
async fn stream(
    State(s): State<Arc<AppState>>,
    UrlPath(id): UrlPath<String>,
    headers: HeaderMap,
    ws: Result<WebSocketUpgrade, WebSocketUpgradeRejection>,
) -> Response {
    let origin = headers.get(header::ORIGIN).and_then(|v| v.to_str().ok());
    if !s.origin_allowed(origin) {
        return ApiError::new(
            StatusCode::FORBIDDEN,
            "origin_not_allowed",
            format!("origin {origin:?} is not allowed"),
        )
        .into_response();
    }
    let scene = match s.scene(&id) {
        Ok(scene) => scene,
        Err(e) => return e.into_response(),
    };
    // Scripts can authenticate before the upgrade (browsers cannot set headers and do it in hello):
    // then a full session quota is an HTTP 429 rather than an error message after the upgrade.
    if let (Some(auth), Some(token)) = (
        &s.auth,
        bearer(
            headers
                .get(header::AUTHORIZATION)
                .and_then(|v| v.to_str().ok()),
        ),
    ) {
        if let Err(e) = auth
            .authorize(Some(token), Scope::Render, Some(&id))
            .and_then(|name| auth.check_session_capacity(&name))
        {
            return ApiError::from(e).into_response();
        }
    }
    match ws {
        Ok(ws) => ws
            .max_message_size(s.limits.max_body_bytes)
            .on_upgrade(move |socket| crate::session::run(socket, s, id, scene)),
        Err(r) => {
            ApiError::new(r.status(), "websocket_upgrade_required", r.body_text()).into_response()
        }
    }
}

#[utoipa::path(get, path = "/v1/environments", responses((status = 200, description = "environment names", body = Vec<String>), (status = 401, description = "missing or unknown API key", body = ErrorBody), (status = 403, description = "the key lacks the scope or scene", body = ErrorBody)))]
async fn list_environments(
    State(s): State<Arc<AppState>>,
    headers: HeaderMap,
) -> Result<Json<Vec<String>>, ApiError> {
    s.authorize(&headers, Scope::Render, None)?;
    Ok(Json(s.environments.names()))
}

/// Reply to an environment upload.
#[derive(serde::Serialize)]
struct Uploaded {
    id: String,
    width: u32,
    height: u32,
    clamped_texels: usize,
}

#[utoipa::path(post, path = "/v1/environments", request_body(content = Vec<u8>, description = "an OpenEXR or Radiance HDR file", content_type = "application/octet-stream"), responses((status = 200, description = "id, size and clamped texel count of the upload"), (status = 400, description = "invalid_environment", body = ErrorBody), (status = 413, description = "upload_too_large", body = ErrorBody), (status = 415, description = "unsupported_format", body = ErrorBody), (status = 507, description = "too_many_environments", body = ErrorBody), (status = 401, description = "missing or unknown API key", body = ErrorBody), (status = 403, description = "the key lacks the scope or scene", body = ErrorBody), (status = 408, description = "body_timeout: the body did not arrive in time", body = ErrorBody)))]
async fn upload_environment(
    State(s): State<Arc<AppState>>,
    headers: HeaderMap,
    body: Result<UploadBody, ApiError>,
) -> Result<Json<Uploaded>, ApiError> {
    s.metrics.requests.fetch_add(1, Ordering::Relaxed);
    s.authorize(&headers, Scope::Upload, None)?;
    let LimitedBody(body) = body?;
    if scenes::environment::EnvironmentFormat::sniff(&body).is_none() {
        return Err(ApiError::new(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "unsupported_format",
            "environments must be OpenEXR or Radiance HDR files",
        ));
    }
    if s.environments.uploaded() >= s.limits.max_uploads {
        return Err(ApiError::new(
            StatusCode::INSUFFICIENT_STORAGE,
            "too_many_environments",
            format!(
                "the server keeps at most {} uploaded environments",
                s.limits.max_uploads
            ),
        ));
    }
    use sha2::Digest;
    let digest = sha2::Sha256::digest(&body);
    let id = format!(
        "upload-{}",
        digest
            .iter()
            .take(8)
            .map(|b| format!("{b:02x}"))
            .collect::<String>()
    );
    let name = id.clone();
    let loaded =
        tokio::task::spawn_blocking(move || scenes::environment::decode_environment(&body, &name))
            .await
            .map_err(|e| {
                ApiError::new(
                    StatusCode::INTERNAL_SERVER_ERROR,
                    "decode_panicked",
                    e.to_string(),
                )
            })?
            .map_err(|e| {
                ApiError::new(
                    StatusCode::BAD_REQUEST,
                    "invalid_environment",
                    e.to_string(),
                )
            })?;
    let reply = Uploaded {
        id: id.clone(),
        width: loaded.image.width,
        height: loaded.image.height,
        clamped_texels: loaded.clamped_texels,
    };
    s.environments.insert(&id, loaded.image);
    Ok(Json(reply))
}

/// Query of `GET /v1/environments/{id}/coefficients`.
#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct CoefficientsQuery {
    #[serde(default = "default_terms")]
    terms: u32,
    #[serde(default = "default_weighting")]
    weighting: protocol::Weighting,
    #[serde(default = "default_resolution")]
    resolution: u32,
    #[serde(default)]
    rotation_deg: f32,
    #[serde(default)]
    exposure_ev: f32,
    /// Scene whose transport weights transport weighting (and whose basis it uses).
    #[serde(default)]
    scene: Option<String>,
}

fn default_terms() -> u32 {
    200
}
fn default_weighting() -> protocol::Weighting {
    protocol::Weighting::Area
}
fn default_resolution() -> u32 {
    32
}

#[utoipa::path(get, path = "/v1/environments/{id}/coefficients", params(("id" = String, Path, description = "environment name"), ("terms" = Option<u32>, Query, description = "terms kept (default 200, 0 for all)"), ("weighting" = Option<String>, Query, description = "magnitude, area (default) or transport"), ("resolution" = Option<u32>, Query, description = "cubemap face resolution (default 32, or the scene's)"), ("rotation_deg" = Option<f32>, Query, description = "rotation about +Y"), ("exposure_ev" = Option<f32>, Query, description = "exposure, stops"), ("scene" = Option<String>, Query, description = "scene whose transport weights transport weighting")), responses((status = 200, body = protocol::SparseLighting), (status = 404, description = "unknown_environment", body = ErrorBody), (status = 422, description = "unsupported_resolution, transport_weighting_needs_scene, too_many_terms", body = ErrorBody), (status = 401, description = "missing or unknown API key", body = ErrorBody), (status = 403, description = "the key lacks the scope or scene", body = ErrorBody)))]
async fn environment_coefficients(
    State(s): State<Arc<AppState>>,
    UrlPath(id): UrlPath<String>,
    headers: HeaderMap,
    query: Result<
        axum::extract::Query<CoefficientsQuery>,
        axum::extract::rejection::QueryRejection,
    >,
) -> Result<Json<protocol::SparseLighting>, ApiError> {
    s.metrics.requests.fetch_add(1, Ordering::Relaxed);
    s.authorize(&headers, Scope::Render, None)?;
    let q = query
        .map_err(|e| ApiError::new(StatusCode::BAD_REQUEST, "invalid_query", e.body_text()))?
        .0;
    let scene = q.scene.as_deref().map(|id| s.scene(id)).transpose()?;
    let resolution = scene
        .as_ref()
        .map_or(q.resolution, |f| f.file.meta.resolution);
    let layout = protocol::CubemapLayout::new(resolution).map_err(|e| {
        ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            "unsupported_resolution",
            e.to_string(),
        )
    })?;
    if q.weighting == protocol::Weighting::Transport && scene.is_none() {
        return Err(ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            "transport_weighting_needs_scene",
            "transport weighting ranks by a scene's transport: pass scene=ID",
        ));
    }
    if q.terms as usize > protocol::lighting::MAX_LIGHTING_TERMS {
        return Err(ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            "too_many_terms",
            format!(
                "terms is limited to {}",
                protocol::lighting::MAX_LIGHTING_TERMS
            ),
        ));
    }
    if !q.rotation_deg.is_finite() || !q.exposure_ev.is_finite() || q.exposure_ev.abs() > 64.0 {
        return Err(ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_environment_parameters",
            "rotation_deg and exposure_ev must be finite, exposure within ±64",
        ));
    }
    let st = s.clone();
    let lighting =
        tokio::task::spawn_blocking(move || -> Result<protocol::SparseLighting, RenderError> {
            let proj = st.environments.projected(
                &id,
                layout,
                protocol::environment::EnvironmentTransform {
                    rotation_deg: q.rotation_deg,
                    exposure_ev: q.exposure_ev,
                },
            )?;
            Ok(if q.terms == 0 {
                proj.exact()
            } else {
                let weights = scene.as_ref().map(|f| f.file.column_weights());
                proj.approximate(q.terms as usize, q.weighting, weights.as_deref())
                    .expect("weights match the basis")
            })
        })
        .await
        .map_err(|e| {
            ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, "internal", e.to_string())
        })??;
    Ok(Json(lighting))
}

/// `POST /v1/admin/scenes`: load (or reload) a transport file from the scenes directory.
#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct LoadScene {
    /// File name inside the server's scenes directory, e.g. `bunny.rlt`.
    file: String,
}

#[utoipa::path(post, path = "/v1/admin/scenes", request_body(content = String, description = "{\"file\": \"name.rlt\"}", content_type = "application/json"), responses((status = 200, body = SceneInfo), (status = 404, description = "file_not_found", body = ErrorBody), (status = 422, description = "invalid_file_name, invalid_transport", body = ErrorBody), (status = 401, description = "missing or unknown API key", body = ErrorBody), (status = 403, description = "the key lacks the scope or scene", body = ErrorBody), (status = 413, description = "body_too_large", body = ErrorBody), (status = 408, description = "body_timeout: the body did not arrive in time", body = ErrorBody)))]
async fn admin_load_scene(
    State(s): State<Arc<AppState>>,
    headers: HeaderMap,
    body: Result<RequestBody, ApiError>,
) -> Result<Json<SceneInfo>, ApiError> {
    s.authorize(&headers, Scope::Admin, None)?;
    let req: LoadScene = parse_json(body)?;
    let dir = s.scenes_dir.clone().ok_or_else(|| {
        ApiError::new(
            StatusCode::CONFLICT,
            "no_scenes_dir",
            "the server was started without a scenes directory",
        )
    })?;
    let name = Path::new(&req.file);
    let plain =
        name.components().count() == 1 && name.extension().and_then(|e| e.to_str()) == Some("rlt");
    if !plain {
        return Err(ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_file_name",
            "give a bare file name ending in .rlt",
        ));
    }
    let path = dir.join(name);
    let id = name
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or_default()
        .to_string();
    let file = tokio::task::spawn_blocking(move || TransportFile::read(&path))
        .await
        .map_err(|e| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, "internal", e.to_string()))?
        .map_err(|e| match e {
            scenes::transport::TransportError::Io { .. } => {
                ApiError::new(StatusCode::NOT_FOUND, "file_not_found", e.to_string())
            }
            e => ApiError::new(
                StatusCode::UNPROCESSABLE_ENTITY,
                "invalid_transport",
                e.to_string(),
            ),
        })?;
    let (st, sid) = (s.clone(), id.clone());
    let scene = tokio::task::spawn_blocking(move || st.insert_scene(&sid, file))
        .await
        .map_err(|e| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, "internal", e.to_string()))?;
    tracing::info!(scene = %id, backend = scene.backend(), "scene loaded through the admin API");
    Ok(Json(s.info(&id, &scene)))
}

#[utoipa::path(delete, path = "/v1/admin/scenes/{id}", params(("id" = String, Path, description = "scene id")), responses((status = 204, description = "unloaded"), (status = 404, description = "unknown_scene", body = ErrorBody), (status = 401, description = "missing or unknown API key", body = ErrorBody), (status = 403, description = "the key lacks the scope or scene", body = ErrorBody)))]
async fn admin_unload_scene(
    State(s): State<Arc<AppState>>,
    UrlPath(id): UrlPath<String>,
    headers: HeaderMap,
) -> Result<StatusCode, ApiError> {
    s.authorize(&headers, Scope::Admin, None)?;
    // Sessions streaming this scene hold their own reference and finish undisturbed.
    match s.scenes.write().unwrap().remove(&id) {
        Some(_) => {
            tracing::info!(scene = %id, "scene unloaded through the admin API");
            Ok(StatusCode::NO_CONTENT)
        }
        None => Err(ApiError::new(
            StatusCode::NOT_FOUND,
            "unknown_scene",
            format!("no scene {id:?}"),
        )),
    }
}

#[utoipa::path(get, path = "/metrics", responses((status = 200, description = "Prometheus text exposition", content_type = "text/plain")))]
async fn metrics(State(s): State<Arc<AppState>>) -> impl IntoResponse {
    let m = &s.metrics;
    let g = |a: &AtomicU64| a.load(Ordering::Relaxed);
    let mut text = format!(
        "# TYPE relight_requests_total counter\nrelight_requests_total {}\n\
         # TYPE relight_request_errors_total counter\nrelight_request_errors_total {}\n\
         # TYPE relight_frames_total counter\nrelight_frames_total {}\n\
         # TYPE relight_dropped_frames_total counter\nrelight_dropped_frames_total {}\n\
         # TYPE relight_sessions gauge\nrelight_sessions {}\n\
         # TYPE relight_scenes gauge\nrelight_scenes {}\n",
        g(&m.requests),
        g(&m.errors),
        g(&m.frames),
        g(&m.dropped_frames),
        m.sessions.load(Ordering::Relaxed),
        s.scenes.read().unwrap().len()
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

/// Serves `state` on `listener` until `shutdown` resolves, then finishes in-flight requests.
pub async fn serve(
    listener: tokio::net::TcpListener,
    state: Arc<AppState>,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let st = state.clone();
    tokio::spawn(async move {
        shutdown.await;
        // Sessions see this, finish the frame they render and close with a reason.
        let _ = st.shutdown.send(true);
        let _ = stop_tx.send(true);
    });
    let mut http = hyper::server::conn::http1::Builder::new();
    http.timer(hyper_util::rt::TokioTimer::new())
        .header_read_timeout(state.limits.read_timeout);
    let app = router(state);
    // Every connection task holds a receiver; `closed()` resolves when the last one is gone.
    let (done_tx, done_rx) = tokio::sync::watch::channel(());
    let mut stop = stop_rx.clone();
    loop {
        let tcp = tokio::select! {
            accepted = listener.accept() => match accepted {
                Ok((tcp, _)) => tcp,
                Err(e) => {
                    // Out of file descriptors and the like: wait, do not spin; a peer that
                    // reset before the accept is nothing to wait for.
                    if !matches!(e.kind(), std::io::ErrorKind::ConnectionAborted | std::io::ErrorKind::ConnectionReset) {
                        tracing::warn!(error = %e, "accept failed; retrying in 1 s");
                        tokio::time::sleep(Duration::from_secs(1)).await;
                    }
                    continue;
                }
            },
            _ = stopped(&mut stop) => break,
        };
        // Frames are latency-bound: never let Nagle's algorithm hold back the tail of one.
        let _ = tcp.set_nodelay(true);
        let conn = http
            .serve_connection(
                hyper_util::rt::TokioIo::new(tcp),
                hyper_util::service::TowerToHyperService::new(app.clone()),
            )
            .with_upgrades();
        let mut stop = stop_rx.clone();
        let done = done_rx.clone();
        tokio::spawn(async move {
            let mut conn = std::pin::pin!(conn);
            tokio::select! {
                _ = conn.as_mut() => {}
                _ = stopped(&mut stop) => {
                    // Finish the request in flight, then close.
                    conn.as_mut().graceful_shutdown();
                    let _ = conn.await;
                }
            }
            drop(done);
        });
    }
    drop(done_rx);
    drop(listener);
    done_tx.closed().await;
    Ok(())
}

/// Resolves once `stop` holds `true` (or its sender is gone).
async fn stopped(stop: &mut tokio::sync::watch::Receiver<bool>) {
    let _ = stop.wait_for(|s| *s).await;
}

/// Resolves on Ctrl-C or SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        if let Ok(mut s) = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        {
            s.recv().await;
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {},
        _ = term => {},
    }
    tracing::info!("shutting down: finishing in-flight requests");
}
