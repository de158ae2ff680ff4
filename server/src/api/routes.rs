//! The router and its middleware stack; each endpoint's handlers live in a module of their own.

use crate::api::error::ApiError;
use crate::api::{datasets, health, materials, openapi, render, upload};
use crate::service::state::AppState;
use axum::error_handling::HandleErrorLayer;
use axum::extract::State;
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{middleware, Router};
use std::sync::Arc;
use std::time::Duration;
use tower::limit::GlobalConcurrencyLimitLayer;
use tower::{BoxError, ServiceBuilder};
use tower_http::catch_panic::CatchPanicLayer;
use tower_http::limit::RequestBodyLimitLayer;
use tower_http::trace::TraceLayer;

use crate::api::access::AccessPolicy;
use crate::api::request_id::RequestId;

/// Every API (method, path) the router serves; the OpenAPI document must list exactly these (tested). The web
/// client's files are [`crate::api::static_files::FILES`].
pub const ROUTES: &[(&str, &str)] = &[
    ("get", "/health"),
    ("get", "/health/live"),
    ("get", "/health/ready"),
    ("get", "/metrics"),
    ("get", "/api/v1/openapi.json"),
    ("get", "/api/v1/datasets"),
    ("post", "/api/v1/datasets"),
    ("get", "/api/v1/datasets/{id}"),
    ("delete", "/api/v1/datasets/{id}"),
    ("get", "/api/v1/materials"),
    ("get", "/api/v1/presets"),
    ("get", "/api/v1/render"),
    ("post", "/api/v1/render"),
    ("post", "/api/v1/datasets/{id}/render"),
];

/// The whole service as a router with the default access rules ([`AccessPolicy::default`]: no tokens, the
/// default `Host` allowlist, no CORS), ready for [`crate::serve::serve`] or `tower::ServiceExt::oneshot`.
pub fn app(state: AppState) -> Router {
    app_with_access(state, AccessPolicy::default())
}

/// The whole service under `access` (`--token`, `--allowed-hosts`, `--cors-origins`, ...).
pub fn app_with_access(state: AppState, access: AccessPolicy) -> Router {
    let limits = state.limits.clone();
    let cors = access.cors_layer();
    let access = Arc::new(access);
    // Backstop only: renders answer their own 504 at `request_timeout`; this catches anything else that hangs.
    let json_timeout = limits.request_timeout + Duration::from_secs(2);
    let timeout = |after: Duration| {
        ServiceBuilder::new()
            .layer(HandleErrorLayer::new(middleware_error))
            .timeout(after)
    };
    // Router::layer wraps each route separately, so each limit uses one shared semaphore (the Global variant of
    // ConcurrencyLimitLayer); load_shed answers 503 at once instead of queueing past the limit.
    let shed = |max: usize| {
        ServiceBuilder::new()
            .layer(HandleErrorLayer::new(middleware_error))
            .load_shed()
            .layer(GlobalConcurrencyLimitLayer::new(max))
    };

    // Health and metrics: outside every concurrency limit and load shedding, so that a load balancer, an
    // orchestrator or a scraper sees a busy server as alive; only the timeout.
    let health_routes = Router::new()
        .route("/health", get(health::health))
        .route("/health/live", get(health::live))
        .route("/health/ready", get(health::ready))
        .route("/metrics", get(crate::api::metrics::metrics))
        .layer(timeout(json_timeout));

    // JSON (and bodiless) routes: small bodies, the normal timeout.
    let json_routes = Router::new()
        .route("/api/v1/openapi.json", get(openapi::openapi_doc))
        .route("/api/v1/datasets", get(datasets::list))
        .route("/api/v1/datasets/{id}", get(datasets::get).delete(datasets::delete))
        .route("/api/v1/materials", get(materials::list))
        .route("/api/v1/presets", get(crate::api::presets::list_presets))
        .route("/api/v1/render", get(render::get).post(render::post))
        .route("/api/v1/datasets/{id}/render", post(render::post_for_dataset))
        .layer(RequestBodyLimitLayer::new(limits.max_json_bytes))
        // The limit is --max-json-bytes (the layer above), not axum's own 2 MiB default for extracted bodies.
        .layer(axum::extract::DefaultBodyLimit::disable())
        .layer(timeout(json_timeout));
    #[cfg(test)]
    let json_routes = json_routes.route("/test/panic", get(test_panic));
    let general_routes = json_routes
        .merge(crate::api::static_files::routes())
        .fallback(no_route)
        .layer(shed(limits.max_concurrency));

    // Uploads stream their body with their own size check, get a longer timeout and a concurrency bound of their
    // own: slow upload bodies cannot take the permits renders need.
    let upload_routes = Router::new()
        .route("/api/v1/datasets", post(upload::upload))
        .layer(timeout(limits.upload_timeout))
        .layer(shed(limits.max_upload_concurrency));

    let routes = health_routes
        .merge(upload_routes)
        .merge(general_routes)
        // A panic anywhere below becomes this request's 500 in the API's error format; the connection and the
        // server carry on.
        .layer(CatchPanicLayer::custom(panic_response))
        .layer(middleware::map_response(json_error_bodies))
        // Host allowlist, cross-site refusal and tokens, before any limit or handler (refusals are counted below).
        .layer(middleware::from_fn_with_state(access, crate::api::access::enforce));
    // CORS outside the access checks: preflights are answered here, and refusals carry the CORS headers too.
    let routes = match cors {
        Some(cors) => routes.layer(cors),
        None => routes,
    };
    routes
        .layer(middleware::from_fn_with_state(
            state.clone(),
            crate::api::metrics::count_requests,
        ))
        .layer(
            TraceLayer::new_for_http().make_span_with(|req: &axum::extract::Request| {
                let id = req
                    .extensions()
                    .get::<RequestId>()
                    .and_then(|id| id.0.to_str().ok())
                    .unwrap_or("");
                tracing::info_span!("request", method = %req.method(), uri = %req.uri(), request_id = %id)
            }),
        )
        .layer(middleware::from_fn(crate::api::request_id::request_id))
        .layer(middleware::map_response_with_state(state.clone(), served_by))
        .with_state(state)
}

/// `X-Served-By` (`--served-by`) on every response, errors included: which replica behind a router answered.
async fn served_by(State(state): State<AppState>, mut resp: Response) -> Response {
    if let Some(name) = &state.served_by {
        resp.headers_mut().insert("x-served-by", name.clone());
    }
    resp
}

/// The answer to a request whose handling panicked; the panic's message goes to the log, not to the client.
fn panic_response(panic: Box<dyn std::any::Any + Send + 'static>) -> Response {
    let what = panic
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| panic.downcast_ref::<String>().cloned())
        .unwrap_or_default();
    tracing::error!(panic = %what, "a request handler panicked");
    ApiError::internal("the server failed while handling this request").into_response()
}

/// A handler that panics: the panic layer's test.
#[cfg(test)]
async fn test_panic() -> Response {
    panic!("test panic")
}

async fn middleware_error(err: BoxError) -> ApiError {
    if err.is::<tower::timeout::error::Elapsed>() {
        ApiError::new(
            StatusCode::GATEWAY_TIMEOUT,
            "timeout",
            "the request did not finish in time",
        )
    } else if err.is::<tower::load_shed::error::Overloaded>() {
        ApiError::service_unavailable("overloaded", "too many concurrent requests; retry shortly", 1)
    } else {
        ApiError::internal(format!("middleware error: {err}"))
    }
}

/// Errors produced outside our handlers (405 from the router, 413 from the body-limit layer) have plain or empty
/// bodies; give them the same JSON shape as everything else.
async fn json_error_bodies(resp: Response) -> Response {
    let status = resp.status();
    let is_json = resp
        .headers()
        .get(header::CONTENT_TYPE)
        .is_some_and(|v| v.as_bytes().starts_with(b"application/json"));
    if !(status.is_client_error() || status.is_server_error()) || is_json {
        return resp;
    }
    let code = match status {
        StatusCode::METHOD_NOT_ALLOWED => "method_not_allowed",
        StatusCode::PAYLOAD_TOO_LARGE => "payload_too_large",
        StatusCode::NOT_FOUND => "not_found",
        StatusCode::UNSUPPORTED_MEDIA_TYPE => "unsupported_media_type",
        s if s.is_server_error() => "internal",
        _ => "bad_request",
    };
    let message = status.canonical_reason().unwrap_or("error").to_string();
    let (mut parts, _) = resp.into_parts();
    let mut new = ApiError::new(status, code, message).into_response();
    // Keep headers such as `Allow`; the body and its length are replaced.
    parts.headers.remove(header::CONTENT_LENGTH);
    for (k, v) in new.headers() {
        parts.headers.insert(k.clone(), v.clone());
    }
    Response::from_parts(parts, std::mem::take(new.body_mut()))
}

async fn no_route() -> ApiError {
    ApiError::not_found("no_route", "no such route; see /api/v1/openapi.json")
}
