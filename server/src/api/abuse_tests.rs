//! The rest of issue 12 over the HTTP API: memory-only uploads are never dropped, the render cost budget, memory
//! accounting, access rules and readiness.

use crate::app;
use crate::config::Limits;
use crate::service::backend::RenderBackends;
use crate::service::datasets::{DatasetStore, NewDataset, SourceDtype, VoxelData};
use crate::service::state::AppState;
use crate::service::testing::*;
use axum::body::Body;
use axum::http::{header, Request, StatusCode};
use axum::Router;
use serde_json::{json, Value};
use std::sync::Arc;

use super::tests::{get, send_owned as send, Reply};

const MIB: u64 = 1 << 20;

fn upload_req(query: &str, body: impl Into<Body>) -> Request<Body> {
    Request::post(format!("/api/v1/datasets?{query}"))
        .header(header::CONTENT_TYPE, "application/octet-stream")
        .body(body.into())
        .unwrap()
}

fn render_req(body: Value) -> Request<Body> {
    Request::post("/api/v1/render")
        .header(header::CONTENT_TYPE, "application/json")
        .body(Body::from(body.to_string()))
        .unwrap()
}

async fn render(app: &Router, body: Value) -> Reply {
    send(app.clone(), render_req(body)).await
}

/// A u8 dataset of `dims`, every voxel `fill`.
fn filled(name: &str, dims: [u32; 3], fill: u8) -> NewDataset {
    let count = dims.iter().map(|d| *d as usize).product();
    NewDataset {
        voxels: VoxelData::U8(vec![fill; count]),
        dims,
        name: name.into(),
        dtype: SourceDtype::U8,
        ..sphere(2)
    }
}

/// State with the placeholder renderer and the built-ins `b0`.. of `dims` each (u8).
fn state_with_builtins(limits: Limits, builtins: usize, dims: [u32; 3]) -> AppState {
    let store = Arc::new(DatasetStore::new(limits.memory_budget_bytes));
    for i in 0..builtins {
        let name = format!("b{i}");
        let n = name.clone();
        store
            .register_builtin(&name, Arc::new(move || Ok(filled(&n, dims, 100))))
            .expect("test builtin");
    }
    AppState::new(
        limits,
        store,
        RenderBackends::cpu_only(Box::new(PlaceholderBackend)),
        test_library(),
    )
    .expect("spawn worker")
}

// ---------------------------------------------------------------------------------------------------------------
// 1. Memory-only mode never drops a listed upload

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn memory_only_uploads_survive_rendering_the_builtins() {
    // The issue's scenario: three 24 MiB uploads under a 64 MiB budget, then every built-in rendered (four of
    // 8 MiB each here).
    let app = app(state_with_builtins(
        Limits {
            memory_budget_bytes: 64 * MIB,
            max_upload_bytes: 64 * MIB,
            // Every render reaches the store (no frame answered from the cache).
            frame_cache_bytes: 0,
            ..test_limits()
        },
        4,
        [256, 256, 128],
    ));
    let mut ids = Vec::new();
    let mut refused = Vec::new();
    for i in 0..3 {
        let r = send(
            app.clone(),
            upload_req(&format!("name=u{i}&dims=256,256,384&dtype=u8"), vec![i as u8; 24 << 20]),
        )
        .await;
        match r.status {
            StatusCode::CREATED => ids.push(r.json()["id"].as_str().unwrap().to_string()),
            _ => refused.push(r),
        }
    }
    // Two fit next to room for a built-in; the third is refused with a clear error instead of evicting another.
    assert_eq!(ids.len(), 2);
    assert_eq!(refused.len(), 1);
    let r = &refused[0];
    assert_eq!(r.status, StatusCode::INSUFFICIENT_STORAGE);
    assert_eq!(r.headers[header::CONTENT_TYPE], "application/json");
    assert_eq!(r.error().0, "memory_budget_full");
    let message = r.json()["error"]["message"].as_str().unwrap_or_default().to_string();
    assert!(message.contains("--store-dir"), "{message}");

    for _ in 0..2 {
        for b in 0..4 {
            let r = render(&app, json!({"dataset": format!("b{b}"), "width": 8, "height": 8})).await;
            assert_eq!(r.status, StatusCode::OK, "b{b}: {:?}", r.body);
        }
    }
    for id in &ids {
        assert_eq!(
            get(&app, &format!("/api/v1/datasets/{id}")).await.status,
            StatusCode::OK
        );
        let r = render(&app, json!({"dataset": id, "width": 8, "height": 8})).await;
        assert_eq!(r.status, StatusCode::OK, "{id}");
    }
    let health = get(&app, "/health").await.json();
    assert!(
        health["datasets"]["resident_bytes"].as_u64().unwrap() <= 64 * MIB,
        "{health}"
    );
}

// ---------------------------------------------------------------------------------------------------------------
// 2. The render cost budget

/// State with built-ins of the real ones' sizes (`refractive-cube` 128^3, `head` 256x256x225; filled, u8) under the
/// default limits but a larger memory budget.
fn full_size_state(limits: Limits) -> AppState {
    let store = Arc::new(DatasetStore::new(limits.memory_budget_bytes));
    for (id, dims) in [("refractive-cube", [128, 128, 128]), ("head", [256, 256, 225])] {
        store
            .register_builtin(id, Arc::new(move || Ok(filled(id, dims, 50))))
            .expect("test builtin");
    }
    AppState::new(
        limits,
        store,
        RenderBackends::cpu_only(Box::new(PlaceholderBackend)),
        test_library(),
    )
    .expect("spawn worker")
}

fn request(v: Value) -> crate::service::request::RenderRequest {
    serde_json::from_value(v).expect("a render request")
}

#[tokio::test]
async fn the_cost_budget_admits_normal_requests_and_refuses_the_issues_example() {
    let state = full_size_state(Limits {
        memory_budget_bytes: 64 * MIB,
        ..Limits::default()
    });
    // The README's requests, the web client's largest full frames (1024 per side) in every mode, and the largest
    // RGBA frame.
    for ok in [
        json!({"dataset": "refractive-cube", "width": 512, "height": 512, "mode": "spectral", "bands": 31}),
        json!({"dataset": "refractive-cube", "width": 384, "height": 384, "mode": "spectral_refractive"}),
        json!({"dataset": "head", "width": 512, "height": 512, "mode": "rgba"}),
        json!({"dataset": "head", "width": 1024, "height": 1024, "mode": "spectral"}),
        json!({"dataset": "refractive-cube", "width": 1024, "height": 1024, "mode": "spectral_refractive"}),
        json!({"dataset": "refractive-cube", "width": 1024, "height": 1024, "mode": "spectral_refractive",
               "dispersion_tolerance": 0}),
        json!({"dataset": "head", "width": 4096, "height": 4096, "mode": "rgba"}),
    ] {
        assert!(state.prepare(request(ok.clone())).is_ok(), "{ok}");
    }
    // The issue's: 4096x4096, 64 bands, exact dispersion.
    let app = app(state);
    let r = render(
        &app,
        json!({"dataset": "refractive-cube", "width": 4096, "height": 4096, "mode": "spectral_refractive",
               "bands": 64, "dispersion_tolerance": 0, "renderer": "cpu"}),
    )
    .await;
    assert_eq!(r.status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(r.error(), ("render_too_expensive".into(), Some("width".into())));
    let message = r.json()["error"]["message"].as_str().unwrap_or_default().to_string();
    for field in [
        "`width`",
        "`height`",
        "`step`",
        "`bands`",
        "`max_reflections`",
        "`dispersion_tolerance`",
        "--max-render-cost",
    ] {
        assert!(message.contains(field), "{field} missing from: {message}");
    }
    // The same as a GET.
    let r = get(
        &app,
        "/api/v1/render?dataset=refractive-cube&width=4096&height=4096&mode=spectral_refractive&bands=64&dispersion_tolerance=0",
    )
    .await;
    assert_eq!(r.status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(r.error(), ("render_too_expensive".into(), Some("width".into())));
}

#[tokio::test]
async fn the_cost_refusal_names_the_field_that_drives_it() {
    // 16^3 test sphere: 56 steps at 0.5. A budget of 64 x 64 pixels x 56 steps x 31 bands.
    let max = 64 * 64 * 56 * 31;
    let app = app(state_with(
        Limits {
            max_render_cost: max,
            ..test_limits()
        },
        RenderBackends::cpu_only(Box::new(PlaceholderBackend)),
    ));
    let base = json!({"dataset": "cube", "width": 64, "height": 64, "mode": "spectral"});
    let with = |extra: Value| {
        let mut b = base.clone();
        for (k, v) in extra.as_object().unwrap() {
            b[k] = v.clone();
        }
        b
    };
    assert_eq!(render(&app, base.clone()).await.status, StatusCode::OK);
    for (extra, field) in [
        (json!({"bands": 64}), "bands"),
        (json!({"step": 0.2}), "step"),
        (json!({"width": 65}), "width"),
        (json!({"width": 32, "height": 129}), "height"),
        (
            json!({"mode": "spectral_refractive", "width": 16, "height": 16, "max_reflections": 32}),
            "max_reflections",
        ),
        (
            json!({"mode": "spectral_refractive", "width": 16, "height": 16, "max_reflections": 1, "dispersion_tolerance": 0}),
            "dispersion_tolerance",
        ),
    ] {
        let r = render(&app, with(extra.clone())).await;
        assert_eq!(r.status, StatusCode::UNPROCESSABLE_ENTITY, "{extra}");
        assert_eq!(
            r.error(),
            ("render_too_expensive".into(), Some(field.into())),
            "{extra}"
        );
    }
    // RGBA counts one band: 31 times the pixels fit.
    let r = render(
        &app,
        json!({"dataset": "cube", "width": 352, "height": 352, "mode": "rgba"}),
    )
    .await;
    assert_eq!(r.status, StatusCode::OK);
}

// ---------------------------------------------------------------------------------------------------------------
// 4. Memory accounting

/// A request body that sends what it is given and ends when the sender is dropped.
struct Trickle(tokio::sync::mpsc::Receiver<axum::body::Bytes>);

impl http_body::Body for Trickle {
    type Data = axum::body::Bytes;
    type Error = std::convert::Infallible;
    fn poll_frame(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<Option<Result<http_body::Frame<axum::body::Bytes>, Self::Error>>> {
        self.0
            .poll_recv(cx)
            .map(|chunk| chunk.map(|c| Ok(http_body::Frame::data(c))))
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_uploads_are_reserved_against_the_budget_together() {
    // 8 MiB: each 5 MiB upload fits next to the 4 KiB built-in, two do not.
    let app = app(state_with(
        Limits {
            max_upload_bytes: 8 * MIB,
            ..test_limits()
        },
        RenderBackends::cpu_only(Box::new(PlaceholderBackend)),
    ));
    let five = 5 * MIB as usize;
    let (tx, rx) = tokio::sync::mpsc::channel(1);
    let first = tokio::spawn(send(
        app.clone(),
        upload_req("name=first&dims=1024,1024,5&dtype=u8", Body::new(Trickle(rx))),
    ));
    let chunk = axum::body::Bytes::from(vec![1u8; five / 5]);
    tx.send(chunk.clone()).await.unwrap();
    // The channel holds one chunk: this returns once the handler has read the first, so it has its reservation.
    tx.send(chunk.clone()).await.unwrap();
    let health = get(&app, "/health").await.json();
    assert_eq!(health["memory"]["reserved_bytes"], 5 * MIB, "{health}");
    assert_eq!(health["memory"]["used_bytes"], 5 * MIB + 4096, "{health}");
    assert_eq!(health["memory"]["budget_bytes"], 8 * MIB, "{health}");
    // The second is refused at once, before its body is read, not accepted beside the first.
    let second = send(
        app.clone(),
        upload_req("name=second&dims=1024,1024,5&dtype=u8", vec![2u8; five]),
    )
    .await;
    assert_eq!(second.status, StatusCode::INSUFFICIENT_STORAGE);
    assert_eq!(second.error().0, "memory_budget_full");
    for _ in 0..3 {
        tx.send(chunk.clone()).await.unwrap();
    }
    drop(tx);
    let first = first.await.unwrap();
    assert_eq!(first.status, StatusCode::CREATED, "{:?}", first.body);
    let health = get(&app, "/health").await.json();
    assert_eq!(health["memory"]["reserved_bytes"], 0, "{health}");
    assert_eq!(health["memory"]["pinned_bytes"], 5 * MIB, "{health}");
    let names: Vec<Value> = get(&app, "/api/v1/datasets").await.json()["datasets"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d["name"].clone())
        .collect();
    assert_eq!(names, vec![json!("Test sphere"), json!("first")]);

    // A failed upload gives its reservation back.
    let r = send(
        app.clone(),
        upload_req("name=short&dims=16,16,16&dtype=u8", vec![0u8; 100]),
    )
    .await;
    assert_eq!(r.status, StatusCode::BAD_REQUEST);
    assert_eq!(get(&app, "/health").await.json()["memory"]["reserved_bytes"], 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_number_of_datasets_is_capped() {
    let app = app(state_with(
        Limits {
            max_datasets: 2,
            ..test_limits()
        },
        RenderBackends::cpu_only(Box::new(PlaceholderBackend)),
    ));
    let up = |name: &str| upload_req(&format!("name={name}&dims=2,2,2&dtype=u8"), vec![0u8; 8]);
    let a = send(app.clone(), up("a")).await;
    assert_eq!(a.status, StatusCode::CREATED);
    // An upload in progress holds a place too.
    let (tx, rx) = tokio::sync::mpsc::channel(1);
    let slow = tokio::spawn(send(
        app.clone(),
        upload_req("name=slow&dims=2,2,2&dtype=u8", Body::new(Trickle(rx))),
    ));
    tx.send(axum::body::Bytes::from_static(&[0u8; 4])).await.unwrap();
    tx.send(axum::body::Bytes::from_static(&[0u8; 4])).await.unwrap();
    let r = send(app.clone(), up("c")).await;
    assert_eq!(r.status, StatusCode::INSUFFICIENT_STORAGE);
    assert_eq!(r.error().0, "too_many_datasets");
    assert!(r.json()["error"]["message"]
        .as_str()
        .unwrap_or_default()
        .contains("--max-datasets"));
    // File uploads count the same.
    let nrrd = crate::formats::nrrd::write_nrrd("uchar", [2, 2, 2], [1.0; 3], &[7u8; 8], false);
    let r = send(app.clone(), upload_req("name=file&format=nrrd", nrrd.clone())).await;
    assert_eq!(r.error().0, "too_many_datasets");
    drop(tx);
    assert_eq!(slow.await.unwrap().status, StatusCode::CREATED);
    let id = a.json()["id"].as_str().unwrap().to_string();
    let r = send(
        app.clone(),
        Request::delete(format!("/api/v1/datasets/{id}"))
            .body(Body::empty())
            .unwrap(),
    )
    .await;
    assert_eq!(r.status, StatusCode::NO_CONTENT);
    assert_eq!(
        send(app.clone(), upload_req("name=file&format=nrrd", nrrd))
            .await
            .status,
        StatusCode::CREATED
    );
    let health = get(&app, "/health").await.json();
    assert_eq!(
        (
            health["datasets"]["uploads"].clone(),
            health["datasets"]["max_uploads"].clone()
        ),
        (json!(2), json!(2))
    );
}

#[tokio::test]
async fn precomputed_gradients_over_the_budget_are_refused() {
    // The 16^3 test sphere: 4 KiB of voxels, 32 KiB of gradients (8 B/voxel).
    let app = app(state_with(
        Limits {
            memory_budget_bytes: 30_000,
            ..test_limits()
        },
        RenderBackends::cpu_only(Box::new(PlaceholderBackend)),
    ));
    let body = |pre: bool| json!({"dataset": "cube", "width": 8, "height": 8, "precomputed_gradients": pre});
    assert_eq!(render(&app, body(false)).await.status, StatusCode::OK);
    let r = render(&app, body(true)).await;
    assert_eq!(r.status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(r.error(), ("out_of_range".into(), Some("precomputed_gradients".into())));
}

// ---------------------------------------------------------------------------------------------------------------
// 5. Access

const TOKEN: &str = "test-token-0123456789";

fn guarded(token_for_renders: bool, hosts: &[&str], origins: &[&str]) -> Router {
    let policy = crate::api::access::AccessPolicy::new(
        vec![TOKEN.to_string()],
        None,
        token_for_renders,
        &hosts.iter().map(|h| h.to_string()).collect::<Vec<_>>(),
        &origins.iter().map(|o| o.to_string()).collect::<Vec<_>>(),
    )
    .unwrap();
    crate::api::routes::app_with_access(test_state(), policy)
}

fn with_header(mut req: Request<Body>, name: &'static str, value: &str) -> Request<Body> {
    req.headers_mut()
        .insert(name, axum::http::HeaderValue::from_str(value).unwrap());
    req
}

fn bearer(req: Request<Body>, token: &str) -> Request<Body> {
    with_header(req, "authorization", &format!("Bearer {token}"))
}

fn small_upload() -> Request<Body> {
    upload_req("name=a&dims=2,2,2&dtype=u8", vec![0u8; 8])
}

fn render_get_req() -> Request<Body> {
    Request::get("/api/v1/render?dataset=cube&width=8&height=8")
        .body(Body::empty())
        .unwrap()
}

/// A JSON error with `status` and `code`.
fn assert_refused(r: &Reply, status: StatusCode, code: &str) {
    assert_eq!(r.status, status, "{:?}", r.body);
    assert_eq!(r.headers[header::CONTENT_TYPE], "application/json");
    assert_eq!(r.error().0, code);
}

#[tokio::test]
async fn mutations_need_a_token_when_one_is_configured() {
    let app = guarded(false, &[], &[]);
    let r = send(app.clone(), small_upload()).await;
    assert_refused(&r, StatusCode::UNAUTHORIZED, "token_required");
    assert!(r.headers[header::WWW_AUTHENTICATE]
        .to_str()
        .unwrap()
        .starts_with("Bearer"));
    let r = send(app.clone(), bearer(small_upload(), "test-token-wrong-0000")).await;
    assert_refused(&r, StatusCode::UNAUTHORIZED, "invalid_token");
    assert!(r.headers[header::WWW_AUTHENTICATE]
        .to_str()
        .unwrap()
        .contains("invalid_token"));
    let r = send(app.clone(), with_header(small_upload(), "authorization", TOKEN)).await;
    assert_refused(&r, StatusCode::UNAUTHORIZED, "invalid_token");
    let r = send(app.clone(), bearer(small_upload(), TOKEN)).await;
    assert_eq!(r.status, StatusCode::CREATED);
    let id = r.json()["id"].as_str().unwrap().to_string();
    let delete = || {
        Request::delete(format!("/api/v1/datasets/{id}"))
            .body(Body::empty())
            .unwrap()
    };
    assert_refused(
        &send(app.clone(), delete()).await,
        StatusCode::UNAUTHORIZED,
        "token_required",
    );
    assert_eq!(
        get(&app, &format!("/api/v1/datasets/{id}")).await.status,
        StatusCode::OK
    );
    // Renders and reads stay open without --token-for-renders.
    assert_eq!(send(app.clone(), render_get_req()).await.status, StatusCode::OK);
    assert_eq!(
        render(&app, json!({"dataset": "cube", "width": 8, "height": 8}))
            .await
            .status,
        StatusCode::OK
    );
    assert_eq!(get(&app, "/api/v1/datasets").await.status, StatusCode::OK);
    assert_eq!(
        send(app.clone(), bearer(delete(), TOKEN)).await.status,
        StatusCode::NO_CONTENT
    );
    // Without any token configured (the default), mutations are open as before.
    let open = app_default();
    assert_eq!(send(open, small_upload()).await.status, StatusCode::CREATED);
}

fn app_default() -> Router {
    app(test_state())
}

#[tokio::test]
async fn renders_need_the_token_with_token_for_renders() {
    let app = guarded(true, &[], &[]);
    let post = || render_req(json!({"dataset": "cube", "width": 8, "height": 8}));
    let by_path = || {
        Request::post("/api/v1/datasets/cube/render")
            .header(header::CONTENT_TYPE, "application/json")
            .body(Body::from(r#"{"width": 8, "height": 8}"#))
            .unwrap()
    };
    for (name, req) in [("get", render_get_req()), ("post", post()), ("path", by_path())] {
        assert_refused(
            &send(app.clone(), req).await,
            StatusCode::UNAUTHORIZED,
            "token_required",
        );
        let _ = name;
    }
    for req in [render_get_req(), post(), by_path()] {
        assert_eq!(send(app.clone(), bearer(req, TOKEN)).await.status, StatusCode::OK);
    }
    // Health, metrics and reads stay open.
    for uri in [
        "/health",
        "/health/ready",
        "/metrics",
        "/api/v1/datasets",
        "/api/v1/openapi.json",
    ] {
        assert_eq!(get(&app, uri).await.status, StatusCode::OK, "{uri}");
    }
}

#[tokio::test]
async fn only_allowed_host_names_reach_the_api() {
    let app = app_default();
    let at = |host: &str, uri: &str| with_header(Request::get(uri).body(Body::empty()).unwrap(), "host", host);
    for host in [
        "localhost:8080",
        "127.0.0.1:8080",
        "[::1]:8080",
        "10.0.0.7",
        "viewer.localhost",
    ] {
        assert_eq!(
            send(app.clone(), at(host, "/api/v1/datasets")).await.status,
            StatusCode::OK,
            "{host}"
        );
    }
    // DNS rebinding: a page of evil.example whose name now resolves to this server.
    let r = send(app.clone(), at("evil.example:8080", "/api/v1/datasets")).await;
    assert_refused(&r, StatusCode::FORBIDDEN, "host_not_allowed");
    let r = send(app.clone(), with_header(small_upload(), "host", "evil.example")).await;
    assert_refused(&r, StatusCode::FORBIDDEN, "host_not_allowed");
    // Probes are not checked: an orchestrator names the server as it likes.
    assert_eq!(
        send(app.clone(), at("spectravol-0.internal", "/health/ready"))
            .await
            .status,
        StatusCode::OK
    );
    assert_eq!(
        send(app.clone(), at("prometheus-target", "/metrics")).await.status,
        StatusCode::OK
    );
    // --allowed-hosts adds names.
    let app = guarded(false, &["spectravol.example.com", ".corp.test"], &[]);
    for host in ["spectravol.example.com", "a.corp.test:443"] {
        assert_eq!(
            send(app.clone(), at(host, "/api/v1/datasets")).await.status,
            StatusCode::OK,
            "{host}"
        );
    }
    let r = send(app.clone(), at("evil.example", "/api/v1/datasets")).await;
    assert_refused(&r, StatusCode::FORBIDDEN, "host_not_allowed");
}

#[tokio::test]
async fn cors_is_off_by_default_and_cross_site_pages_are_refused() {
    let app = app_default();
    let origin = "https://viewer.example.org";
    // Same-origin and non-browser requests: served, with no CORS headers.
    let r = send(app.clone(), with_header(render_get_req(), "origin", origin)).await;
    assert_eq!(r.status, StatusCode::OK);
    assert!(!r.headers.contains_key("access-control-allow-origin"));
    // Another site's <img> or form (the browser says cross-site): refused.
    let cross = |req: Request<Body>| with_header(with_header(req, "sec-fetch-site", "cross-site"), "origin", origin);
    assert_refused(
        &send(app.clone(), cross(render_get_req())).await,
        StatusCode::FORBIDDEN,
        "cross_site_request",
    );
    assert_refused(
        &send(app.clone(), cross(small_upload())).await,
        StatusCode::FORBIDDEN,
        "cross_site_request",
    );
    let r = send(
        app.clone(),
        with_header(render_get_req(), "sec-fetch-site", "same-origin"),
    )
    .await;
    assert_eq!(r.status, StatusCode::OK);

    // --cors-origins: that origin may call the API and read the answers; preflights are answered.
    let app = guarded(false, &[], &[origin]);
    let r = send(app.clone(), cross(render_get_req())).await;
    assert_eq!(r.status, StatusCode::OK);
    assert_eq!(r.headers["access-control-allow-origin"], origin);
    assert!(r.headers["access-control-expose-headers"]
        .to_str()
        .unwrap()
        .contains("x-render-time-ms"));
    let preflight = Request::builder()
        .method("OPTIONS")
        .uri("/api/v1/datasets?name=a&dims=2,2,2&dtype=u8")
        .header("origin", origin)
        .header("access-control-request-method", "POST")
        .header("access-control-request-headers", "authorization,content-type")
        .body(Body::empty())
        .unwrap();
    let r = send(app.clone(), preflight).await;
    assert!(r.status.is_success(), "{}", r.status);
    assert_eq!(r.headers["access-control-allow-origin"], origin);
    // An upload from there still needs the token.
    let r = send(app.clone(), cross(small_upload())).await;
    assert_refused(&r, StatusCode::UNAUTHORIZED, "token_required");
    assert_eq!(r.headers["access-control-allow-origin"], origin);
    // Another origin is not allowed.
    let r = send(
        app.clone(),
        with_header(
            with_header(render_get_req(), "sec-fetch-site", "cross-site"),
            "origin",
            "https://evil.example",
        ),
    )
    .await;
    assert_refused(&r, StatusCode::FORBIDDEN, "cross_site_request");
    assert!(!r.headers.contains_key("access-control-allow-origin"));
}

#[tokio::test]
async fn uploads_require_their_content_type() {
    let app = app_default();
    for content_type in [
        None,
        Some("text/plain"),
        Some("application/x-www-form-urlencoded"),
        Some("multipart/form-data; boundary=x"),
    ] {
        let mut req = Request::post("/api/v1/datasets?name=a&dims=2,2,2&dtype=u8");
        if let Some(t) = content_type {
            req = req.header(header::CONTENT_TYPE, t);
        }
        let r = send(app.clone(), req.body(Body::from(vec![0u8; 8])).unwrap()).await;
        assert_refused(&r, StatusCode::UNSUPPORTED_MEDIA_TYPE, "unsupported_media_type");
        assert!(r.json()["error"]["message"]
            .as_str()
            .unwrap()
            .contains("application/octet-stream"));
    }
    let r = send(
        app.clone(),
        Request::post("/api/v1/datasets?name=a&dims=2,2,2&dtype=u8")
            .header(header::CONTENT_TYPE, "Application/Octet-Stream; charset=binary")
            .body(Body::from(vec![0u8; 8]))
            .unwrap(),
    )
    .await;
    assert_eq!(r.status, StatusCode::CREATED);
}

// ---------------------------------------------------------------------------------------------------------------
// 6. Readiness

#[tokio::test]
async fn readiness_fails_while_the_store_directory_is_unavailable() {
    let dir = std::env::temp_dir().join(format!("spectravol-ready-{}", crate::service::store_dir::random_id()));
    let app = app(state_with_store_dir(&dir, "r1"));
    assert_eq!(get(&app, "/health/ready").await.status, StatusCode::OK);
    std::fs::remove_dir_all(&dir).unwrap();
    let r = get(&app, "/health/ready").await;
    assert_eq!(r.status, StatusCode::SERVICE_UNAVAILABLE);
    assert_eq!(r.error().0, "store_unavailable");
    assert!(r.headers.contains_key(header::RETRY_AFTER));
    let health = get(&app, "/health").await.json();
    assert_eq!(health["status"], "degraded");
    assert_eq!(health["problems"], json!(["store_unavailable"]));
    let metrics = String::from_utf8(get(&app, "/metrics").await.body.to_vec()).unwrap();
    assert!(metrics.contains("spectravol_ready 0"), "{metrics}");
    // Back again: ready, and no probe file is left behind.
    std::fs::create_dir_all(&dir).unwrap();
    assert_eq!(get(&app, "/health/ready").await.status, StatusCode::OK);
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 0);
    let _ = std::fs::remove_dir_all(&dir);
}
