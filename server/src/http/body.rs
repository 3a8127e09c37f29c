//! Request bodies: read within their limit and timeout, then parsed.

use std::sync::Arc;
use std::time::Duration;

use axum::body::{Body, Bytes, HttpBody};
use axum::extract::{FromRequest, Request};
use axum::http::StatusCode;

use super::{ApiError, AppState};

/// How much more than its limit a body may send, and for how long, before its 413 goes out.
///
/// An HTTP/1.1 client sends its whole body before it reads the response. A server that answers
/// and closes its socket with bytes still unread makes the kernel reset the connection, and the
/// client sees a broken pipe instead of the 413. So the rest of an oversized body is read and
/// discarded, within these bounds; a body that declares more (`Content-Length`) is refused at once.
const DRAIN_BYTES: u64 = 64 << 20;
const DRAIN_TIME: Duration = Duration::from_secs(10);

/// Reads `body` whole if it holds at most `limit` bytes and arrives within `time`; otherwise
/// answers 408 `body_timeout`, or 413 with `code` after discarding the rest as [`DRAIN_BYTES`]
/// describes. `time` bounds the bytes within the limit only: once a body is over it, the answer is
/// 413 however slowly the rest comes.
async fn read_limited(
    body: Body,
    limit: usize,
    code: &str,
    time: Duration,
) -> Result<Bytes, ApiError> {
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
    let deadline = tokio::time::Instant::now() + time;
    // A declared length is a claim, not bytes: reserve at most 1 MiB for it up front.
    let mut bytes = Vec::with_capacity(declared.min(limit as u64).min(1 << 20) as usize);
    let mut chunks = body.into_data_stream();
    loop {
        let Ok(next) = tokio::time::timeout_at(deadline, chunks.next()).await else {
            return Err(ApiError::new(
                StatusCode::REQUEST_TIMEOUT,
                "body_timeout",
                format!(
                    "the request body did not arrive within {} s",
                    time.as_secs_f64()
                ),
            ));
        };
        let Some(chunk) = next else {
            return Ok(bytes.into());
        };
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
}

/// A request body read by [`read_limited`] before the handler runs: an environment upload
/// (`UPLOAD`) within [`Limits::max_upload_bytes`], over it 413 `upload_too_large`; any other body
/// within [`Limits::max_body_bytes`], over it 413 `body_too_large`.
pub(super) struct LimitedBody<const UPLOAD: bool>(pub(super) Bytes);

pub(super) type RequestBody = LimitedBody<false>;
pub(super) type UploadBody = LimitedBody<true>;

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
pub(super) fn parse_json<T: serde::de::DeserializeOwned>(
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
