//! The HTTP API (axum): scenes, rendering, health and metrics. Versioned under `/v1`; every error is
//! JSON `{code, message, details}` with a stable `code`.
//!
//! Rendering runs on tokio's blocking pool behind a semaphore sized to the cores, never on the async
//! workers; a request that cannot get a worker in time waits, it is never dropped silently.

mod body;
mod error;
mod handlers;
mod metrics;
mod state;
mod web;

pub use error::ApiError;
use metrics::Metrics;
pub use metrics::ProcessUsage;
pub use state::{AppState, BuildInfo, Limits, DEFAULT_MAX_MESSAGES_PER_SECOND};

use std::sync::Arc;
use std::time::Duration;

use axum::http::StatusCode;
use axum::routing::{delete, get, post};
use axum::{Json, Router};
use protocol::api::{ErrorBody, RenderRequest, SceneInfo};

/// The OpenAPI document, generated from the handlers' annotations and the wire types.
#[derive(utoipa::OpenApi)]
#[openapi(
    info(
        title = "Relight",
        description = "All-frequency relighting as a service. Errors are JSON {code, message, details}; with API keys configured, send Authorization: Bearer <key>."
    ),
    paths(
        handlers::healthz,
        handlers::readyz,
        metrics::metrics,
        handlers::list_scenes,
        handlers::get_scene,
        handlers::render,
        handlers::render_batch,
        handlers::stream,
        handlers::list_environments,
        handlers::upload_environment,
        handlers::environment_coefficients,
        handlers::environment_image,
        handlers::transport_weights,
        handlers::admin_load_scene,
        handlers::admin_unload_scene,
        openapi
    ),
    components(schemas(
        RenderRequest,
        SceneInfo,
        ErrorBody,
        protocol::SparseLighting,
        protocol::api::BatchRequest,
        protocol::api::BatchItem,
        protocol::stream::ControlMessage,
        protocol::stream::ServerMessage
    )),
    modifiers(&ClosedControlMessages)
)]
pub struct ApiDoc;

/// The WebSocket control messages refuse unknown fields (`deny_unknown_fields` on the enum), which
/// utoipa does not carry to the variants of an internally tagged enum: each variant's schema is
/// closed here, so that the document refuses what the server refuses.
struct ClosedControlMessages;

impl utoipa::Modify for ClosedControlMessages {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        use utoipa::openapi::schema::{AdditionalProperties, Schema};
        use utoipa::openapi::RefOr;
        let Some(components) = openapi.components.as_mut() else {
            return;
        };
        if let Some(RefOr::T(Schema::OneOf(messages))) =
            components.schemas.get_mut("ControlMessage")
        {
            for variant in &mut messages.items {
                if let RefOr::T(Schema::Object(object)) = variant {
                    object.additional_properties =
                        Some(Box::new(AdditionalProperties::FreeForm(false)));
                }
            }
        }
    }
}

#[utoipa::path(get, path = "/v1/openapi.json", responses((status = 200, description = "this document (OpenAPI 3.1)", content_type = "application/json")))]
async fn openapi() -> Json<utoipa::openapi::OpenApi> {
    Json(<ApiDoc as utoipa::OpenApi>::openapi())
}

/// The response header naming a sharded replica's shard, `INDEX/COUNT` (`relight serve --shard`).
pub const SHARD_HEADER: &str = "x-relight-shard";

/// The router over `state`.
pub fn router(state: Arc<AppState>) -> Router {
    let web = match &state.web_dir {
        Some(dist) => web::routes(dist),
        None => Router::new(),
    };
    let router = web
        .route("/healthz", get(handlers::healthz))
        .route("/readyz", get(handlers::readyz))
        .route("/metrics", get(metrics::metrics))
        .route("/v1/openapi.json", get(openapi))
        .route("/v1/scenes", get(handlers::list_scenes))
        .route("/v1/scenes/{id}", get(handlers::get_scene))
        .route("/v1/scenes/{id}/render", post(handlers::render))
        .route("/v1/scenes/{id}/render-batch", post(handlers::render_batch))
        .route("/v1/scenes/{id}/stream", get(handlers::stream))
        .route(
            "/v1/scenes/{id}/transport-weights",
            get(handlers::transport_weights),
        )
        .route(
            "/v1/environments",
            get(handlers::list_environments).post(handlers::upload_environment),
        )
        .route(
            "/v1/environments/{id}/coefficients",
            get(handlers::environment_coefficients),
        )
        .route(
            "/v1/environments/{id}/image",
            get(handlers::environment_image),
        )
        .route("/v1/admin/scenes", post(handlers::admin_load_scene))
        .route(
            "/v1/admin/scenes/{id}",
            delete(handlers::admin_unload_scene),
        )
        .fallback(|| async {
            ApiError::new(StatusCode::NOT_FOUND, "not_found", "no such endpoint")
        });
    // A shard's replica names itself on every response, so that a router's choices can be checked
    // (and a misrouted request spotted in a proxy's logs).
    let shard = state
        .shard
        .as_ref()
        .map(|c| axum::http::HeaderValue::from_str(&c.shard.to_string()).expect("digits and /"));
    let router = match shard {
        Some(value) => router.layer(tower_http::set_header::SetResponseHeaderLayer::overriding(
            axum::http::HeaderName::from_static(SHARD_HEADER),
            value,
        )),
        None => router,
    };
    router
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

/// Serves `state` on `listener` until `shutdown` resolves, then finishes in-flight requests.
///
/// HTTP/1.1 with WebSocket upgrades. A request head must arrive within [`Limits::read_timeout`],
/// which also closes keep-alive connections idle that long; hyper applies it, axum's own `serve`
/// sets no timer and so would wait forever on a client that stops halfway through a head.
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
