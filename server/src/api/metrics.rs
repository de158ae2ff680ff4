//! `GET /metrics`: Prometheus text, never shed; and the layer that counts every answered request.

use axum::extract::{MatchedPath, Request, State};
use axum::http::{header, HeaderValue, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use crate::api::error::ApiError;
use crate::service::state::AppState;

/// The exposition format `prometheus_client` writes (OpenMetrics text).
const CONTENT_TYPE: &str = "application/openmetrics-text; version=1.0.0; charset=utf-8";

pub async fn metrics(State(state): State<AppState>) -> Result<Response, ApiError> {
    let text = state
        .metrics
        .encode(
            &state.store.stats(),
            state.worker.info(),
            state.unreadiness().is_empty(),
        )
        .map_err(|e| ApiError::internal(format!("metrics encoding failed: {e}")))?;
    let mut resp = (StatusCode::OK, text).into_response();
    resp.headers_mut()
        .insert(header::CONTENT_TYPE, HeaderValue::from_static(CONTENT_TYPE));
    Ok(resp)
}

/// Counts the request under its route pattern (never its raw path) once it is answered, whatever answered it
/// (handler, load shedding, timeout, panic).
pub async fn count_requests(State(state): State<AppState>, req: Request, next: Next) -> Response {
    let route = req
        .extensions()
        .get::<MatchedPath>()
        .map_or_else(|| "unmatched".to_string(), |p| p.as_str().to_string());
    let method = req.method().as_str().to_string();
    let resp = next.run(req).await;
    state.metrics.request(&route, &method, resp.status().as_u16());
    resp
}
