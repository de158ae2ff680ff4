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
    // The scenario: three 24 MiB uploads under a 64 MiB budget, then every built-in rendered (four of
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
        assert_eq!(get(&app, &format!("/api/v1/datasets/{id}")).await.status, StatusCode::OK);
        let r = render(&app, json!({"dataset": id, "width": 8, "height": 8})).await;
        assert_eq!(r.status, StatusCode::OK, "{id}");
    }
    let health = get(&app, "/health").await.json();
    assert!(health["datasets"]["resident_bytes"].as_u64().unwrap() <= 64 * MIB, "{health}");
}

