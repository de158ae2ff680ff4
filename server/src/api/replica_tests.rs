//! Replicas behind a router: `POST /api/v1/datasets/{id}/render`, `X-Served-By`, and uploads that are durable in a
//! store directory shared by several servers (and kept across restarts).

use crate::api::tests::{delete, send, spawn_server, Reply};
use crate::app;
use crate::service::store_dir::{is_stored_id, random_id};
use crate::service::testing::*;
use axum::body::Body;
use axum::http::{header, Request, StatusCode};
use axum::Router;
use serde_json::json;

async fn post(app: &Router, uri: &str, content_type: &str, body: impl Into<Body>) -> Reply {
    let req = Request::post(uri)
        .header(header::CONTENT_TYPE, content_type)
        .body(body.into());
    send(app, req.unwrap()).await
}

async fn render(app: &Router, id: &str, body: serde_json::Value) -> Reply {
    post(
        app,
        &format!("/api/v1/datasets/{id}/render"),
        "application/json",
        body.to_string(),
    )
    .await
}

async fn upload_ramp(app: &Router) -> String {
    let body: Vec<u8> = (0..64u8).collect();
    let r = post(
        app,
        "/api/v1/datasets?name=ramp&dims=4,4,4&dtype=u8",
        "application/octet-stream",
        body,
    )
    .await;
    assert_eq!(r.status, StatusCode::CREATED, "{:?}", r.body);
    r.json()["id"].as_str().unwrap().to_string()
}

fn temp_dir() -> std::path::PathBuf {
    std::env::temp_dir().join(format!("spectravol-replica-test-{}", random_id()))
}

#[tokio::test]
async fn the_dataset_path_renders_like_the_body() {
    let app = app(test_state());
    let plain = post(
        &app,
        "/api/v1/render",
        "application/json",
        json!({"dataset": "cube", "width": 12, "height": 8}).to_string(),
    )
    .await;
    assert_eq!(plain.status, StatusCode::OK);
    // `dataset` left out, or the same as the path's: the same frame.
    for body in [
        json!({"width": 12, "height": 8}),
        json!({"dataset": "cube", "width": 12, "height": 8}),
    ] {
        let r = render(&app, "cube", body).await;
        assert_eq!(r.status, StatusCode::OK, "{:?}", r.body);
        assert_eq!(r.headers[header::CONTENT_TYPE], "image/png");
        assert_eq!(r.body, plain.body);
        assert_eq!(r.headers[header::ETAG], plain.headers[header::ETAG]);
    }
    // A different one is refused, naming `dataset`; so is one that is not a string.
    let r = render(&app, "cube", json!({"dataset": "other", "width": 12, "height": 8})).await;
    assert_eq!(r.status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(r.error(), ("dataset_mismatch".into(), Some("dataset".into())));
    let r = render(&app, "cube", json!({"dataset": 3, "width": 12, "height": 8})).await;
    assert_eq!(r.status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(r.error().1.as_deref(), Some("dataset"));
    // Field errors are named as in the plain route.
    let r = render(&app, "cube", json!({"width": 0, "height": 8})).await;
    assert_eq!(r.status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(r.error().1.as_deref(), Some("width"));
    let r = render(&app, "cube", json!({"width": 4, "height": 8, "nope": 1})).await;
    assert_eq!(r.status, StatusCode::UNPROCESSABLE_ENTITY);
    // Unknown dataset, malformed JSON, a JSON array, the wrong content type.
    let r = render(&app, "missing", json!({"width": 4, "height": 4})).await;
    assert_eq!(r.status, StatusCode::NOT_FOUND);
    assert_eq!(r.error().0, "dataset_not_found");
    let r = post(
        &app,
        "/api/v1/datasets/cube/render",
        "application/json",
        "{\"width\": 4,",
    )
    .await;
    assert_eq!(r.status, StatusCode::BAD_REQUEST);
    assert_eq!(r.error().0, "malformed_json");
    let r = post(&app, "/api/v1/datasets/cube/render", "application/json", "[1]").await;
    assert_eq!(r.status, StatusCode::UNPROCESSABLE_ENTITY);
    let r = post(&app, "/api/v1/datasets/cube/render", "text/plain", "{}").await;
    assert_eq!(r.status, StatusCode::UNSUPPORTED_MEDIA_TYPE);
    // The frame cache and If-None-Match work there too.
    let etag = plain.headers[header::ETAG].clone();
    let req = Request::post("/api/v1/datasets/cube/render")
        .header(header::CONTENT_TYPE, "application/json")
        .header(header::IF_NONE_MATCH, etag)
        .body(Body::from(json!({"width": 12, "height": 8}).to_string()))
        .unwrap();
    assert_eq!(send(&app, req).await.status, StatusCode::NOT_MODIFIED);
}

#[tokio::test]
async fn every_response_names_the_replica() {
    let dir = temp_dir();
    let app = app(state_with_store_dir(&dir, "replica-7"));
    for uri in ["/health", "/api/v1/datasets", "/no/such/route"] {
        let r = send(&app, Request::get(uri).body(Body::empty()).unwrap()).await;
        assert_eq!(r.headers["x-served-by"], "replica-7", "{uri}");
    }
    let r = render(&app, "cube", json!({"width": 0, "height": 1})).await;
    assert_eq!(r.headers["x-served-by"], "replica-7");
    // None without a name.
    let r = send(&app_plain(), Request::get("/health").body(Body::empty()).unwrap()).await;
    assert!(r.headers.get("x-served-by").is_none());
    let _ = std::fs::remove_dir_all(&dir);
}

fn app_plain() -> Router {
    app(test_state())
}

#[tokio::test]
async fn uploads_survive_a_restart_and_eviction() {
    let dir = temp_dir();
    let first = app(state_with_store_dir(&dir, "a"));
    let id = upload_ramp(&first).await;
    assert!(is_stored_id(&id), "{id}");
    let frame = render(&first, &id, json!({"width": 8, "height": 8})).await;
    assert_eq!(frame.status, StatusCode::OK);
    // On disk before the 201, and nothing temporary left over.
    let names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    assert_eq!(names, vec![format!("{id}.svol")]);
    drop(first);

    // A restart: the upload is listed and renders the same; a new upload gets another id.
    let second = app(state_with_store_dir(&dir, "a"));
    let list = send(&second, Request::get("/api/v1/datasets").body(Body::empty()).unwrap()).await;
    let ids: Vec<String> = list.json()["datasets"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d["id"].as_str().unwrap().to_string())
        .collect();
    assert!(ids.contains(&id), "{ids:?}");
    let again = render(&second, &id, json!({"width": 8, "height": 8})).await;
    assert_eq!(again.status, StatusCode::OK);
    assert_eq!(again.body, frame.body);
    let other = upload_ramp(&second).await;
    assert_ne!(other, id);

    // Delete removes the file; the dataset does not come back after the next restart.
    let r = delete(&second, &format!("/api/v1/datasets/{id}")).await;
    assert_eq!(r.status, StatusCode::NO_CONTENT);
    assert!(!dir.join(format!("{id}.svol")).exists());
    drop(second);
    let third = app(state_with_store_dir(&dir, "a"));
    assert_eq!(
        render(&third, &id, json!({"width": 8, "height": 8})).await.status,
        StatusCode::NOT_FOUND
    );
    assert_eq!(
        render(&third, &other, json!({"width": 8, "height": 8})).await.status,
        StatusCode::OK
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test]
async fn replicas_sharing_a_store_see_each_others_uploads() {
    let dir = temp_dir();
    let a = app(state_with_store_dir(&dir, "a"));
    let b = app(state_with_store_dir(&dir, "b"));
    let id = upload_ramp(&a).await;
    // b has never seen it: found by id in the shared directory, loaded on demand.
    let r = render(&b, &id, json!({"width": 8, "height": 8})).await;
    assert_eq!(r.status, StatusCode::OK, "{:?}", r.body);
    assert_eq!(r.headers["x-served-by"], "b");
    assert_eq!(r.body, render(&a, &id, json!({"width": 8, "height": 8})).await.body);
    let r = send(
        &b,
        Request::get(format!("/api/v1/datasets/{id}"))
            .body(Body::empty())
            .unwrap(),
    )
    .await;
    assert_eq!(r.json()["name"], "ramp");
    // Uploaded on b: listed by a.
    let other = upload_ramp(&b).await;
    let list = send(&a, Request::get("/api/v1/datasets").body(Body::empty()).unwrap()).await;
    assert!(list.body.windows(other.len()).any(|w| w == other.as_bytes()));
    // Deleted on b: gone on a as well.
    let r = delete(&b, &format!("/api/v1/datasets/{id}")).await;
    assert_eq!(r.status, StatusCode::NO_CONTENT);
    assert_eq!(
        render(&a, &id, json!({"width": 8, "height": 8})).await.status,
        StatusCode::NOT_FOUND
    );
    // Ids that are not stored ids never reach the file system.
    assert_eq!(
        render(&a, "..%2F..%2Fetc%2Fpasswd", json!({"width": 8, "height": 8}))
            .await
            .status,
        StatusCode::NOT_FOUND
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_health_command_checks_a_real_server() {
    let (addr, stop_tx, server) = spawn_server().await;
    let check = |path: &'static str| {
        let url = format!("http://{addr}{path}");
        tokio::task::spawn_blocking(move || crate::health_check::check(&url, std::time::Duration::from_secs(5)))
    };
    assert_eq!(check("/health/ready").await.unwrap(), Ok(200));
    assert_eq!(check("/health").await.unwrap(), Ok(200));
    let err = check("/no/such/route").await.unwrap().unwrap_err();
    assert!(err.contains("404"), "{err}");
    let _ = stop_tx.send(());
    server.await.unwrap().unwrap();
    assert!(
        check("/health/ready").await.unwrap().is_err(),
        "answered after shutdown"
    );
}
