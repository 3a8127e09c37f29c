//! The route handlers, one per endpoint, each with its OpenAPI annotation.

use std::path::Path;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Instant;

use axum::body::Bytes;
use axum::extract::ws::rejection::WebSocketUpgradeRejection;
use axum::extract::ws::WebSocketUpgrade;
use axum::extract::{Path as UrlPath, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use protocol::api::{ErrorBody, RenderRequest, SceneInfo};
use scenes::wavelet::WaveletTransportFile;

use crate::auth::{bearer, Scope};
use crate::render::{render_request, LoadedScene, RenderError};

use super::body::{parse_json, LimitedBody, RequestBody, UploadBody};
use super::{ApiError, AppState};

/// Bytes a WebSocket session reads from its socket at a time (see [`stream`]'s upgrade).
const WS_READ_BUFFER_BYTES: usize = 16 * 1024;

#[utoipa::path(get, path = "/healthz", responses((status = 200, description = "the process serves requests", content_type = "text/plain")))]
pub(super) async fn healthz() -> &'static str {
    "ok"
}

/// Reply of `GET /readyz` when ready.
#[derive(serde::Serialize, utoipa::ToSchema)]
pub(super) struct Ready {
    /// Scenes loaded.
    scenes: usize,
    /// The replica's shard of the catalogue, `INDEX/COUNT`, when it serves one.
    #[serde(skip_serializing_if = "Option::is_none")]
    shard: Option<String>,
}

/// Ready once the scenes are loaded (the server listens only after loading them): a replica
/// without a shard needs at least one scene; a shard's replica is ready with whatever its share is,
/// none included (more replicas than scenes).
#[utoipa::path(get, path = "/readyz", responses((status = 200, description = "the scenes are loaded: at least one, or the replica's shard of them", body = Ready), (status = 503, description = "no scene is loaded (and the replica serves no shard)", body = ErrorBody)))]
pub(super) async fn readyz(State(s): State<Arc<AppState>>) -> Response {
    let n = s.scenes.read().unwrap().len();
    let shard = s.shard.as_ref().map(|c| c.shard.to_string());
    if n > 0 || shard.is_some() {
        Json(Ready { scenes: n, shard }).into_response()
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
pub(super) async fn list_scenes(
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
    let mut infos: Vec<SceneInfo> = scenes.iter().map(|(id, f)| s.info(id, f)).collect();
    // A sharded replica lists the other shards' scenes too (backend `remote`), so that the list
    // is the whole catalogue through the router; a scene loaded here wins over its remote entry.
    infos.extend(
        s.other_shards
            .read()
            .unwrap()
            .values()
            .filter(|i| !s.scenes.read().unwrap().contains_key(&i.id))
            .cloned(),
    );
    infos.sort_by(|a, b| a.id.cmp(&b.id));
    // A key limited to some scenes sees only those.
    infos.retain(|i| s.authorize(&headers, Scope::Render, Some(&i.id)).is_ok());
    Ok(Json(infos))
}

#[utoipa::path(get, path = "/v1/scenes/{id}", params(("id" = String, Path, description = "scene id")), responses((status = 200, description = "the scene: modes, materials, cameras, environments", body = SceneInfo), (status = 404, description = "unknown_scene", body = ErrorBody), (status = 401, description = "missing or unknown API key", body = ErrorBody), (status = 403, description = "the key lacks the scope or scene", body = ErrorBody)))]
pub(super) async fn get_scene(
    State(s): State<Arc<AppState>>,
    UrlPath(id): UrlPath<String>,
    headers: HeaderMap,
) -> Result<Json<SceneInfo>, ApiError> {
    s.metrics.requests.fetch_add(1, Ordering::Relaxed);
    s.authorize(&headers, Scope::Render, Some(&id))?;
    let f = s.scene(&id)?;
    Ok(Json(s.info(&id, &f)))
}

/// Reply of `GET /v1/scenes/{id}/transport-weights`.
#[derive(serde::Serialize, utoipa::ToSchema)]
pub(super) struct TransportWeights {
    /// Cubemap face resolution of the basis.
    resolution: u32,
    /// Per coefficient index: the scene's mean absolute transport coefficient (what transport
    /// weighting multiplies each lighting coefficient's magnitude by).
    weights: Vec<f64>,
}

#[utoipa::path(get, path = "/v1/scenes/{id}/transport-weights", params(("id" = String, Path, description = "scene id")), responses((status = 200, description = "one weight per coefficient index, for clients that approximate lighting with transport weighting themselves", body = TransportWeights), (status = 404, description = "unknown_scene", body = ErrorBody), (status = 401, description = "missing or unknown API key", body = ErrorBody), (status = 403, description = "the key lacks the scope or scene", body = ErrorBody)))]
/// The weights of transport weighting for this scene (each `f32` written exactly), so that a client
/// ranks coefficients as `lighting::approximate` does on the server.
pub(super) async fn transport_weights(
    State(s): State<Arc<AppState>>,
    UrlPath(id): UrlPath<String>,
    headers: HeaderMap,
) -> Result<Json<TransportWeights>, ApiError> {
    s.metrics.requests.fetch_add(1, Ordering::Relaxed);
    s.authorize(&headers, Scope::Render, Some(&id))?;
    let f = s.scene(&id)?;
    Ok(Json(TransportWeights {
        resolution: f.file.meta.resolution,
        weights: f.file.column_weights().iter().map(|&w| w as f64).collect(),
    }))
}

#[utoipa::path(post, path = "/v1/scenes/{id}/render", params(("id" = String, Path, description = "scene id")), request_body = RenderRequest, responses((status = 200, description = "the image, in the requested format; x-relight-*-ms headers carry timings", content((Vec<u8> = "image/png"), (Vec<u8> = "image/jpeg"), (Vec<u8> = "image/x-exr"))), (status = 400, description = "invalid_json, invalid_request", body = ErrorBody), (status = 404, description = "unknown_scene, unknown_environment, unknown_camera", body = ErrorBody), (status = 413, description = "body_too_large", body = ErrorBody), (status = 422, description = "invalid lighting, view or output", body = ErrorBody), (status = 401, description = "missing or unknown API key", body = ErrorBody), (status = 403, description = "the key lacks the scope or scene", body = ErrorBody), (status = 408, description = "body_timeout: the body did not arrive in time", body = ErrorBody)))]
pub(super) async fn render(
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
    let state = s.clone();
    let format = req.output.format;
    let frame = tokio::task::spawn_blocking(move || {
        state.frame_pools.run(|| {
            render_request(
                &scene,
                &req,
                &state.families,
                &state.environments,
                &state.limits.frame(),
            )
        })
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
pub(super) async fn render_batch(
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

#[utoipa::path(get, path = "/v1/scenes/{id}/stream", params(("id" = String, Path, description = "scene id")), responses((status = 101, description = "WebSocket session: text messages are the components ControlMessage (client to server) and ServerMessage (server to client); frames are binary, a 44-byte header (protocol::stream::FrameHeader) then the image"), (status = 403, description = "origin_not_allowed", body = ErrorBody), (status = 404, description = "unknown_scene", body = ErrorBody)))]
pub(super) async fn stream(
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
            // Each read of the socket zeroes this much of tungstenite's buffer first (128 KiB by
            // default): control messages are a few hundred bytes, and a client editing 30 times
            // a second made that memset 1% of the server's CPU at 128 sessions (2026-12-25). A
            // larger message takes several reads.
            .read_buffer_size(WS_READ_BUFFER_BYTES)
            .on_upgrade(move |socket| crate::session::run(socket, s, id, scene)),
        Err(r) => {
            ApiError::new(r.status(), "websocket_upgrade_required", r.body_text()).into_response()
        }
    }
}

#[utoipa::path(get, path = "/v1/environments", responses((status = 200, description = "environment names", body = Vec<String>), (status = 401, description = "missing or unknown API key", body = ErrorBody), (status = 403, description = "the key lacks the scope or scene", body = ErrorBody)))]
pub(super) async fn list_environments(
    State(s): State<Arc<AppState>>,
    headers: HeaderMap,
) -> Result<Json<Vec<String>>, ApiError> {
    s.authorize(&headers, Scope::Render, None)?;
    Ok(Json(s.environments.names()))
}

/// Reply to an environment upload.
#[derive(serde::Serialize, utoipa::ToSchema)]
pub(super) struct Uploaded {
    /// The name requests use for it.
    id: String,
    /// Width of the lat-long map, texels.
    width: u32,
    /// Height, texels.
    height: u32,
    /// Texels that had a negative channel, clamped to zero.
    clamped_texels: usize,
}

#[utoipa::path(post, path = "/v1/environments", params(("scene" = Option<String>, Query, description = "the scene the upload is for: routes it to that scene's replica in a sharded deployment (uploads are held per replica); the server ignores it")), request_body(content = Vec<u8>, description = "an OpenEXR or Radiance HDR file", content_type = "application/octet-stream"), responses((status = 200, description = "id, size and clamped texel count of the upload", body = Uploaded), (status = 400, description = "invalid_environment", body = ErrorBody), (status = 413, description = "upload_too_large", body = ErrorBody), (status = 415, description = "unsupported_format", body = ErrorBody), (status = 507, description = "too_many_environments", body = ErrorBody), (status = 401, description = "missing or unknown API key", body = ErrorBody), (status = 403, description = "the key lacks the scope or scene", body = ErrorBody), (status = 408, description = "body_timeout: the body did not arrive in time", body = ErrorBody)))]
pub(super) async fn upload_environment(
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
pub(super) struct CoefficientsQuery {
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

#[utoipa::path(get, path = "/v1/environments/{id}/coefficients", params(("id" = String, Path, description = "environment name"), ("terms" = Option<u32>, Query, description = "terms kept (default 200, 0 for all)"), ("weighting" = Option<String>, Query, description = "magnitude, area (default) or transport"), ("resolution" = Option<u32>, Query, description = "cubemap face resolution (default 32, or the scene's)"), ("rotation_deg" = Option<f32>, Query, description = "rotation about +Y"), ("exposure_ev" = Option<f32>, Query, description = "exposure, stops"), ("scene" = Option<String>, Query, description = "scene whose transport weights transport weighting")), responses((status = 200, description = "the sparse approximation", body = protocol::SparseLighting), (status = 400, description = "invalid_query", body = ErrorBody), (status = 404, description = "unknown_environment", body = ErrorBody), (status = 422, description = "unsupported_resolution, transport_weighting_needs_scene, too_many_terms", body = ErrorBody), (status = 401, description = "missing or unknown API key", body = ErrorBody), (status = 403, description = "the key lacks the scope or scene", body = ErrorBody)))]
pub(super) async fn environment_coefficients(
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
            let proj = st.environments.projected(&id, layout, q.rotation_deg)?;
            let lighting = if q.terms == 0 {
                proj.exact()
            } else {
                let weights = scene.as_ref().map(|f| f.file.column_weights());
                proj.approximate(q.terms as usize, q.weighting, weights.as_deref())
                    .expect("weights match the basis")
            };
            Ok(crate::lighting::scaled(lighting, 2f32.powf(q.exposure_ev)))
        })
        .await
        .map_err(|e| {
            ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, "internal", e.to_string())
        })??;
    Ok(Json(lighting))
}

/// Query of `GET /v1/environments/{id}/image`.
#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct ImageQuery {
    /// Widest image wanted: a wider one is halved (2×2 means) until it fits.
    #[serde(default = "default_max_width")]
    max_width: u32,
    /// The scene the image is for: read only by a sharded deployment's router, which sends the
    /// request to that scene's replica (deploy/k8s/base/router).
    #[serde(default)]
    #[allow(dead_code)]
    scene: Option<String>,
}

fn default_max_width() -> u32 {
    2048
}

#[utoipa::path(get, path = "/v1/environments/{id}/image", params(("id" = String, Path, description = "environment name"), ("max_width" = Option<u32>, Query, description = "widest image wanted (default 2048): a wider one is halved, 2×2 means, until it fits or cannot be halved"), ("scene" = Option<String>, Query, description = "the scene the image is for: routes the request to that scene's replica in a sharded deployment; the server ignores it")), responses((status = 200, description = "the lat-long radiance as little-endian f32 RGB, rows top (+Y) to bottom; x-relight-width and x-relight-height give its size", content_type = "application/octet-stream"), (status = 404, description = "unknown_environment", body = ErrorBody), (status = 400, description = "invalid_query", body = ErrorBody), (status = 401, description = "missing or unknown API key", body = ErrorBody), (status = 403, description = "the key lacks the scope or scene", body = ErrorBody)))]
/// The environment's lat-long image, for clients that project and approximate it themselves (the
/// browser client does): exactly the server's image when it fits `max_width`.
pub(super) async fn environment_image(
    State(s): State<Arc<AppState>>,
    UrlPath(id): UrlPath<String>,
    headers: HeaderMap,
    query: Result<axum::extract::Query<ImageQuery>, axum::extract::rejection::QueryRejection>,
) -> Result<axum::response::Response, ApiError> {
    s.metrics.requests.fetch_add(1, Ordering::Relaxed);
    s.authorize(&headers, Scope::Render, None)?;
    let q = query
        .map_err(|e| ApiError::new(StatusCode::BAD_REQUEST, "invalid_query", e.body_text()))?
        .0;
    let image = s.environments.get(&id)?;
    let bytes = tokio::task::spawn_blocking(move || {
        let mut halved = None;
        while halved.as_ref().unwrap_or(&*image).width > q.max_width {
            match halved.as_ref().unwrap_or(&*image).halved() {
                Some(h) => halved = Some(h),
                None => break,
            }
        }
        let image = halved.as_ref().unwrap_or(&*image);
        let mut bytes = Vec::with_capacity(image.texels.len() * 12);
        for t in &image.texels {
            for c in t {
                bytes.extend_from_slice(&c.to_le_bytes());
            }
        }
        (image.width, image.height, bytes)
    })
    .await
    .map_err(|e| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, "internal", e.to_string()))?;
    let (width, height, bytes) = bytes;
    Ok((
        [
            (
                axum::http::header::CONTENT_TYPE,
                "application/octet-stream".to_string(),
            ),
            (axum::http::header::CACHE_CONTROL, "no-cache".to_string()),
            (
                axum::http::HeaderName::from_static("x-relight-width"),
                width.to_string(),
            ),
            (
                axum::http::HeaderName::from_static("x-relight-height"),
                height.to_string(),
            ),
        ],
        bytes,
    )
        .into_response())
}

/// `POST /v1/admin/scenes`: load (or reload) a transport file from the scenes directory.
#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct LoadScene {
    /// File name inside the server's scenes directory, e.g. `bunny.rlt`.
    file: String,
}

#[utoipa::path(post, path = "/v1/admin/scenes", request_body(content = String, description = "{\"file\": \"name.rlt\"}: a scene's wavelet file, or one of its other modes' (name.MODE.rlt), which loads the scene whole (from its modes' files alone if it was baked without the wavelet mode)", content_type = "application/json"), responses((status = 200, description = "the scene, loaded", body = SceneInfo), (status = 404, description = "file_not_found", body = ErrorBody), (status = 409, description = "no_scenes_dir; not_in_shard: the scene belongs to another replica's shard", body = ErrorBody), (status = 422, description = "invalid_file_name, invalid_transport", body = ErrorBody), (status = 401, description = "missing or unknown API key", body = ErrorBody), (status = 403, description = "the key lacks the scope or scene", body = ErrorBody), (status = 413, description = "body_too_large", body = ErrorBody), (status = 408, description = "body_timeout: the body did not arrive in time", body = ErrorBody)))]
pub(super) async fn admin_load_scene(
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
    let named = dir.join(name);
    // A mode's file names its scene, whose wavelet file (if it was baked for that mode) is read
    // with it: a reload of the whole scene.
    let path = crate::modes::host_of(&named).map_or(named.clone(), |(wavelet, _)| wavelet);
    let id = path
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or_default()
        .to_string();
    if let Some(shard) = s.shard.as_ref().filter(|c| !c.holds(&id)) {
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            "not_in_shard",
            format!(
                "scene {id:?} belongs to the router's member {}, not to this replica (shard {})",
                shard.holder_of(&id),
                shard.shard
            ),
        ));
    }
    if !path.is_file() {
        return admin_load_modes(&s, &id, named, path).await;
    }
    let wavelet = path.clone();
    let file = tokio::task::spawn_blocking(move || WaveletTransportFile::read(&path))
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
    let modes = read_modes_beside(wavelet).await?;
    let (st, sid) = (s.clone(), id.clone());
    let scene = tokio::task::spawn_blocking(move || st.insert_scene(&sid, file, modes))
        .await
        .map_err(|e| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, "internal", e.to_string()))?
        .map_err(|e| ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, "invalid_transport", e))?;
    tracing::info!(scene = %id, backend = scene.backend(), "scene loaded through the admin API");
    Ok(Json(s.info(&id, &scene)))
}

/// The other modes' files beside the wavelet file `wavelet` (which need not exist), every one
/// readable, or `invalid_transport` naming the first that is not.
async fn read_modes_beside(
    wavelet: std::path::PathBuf,
) -> Result<crate::render::ModeFiles, ApiError> {
    let (modes, unreadable) =
        tokio::task::spawn_blocking(move || crate::render::ModeFiles::read_beside(&wavelet))
            .await
            .map_err(|e| {
                ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, "internal", e.to_string())
            })?;
    match unreadable.into_iter().next() {
        Some((_, e)) => Err(ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_transport",
            e,
        )),
        None => Ok(modes),
    }
}

/// [`admin_load_scene`] of a scene baked without the wavelet mode (no `wavelet` file): from its
/// modes' files, of which the request `named` one.
async fn admin_load_modes(
    s: &Arc<AppState>,
    id: &str,
    named: std::path::PathBuf,
    wavelet: std::path::PathBuf,
) -> Result<Json<SceneInfo>, ApiError> {
    if !named.is_file() {
        return Err(ApiError::new(
            StatusCode::NOT_FOUND,
            "file_not_found",
            format!("no file {}", named.display()),
        ));
    }
    let modes = read_modes_beside(wavelet).await?;
    let (st, sid) = (s.clone(), id.to_string());
    let scene = tokio::task::spawn_blocking(move || st.insert_modes(&sid, modes))
        .await
        .map_err(|e| ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, "internal", e.to_string()))?
        .map_err(|e| ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, "invalid_transport", e))?;
    tracing::info!(scene = %id, backend = scene.backend(), "scene loaded through the admin API, without the wavelet mode");
    Ok(Json(s.info(id, &scene)))
}

#[utoipa::path(delete, path = "/v1/admin/scenes/{id}", params(("id" = String, Path, description = "scene id")), responses((status = 204, description = "unloaded"), (status = 404, description = "unknown_scene", body = ErrorBody), (status = 401, description = "missing or unknown API key", body = ErrorBody), (status = 403, description = "the key lacks the scope or scene", body = ErrorBody)))]
pub(super) async fn admin_unload_scene(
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
