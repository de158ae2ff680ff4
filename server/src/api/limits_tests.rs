//! The service under abuse (issue 12): load shedding that spares `/health`, the upload bound, panics, uploads that
//! time out, hidden characters in names, NRRD byte skips, `--max-steps`.

use crate::api::upload::upload_gate;
use crate::app;
use crate::config::Limits;
use crate::service::backend::RenderBackends;
use crate::service::cpu::CpuBackend;
use crate::service::materials::OpticsLibrary;
use crate::service::testing::*;
use axum::body::{Body, Bytes};
use axum::http::{header, Request, StatusCode};

use serde_json::{json, Value};
use std::sync::Arc;
use std::time::Duration;

use super::tests::{gated, get, send_owned as send, wait_started};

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

fn dataset_names(v: &Value) -> Vec<String> {
    v["datasets"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|d| d["name"].as_str().map(str::to_string))
                .collect()
        })
        .unwrap_or_default()
}

/// A request body that sends what it is given and ends when the sender is dropped.
struct Trickle(tokio::sync::mpsc::Receiver<Bytes>);

impl http_body::Body for Trickle {
    type Data = Bytes;
    type Error = std::convert::Infallible;
    fn poll_frame(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<Option<Result<http_body::Frame<Bytes>, Self::Error>>> {
        self.0
            .poll_recv(cx)
            .map(|chunk| chunk.map(|c| Ok(http_body::Frame::data(c))))
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_and_metrics_are_never_shed() {
    let (app, started, release) = gated(Limits {
        max_concurrency: 1,
        max_upload_concurrency: 1,
        ..test_limits()
    });
    let render = tokio::spawn(send(
        app.clone(),
        render_req(json!({"dataset": "cube", "width": 8, "height": 8})),
    ));
    wait_started(&started).await;
    // Every permit is taken: other routes are shed, health still answers.
    let r = get(&app, "/api/v1/materials").await;
    assert_eq!(r.status, StatusCode::SERVICE_UNAVAILABLE);
    assert_eq!(r.error().0, "overloaded");
    for _ in 0..3 {
        let r = get(&app, "/health").await;
        assert_eq!(r.status, StatusCode::OK);
        assert_eq!(r.json()["status"], "ok");
        assert_eq!(get(&app, "/metrics").await.status, StatusCode::OK);
    }
    release.send(()).unwrap();
    assert_eq!(render.await.unwrap().status, StatusCode::OK);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn slow_uploads_have_their_own_bound_and_leave_renders_their_permits() {
    let app = app(state_with(
        Limits {
            max_concurrency: 1,
            max_upload_concurrency: 1,
            ..test_limits()
        },
        RenderBackends::cpu_only(Box::new(PlaceholderBackend)),
    ));
    // An upload whose body stops half-way: it holds the one upload permit.
    let (tx, rx) = tokio::sync::mpsc::channel(1);
    let slow = tokio::spawn(send(
        app.clone(),
        upload_req("name=slow&dims=2,2,2&dtype=u8", Body::new(Trickle(rx))),
    ));
    tx.send(Bytes::from_static(&[0u8; 2])).await.unwrap();
    // The channel holds one chunk: this returns once the handler has read the first, so it holds the permit.
    tx.send(Bytes::from_static(&[0u8; 2])).await.unwrap();
    // A second upload is shed while it waits ...
    let shed = send(app.clone(), upload_req("name=second&dims=2,2,2&dtype=u8", vec![1u8; 8])).await;
    assert_eq!(shed.status, StatusCode::SERVICE_UNAVAILABLE);
    assert_eq!(shed.error().0, "overloaded");
    assert!(shed.headers.contains_key(header::RETRY_AFTER));
    // ... but renders and reads are not: the upload does not hold their permit.
    let r = send(
        app.clone(),
        render_req(json!({"dataset": "cube", "width": 8, "height": 8})),
    )
    .await;
    assert_eq!(r.status, StatusCode::OK, "{:?}", r.body);
    assert_eq!(get(&app, "/api/v1/datasets").await.status, StatusCode::OK);
    // The rest of the body arrives: the upload completes and frees its permit.
    tx.send(Bytes::from_static(&[0u8; 2])).await.unwrap();
    tx.send(Bytes::from_static(&[0u8; 2])).await.unwrap();
    drop(tx);
    assert_eq!(slow.await.unwrap().status, StatusCode::CREATED);
    let r = send(app.clone(), upload_req("name=third&dims=2,2,2&dtype=u8", vec![1u8; 8])).await;
    assert_eq!(r.status, StatusCode::CREATED);
}

#[tokio::test]
async fn a_panicking_handler_answers_a_json_500() {
    let app = app(test_state());
    for _ in 0..2 {
        let r = get(&app, "/test/panic").await;
        assert_eq!(r.status, StatusCode::INTERNAL_SERVER_ERROR);
        assert_eq!(r.headers[header::CONTENT_TYPE], "application/json");
        assert_eq!(r.error(), ("internal".into(), None));
        assert!(!r.json()["error"]["message"]
            .as_str()
            .unwrap_or("")
            .contains("test panic"));
    }
    assert_eq!(get(&app, "/health").await.status, StatusCode::OK);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_upload_that_timed_out_never_inserts_its_dataset() {
    let app = app(state_with(
        Limits {
            upload_timeout: Duration::from_millis(300),
            ..test_limits()
        },
        RenderBackends::cpu_only(Box::new(PlaceholderBackend)),
    ));
    let nrrd = crate::formats::nrrd::write_nrrd("uchar", [2, 2, 2], [1.0; 3], &[7u8; 8], true);
    for (name, query, body) in [
        ("late-raw", "dims=2,2,2&dtype=u8", vec![1u8; 8]),
        ("late-nrrd", "format=nrrd", nrrd),
    ] {
        // The upload is held between decoding and insertion until after its timeout has answered.
        let (release, passed) = upload_gate::hold(name);
        let r = send(app.clone(), upload_req(&format!("name={name}&{query}"), body)).await;
        assert_eq!(r.status, StatusCode::GATEWAY_TIMEOUT, "{name}");
        assert_eq!(r.error().0, "timeout");
        release.send(()).unwrap();
        tokio::task::spawn_blocking(move || passed.recv_timeout(Duration::from_secs(10)))
            .await
            .unwrap()
            .expect("the held upload went on");
        let names = dataset_names(&get(&app, "/api/v1/datasets").await.json());
        assert!(
            !names.iter().any(|n| n == name),
            "{name} was inserted after its 504: {names:?}"
        );
    }
    // Without the hold, the same upload is stored.
    let r = send(
        app.clone(),
        upload_req("name=on-time&dims=2,2,2&dtype=u8", vec![1u8; 8]),
    )
    .await;
    assert_eq!(r.status, StatusCode::CREATED);
}

#[tokio::test]
async fn names_and_units_with_hidden_characters_are_refused() {
    let app = app(test_state());
    // Right-to-left override, zero-width space, zero-width joiner, byte-order mark, soft hyphen, left-to-right
    // isolate, a line separator, a tag character, and a C1 control.
    for hidden in [
        "%E2%80%AE",
        "%E2%80%8B",
        "%E2%80%8D",
        "%EF%BB%BF",
        "%C2%AD",
        "%E2%81%A6",
        "%E2%80%A8",
        "%F3%A0%80%81",
        "%C2%85",
    ] {
        let r = send(
            app.clone(),
            upload_req(&format!("name=head{hidden}gpj.exe&dims=2,2,2&dtype=u8"), vec![0u8; 8]),
        )
        .await;
        assert_eq!(r.status, StatusCode::UNPROCESSABLE_ENTITY, "{hidden}");
        assert_eq!(r.error(), ("invalid_value".into(), Some("name".into())), "{hidden}");
        let r = send(
            app.clone(),
            upload_req(&format!("name=ok&units=H{hidden}U&dims=2,2,2&dtype=u8"), vec![0u8; 8]),
        )
        .await;
        assert_eq!(r.error(), ("invalid_value".into(), Some("units".into())), "{hidden}");
    }
    assert_eq!(dataset_names(&get(&app, "/api/v1/datasets").await.json()).len(), 1);
    // Letters of any script are fine.
    let r = send(
        app.clone(),
        upload_req(
            "name=Kopf%20%C3%BC%20%E9%A0%AD%20%D7%A8%D7%90%D7%A9&dims=2,2,2&dtype=u8",
            vec![0u8; 8],
        ),
    )
    .await;
    assert_eq!(r.status, StatusCode::CREATED, "{:?}", r.body);
    assert_eq!(r.json()["name"], "Kopf ü 頭 ראש");
}

#[tokio::test]
async fn an_nrrd_byte_skip_past_the_limit_is_refused() {
    // The upload limit in tests is 1 MiB: a gzip stream that really holds 2 MiB to skip.
    let mut stream = vec![0u8; 2 << 20];
    stream.extend(1..=8u8);
    let gz = {
        use std::io::Write;
        let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
        enc.write_all(&stream).unwrap();
        enc.finish().unwrap()
    };
    let file = |skip: usize| {
        let mut f = format!("NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2 2\nencoding: gzip\nbyte skip: {skip}\n\n")
            .into_bytes();
        f.extend_from_slice(&gz);
        f
    };
    let app = app(test_state());
    let r = send(app.clone(), upload_req("name=skip&format=nrrd", file(2 << 20))).await;
    assert_eq!(r.status, StatusCode::UNPROCESSABLE_ENTITY, "{:?}", r.body);
    assert_eq!(r.error(), ("invalid_file".into(), Some("body".into())));
    let message = r.json()["error"]["message"].as_str().unwrap_or("").to_string();
    assert!(message.contains("byte skip") && message.contains("limit"), "{message}");
    assert_eq!(dataset_names(&get(&app, "/api/v1/datasets").await.json()).len(), 1);
}

#[tokio::test]
async fn max_steps_reaches_the_renderer() {
    // The real CPU renderer builds its scene with the service's step limit.
    let cpu = |max_steps: u32| {
        app(state_with(
            Limits {
                max_steps_per_ray: max_steps,
                ..test_limits()
            },
            RenderBackends::cpu_only(Box::new(CpuBackend::new(Arc::new(OpticsLibrary::default())))),
        ))
    };
    // The 16^3 test sphere's diagonal is 27.7 voxels: 5543 steps of 0.005, over the scene builder's default of
    // 4096 but within the service's 16384.
    let body = |step: f64| json!({"dataset": "cube", "width": 4, "height": 4, "step": step, "renderer": "cpu"});
    let r = send(cpu(16384), render_req(body(0.005))).await;
    assert_eq!(r.status, StatusCode::OK, "{}", String::from_utf8_lossy(&r.body));
    // A small limit is applied as before: a 422 naming `step`.
    let small = cpu(100);
    let r = send(small.clone(), render_req(body(0.25))).await;
    assert_eq!(r.status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(r.error(), ("out_of_range".into(), Some("step".into())));
    let r = send(small, render_req(body(0.5))).await;
    assert_eq!(r.status, StatusCode::OK, "{}", String::from_utf8_lossy(&r.body));
}
