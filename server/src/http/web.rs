//! The browser client, served from its built files (`web-client/dist`, `npm run build`): `/` is its
//! `index.html` (revalidated on every load, so a rebuilt client is picked up at once), `/assets/*`
//! the bundles Vite names by content hash (cached for a year: a new build has new names).

use std::path::{Path, PathBuf};

use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Router;
use tower_http::services::ServeDir;
use tower_http::set_header::SetResponseHeaderLayer;

use super::error::ApiError;

/// The routes of a client built into `dist`.
pub(super) fn routes<S: Clone + Send + Sync + 'static>(dist: &Path) -> Router<S> {
    let index = dist.join("index.html");
    let assets = ServeDir::new(dist.join("assets"));
    let assets = Router::new()
        .fallback_service(assets)
        .layer(SetResponseHeaderLayer::overriding(
            header::CACHE_CONTROL,
            HeaderValue::from_static("public, max-age=31536000, immutable"),
        ));
    Router::new()
        .route("/", axum::routing::get(move || serve_index(index.clone())))
        .nest("/assets", assets)
}

async fn serve_index(path: PathBuf) -> Response {
    match tokio::fs::read(&path).await {
        Ok(bytes) => (
            [
                (header::CONTENT_TYPE, "text/html; charset=utf-8"),
                (header::CACHE_CONTROL, "no-cache"),
            ],
            bytes,
        )
            .into_response(),
        Err(e) => ApiError::new(
            StatusCode::NOT_FOUND,
            "web_client_not_built",
            format!(
                "the browser client is not built ({}: {e}): run scripts/demo.sh, or npm ci && npm run build in web-client",
                path.display()
            ),
        )
        .into_response(),
    }
}
