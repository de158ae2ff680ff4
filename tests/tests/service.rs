//! The real service over a real `127.0.0.1:0` listener, with the real renderers (the wgpu renderer on lavapipe or
//! any GPU, and the CPU reference), small built-in datasets, and every endpoint and error path.

use std::sync::Arc;
use std::time::Duration;

use spectravol_server::app;
use spectravol_server::config::{ConnectionLimits, Limits};
use spectravol_server::serve::serve;
use spectravol_server::service::backend::default_backends;
use spectravol_server::service::builtins::{builtin_datasets_sized, register_builtins};
use spectravol_server::service::datasets::DatasetStore;
use spectravol_server::service::materials::OpticsLibrary;
use spectravol_server::AppState;
use spectravol_shared::metric::{diff_images, TOLERANCE};
use spectravol_tests::{AsyncClient, Body, Method};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

/// Starts the service with small built-ins and the real backends; returns a client for it.
async fn start() -> (AsyncClient, AppState) {
    start_with(Limits {
        queue_depth: 16,
        request_timeout: Duration::from_secs(120),
        ..Limits::default()
    })
    .await
}

async fn start_with(limits: Limits) -> (AsyncClient, AppState) {
    start_with_connections(limits, ConnectionLimits::default()).await
}

async fn start_with_connections(limits: Limits, connections: ConnectionLimits) -> (AsyncClient, AppState) {
    let store = Arc::new(DatasetStore::new(limits.memory_budget_bytes));
    assert_eq!(register_builtins(&store, builtin_datasets_sized(Some(40))), 4);
    let library = Arc::new(OpticsLibrary::default());
    let backends = default_backends(library.clone(), limits.memory_budget_bytes);
    let state = AppState::new(limits, store, backends, library).expect("worker");
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.expect("bind");
    let addr = listener.local_addr().expect("addr");
    let router = app(state.clone());
    tokio::spawn(serve(listener, router, connections, std::future::pending()));
    (AsyncClient::new(addr), state)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_datasets_materials_and_openapi() {
    let (http, _) = start().await;
    let h = http.get("/health").await;
    assert_eq!(h.status, 200);
    let h = h.json();
    let gpu = h["gpu_available"].as_bool().expect("gpu_available");
    assert_eq!(h["cpu_fallback"].as_bool(), Some(!gpu), "{h}");
    if gpu {
        assert_ne!(h["adapter"], "cpu", "{h}");
        assert!(
            ["hardware", "software"].contains(&h["adapter_kind"].as_str().unwrap_or("")),
            "{h}"
        );
        // The tests run on Mesa >= 25 (scripts/test), whose lavapipe is not known to leak.
        if std::env::var("SPECTRAVOL_REQUIRE_MESA_MAJOR").is_ok() {
            assert_eq!(h["warnings"], serde_json::json!([]), "{h}");
        }
    } else {
        eprintln!("NOTE: no GPU adapter (not even lavapipe): the service runs on the CPU fallback");
    }
    assert_eq!(h["datasets_resident"], 4);

    let list = http.get("/api/v1/datasets").await.json();
    let ids: Vec<&str> = list["datasets"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d["id"].as_str().unwrap())
        .collect();
    for id in ["cube", "refractive-cube", "head", "convection"] {
        assert!(ids.contains(&id), "{ids:?}");
    }
    let head = http.get("/api/v1/datasets/head").await.json();
    assert_eq!(head["dtype"], "u16");
    assert_eq!(head["histogram"].as_array().map(|h| h.len()), Some(256));
    assert_eq!(http.get("/api/v1/datasets/nope").await.status, 404);

    let materials = http.get("/api/v1/materials").await.json();
    let bk7 = materials["materials"]
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["name"] == "bk7")
        .expect("bk7")
        .clone();
    assert_eq!(bk7["ior"].as_array().map(|a| a.len()), Some(31));
    assert!(bk7["source"].as_str().unwrap().contains("Schott"), "{bk7}");
    assert_eq!(materials["units"]["k"], "1/mm");

    let doc = http.get("/api/v1/openapi.json").await.json();
    assert!(doc["paths"]["/api/v1/render"].is_object());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn gpu_and_cpu_renders_agree_end_to_end() {
    let (http, _) = start().await;
    for (dataset, mode) in [
        ("cube", "spectral"),
        ("cube", "rgba"),
        ("refractive-cube", "spectral_refractive"),
    ] {
        let body = |renderer: &str| {
            format!(
                r#"{{"dataset":"{dataset}","width":48,"height":48,"mode":"{mode}","bands":8,"renderer":"{renderer}"}}"#
            )
        };
        let cpu = http.post_json("/api/v1/render", &body("cpu")).await;
        assert_eq!(cpu.status, 200, "{}", String::from_utf8_lossy(&cpu.body));
        assert_eq!(cpu.header("x-renderer"), Some("cpu"));
        assert!(cpu
            .header("x-render-time-ms")
            .and_then(|t| t.parse::<f64>().ok())
            .is_some());
        let gpu = http.post_json("/api/v1/render", &body("gpu")).await;
        if gpu.status == 422 && gpu.json()["error"]["code"] == "renderer_unavailable" {
            eprintln!("NOTE: no GPU adapter, GPU/CPU comparison skipped");
            return;
        }
        assert_eq!(gpu.status, 200, "{}", String::from_utf8_lossy(&gpu.body));
        assert_ne!(gpu.header("x-renderer"), Some("cpu"));
        let d = diff_images(&gpu.png(), &cpu.png()).unwrap();
        println!("{dataset} {mode}: GPU vs CPU {d:?}");
        TOLERANCE.check(&d).unwrap_or_else(|e| panic!("{dataset} {mode}: {e}"));
    }
}

/// `lighting.shade_at` reaches both renderers: lit at the sample points the frame changes, and GPU and CPU agree.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn shading_at_the_sample_points_end_to_end() {
    let (http, _) = start().await;
    for mode in ["rgba", "spectral"] {
        let body = |renderer: &str, at: &str| {
            format!(
                r#"{{"dataset":"head","width":48,"height":48,"mode":"{mode}","bands":8,"renderer":"{renderer}","lighting":{{"shade_at":"{at}"}}}}"#
            )
        };
        let midpoint = http.post_json("/api/v1/render", &body("cpu", "segment_midpoint")).await;
        assert_eq!(midpoint.status, 200, "{}", String::from_utf8_lossy(&midpoint.body));
        let samples = http.post_json("/api/v1/render", &body("cpu", "sample_points")).await;
        assert_eq!(samples.status, 200, "{}", String::from_utf8_lossy(&samples.body));
        assert_ne!(
            midpoint.png().into_raw(),
            samples.png().into_raw(),
            "{mode}: the light moved"
        );
        let gpu = http.post_json("/api/v1/render", &body("gpu", "sample_points")).await;
        if gpu.status == 422 && gpu.json()["error"]["code"] == "renderer_unavailable" {
            eprintln!("NOTE: no GPU adapter, GPU/CPU comparison skipped");
            return;
        }
        assert_eq!(gpu.status, 200, "{}", String::from_utf8_lossy(&gpu.body));
        let d = diff_images(&gpu.png(), &samples.png()).unwrap();
        println!("head {mode} at sample points: GPU vs CPU {d:?}");
        TOLERANCE.check(&d).unwrap_or_else(|e| panic!("{mode}: {e}"));
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn get_form_upload_render_and_delete() {
    let (http, _) = start().await;
    let r = http
        .get("/api/v1/render?dataset=cube&width=32&height=24&mode=spectral&bands=4&azimuth=40")
        .await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    assert_eq!(r.png().dimensions(), (32, 24));

    // A 16^3 u8 sphere, uploaded raw.
    let n = 16usize;
    let voxels: Vec<u8> = (0..n * n * n)
        .map(|i| {
            let (x, y, z) = ((i % n) as f32, ((i / n) % n) as f32, (i / (n * n)) as f32);
            let c = (n as f32 - 1.0) / 2.0;
            if ((x - c).powi(2) + (y - c).powi(2) + (z - c).powi(2)).sqrt() < 6.0 {
                200
            } else {
                0
            }
        })
        .collect();
    let up = http
        .post(
            "/api/v1/datasets?name=ball&dims=16,16,16&dtype=u8&spacing=1,1,2",
            "application/octet-stream",
            voxels.as_slice(),
        )
        .await;
    assert_eq!(up.status, 201, "{}", String::from_utf8_lossy(&up.body));
    let id = up.json()["id"].as_str().unwrap().to_string();
    let tf = r#"{"points":[{"value":0,"rgb":[0,0,0],"alpha":0},{"value":100,"rgb":[1,0.5,0.2],"alpha":0.5},{"value":255,"rgb":[1,0.5,0.2],"alpha":0.5}]}"#;
    let body = format!(
        r#"{{"dataset":"{id}","width":32,"height":32,"mode":"rgba","transfer_function":{tf},"camera":{{"azimuth_deg":0,"elevation_deg":0,"distance":2}}}}"#
    );
    let img = http.post_json("/api/v1/render", &body).await.png();
    assert_ne!(
        img.get_pixel(16, 16),
        img.get_pixel(0, 0),
        "the uploaded ball is visible"
    );

    // A body shorter than dims x dtype: rejected, and no half dataset remains.
    let before = http.get("/api/v1/datasets").await.json()["datasets"]
        .as_array()
        .unwrap()
        .len();
    let bad = http
        .post(
            "/api/v1/datasets?name=short&dims=16,16,16&dtype=u16&spacing=1,1,1",
            "application/octet-stream",
            voxels.as_slice(),
        )
        .await;
    assert!(matches!(bad.status, 400 | 413), "{}", bad.status);
    assert!(!bad.error_field().is_empty(), "the error names the field");
    assert_eq!(
        http.get("/api/v1/datasets").await.json()["datasets"]
            .as_array()
            .unwrap()
            .len(),
        before
    );

    assert_eq!(http.delete(&format!("/api/v1/datasets/{id}")).await.status, 204);
    assert_eq!(http.get(&format!("/api/v1/datasets/{id}")).await.status, 404);
    let builtin = http.delete("/api/v1/datasets/cube").await;
    assert_eq!(builtin.status, 403);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_requests_get_json_errors_naming_the_field() {
    let (http, _) = start().await;
    let cases: [(&str, u16, &str); 7] = [
        (r#"{"dataset":"cube","width":32,"height":"#, 400, ""),
        (r#"{"dataset":"cube","width":32,"height":32,"colour":1}"#, 422, "colour"),
        (r#"{"dataset":"cube","width":0,"height":32}"#, 422, "width"),
        (r#"{"dataset":"cube","width":100000,"height":32}"#, 422, "width"),
        (
            r#"{"dataset":"cube","width":32,"height":32,"camera":{"azimuth_deg":0,"elevation_deg":0,"distance":1e400}}"#,
            422,
            "camera.distance",
        ),
        (r#"{"dataset":"cube","width":32,"height":32,"step":0}"#, 422, "step"),
        (
            r#"{"dataset":"cube","width":32,"height":32,"mode":"spectral","materials":{"points":[{"value":0,"material":"unobtainium"}]}}"#,
            422,
            "materials.points[0].material",
        ),
    ];
    for (body, status, field) in cases {
        let r = http.post_json("/api/v1/render", body).await;
        assert_eq!(r.status, status, "{body}: {}", String::from_utf8_lossy(&r.body));
        assert!(r.json()["error"]["code"].is_string(), "{body}");
        if !field.is_empty() {
            assert_eq!(r.error_field(), field, "{body}");
        }
    }
    let r = http
        .post_json("/api/v1/render", r#"{"dataset":"missing","width":8,"height":8}"#)
        .await;
    assert_eq!((r.status, r.error_field().as_str()), (404, "dataset"));
    // The service is still healthy after all that.
    assert_eq!(http.get("/health").await.status, 200);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_renders_all_complete() {
    let (http, _) = start().await;
    let tasks: Vec<_> = (0..6)
        .map(|i| {
            let http = http.clone();
            tokio::spawn(async move {
                let body = format!(r#"{{"dataset":"cube","width":24,"height":24,"mode":"spectral","bands":4,"camera":{{"azimuth_deg":{},"elevation_deg":10,"distance":2.5}}}}"#, i * 30);
                http.post_json("/api/v1/render", &body).await
            })
        })
        .collect();
    for t in tasks {
        let r = t.await.expect("task");
        assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
        assert_eq!(r.png().dimensions(), (24, 24));
    }
}

/// An expensive frame whose deadline passes is stopped, on the CPU and on the GPU path (bands of rows), so that a
/// cheap request sent after it does not wait for it: before, the worker finished every frame it had started.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_expensive_frame_past_its_deadline_stops_and_a_cheap_one_follows() {
    let (http, _) = start_with(Limits {
        queue_depth: 4,
        request_timeout: Duration::from_secs(8),
        ..Limits::default()
    })
    .await;
    for renderer in ["gpu", "cpu"] {
        // Minutes of work on 2 cores: 2048^2 rays, 64 bands of pre-integrated segments, steps of 0.02 voxel.
        let expensive = format!(
            r#"{{"dataset":"head","width":2048,"height":2048,"mode":"spectral","bands":64,"step":0.02,
               "renderer":"{renderer}"}}"#
        );
        let cheap = format!(r#"{{"dataset":"cube","width":16,"height":16,"renderer":"{renderer}"}}"#);
        // The same variant at 8x8 first: lavapipe compiles a shader at its first dispatch, which takes seconds for
        // a 64-band one and is not what this test is about.
        let warm = expensive.replace("2048", "8");
        let tw = std::time::Instant::now();
        let w = http.post_json("/api/v1/render", &warm).await;
        println!("{renderer}: warm-up {} in {:?}", w.status, tw.elapsed());
        if renderer == "gpu" && w.status == 422 && w.json()["error"]["code"] == "renderer_unavailable" {
            eprintln!("NOTE: no GPU adapter, the GPU half is skipped");
            continue;
        }
        assert_eq!(
            w.status,
            200,
            "{renderer} warm-up: {}",
            String::from_utf8_lossy(&w.body)
        );
        let t0 = std::time::Instant::now();
        let slow = {
            let http = http.clone();
            tokio::spawn(async move { http.post_json("/api/v1/render", &expensive).await })
        };
        // Sent 8 s in, at the expensive frame's deadline, the cheap frame's own 8 s deadline leaves 8 s past it
        // for the expensive one to stop: on lavapipe a chunk of this frame takes up to ~3 s through the built-in
        // head, which hides no ray early, and over 6 s on a busy host (a CI run saw one).
        tokio::time::sleep(Duration::from_secs(8)).await;
        let fast = http.post_json("/api/v1/render", &cheap).await;
        let slow = slow.await.expect("join");
        if renderer == "gpu" && fast.status == 422 && fast.json()["error"]["code"] == "renderer_unavailable" {
            eprintln!("NOTE: no GPU adapter, the GPU half is skipped");
            continue;
        }
        let elapsed = t0.elapsed();
        println!(
            "{renderer}: expensive {} then cheap {} after {elapsed:?}",
            slow.status, fast.status
        );
        assert_eq!(slow.status, 504, "{renderer}: {}", String::from_utf8_lossy(&slow.body));
        // The cheap frame waited behind the stopped one until its 8 s deadline at most, and was not timed out.
        assert_eq!(fast.status, 200, "{renderer}: {}", String::from_utf8_lossy(&fast.body));
        assert!(elapsed < Duration::from_secs(40), "{renderer}: {elapsed:?}");
    }
}

/// A client that goes away (the web client aborts a full frame when the camera moves on) stops its frame: the
/// connection's close drops the request, the worker sees nobody waits, and a cheap request right after it is
/// answered long before the expensive frame could have finished or timed out.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_frame_whose_client_hangs_up_stops() {
    let (http, _) = start_with(Limits {
        queue_depth: 4,
        request_timeout: Duration::from_secs(120),
        ..Limits::default()
    })
    .await;
    let body =
        r#"{"dataset":"head","width":2048,"height":2048,"mode":"spectral","bands":64,"step":0.02,"renderer":"cpu"}"#;
    // The client gives up after 1.5 s: the timed-out request closes its connection.
    let gave_up = http
        .with_timeout(Duration::from_millis(1500))
        .try_send(Method::POST, "/api/v1/render", Body::json_text(body))
        .await;
    println!("expensive frame given up: {:?}", gave_up.map(|r| r.status));
    let t0 = std::time::Instant::now();
    let cheap = http
        .post_json(
            "/api/v1/render",
            r#"{"dataset":"cube","width":16,"height":16,"renderer":"cpu"}"#,
        )
        .await;
    println!("cheap frame {} after the hang-up, {:?}", cheap.status, t0.elapsed());
    assert_eq!(cheap.status, 200, "{}", String::from_utf8_lossy(&cheap.body));
    assert!(t0.elapsed() < Duration::from_secs(30), "{:?}", t0.elapsed());
}

/// The review's stalled-connection attack: 200 requests whose head is never finished. Each used to hold its
/// connection (and a file descriptor) for good; now each is closed at the header timeout, and the server answers
/// throughout.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stalled_request_heads_are_dropped_at_the_header_timeout() {
    let (http, _) = start_with_connections(
        Limits::default(),
        ConnectionLimits {
            header_read_timeout: Duration::from_millis(500),
            ..ConnectionLimits::default()
        },
    )
    .await;
    // Raw sockets: a request head left unfinished on purpose is not something an HTTP client sends.
    let mut stalled = Vec::new();
    for i in 0..200 {
        let mut s = tokio::net::TcpStream::connect(http.addr()).await.expect("connect");
        s.write_all(format!("GET /health HTTP/1.1\r\nHost: x\r\nX-Stalled: {i}").as_bytes())
            .await
            .expect("write");
        stalled.push(s);
    }
    assert_eq!(
        http.get("/health").await.status,
        200,
        "the server answers while they stall"
    );
    let t0 = std::time::Instant::now();
    for (i, s) in stalled.iter_mut().enumerate() {
        let mut rest = Vec::new();
        let closed = tokio::time::timeout(Duration::from_secs(10), s.read_to_end(&mut rest)).await;
        assert!(
            closed.is_ok(),
            "stalled request {i} still open after {:?}",
            t0.elapsed()
        );
    }
    println!("200 stalled heads closed within {:?}", t0.elapsed());
    assert_eq!(http.get("/health").await.status, 200);
}
