//! The web client (`client-web/`), embedded in the binary so that serving it never depends on the working
//! directory. No build step: the files are served as written.

use axum::http::{header, HeaderValue};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::Router;

const INDEX_HTML: &str = include_str!("../../../client-web/index.html");
const APP_JS: &str = include_str!("../../../client-web/app.js");
const PREVIEW_JS: &str = include_str!("../../../client-web/preview.js");
const PRESETS_JS: &str = include_str!("../../../client-web/presets.js");
const STYLE_CSS: &str = include_str!("../../../client-web/style.css");

/// The web client's (method, path) pairs: not API routes, so not in the OpenAPI document.
pub const STATIC_ROUTES: &[(&str, &str)] = &[
    ("get", "/"),
    ("get", "/app.js"),
    ("get", "/preview.js"),
    ("get", "/presets.js"),
    ("get", "/style.css"),
];

/// Routes for the embedded client; merged into [`crate::api::app`].
pub fn routes<S: Clone + Send + Sync + 'static>() -> Router<S> {
    Router::new()
        .route("/", get(|| async { file(INDEX_HTML, "text/html; charset=utf-8") }))
        .route(
            "/app.js",
            get(|| async { file(APP_JS, "text/javascript; charset=utf-8") }),
        )
        .route(
            "/preview.js",
            get(|| async { file(PREVIEW_JS, "text/javascript; charset=utf-8") }),
        )
        .route(
            "/presets.js",
            get(|| async { file(PRESETS_JS, "text/javascript; charset=utf-8") }),
        )
        .route(
            "/style.css",
            get(|| async { file(STYLE_CSS, "text/css; charset=utf-8") }),
        )
}

fn file(body: &'static str, content_type: &'static str) -> Response {
    // no-cache (revalidate) rather than no-store: a new server version is picked up on reload.
    (
        [
            (header::CONTENT_TYPE, HeaderValue::from_static(content_type)),
            (header::CACHE_CONTROL, HeaderValue::from_static("no-cache")),
        ],
        body,
    )
        .into_response()
}
