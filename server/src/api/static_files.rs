//! The web client (`client-web/`), embedded in the binary so that serving it never depends on the working
//! directory. No build step: the files are served as written.

use axum::http::{header, HeaderValue};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::Router;

const JS: &str = "text/javascript; charset=utf-8";

/// The web client's files: (path, body, content type). Every ES module a file imports must be here (tested).
pub const FILES: &[(&str, &str, &str)] = &[
    (
        "/",
        include_str!("../../../client-web/index.html"),
        "text/html; charset=utf-8",
    ),
    (
        "/style.css",
        include_str!("../../../client-web/style.css"),
        "text/css; charset=utf-8",
    ),
    ("/app.js", include_str!("../../../client-web/app.js"), JS),
    ("/api.js", include_str!("../../../client-web/api.js"), JS),
    ("/camera.js", include_str!("../../../client-web/camera.js"), JS),
    ("/scheduler.js", include_str!("../../../client-web/scheduler.js"), JS),
    ("/preview.js", include_str!("../../../client-web/preview.js"), JS),
    ("/presets.js", include_str!("../../../client-web/presets.js"), JS),
    ("/tf-model.js", include_str!("../../../client-web/tf-model.js"), JS),
    ("/tf-editor.js", include_str!("../../../client-web/tf-editor.js"), JS),
    ("/surfaces.js", include_str!("../../../client-web/surfaces.js"), JS),
];

/// The web client's (method, path) pairs: not API routes, so not in the OpenAPI document.
pub fn static_routes() -> impl Iterator<Item = (&'static str, &'static str)> {
    FILES.iter().map(|(path, _, _)| ("get", *path))
}

/// Routes for the embedded client; merged into [`crate::api::app`].
pub fn routes<S: Clone + Send + Sync + 'static>() -> Router<S> {
    FILES.iter().fold(Router::new(), |router, &(path, body, content_type)| {
        router.route(path, get(move || async move { file(body, content_type) }))
    })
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
