//! Endpoint tests: through `tower::ServiceExt::oneshot`, and over a real TCP listener.

use crate::api::openapi;
use crate::api::render::{render_request_from_query, RENDER_QUERY_PARAMS};
use crate::api::routes::ROUTES;
use crate::app;
use crate::config::Limits;
use crate::service::backend::RenderBackends;
use crate::service::request::*;
use crate::service::testing::UnavailableBackend;
use crate::service::testing::*;
use axum::body::{to_bytes, Body, Bytes};
use axum::http::{header, HeaderMap, Request, StatusCode};
use axum::Router;
use serde_json::{json, Value};
use std::sync::{mpsc, Arc, Mutex};
use std::time::Duration;
use tower::ServiceExt;

/// A response read whole; shared with the other API test modules.
pub(super) struct Reply {
    pub(super) status: StatusCode,
    pub(super) headers: HeaderMap,
    pub(super) body: Bytes,
}

impl Reply {
    pub(super) fn json(&self) -> Value {
        serde_json::from_slice(&self.body).unwrap_or_else(|e| panic!("not JSON ({e}): {:?}", self.body))
    }
    /// `(code, field)` of a JSON error.
    pub(super) fn error(&self) -> (String, Option<String>) {
        let v = self.json();
        let e = &v["error"];
        assert!(e["message"].is_string(), "error without message: {v}");
        (
            e["code"].as_str().unwrap_or_default().to_string(),
            e["field"].as_str().map(str::to_string),
        )
    }
}

pub(super) async fn send(app: &Router, req: Request<Body>) -> Reply {
    let resp = app.clone().oneshot(req).await.unwrap();
    let status = resp.status();
    let headers = resp.headers().clone();
    let body = to_bytes(resp.into_body(), usize::MAX).await.unwrap();
    Reply { status, headers, body }
}

pub(super) async fn get(app: &Router, uri: &str) -> Reply {
    send(app, Request::get(uri).body(Body::empty()).unwrap()).await
}

pub(super) async fn delete(app: &Router, uri: &str) -> Reply {
    send(app, Request::delete(uri).body(Body::empty()).unwrap()).await
}

async fn post_json(app: &Router, uri: &str, body: impl Into<String>) -> Reply {
    let req = Request::post(uri)
        .header(header::CONTENT_TYPE, "application/json")
        .body(Body::from(body.into()));
    send(app, req.unwrap()).await
}

async fn upload(app: &Router, query: &str, body: Vec<u8>) -> Reply {
    let req = Request::post(format!("/api/v1/datasets?{query}"))
        .header(header::CONTENT_TYPE, "application/octet-stream")
        .body(Body::from(body))
        .unwrap();
    send(app, req).await
}

fn png_size(bytes: &[u8]) -> (u32, u32) {
    let img = image::load_from_memory(bytes).expect("decodable PNG");
    (img.width(), img.height())
}

fn dataset_count(v: &Value) -> usize {
    v["datasets"].as_array().map_or(0, |a| a.len())
}

/// `GET /api/v1/datasets/{id}` lists the isosurfaces the surface styles show without `isosurfaces`: a built-in's
/// own, an upload's where its default transfer function turns visible.
#[tokio::test]
async fn datasets_list_their_default_isosurfaces() {
    let app = app(test_state());
    let v = get(&app, "/api/v1/datasets/cube").await.json();
    let isos = v["default_isosurfaces"].as_array().expect("default_isosurfaces");
    assert_eq!(isos.len(), 1, "{v}");
    // The built-in cube's: half way up its value range, blue, opaque.
    assert_eq!(isos[0]["value"], json!(127.5));
    let rgb: Vec<f64> = isos[0]["rgb"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_f64().unwrap())
        .collect();
    for (c, want) in rgb.iter().zip([0.2, 0.35, 0.9]) {
        assert!((c - want).abs() < 1e-6, "{rgb:?}");
    }
    assert_eq!(isos[0]["alpha"], json!(1.0));
    assert!(isos[0].get("material").is_none(), "{}", isos[0]);
    // They are the surfaces a request without `isosurfaces` gets.
    let r = post_json(
        &app,
        "/api/v1/render",
        json!({"dataset": "cube", "width": 8, "height": 8, "style": "isosurface"}).to_string(),
    )
    .await;
    assert_eq!(r.status, StatusCode::OK, "{:?}", r.body);
    let settings: RenderSettings = serde_json::from_str(r.headers["x-settings"].to_str().unwrap()).unwrap();
    assert_eq!(settings.isosurfaces, Some(isos.len()));

    // An upload: where its default transfer function first turns visible, in its colour there; the upload's answer
    // lists them too.
    let raw: Vec<u8> = (0..64u8).map(|i| i * 4).collect();
    let up = upload(&app, "name=ramp&dims=4,4,4&dtype=u8", raw).await.json();
    let id = up["id"].as_str().unwrap();
    let v = get(&app, &format!("/api/v1/datasets/{id}")).await.json();
    assert_eq!(v["default_isosurfaces"], up["default_isosurfaces"]);
    let visible = v["default_transfer_function"]["points"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["alpha"].as_f64().unwrap() > 0.0)
        .cloned()
        .expect("a visible point");
    assert_eq!(
        v["default_isosurfaces"],
        json!([{"value": visible["value"], "rgb": visible["rgb"], "alpha": 1.0}]),
        "{v}"
    );
}

// ---------------------------------------------------------------------------------------------------------------

#[tokio::test]
async fn health_reports_renderer_and_store() {
    let app = app(test_state());
    let r = get(&app, "/health").await;
    assert_eq!(r.status, StatusCode::OK);
    let v = r.json();
    assert_eq!(v["adapter"], "cpu");
    assert_eq!(v["backend"], "cpu");
    assert_eq!(v["cpu_fallback"], true);
    assert_eq!(v["adapter_kind"], "cpu");
    assert_eq!(v["warnings"], json!([]));
    assert_eq!(v["datasets_resident"], 1);
    assert_eq!(v["queue"]["depth"], 4);
    assert!(v["gpu_memory_used_bytes"].is_null());
}

#[tokio::test]
async fn datasets_list_and_get() {
    let app = app(test_state());
    let r = get(&app, "/api/v1/datasets").await;
    assert_eq!(r.status, StatusCode::OK);
    let v = r.json();
    assert_eq!(v["datasets"][0]["id"], "cube");
    assert_eq!(v["datasets"][0]["builtin"], true);
    assert_eq!(v["datasets"][0]["dims"], json!([16, 16, 16]));

    let v = get(&app, "/api/v1/datasets/cube").await.json();
    assert_eq!(v["dtype"], "u8");
    assert_eq!(v["value_range"], json!([0.0, 255.0]));
    assert_eq!(v["histogram"].as_array().unwrap().len(), 256);
    assert_eq!(
        v["histogram"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_u64().unwrap())
            .sum::<u64>(),
        4096
    );

    let r = get(&app, "/api/v1/datasets/nope").await;
    assert_eq!(r.status, StatusCode::NOT_FOUND);
    assert_eq!(r.error(), ("dataset_not_found".into(), Some("id".into())));
}

#[tokio::test]
async fn upload_render_delete_roundtrip() {
    let app = app(test_state());
    let body: Vec<u8> = (0..32u16).flat_map(|v| (v * 1000).to_be_bytes()).collect();
    let r = upload(&app, "name=ramp&dims=4,4,2&dtype=u16&spacing=1,1,2.5&endian=big", body).await;
    assert_eq!(r.status, StatusCode::CREATED, "{:?}", r.body);
    let v = r.json();
    let id = v["id"].as_str().unwrap().to_string();
    assert_eq!(r.headers[header::LOCATION], format!("/api/v1/datasets/{id}"));
    assert_eq!(v["dims"], json!([4, 4, 2]));
    assert_eq!(v["spacing"], json!([1.0, 1.0, 2.5]));
    assert_eq!(v["data_range"], json!([0.0, 31000.0]));
    assert_eq!(v["builtin"], false);

    let r = post_json(
        &app,
        "/api/v1/render",
        json!({"dataset": id, "width": 8, "height": 8}).to_string(),
    )
    .await;
    assert_eq!(r.status, StatusCode::OK);
    assert_eq!(dataset_count(&get(&app, "/api/v1/datasets").await.json()), 2);

    let r = delete(&app, &format!("/api/v1/datasets/{id}")).await;
    assert_eq!(r.status, StatusCode::NO_CONTENT);
    assert_eq!(
        get(&app, &format!("/api/v1/datasets/{id}")).await.status,
        StatusCode::NOT_FOUND
    );
    let r = delete(&app, &format!("/api/v1/datasets/{id}")).await;
    assert_eq!(r.status, StatusCode::NOT_FOUND);
}

#[tokio::test]
async fn upload_i16_and_f32_ranges() {
    let app = app(test_state());
    let raw: Vec<u8> = [-100i16, 0, 100, 200].iter().flat_map(|x| x.to_le_bytes()).collect();
    let v = upload(&app, "name=ct&dims=2,2,1&dtype=i16", raw).await.json();
    assert_eq!(v["value_range"], json!([-32768.0, 32767.0]));
    assert_eq!(v["data_range"], json!([-100.0, 200.0]));
    assert_eq!(v["storage"], "u16");

    let raw: Vec<u8> = [0.5f32, 1.5, 2.5, 3.5].iter().flat_map(|x| x.to_le_bytes()).collect();
    let v = upload(&app, "name=sim&dims=4,1,1&dtype=f32", raw).await.json();
    assert_eq!(v["value_range"], json!([0.5, 3.5]));
    assert_eq!(v["dtype"], "f32");
}

#[tokio::test]
async fn upload_nrrd_and_nifti_files() {
    use crate::formats::nifti::write_nifti;
    use crate::formats::nrrd::write_nrrd;
    let app = app(test_state());
    let data: Vec<u8> = [-1024i16, 0, 1000, 3071].iter().flat_map(|x| x.to_le_bytes()).collect();
    for gz in [false, true] {
        let file = write_nrrd("short", [2, 2, 1], [0.5, 0.5, 2.0], &data, gz);
        let r = upload(&app, "name=ct&format=nrrd&units=HU", file).await;
        assert_eq!(r.status, StatusCode::CREATED);
        let v = r.json();
        assert_eq!(v["dims"], json!([2, 2, 1]));
        assert_eq!(v["spacing"], json!([0.5, 0.5, 2.0]));
        assert_eq!(v["dtype"], "i16");
        assert_eq!(v["units"], "HU");
        assert_eq!(v["data_range"], json!([-1024.0, 3071.0]));
    }
    let file = write_nifti([2, 2, 1], [0.7, 0.7, 3.0], 4, 16, 1.0, -1024.0, &[0; 8]);
    let v = upload(&app, "name=mr&format=nifti", file).await.json();
    assert_eq!(v["value_range"], json!([-1024.0, -1024.0]));
    assert_eq!(dataset_count(&get(&app, "/api/v1/datasets").await.json()), 4);

    // Bad files: 422 naming the body, and nothing added.
    let mut bad = write_nrrd("short", [2, 2, 1], [1.0; 3], &data, false);
    bad.truncate(bad.len() - 1);
    let r = upload(&app, "name=x&format=nrrd", bad).await;
    assert_eq!(r.status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(r.error(), ("invalid_file".into(), Some("body".into())));
    let r = upload(&app, "name=x&format=nifti", b"not a nifti file at all".to_vec()).await;
    assert_eq!(r.error(), ("invalid_file".into(), Some("body".into())));
    // Absurd dims are refused before any voxel is allocated.
    let huge = b"NRRD0004\ntype: float\ndimension: 3\nsizes: 2048 2048 2048\nencoding: gzip\nendian: little\n\n";
    let r = upload(&app, "name=x&format=nrrd", huge.to_vec()).await;
    assert_eq!(r.status, StatusCode::PAYLOAD_TOO_LARGE);
    let r = upload(&app, "name=x&format=analyze", vec![0; 4]).await;
    assert_eq!(r.error().1.as_deref(), Some("format"));
    // Raw parameters do not go with a file format.
    let r = upload(&app, "name=x&format=nrrd&dims=1,1,1", vec![0; 4]).await;
    assert_eq!(r.error().1.as_deref(), Some("dims"));
    assert_eq!(dataset_count(&get(&app, "/api/v1/datasets").await.json()), 4);
}

/// A CT series of `n` slices (n x n x n/2 at 0.8 x 0.8 x 2 mm): a sphere of bone (1000 HU) in air (-1000 HU),
/// slope 1, intercept -1024, as DICOM slice files in shuffled order, in an uncompressed tar.
fn dicom_sphere_tar(n: u16) -> Vec<u8> {
    use crate::formats::dicom::{write_dicom, SliceSpec};
    let depth = n / 2;
    let mut b = tar::Builder::new(Vec::new());
    for k in (0..depth).rev() {
        let px: Vec<i16> = (0..n * n)
            .map(|i| {
                let (x, y) = (f32::from(i % n) + 0.5, f32::from(i / n) + 0.5);
                let c = f32::from(n) / 2.0;
                // In mm: x, y at 0.8 mm, z at 2 mm; radius 0.35 of the in-plane extent.
                let (dx, dy, dz) = (
                    (x - c) * 0.8,
                    (y - c) * 0.8,
                    (f32::from(k) + 0.5 - f32::from(depth) / 2.0) * 2.0,
                );
                let r = 0.35 * f32::from(n) * 0.8;
                if dx * dx + dy * dy + dz * dz < r * r {
                    2024
                } else {
                    24
                }
            })
            .collect();
        let s = SliceSpec {
            position: Some([0.0, 0.0, 2.0 * f64::from(k)]),
            pixel_spacing: Some([0.8, 0.8]),
            rescale: Some((1.0, -1024.0)),
            instance: Some(i32::from(k) + 1),
            ..SliceSpec::ct(n, n, &px)
        };
        let file = write_dicom(&s).unwrap();
        let mut h = tar::Header::new_ustar();
        h.set_size(file.len() as u64);
        h.set_mode(0o644);
        h.set_cksum();
        b.append_data(&mut h, format!("ct/slice{k:03}.dcm"), &file[..]).unwrap();
    }
    b.into_inner().unwrap()
}

#[tokio::test]
async fn upload_dicom_series_as_tar_and_single_file() {
    use crate::formats::dicom::{write_dicom, SliceSpec};
    let app = app(test_state());
    let r = upload(&app, "name=ct&format=dicom", dicom_sphere_tar(16)).await;
    assert_eq!(r.status, StatusCode::CREATED, "{:?}", r.body);
    let v = r.json();
    assert_eq!(v["dims"], json!([16, 16, 8]));
    assert_eq!(v["spacing"], json!([0.8, 0.8, 2.0]));
    assert_eq!(v["dtype"], "i16");
    assert_eq!(v["units"], "HU");
    assert_eq!(v["value_range"], json!([-1000.0, 1000.0]));
    assert_eq!(v["data_range"], json!([-1000.0, 1000.0]));
    // The listing has it.
    let list = get(&app, "/api/v1/datasets").await.json();
    assert!(list["datasets"].as_array().unwrap().iter().any(|d| d["name"] == "ct"));

    // One slice as a plain DICOM file; an explicit `units` wins over the file's.
    let file = write_dicom(&SliceSpec::ct(2, 2, &[1, 2, 3, 4])).unwrap();
    let v = upload(&app, "name=one&format=dicom&units=raw", file).await.json();
    assert_eq!(
        (v["dims"].clone(), v["units"].clone()),
        (json!([2, 2, 1]), json!("raw"))
    );

    // Bad bodies: 422 naming the body; compressed is `unsupported_file`; dims beyond the limits 413.
    let r = upload(&app, "name=x&format=dicom", b"not dicom".to_vec()).await;
    assert_eq!(
        (r.status, r.error()),
        (
            StatusCode::UNPROCESSABLE_ENTITY,
            ("invalid_file".into(), Some("body".into()))
        )
    );
    let rle = write_dicom(&SliceSpec {
        transfer_syntax: "1.2.840.10008.1.2.4.90",
        ..SliceSpec::ct(2, 2, &[1, 2, 3, 4])
    })
    .unwrap();
    let r = upload(&app, "name=x&format=dicom", rle).await;
    assert_eq!(
        (r.status, r.error().0),
        (StatusCode::UNPROCESSABLE_ENTITY, "unsupported_file".into())
    );
    let huge = write_dicom(&SliceSpec::ct(4096, 4096, &[0; 4])).unwrap();
    let r = upload(&app, "name=x&format=dicom", huge).await;
    assert_eq!(r.status, StatusCode::PAYLOAD_TOO_LARGE);
}

/// The uploaded series rendered with the CPU reference backend: the sphere shows bright on black.
#[tokio::test]
async fn uploaded_dicom_series_renders() {
    use crate::service::cpu::CpuBackend;
    use crate::service::datasets::DatasetStore;
    use crate::service::materials::OpticsLibrary;
    let limits = test_limits();
    let store = Arc::new(DatasetStore::new(limits.memory_budget_bytes));
    let library = Arc::new(OpticsLibrary::default());
    let backends = RenderBackends::cpu_only(Box::new(CpuBackend::new(library.clone())));
    let app = app(crate::AppState::new(limits, store, backends, library).unwrap());
    let r = upload(&app, "name=ct&format=dicom", dicom_sphere_tar(32)).await;
    assert_eq!(r.status, StatusCode::CREATED, "{:?}", r.body);
    let id = r.json()["id"].as_str().unwrap().to_string();
    // Transfer function in Hounsfield units: air transparent, bone white and opaque.
    let body = json!({
        "dataset": id, "width": 48, "height": 48, "background": [0, 0, 0],
        "transfer_function": {"points": [
            {"value": -1000, "rgb": [0, 0, 0], "alpha": 0},
            {"value": 0, "rgb": [1, 1, 1], "alpha": 0},
            {"value": 1000, "rgb": [1, 1, 1], "alpha": 1}
        ]}
    });
    let r = post_json(&app, "/api/v1/render", body.to_string()).await;
    assert_eq!(r.status, StatusCode::OK, "{:?}", r.body);
    assert_eq!(r.headers["x-renderer"], "cpu");
    let img = image::load_from_memory(&r.body).unwrap().to_luma8();
    let centre = img.get_pixel(24, 24)[0];
    let corner = img.get_pixel(1, 1)[0];
    let lit = img.pixels().filter(|p| p[0] > 64).count();
    assert!(centre > 128 && corner < 16, "centre {centre}, corner {corner}");
    let fraction = lit as f64 / (48.0 * 48.0);
    assert!((0.05..0.9).contains(&fraction), "{:.0}% lit", fraction * 100.0);
}

#[tokio::test]
async fn failed_uploads_leave_nothing_behind() {
    let app = app(test_state());
    let count = || async { dataset_count(&get(&app, "/api/v1/datasets").await.json()) };
    assert_eq!(count().await, 1);

    // NaN in f32 data.
    let raw: Vec<u8> = [1.0f32, f32::NAN].iter().flat_map(|x| x.to_le_bytes()).collect();
    let r = upload(&app, "name=x&dims=2,1,1&dtype=f32", raw).await;
    assert_eq!(r.status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(r.error().0, "not_finite");

    // Short and long bodies, with a Content-Length.
    for len in [7usize, 9] {
        let r = upload(&app, "name=x&dims=2,2,2&dtype=u8", vec![0; len]).await;
        assert_eq!(r.status, StatusCode::BAD_REQUEST, "len {len}");
        assert_eq!(r.error(), ("length_mismatch".into(), Some("body".into())));
    }

    // Streamed without Content-Length: the running count catches it, early for a long body.
    for chunks in [
        vec![vec![0u8; 4], vec![0u8; 3]],
        vec![vec![0u8; 4], vec![0u8; 4], vec![0u8; 4]],
    ] {
        let req = Request::post("/api/v1/datasets?name=x&dims=2,2,2&dtype=u8")
            .header(header::CONTENT_TYPE, "application/octet-stream")
            .body(Body::new(Chunks(chunks)))
            .unwrap();
        let r = send(&app, req).await;
        assert_eq!(r.status, StatusCode::BAD_REQUEST);
        assert_eq!(r.error().0, "length_mismatch");
    }

    // Bigger than the upload limit (1 MiB in tests): refused before reading.
    let r = upload(&app, "name=x&dims=2048,2048,2048&dtype=f32", vec![0; 16]).await;
    assert_eq!(r.status, StatusCode::PAYLOAD_TOO_LARGE);
    assert_eq!(r.error().0, "payload_too_large");

    assert_eq!(count().await, 1);
}

/// A body that arrives in the given chunks without a Content-Length.
struct Chunks(Vec<Vec<u8>>);

impl http_body::Body for Chunks {
    type Data = Bytes;
    type Error = std::convert::Infallible;
    fn poll_frame(
        mut self: std::pin::Pin<&mut Self>,
        _cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<Option<Result<http_body::Frame<Bytes>, Self::Error>>> {
        let next = if self.0.is_empty() {
            None
        } else {
            Some(self.0.remove(0))
        };
        std::task::Poll::Ready(next.map(|c| Ok(http_body::Frame::data(Bytes::from(c)))))
    }
}

#[tokio::test]
async fn upload_parameter_errors_name_the_parameter() {
    let app = app(test_state());
    let cases = [
        ("dims=2,2,2&dtype=u8", "missing_field", "name"),
        ("name=x&dtype=u8", "missing_field", "dims"),
        ("name=x&dims=2,2&dtype=u8", "invalid_value", "dims"),
        ("name=x&dims=2,0,2&dtype=u8", "out_of_range", "dims"),
        ("name=x&dims=2,2,2&dtype=u32", "invalid_value", "dtype"),
        ("name=x&dims=2,2,2&dtype=u8&spacing=1,0,1", "out_of_range", "spacing"),
        ("name=x&dims=2,2,2&dtype=u8&spacing=1,inf,1", "not_finite", "spacing"),
        ("name=x&dims=2,2,2&dtype=u8&endian=middle", "invalid_value", "endian"),
        ("name=x&dims=2,2,2&dtype=u8&colour=red", "unknown_field", "colour"),
        ("name=x&name=y&dims=2,2,2&dtype=u8", "duplicate_parameter", "name"),
    ];
    for (q, code, field) in cases {
        let r = upload(&app, q, vec![0; 8]).await;
        assert!(r.status.is_client_error(), "{q}: {}", r.status);
        assert_eq!(r.error(), (code.to_string(), Some(field.to_string())), "{q}");
    }
    assert_eq!(dataset_count(&get(&app, "/api/v1/datasets").await.json()), 1);
}

#[tokio::test]
async fn builtin_cannot_be_deleted() {
    let app = app(test_state());
    let r = delete(&app, "/api/v1/datasets/cube").await;
    assert_eq!(r.status, StatusCode::FORBIDDEN);
    assert_eq!(r.error(), ("builtin_dataset".into(), Some("id".into())));
    assert_eq!(get(&app, "/api/v1/datasets/cube").await.status, StatusCode::OK);
}

#[tokio::test]
async fn materials_listed() {
    let app = app(test_state());
    let v = get(&app, "/api/v1/materials").await.json();
    assert_eq!(v["materials"][0]["name"], "glass");
    assert_eq!(v["materials"][0]["ior"], 1.5);
}

#[tokio::test]
async fn openapi_matches_the_code() {
    let app = app(test_state());
    let doc = get(&app, "/api/v1/openapi.json").await.json();
    assert_eq!(doc, openapi::document());
    assert!(doc["openapi"].as_str().unwrap().starts_with("3."));

    // Paths and methods are exactly the router's.
    let mut documented = Vec::new();
    for (path, item) in doc["paths"].as_object().unwrap() {
        for method in item.as_object().unwrap().keys().filter(|k| *k != "parameters") {
            documented.push((method.clone(), path.clone()));
        }
    }
    let mut served: Vec<_> = ROUTES.iter().map(|(m, p)| (m.to_string(), p.to_string())).collect();
    documented.sort();
    served.sort();
    assert_eq!(documented, served);
    // And every listed route is served (not the JSON 404 fallback or a 405).
    for (method, path) in ROUTES {
        let uri = path.replace("{id}", "cube");
        let req = Request::builder()
            .method(method.to_uppercase().as_str())
            .uri(&uri)
            .body(Body::empty())
            .unwrap();
        let r = send(&app, req).await;
        assert!(
            r.status != StatusCode::METHOD_NOT_ALLOWED
                && !(r.status == StatusCode::NOT_FOUND && r.error().0 == "no_route"),
            "{method} {uri}: {}",
            r.status
        );
    }

    // Request schemas list exactly the struct fields (a fully populated request serializes every field).
    let props = |name: &str| {
        let mut keys: Vec<String> = doc["components"]["schemas"][name]["properties"]
            .as_object()
            .unwrap()
            .keys()
            .cloned()
            .collect();
        keys.sort();
        keys
    };
    let fields = |v: Value| {
        let mut keys: Vec<String> = v.as_object().unwrap().keys().cloned().collect();
        keys.sort();
        keys
    };
    let mut full = RenderRequest::new("cube", 1, 1);
    full.transfer_function = Some(TransferFunctionSpec { points: vec![] });
    full.materials = Some(MaterialsSpec { points: vec![] });
    full.preset = Some("auto".into());
    full.background = Some(Background::Pattern(BackgroundPattern::Black));
    full.camera = Some(CameraSpec::default());
    full.format = OutputFormat::Jpeg;
    full.quality = Some(85);
    full.isosurfaces = Some(vec![]);
    assert_eq!(props("RenderRequest"), fields(serde_json::to_value(&full).unwrap()));
    let orbit = OrbitCamera {
        azimuth_deg: 0.0,
        elevation_deg: 0.0,
        distance: 1.0,
        target: Some([0.0; 3]),
        fov_deg: Some(30.0),
        orthographic: false,
    };
    assert_eq!(props("OrbitCamera"), fields(serde_json::to_value(&orbit).unwrap()));
    let look = LookAtCamera {
        eye: [0.0; 3],
        target: [0.0; 3],
        up: [0.0; 3],
        fov_deg: Some(1.0),
        orthographic: true,
    };
    assert_eq!(props("LookAtCamera"), fields(serde_json::to_value(&look).unwrap()));

    // GET render query parameters are exactly the ones the parser takes.
    let params = doc["paths"]["/api/v1/render"]["get"]["parameters"].as_array().unwrap();
    let mut names: Vec<&str> = params
        .iter()
        .filter(|p| p["in"] == "query")
        .map(|p| p["name"].as_str().unwrap())
        .collect();
    let mut expected = RENDER_QUERY_PARAMS.to_vec();
    names.sort();
    expected.sort();
    assert_eq!(names, expected);
}

#[tokio::test]
async fn web_client_files_are_served_with_types() {
    use crate::api::static_files::{static_routes, FILES};
    let app = app(test_state());
    let type_of = |path: &str| match path.rsplit_once('.').map(|(_, ext)| ext) {
        Some("js") => "text/javascript",
        Some("css") => "text/css",
        _ => "text/html",
    };
    let mut bodies = Vec::new();
    for (_, path) in static_routes() {
        let r = get(&app, path).await;
        assert_eq!(r.status, StatusCode::OK, "{path}");
        let ct = r.headers[header::CONTENT_TYPE].to_str().unwrap();
        assert!(ct.starts_with(type_of(path)), "{path}: {ct}");
        assert_eq!(r.headers[header::CACHE_CONTROL], "no-cache", "{path}");
        assert!(!r.body.is_empty(), "{path}");
        bodies.push((path, String::from_utf8(r.body.to_vec()).unwrap()));
    }
    // Every static route is listed, and none of them is in the API document.
    let doc = openapi::document();
    for (_, path) in static_routes() {
        assert!(doc["paths"].get(path).is_none(), "{path} is not an API route");
    }
    // The page loads app.js as a module, and the stylesheet.
    let index = &bodies.iter().find(|(p, _)| *p == "/").unwrap().1;
    assert!(index.contains(r#"<script type="module" src="app.js">"#) && index.contains("style.css"));
    // Every module a served module imports (`import ... from "./x.js";`, one statement a line) is served.
    for (path, body) in bodies.iter().filter(|(p, _)| p.ends_with(".js")) {
        for line in body.lines().filter(|l| l.starts_with("import ")) {
            let module = line
                .rsplit(['"', '\''])
                .nth(1)
                .unwrap_or_else(|| panic!("{path}: an import over several lines: {line}"))
                .trim_start_matches('.');
            assert!(
                FILES.iter().any(|(p, _, _)| *p == module),
                "{path} imports {module}, which is not served"
            );
        }
    }
}

#[test]
fn every_render_query_parameter_is_accepted() {
    // Orbit form with everything but the look-at-only parameters, then the look-at form.
    let q = "dataset=cube&width=8&height=8&azimuth=10&elevation=5&distance=3&target=0,0,0&fov=40&orthographic=false\
             &mode=spectral&step=1&bands=16&renderer=cpu&shading=false&gradient=sobel&precomputed_gradients=true\
             &transfer_function=%7B%22points%22%3A%5B%5D%7D&materials=%7B%22points%22%3A%5B%5D%7D&background=0.1,0.2,0.3\
             &max_reflections=2&dispersion_tolerance=0.25&km_sampling=point&km_composition=paper&filtering=hardware&format=jpeg&quality=40";
    let req = render_request_from_query(Some(q)).unwrap();
    assert_eq!(req.mode, RenderMode::Spectral);
    assert_eq!(req.dispersion_tolerance, 0.25);
    assert_eq!(req.km_sampling, crate::service::request::KmSampling::Point);
    assert_eq!(req.km_composition, crate::service::request::KmComposition::Paper);
    assert_eq!(req.filtering, crate::service::request::Filtering::Hardware);
    assert_eq!(req.background, Some(Background::Color([0.1, 0.2, 0.3])));
    assert_eq!(req.gradient, GradientMethod::Sobel);
    assert_eq!((req.format, req.quality), (OutputFormat::Jpeg, Some(40)));
    let q = "dataset=cube&width=8&height=8&eye=1,2,3&target=0,0,0&up=0,0,1&background=squares";
    let req = render_request_from_query(Some(q)).unwrap();
    assert!(matches!(
        req.camera,
        Some(CameraSpec::LookAt(LookAtCamera {
            eye: [1.0, 2.0, 3.0],
            ..
        }))
    ));
    assert_eq!(req.background, Some(Background::Pattern(BackgroundPattern::Squares)));
    // No camera parameter: the dataset's default view.
    let req = render_request_from_query(Some("dataset=cube&width=8&height=8")).unwrap();
    assert_eq!(req.camera, None);
}

// ---------------------------------------------------------------------------------------------------------------
// Rendering

#[tokio::test]
async fn metrics_count_requests_by_route_and_renders_by_mode() {
    let app = app(test_state());
    let body = json!({"dataset": "cube", "width": 8, "height": 8});
    assert_eq!(
        post_json(&app, "/api/v1/render", body.to_string()).await.status,
        StatusCode::OK
    );
    assert_eq!(get(&app, "/api/v1/datasets/nope").await.status, StatusCode::NOT_FOUND);
    assert_eq!(get(&app, "/no/such/route").await.status, StatusCode::NOT_FOUND);
    let r = get(&app, "/metrics").await;
    assert_eq!(r.status, StatusCode::OK);
    assert!(r.headers[header::CONTENT_TYPE]
        .to_str()
        .unwrap()
        .starts_with("application/openmetrics-text"));
    let text = std::str::from_utf8(&r.body).unwrap();
    for line in [
        r#"spectravol_http_requests_total{route="/api/v1/render",method="POST",status="200"} 1"#,
        // Route patterns, never raw paths: ids and probes do not grow the label set.
        r#"spectravol_http_requests_total{route="/api/v1/datasets/{id}",method="GET",status="404"} 1"#,
        r#"spectravol_http_requests_total{route="unmatched",method="GET",status="404"} 1"#,
        r#"spectravol_render_seconds_count{mode="rgba",renderer="cpu"} 1"#,
        "spectravol_render_queue_wait_seconds_count 1",
        "spectravol_render_queue_depth 0",
        "spectravol_renders_cancelled_total 0",
        "spectravol_gpu_device_losses_total 0",
        "spectravol_ready 1",
    ] {
        assert!(text.lines().any(|l| l == line), "no `{line}` in\n{text}");
    }
    let datasets = dataset_count(&get(&app, "/api/v1/datasets").await.json());
    assert!(
        text.lines().any(|l| l == format!("spectravol_datasets {datasets}")),
        "{text}"
    );
    assert!(text.ends_with("# EOF\n"));
}

#[tokio::test]
async fn render_post_returns_png_with_headers() {
    let app = app(test_state());
    let body = json!({
        "dataset": "cube", "width": 64, "height": 32,
        "camera": {"azimuth_deg": 45, "elevation_deg": 10, "distance": 3},
        "transfer_function": {"points": [{"value": 0, "rgb": [0, 0, 0], "alpha": 0}, {"value": 255, "rgb": [1, 0.5, 0], "alpha": 1}]}
    });
    let r = post_json(&app, "/api/v1/render", body.to_string()).await;
    assert_eq!(r.status, StatusCode::OK, "{:?}", r.body);
    assert_eq!(r.headers[header::CONTENT_TYPE], "image/png");
    assert_eq!(r.headers["x-renderer"], "cpu");
    let ms: f64 = r.headers["x-render-time-ms"].to_str().unwrap().parse().unwrap();
    assert!(ms >= 0.0);
    let settings: RenderSettings = serde_json::from_str(r.headers["x-settings"].to_str().unwrap()).unwrap();
    assert_eq!(
        settings,
        RenderSettings {
            mode: RenderMode::Rgba,
            bands: 31,
            step: 0.5,
            renderer: "cpu".into(),
            width: 64,
            height: 32,
            dispersion_tolerance: None,
            km_sampling: None,
            km_composition: None,
            format: OutputFormat::Png,
            quality: None,
            materials: None,
            style: RenderStyle::Volume,
            isosurfaces: None,
        }
    );
    assert_eq!(r.headers["x-cache"], "miss");
    assert!(r.headers["x-encode-time-ms"].to_str().unwrap().parse::<f64>().unwrap() >= 0.0);
    assert_eq!(&r.body[37..41], b"sRGB");
    assert_eq!(png_size(&r.body), (64, 32));

    // The placeholder depends on the camera: another azimuth gives another image.
    let mut other = body.clone();
    other["camera"]["azimuth_deg"] = json!(200);
    let r2 = post_json(&app, "/api/v1/render", other.to_string()).await;
    assert_eq!(r2.status, StatusCode::OK);
    assert_ne!(r.body, r2.body);
}

#[tokio::test]
async fn render_get_form_matches_post() {
    let app = app(test_state());
    let g = get(
        &app,
        "/api/v1/render?dataset=cube&width=32&height=16&azimuth=90&elevation=0&distance=2&background=white",
    )
    .await;
    assert_eq!(g.status, StatusCode::OK, "{:?}", g.body);
    assert_eq!(g.headers[header::CONTENT_TYPE], "image/png");
    assert_eq!(png_size(&g.body), (32, 16));
    let body = json!({"dataset": "cube", "width": 32, "height": 16, "background": "white",
        "camera": {"azimuth_deg": 90, "elevation_deg": 0, "distance": 2}});
    let p = post_json(&app, "/api/v1/render", body.to_string()).await;
    assert_eq!(p.body, g.body);
}

#[tokio::test]
async fn render_spectral_with_inline_and_library_materials() {
    let app = app(test_state());
    let k: Vec<f32> = vec![0.1; 4];
    let body = json!({
        "dataset": "cube", "width": 8, "height": 8, "mode": "spectral_refractive", "bands": 4,
        "materials": {"points": [
            {"value": 200, "material": "glass"},
            {"value": 10, "material": {"k": k, "s": k, "ior": {"cauchy": {"a": 1.5, "b": 0.004}}}},
            {"value": 100, "material": {"k": k, "s": k, "ior": {"sellmeier": {"b": [1.0, 0.2, 1.0], "c": [0.006, 0.02, 100.0]}}}}
        ]}
    });
    let r = post_json(&app, "/api/v1/render", body.to_string()).await;
    assert_eq!(r.status, StatusCode::OK, "{:?}", r.body);
    let settings: RenderSettings = serde_json::from_str(r.headers["x-settings"].to_str().unwrap()).unwrap();
    assert_eq!((settings.mode, settings.bands), (RenderMode::SpectralRefractive, 4));
    assert_eq!(settings.dispersion_tolerance, Some(0.5), "the default is reported");
    let mut exact = body.clone();
    exact["dispersion_tolerance"] = json!(0);
    let r = post_json(&app, "/api/v1/render", exact.to_string()).await;
    assert_eq!(r.status, StatusCode::OK, "{:?}", r.body);
    let settings: RenderSettings = serde_json::from_str(r.headers["x-settings"].to_str().unwrap()).unwrap();
    assert_eq!(settings.dispersion_tolerance, Some(0.0));
    // The refractive march samples points, whatever was asked.
    assert_eq!(settings.km_sampling, Some(crate::service::request::KmSampling::Point));
}

/// Spectral requests without materials: derived from the request's transfer function, else the dataset's default
/// materials, else derived from the dataset's transfer function; `X-Settings` says which.
#[tokio::test]
async fn spectral_requests_without_materials_derive_them_from_the_transfer_function() {
    use crate::service::derived::MaterialsSource;
    let app = app(test_state());
    let up = upload(&app, "name=mine&dims=4,4,4&dtype=u8", vec![128u8; 64]).await;
    assert_eq!(up.status, StatusCode::CREATED, "{:?}", up.body);
    let id = up.json()["id"].as_str().unwrap().to_string();
    let source = |body: Value| {
        let app = app.clone();
        async move {
            let r = post_json(&app, "/api/v1/render", body.to_string()).await;
            assert_eq!(r.status, StatusCode::OK, "{:?}", r.body);
            let settings: RenderSettings = serde_json::from_str(r.headers["x-settings"].to_str().unwrap()).unwrap();
            settings.materials
        }
    };
    for mode in ["spectral", "spectral_refractive"] {
        let body = json!({"dataset": id, "width": 8, "height": 8, "mode": mode, "bands": 8});
        assert_eq!(source(body).await, Some(MaterialsSource::TransferFunction), "{mode}");
    }
    let tf = json!({"points": [{"value": 0, "rgb": [0, 0, 0], "alpha": 0}, {"value": 255, "rgb": [1, 0.5, 0], "alpha": 0.3}]});
    let body = json!({"dataset": id, "width": 8, "height": 8, "mode": "spectral", "transfer_function": tf});
    assert_eq!(source(body).await, Some(MaterialsSource::TransferFunction));
    let body = json!({"dataset": id, "width": 8, "height": 8, "mode": "spectral", "bands": 4,
        "materials": {"points": [{"value": 0, "material": "tissue"}]}});
    assert_eq!(source(body).await, Some(MaterialsSource::Request));
    let body = json!({"dataset": id, "width": 8, "height": 8, "mode": "rgba"});
    assert_eq!(source(body).await, None);
}

/// A material point without a material (omitted or null) stands for the one derived from the transfer function:
/// accepted in both request forms, the materials still the request's, and what else a point may hold is checked.
#[tokio::test]
async fn material_points_without_a_material_are_derived_from_the_transfer_function() {
    use crate::service::derived::MaterialsSource;
    let app = app(test_state());
    let tf = json!({"points": [{"value": 0, "rgb": [0, 0, 0], "alpha": 0}, {"value": 255, "rgb": [1, 0.5, 0], "alpha": 0.3}]});
    let materials =
        json!({"points": [{"value": 0}, {"value": 128, "material": null}, {"value": 255, "material": "tissue"}]});
    let body = json!({"dataset": "cube", "width": 8, "height": 8, "mode": "spectral", "bands": 4,
        "transfer_function": tf, "materials": materials});
    let r = post_json(&app, "/api/v1/render", body.to_string()).await;
    assert_eq!(r.status, StatusCode::OK, "{:?}", r.body);
    let settings: RenderSettings = serde_json::from_str(r.headers["x-settings"].to_str().unwrap()).unwrap();
    assert_eq!(settings.materials, Some(MaterialsSource::Request));

    let parsed: MaterialsSpec = serde_json::from_value(materials.clone()).unwrap();
    assert!(parsed.points[..2]
        .iter()
        .all(|p| p.material.is_from_transfer_function()));
    // Serialized back, such a point has no material again.
    assert_eq!(
        serde_json::to_value(&parsed).unwrap()["points"][0],
        json!({"value": 0.0})
    );

    let encoded: String = json!({"points": [{"value": 10}, {"value": 200, "material": "tissue"}]})
        .to_string()
        .bytes()
        .map(|b| match b {
            b'a'..=b'z' | b'A'..=b'Z' | b'0'..=b'9' => char::from(b).to_string(),
            _ => format!("%{b:02X}"),
        })
        .collect();
    let q = format!("/api/v1/render?dataset=cube&width=8&height=8&mode=spectral&bands=4&materials={encoded}");
    assert_eq!(get(&app, &q).await.status, StatusCode::OK);

    let bad = json!({"dataset": "cube", "width": 8, "height": 8, "mode": "spectral",
        "materials": {"points": [{"value": 0, "material": 3}]}});
    let r = post_json(&app, "/api/v1/render", bad.to_string()).await;
    assert_eq!(r.status, StatusCode::UNPROCESSABLE_ENTITY, "{:?}", r.body);
    let (_, field) = r.error();
    assert_eq!(field.as_deref(), Some("materials.points[0].material"));
}

/// Raw i16 bytes of a 8x8x8 CT-like cube in HU: air around a block of soft tissue with a bone core.
fn small_ct_bytes() -> Vec<u8> {
    let mut out = Vec::new();
    for z in 0..8i32 {
        for y in 0..8i32 {
            for x in 0..8i32 {
                let edge = [x, y, z].iter().map(|&c| (2 * c - 7).abs()).max().unwrap_or(0);
                let hu: i16 = match edge {
                    0..=1 => 900,
                    2..=4 => 40,
                    _ => -1000,
                };
                out.extend_from_slice(&hu.to_le_bytes());
            }
        }
    }
    out
}

#[tokio::test]
async fn uploads_get_a_default_transfer_function_from_their_data() {
    let app = app(test_state());
    // A CT in HU: the ct-skin preset, air clear.
    let up = upload(&app, "name=ct&dims=8,8,8&dtype=i16&units=HU", small_ct_bytes()).await;
    assert_eq!(up.status, StatusCode::CREATED, "{:?}", up.body);
    let ct = up.json();
    assert_eq!(
        (ct["data_kind"].as_str(), ct["default_preset"].as_str()),
        (Some("ct"), Some("ct-skin"))
    );
    assert_eq!(ct["data_histogram"].as_array().unwrap().len(), 256);
    let tf: TransferFunctionSpec = serde_json::from_value(ct["default_transfer_function"].clone()).unwrap();
    let alpha_at = |tf: &TransferFunctionSpec, v: f32| {
        let tf = crate::service::derived::shared_transfer_function(tf, "t").unwrap();
        tf.eval(f64::from(v)).1
    };
    assert_eq!(alpha_at(&tf, -1000.0), 0.0, "air is clear");
    assert!(alpha_at(&tf, 900.0) > alpha_at(&tf, 40.0) && alpha_at(&tf, 40.0) > 0.0);
    // Raw u8 without units: auto; the dominant value (the background) is clear, the rest visible.
    let mut voxels = vec![10u8; 512];
    for v in voxels.iter_mut().skip(200).take(100) {
        *v = 200;
    }
    let up = upload(&app, "name=raw&dims=8,8,8&dtype=u8", voxels).await;
    let raw = up.json();
    assert_eq!(
        (raw["data_kind"].as_str(), raw["default_preset"].as_str()),
        (Some("other"), Some("auto"))
    );
    let tf: TransferFunctionSpec = serde_json::from_value(raw["default_transfer_function"].clone()).unwrap();
    assert_eq!(alpha_at(&tf, 10.0), 0.0);
    assert!(alpha_at(&tf, 200.0) > 0.0);
}

#[tokio::test]
async fn presets_are_listed_with_the_datasets_they_suit() {
    let app = app(test_state());
    let up = upload(&app, "name=ct&dims=8,8,8&dtype=i16&units=HU", small_ct_bytes()).await;
    let id = up.json()["id"].as_str().unwrap().to_string();
    let list = get(&app, "/api/v1/presets").await;
    assert_eq!(list.status, StatusCode::OK);
    let presets = list.json()["presets"].as_array().unwrap().clone();
    let names: Vec<&str> = presets.iter().map(|p| p["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["auto", "ct-skin", "ct-bone", "ct-vessels", "mri-brain"]);
    let suits = |name: &str| -> Vec<String> {
        let p = presets.iter().find(|p| p["name"] == name).unwrap();
        serde_json::from_value(p["datasets"].clone()).unwrap()
    };
    assert_eq!(suits("ct-bone"), vec![id.clone()]);
    assert!(suits("auto").contains(&"cube".to_string()) && suits("auto").contains(&id));
    assert!(suits("mri-brain").is_empty());
    // Resolved for one dataset: transfer functions in its units, CT material presets from the library.
    let one = get(&app, &format!("/api/v1/presets?dataset={id}")).await.json();
    assert_eq!(
        (one["dataset"].as_str(), one["data_kind"].as_str()),
        (Some(id.as_str()), Some("ct"))
    );
    let bone = one["presets"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == "ct-bone")
        .unwrap()
        .clone();
    assert_eq!(
        (bone["suits"].as_bool(), bone["default"].as_bool()),
        (Some(true), Some(false))
    );
    let tf: TransferFunctionSpec = serde_json::from_value(bone["transfer_function"].clone()).unwrap();
    assert!(tf.points.iter().any(|p| p.value == 150.0 && p.alpha == 0.0));
    let m: MaterialsSpec = serde_json::from_value(bone["materials"].clone()).unwrap();
    assert!(m
        .points
        .iter()
        .any(|p| p.material == MaterialRef::Library("bone".into())));
    let skin = one["presets"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == "ct-skin")
        .unwrap()
        .clone();
    assert_eq!(skin["default"].as_bool(), Some(true));
    let r = get(&app, "/api/v1/presets?dataset=nope").await;
    assert_eq!(
        (r.status, r.json()["error"]["field"].as_str()),
        (StatusCode::NOT_FOUND, Some("dataset"))
    );
    let r = get(&app, "/api/v1/presets?datset=cube").await;
    assert_eq!(r.status, StatusCode::UNPROCESSABLE_ENTITY, "{:?}", r.body);
    assert_eq!(r.json()["error"]["field"].as_str(), Some("datset"));
}

#[tokio::test]
async fn requests_name_a_preset_instead_of_a_transfer_function() {
    use crate::service::derived::MaterialsSource;
    let app = app(test_state());
    let up = upload(&app, "name=ct&dims=8,8,8&dtype=i16&units=HU", small_ct_bytes()).await;
    let id = up.json()["id"].as_str().unwrap().to_string();
    let render = |body: Value| {
        let app = app.clone();
        async move { post_json(&app, "/api/v1/render", body.to_string()).await }
    };
    let r = render(json!({"dataset": id, "width": 8, "height": 8, "preset": "ct-bone"})).await;
    assert_eq!(r.status, StatusCode::OK, "{:?}", r.body);
    for (preset, source) in [
        ("ct-vessels", MaterialsSource::Preset),
        ("auto", MaterialsSource::TransferFunction),
    ] {
        let r =
            render(json!({"dataset": id, "width": 8, "height": 8, "preset": preset, "mode": "spectral", "bands": 8}))
                .await;
        assert_eq!(r.status, StatusCode::OK, "{:?}", r.body);
        let settings: RenderSettings = serde_json::from_str(r.headers["x-settings"].to_str().unwrap()).unwrap();
        assert_eq!(settings.materials, Some(source), "{preset}");
    }
    // The query form too.
    let r = get(
        &app,
        &format!("/api/v1/render?dataset={id}&width=8&height=8&preset=ct-skin"),
    )
    .await;
    assert_eq!(r.status, StatusCode::OK, "{:?}", r.body);
    // Errors name `preset`.
    let tf = json!({"points": [{"value": 0, "rgb": [1, 1, 1], "alpha": 0.5}]});
    for (body, code) in [
        (
            json!({"dataset": id, "width": 8, "height": 8, "preset": "ct-lungs"}),
            "unknown_preset",
        ),
        (
            json!({"dataset": id, "width": 8, "height": 8, "preset": "ct-bone", "transfer_function": tf}),
            "invalid_value",
        ),
        (
            json!({"dataset": id, "width": 8, "height": 8, "preset": ""}),
            "invalid_value",
        ),
        (
            json!({"dataset": id, "width": 8, "height": 8, "preset": 3}),
            "invalid_value",
        ),
    ] {
        let r = render(body.clone()).await;
        assert_eq!(r.status, StatusCode::UNPROCESSABLE_ENTITY, "{body}: {:?}", r.body);
        let e = r.json();
        assert_eq!(
            (e["error"]["code"].as_str(), e["error"]["field"].as_str()),
            (Some(code), Some("preset")),
            "{body}"
        );
    }
    let r = get(
        &app,
        &format!("/api/v1/render?dataset={id}&width=8&height=8&preset=nope"),
    )
    .await;
    assert_eq!(r.status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(r.json()["error"]["field"].as_str(), Some("preset"));
}

#[tokio::test]
async fn km_sampling_and_composition_are_options_of_the_spectral_mode() {
    use crate::service::request::{KmComposition, KmSampling};
    let app = app(test_state());
    let render = |sampling: &str, composition: &str| {
        // A clear absorber in front of a scatterer, with a thin shell of scatterer between them in value.
        let (absorb, scatter, zero) = (vec![0.2f32; 8], vec![2.0f32; 8], vec![0.0f32; 8]);
        let body = json!({"dataset": "cube", "width": 24, "height": 24, "mode": "spectral", "bands": 8,
        "km_sampling": sampling, "km_composition": composition, "background": "white",
        "materials": {"points": [
            {"value": 0, "material": {"k": zero, "s": zero, "ior": 1.0}},
            {"value": 60, "material": {"k": absorb, "s": zero, "ior": 1.0}},
            {"value": 62, "material": {"k": zero, "s": scatter, "ior": 1.0}},
            {"value": 64, "material": {"k": absorb, "s": zero, "ior": 1.0}},
            {"value": 255, "material": {"k": zero, "s": scatter, "ior": 1.0}}
        ]}});
        let app = app.clone();
        async move {
            let r = post_json(&app, "/api/v1/render", body.to_string()).await;
            assert_eq!(r.status, StatusCode::OK, "{:?}", r.body);
            let settings: RenderSettings = serde_json::from_str(r.headers["x-settings"].to_str().unwrap()).unwrap();
            (settings, r.body)
        }
    };
    let (s, exact) = render("preintegrated", "exact").await;
    assert_eq!(
        (s.km_sampling, s.km_composition),
        (Some(KmSampling::Preintegrated), Some(KmComposition::Exact))
    );
    let (s, point) = render("point", "exact").await;
    assert_eq!(s.km_sampling, Some(KmSampling::Point));
    let (s, paper) = render("preintegrated", "paper").await;
    assert_eq!(s.km_composition, Some(KmComposition::Paper));
    // (That each option reaches the renderer is tests/tests/service.rs's job: this backend draws placeholders.)
    let _ = (exact, point, paper);
    // The refractive mode: where every index is 1 nothing bends and the spectral mode's sampling is used (and
    // said); where a material bends light, points.
    let refractive = |ior: f32| {
        let (k, zero) = (vec![0.2f32; 8], vec![0.0f32; 8]);
        let body = json!({"dataset": "cube", "width": 8, "height": 8, "mode": "spectral_refractive", "bands": 8,
        "materials": {"points": [
            {"value": 0, "material": {"k": zero, "s": zero, "ior": 1.0}},
            {"value": 255, "material": {"k": k, "s": k, "ior": ior}}
        ]}});
        let app = app.clone();
        async move {
            let r = post_json(&app, "/api/v1/render", body.to_string()).await;
            assert_eq!(r.status, StatusCode::OK, "{:?}", r.body);
            let settings: RenderSettings = serde_json::from_str(r.headers["x-settings"].to_str().unwrap()).unwrap();
            settings.km_sampling
        }
    };
    assert_eq!(refractive(1.0).await, Some(KmSampling::Preintegrated));
    assert_eq!(refractive(1.5).await, Some(KmSampling::Point));
}

/// A refractive request whose materials bend no light is the spectral mode's scene, surfaces included, so the frame
/// is the spectral mode's, pixel for pixel; where a material refracts, the surfaces are found along the bent paths
/// (point-sampled), which changes the frame.
#[tokio::test]
async fn surface_styles_render_in_the_refractive_mode_bent_or_not() {
    use crate::service::cpu::CpuBackend;
    use crate::service::datasets::DatasetStore;
    use crate::service::materials::OpticsLibrary;
    // The CPU reference renderer on the test's sphere, with the real material library (bone).
    let limits = test_limits();
    let store = Arc::new(DatasetStore::new(limits.memory_budget_bytes));
    store.register_builtin("cube", Arc::new(|| Ok(sphere(16)))).unwrap();
    let library = Arc::new(OpticsLibrary::default());
    let backends = RenderBackends::cpu_only(Box::new(CpuBackend::new(library.clone())));
    let app = app(crate::AppState::new(limits, store, backends, library).unwrap());
    let frame = |mode: &str, ior: f32| {
        let (k, zero) = (vec![0.002f32; 8], vec![0.0f32; 8]);
        let body = json!({"dataset": "cube", "width": 12, "height": 12, "mode": mode, "bands": 8,
        "renderer": "cpu", "style": "mixed", "lighting": {"shadows": true},
        "isosurfaces": [{"value": 128, "material": "bone", "alpha": 0.4}],
        "materials": {"points": [
            {"value": 0, "material": {"k": zero, "s": zero, "ior": 1.0}},
            {"value": 255, "material": {"k": k, "s": k, "ior": ior}}
        ]}});
        let app = app.clone();
        async move { post_json(&app, "/api/v1/render", body.to_string()).await }
    };
    let refractive = frame("spectral_refractive", 1.0).await;
    assert_eq!(refractive.status, StatusCode::OK, "{:?}", refractive.body);
    let spectral = frame("spectral", 1.0).await;
    assert_eq!(spectral.status, StatusCode::OK, "{:?}", spectral.body);
    assert_eq!(refractive.body, spectral.body, "the same scene, the same PNG");
    let settings: RenderSettings = serde_json::from_str(refractive.headers["x-settings"].to_str().unwrap()).unwrap();
    assert_eq!(settings.style, RenderStyle::Mixed);
    let bent = frame("spectral_refractive", 1.5).await;
    assert_eq!(bent.status, StatusCode::OK, "{:?}", bent.body);
    let settings: RenderSettings = serde_json::from_str(bent.headers["x-settings"].to_str().unwrap()).unwrap();
    assert_eq!(
        (settings.style, settings.km_sampling),
        (RenderStyle::Mixed, Some(KmSampling::Point))
    );
    assert_ne!(bent.body, spectral.body, "refraction moves what the rays see");
}

/// (body, expected status, code, field)
fn bad_render_bodies() -> Vec<(String, StatusCode, &'static str, Option<&'static str>)> {
    use StatusCode as S;
    let ok = || json!({"dataset": "cube", "width": 8, "height": 8});
    let with = |k: &str, v: Value| {
        let mut b = ok();
        b[k] = v;
        b.to_string()
    };
    let k4 = json!([0.1, 0.1, 0.1, 0.1]);
    vec![
        ("{\"dataset\": \"cube\", \"width\": 8,".into(), S::BAD_REQUEST, "malformed_json", None),
        ("{\"dataset\": \"cube\" \"width\": 8}".into(), S::BAD_REQUEST, "malformed_json", None),
        ("[1, 2]".into(), S::UNPROCESSABLE_ENTITY, "invalid_value", Some("[0]")),
        (with("colour", json!("red")), S::UNPROCESSABLE_ENTITY, "unknown_field", Some("colour")),
        (
            with("camera", json!({"azimuth_deg": 0, "elevation_deg": 0, "distance": 1, "zoom": 2})),
            S::UNPROCESSABLE_ENTITY,
            "unknown_field",
            Some("camera.zoom"),
        ),
        (
            with("camera", json!({"eye": [0, 0, 1], "target": [0, 0, 0]})),
            S::UNPROCESSABLE_ENTITY,
            "missing_field",
            Some("camera.up"),
        ),
        ("{\"width\": 8, \"height\": 8}".into(), S::UNPROCESSABLE_ENTITY, "missing_field", Some("dataset")),
        (with("dataset", json!("nope")), S::NOT_FOUND, "dataset_not_found", Some("dataset")),
        (
            r#"{"dataset": "cube", "width": 8, "height": 8, "camera": {"azimuth_deg": 0, "elevation_deg": 0, "distance": 1e400}}"#
                .into(),
            S::UNPROCESSABLE_ENTITY,
            "not_finite",
            Some("camera.distance"),
        ),
        (
            with("camera", json!({"azimuth_deg": 0, "elevation_deg": 0, "distance": 1e39})),
            S::UNPROCESSABLE_ENTITY,
            "not_finite",
            Some("camera.distance"),
        ),
        (
            with("camera", json!({"azimuth_deg": 0, "elevation_deg": 0, "distance": -1})),
            S::UNPROCESSABLE_ENTITY,
            "out_of_range",
            Some("camera.distance"),
        ),
        (
            with("camera", json!({"azimuth_deg": 0, "elevation_deg": 90, "distance": 1})),
            S::UNPROCESSABLE_ENTITY,
            "out_of_range",
            Some("camera.elevation_deg"),
        ),
        (
            with("camera", json!({"azimuth_deg": 0, "elevation_deg": 0, "distance": 1, "fov_deg": 180})),
            S::UNPROCESSABLE_ENTITY,
            "out_of_range",
            Some("camera.fov_deg"),
        ),
        (
            with("camera", json!({"eye": [0, 1, 0], "target": [0, 0, 0], "up": [0, 1, 0]})),
            S::UNPROCESSABLE_ENTITY,
            "invalid_value",
            Some("camera.up"),
        ),
        (
            with("camera", json!({"eye": [0, "x", 0], "target": [0, 0, 0], "up": [0, 1, 0]})),
            S::UNPROCESSABLE_ENTITY,
            "invalid_value",
            Some("camera.eye[1]"),
        ),
        (with("camera", json!(5)), S::UNPROCESSABLE_ENTITY, "invalid_value", Some("camera")),
        (with("width", json!(0)), S::UNPROCESSABLE_ENTITY, "out_of_range", Some("width")),
        (with("width", json!(100000)), S::UNPROCESSABLE_ENTITY, "out_of_range", Some("width")),
        (with("width", json!(-1)), S::UNPROCESSABLE_ENTITY, "invalid_value", Some("width")),
        (with("height", json!("tall")), S::UNPROCESSABLE_ENTITY, "invalid_value", Some("height")),
        (with("step", json!(0)), S::UNPROCESSABLE_ENTITY, "out_of_range", Some("step")),
        (with("step", json!(17)), S::UNPROCESSABLE_ENTITY, "out_of_range", Some("step")),
        (with("step", json!(0.0001)), S::UNPROCESSABLE_ENTITY, "out_of_range", Some("step")),
        (with("bands", json!(0)), S::UNPROCESSABLE_ENTITY, "out_of_range", Some("bands")),
        (with("bands", json!(65)), S::UNPROCESSABLE_ENTITY, "out_of_range", Some("bands")),
        (with("mode", json!("xray")), S::UNPROCESSABLE_ENTITY, "invalid_value", Some("mode")),
        (with("renderer", json!("gpu")), S::UNPROCESSABLE_ENTITY, "renderer_unavailable", Some("renderer")),
        (with("max_reflections", json!(1000)), S::UNPROCESSABLE_ENTITY, "out_of_range", Some("max_reflections")),
        (
            with("dispersion_tolerance", json!(-0.5)),
            S::UNPROCESSABLE_ENTITY,
            "out_of_range",
            Some("dispersion_tolerance"),
        ),
        (
            with("dispersion_tolerance", json!(17)),
            S::UNPROCESSABLE_ENTITY,
            "out_of_range",
            Some("dispersion_tolerance"),
        ),
        (
            with("dispersion_tolerance", json!("wide")),
            S::UNPROCESSABLE_ENTITY,
            "invalid_value",
            Some("dispersion_tolerance"),
        ),
        (with("km_sampling", json!("trilinear")), S::UNPROCESSABLE_ENTITY, "invalid_value", Some("km_sampling")),
        (with("km_composition", json!("approximate")), S::UNPROCESSABLE_ENTITY, "invalid_value", Some("km_composition")),
        (with("filtering", json!("bilinear")), S::UNPROCESSABLE_ENTITY, "invalid_value", Some("filtering")),
        (with("background", json!("plaid")), S::UNPROCESSABLE_ENTITY, "invalid_value", Some("background")),
        (with("format", json!("gif")), S::UNPROCESSABLE_ENTITY, "invalid_value", Some("format")),
        (with("quality", json!(80)), S::UNPROCESSABLE_ENTITY, "invalid_value", Some("quality")),
        (
            {
                let mut b = ok();
                b["format"] = json!("webp");
                b["quality"] = json!(80);
                b.to_string()
            },
            S::UNPROCESSABLE_ENTITY,
            "invalid_value",
            Some("quality"),
        ),
        (
            {
                let mut b = ok();
                b["format"] = json!("jpeg");
                b["quality"] = json!(0);
                b.to_string()
            },
            S::UNPROCESSABLE_ENTITY,
            "out_of_range",
            Some("quality"),
        ),
        (
            {
                let mut b = ok();
                b["format"] = json!("jpeg");
                b["quality"] = json!(101);
                b.to_string()
            },
            S::UNPROCESSABLE_ENTITY,
            "out_of_range",
            Some("quality"),
        ),
        (
            {
                let mut b = ok();
                b["format"] = json!("jpeg");
                b["quality"] = json!("high");
                b.to_string()
            },
            S::UNPROCESSABLE_ENTITY,
            "invalid_value",
            Some("quality"),
        ),
        (with("background", json!([1, 2])), S::UNPROCESSABLE_ENTITY, "invalid_value", Some("background")),
        (
            with("transfer_function", json!({"points": [{"value": 0, "rgb": [0, 0, 0], "alpha": 2}]})),
            S::UNPROCESSABLE_ENTITY,
            "out_of_range",
            Some("transfer_function.points[0].alpha"),
        ),
        (
            with("transfer_function", json!({"points": [{"value": 0, "rgb": [0, 0], "alpha": 1}]})),
            S::UNPROCESSABLE_ENTITY,
            "invalid_value",
            Some("transfer_function.points[0].rgb"),
        ),
        (with("transfer_function", json!({"points": []})), S::UNPROCESSABLE_ENTITY, "out_of_range", Some("transfer_function.points")),
        (
            {
                // Spectral without materials derives them from the transfer function, which must then be a function.
                let mut b = ok();
                b["mode"] = json!("spectral");
                b["transfer_function"] = json!({"points": [
                    {"value": 1, "rgb": [1, 0, 0], "alpha": 0.5}, {"value": 1, "rgb": [0, 1, 0], "alpha": 0.5}]});
                b.to_string()
            },
            S::UNPROCESSABLE_ENTITY,
            "invalid_value",
            Some("transfer_function"),
        ),
        (
            with("materials", json!({"points": [{"value": 1, "material": {"k": [0.1], "s": [0.1]}}]})),
            S::UNPROCESSABLE_ENTITY,
            "invalid_value",
            Some("materials.points[0].material.k"),
        ),
        (
            {
                let mut b = ok();
                b["bands"] = json!(4);
                b["materials"] = json!({"points": [{"value": 1, "material": {"k": k4, "s": k4, "ior": "glass"}}]});
                b.to_string()
            },
            S::UNPROCESSABLE_ENTITY,
            "invalid_value",
            Some("materials.points[0].material.ior"),
        ),
        (
            {
                let mut b = ok();
                b["bands"] = json!(4);
                b["materials"] = json!({"points": [{"value": 1, "material": {"k": k4, "s": k4, "ior": {"cauchy": {"a": 1.5}}}}]});
                b.to_string()
            },
            S::UNPROCESSABLE_ENTITY,
            "missing_field",
            Some("materials.points[0].material.ior.cauchy.b"),
        ),
        (
            {
                let mut b = ok();
                b["bands"] = json!(4);
                b["materials"] = json!({"points": [{"value": 1, "material": {"k": k4, "s": k4, "extra": 1}}]});
                b.to_string()
            },
            S::UNPROCESSABLE_ENTITY,
            "unknown_field",
            Some("materials.points[0].material.extra"),
        ),
        (
            with("materials", json!({"points": [{"value": 1, "material": "unobtainium"}]})),
            S::UNPROCESSABLE_ENTITY,
            "unknown_material",
            Some("materials.points[0].material"),
        ),
    ]
}

#[tokio::test]
async fn bad_render_requests_get_json_errors_naming_the_field() {
    let app = app(test_state());
    let mut wrong = Vec::new();
    for (body, status, code, field) in bad_render_bodies() {
        let r = post_json(&app, "/api/v1/render", body.clone()).await;
        assert_eq!(r.headers[header::CONTENT_TYPE], "application/json", "{body}");
        let (c, f) = r.error();
        if (r.status, c.as_str(), f.as_deref()) != (status, code, field) {
            wrong.push(format!(
                "{body}\n  got {} {c} {f:?}: {}",
                r.status,
                r.json()["error"]["message"]
            ));
        }
    }
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
}

#[tokio::test]
async fn bad_get_render_queries() {
    let app = app(test_state());
    let cases = [
        ("dataset=cube&width=8&height=8&distance=inf", "not_finite", "distance"),
        ("dataset=cube&width=8&height=8&distance=NaN", "not_finite", "distance"),
        ("dataset=cube&width=8&height=8&distance=0", "out_of_range", "distance"),
        ("dataset=cube&width=8&height=8&fov=0", "out_of_range", "fov"),
        ("dataset=cube&width=0&height=8", "out_of_range", "width"),
        ("dataset=cube&width=8", "missing_field", "height"),
        ("dataset=cube&width=8&height=8&zoom=2", "unknown_field", "zoom"),
        (
            "dataset=cube&width=8&height=8&eye=1,2,3&target=0,0,0",
            "missing_field",
            "up",
        ),
        (
            "dataset=cube&width=8&height=8&eye=1,2,3&azimuth=3",
            "invalid_value",
            "azimuth",
        ),
        (
            "dataset=cube&width=8&height=8&shading=maybe",
            "invalid_value",
            "shading",
        ),
        (
            "dataset=cube&width=8&height=8&transfer_function=%7B%22points%22%3A%5B%5D%7D",
            "out_of_range",
            "transfer_function.points",
        ),
        (
            "dataset=cube&width=8&height=8&transfer_function=%7Bx",
            "malformed_json",
            "transfer_function",
        ),
        ("dataset=nope&width=8&height=8", "dataset_not_found", "dataset"),
        ("dataset=cube&width=8&height=8&format=bmp", "invalid_value", "format"),
        ("dataset=cube&width=8&height=8&quality=80", "invalid_value", "quality"),
        (
            "dataset=cube&width=8&height=8&format=webp&quality=80",
            "invalid_value",
            "quality",
        ),
        (
            "dataset=cube&width=8&height=8&format=jpeg&quality=0",
            "out_of_range",
            "quality",
        ),
        (
            "dataset=cube&width=8&height=8&format=jpeg&quality=-3",
            "invalid_value",
            "quality",
        ),
        (
            "dataset=cube&width=8&height=8&format=jpeg&quality=9999999999",
            "invalid_value",
            "quality",
        ),
    ];
    let mut wrong = Vec::new();
    for (q, code, field) in cases {
        let r = get(&app, &format!("/api/v1/render?{q}")).await;
        assert!(r.status.is_client_error(), "{q}: {}", r.status);
        if r.error() != (code.to_string(), Some(field.to_string())) {
            wrong.push(format!("{q}: got {:?}", r.error()));
        }
    }
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
}

#[tokio::test]
async fn transport_level_errors_are_json() {
    let limits = Limits {
        max_json_bytes: 1024,
        ..test_limits()
    };
    let app = app(state_with(
        limits,
        RenderBackends::cpu_only(Box::new(PlaceholderBackend)),
    ));
    // No JSON content type.
    let r = send(&app, Request::post("/api/v1/render").body(Body::from("{}")).unwrap()).await;
    assert_eq!(r.status, StatusCode::UNSUPPORTED_MEDIA_TYPE);
    assert_eq!(r.error().0, "unsupported_media_type");
    // Body over the JSON limit: the tower-http layer answers; the body is still our JSON.
    let big = format!("{{\"dataset\": \"{}\"}}", "x".repeat(2000));
    let r = post_json(&app, "/api/v1/render", big).await;
    assert_eq!(r.status, StatusCode::PAYLOAD_TOO_LARGE);
    assert_eq!(r.error().0, "payload_too_large");
    // Wrong method, unknown route.
    let r = send(&app, Request::put("/api/v1/render").body(Body::empty()).unwrap()).await;
    assert_eq!(r.status, StatusCode::METHOD_NOT_ALLOWED);
    assert_eq!(r.error().0, "method_not_allowed");
    let r = get(&app, "/api/v2/nothing").await;
    assert_eq!(r.status, StatusCode::NOT_FOUND);
    assert_eq!(r.error().0, "no_route");
}

// ---------------------------------------------------------------------------------------------------------------
// Load

/// A router over a backend that signals each render's start and waits for a release; shared with limits_tests.
pub(super) fn gated(limits: Limits) -> (Router, mpsc::Receiver<()>, mpsc::Sender<()>) {
    let (started_tx, started_rx) = mpsc::channel();
    let (release_tx, release_rx) = mpsc::channel();
    let backend = GatedBackend {
        started: started_tx,
        release: Arc::new(Mutex::new(release_rx)),
    };
    let state = state_with(
        limits,
        RenderBackends {
            gpu: Some(Box::new(backend)),
            cpu: None,
        },
    );
    (app(state), started_rx, release_tx)
}

fn render_req(azimuth: f32) -> Request<Body> {
    let body = json!({"dataset": "cube", "width": 16, "height": 16,
        "camera": {"azimuth_deg": azimuth, "elevation_deg": 0, "distance": 2}});
    Request::post("/api/v1/render")
        .header(header::CONTENT_TYPE, "application/json")
        .body(Body::from(body.to_string()))
        .unwrap()
}

pub(super) async fn wait_started(rx: &mpsc::Receiver<()>) {
    for _ in 0..500 {
        if rx.try_recv().is_ok() {
            return;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    panic!("render never started");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn full_queue_answers_503_with_retry_after() {
    let (app, started, release) = gated(Limits {
        queue_depth: 1,
        ..test_limits()
    });
    let a = tokio::spawn(send_owned(app.clone(), render_req(0.0)));
    wait_started(&started).await; // A is rendering
    let b = tokio::spawn(send_owned(app.clone(), render_req(10.0)));
    // Wait until B sits in the queue.
    for _ in 0..500 {
        if get(&app, "/health").await.json()["queue"]["pending"] == 1 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    let c = send(&app, render_req(20.0)).await;
    assert_eq!(c.status, StatusCode::SERVICE_UNAVAILABLE);
    assert_eq!(c.headers[header::RETRY_AFTER], "1");
    assert_eq!(c.error().0, "queue_full");
    release.send(()).unwrap();
    release.send(()).unwrap();
    let a = a.await.unwrap();
    let b = b.await.unwrap();
    assert_eq!((a.status, b.status), (StatusCode::OK, StatusCode::OK));
    assert_eq!(a.headers["x-renderer"], "Gated Test Adapter");
    let health = get(&app, "/health").await.json();
    assert_eq!(
        (health["cpu_fallback"].clone(), health["backend"].clone()),
        (json!(false), json!("test"))
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrency_limit_sheds_load() {
    let (app, started, release) = gated(Limits {
        max_concurrency: 1,
        ..test_limits()
    });
    let a = tokio::spawn(send_owned(app.clone(), render_req(0.0)));
    wait_started(&started).await;
    let r = get(&app, "/api/v1/datasets").await;
    assert_eq!(r.status, StatusCode::SERVICE_UNAVAILABLE);
    assert_eq!(r.error().0, "overloaded");
    assert!(r.headers.contains_key(header::RETRY_AFTER));
    // Health checks are never shed.
    assert_eq!(get(&app, "/health").await.status, StatusCode::OK);
    release.send(()).unwrap();
    assert_eq!(a.await.unwrap().status, StatusCode::OK);
    assert_eq!(get(&app, "/api/v1/datasets").await.status, StatusCode::OK);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn slow_render_times_out_with_504() {
    let limits = Limits {
        request_timeout: Duration::from_millis(200),
        ..test_limits()
    };
    let (app, _started, release) = gated(limits);
    let r = send(&app, render_req(0.0)).await;
    assert_eq!(r.status, StatusCode::GATEWAY_TIMEOUT);
    assert_eq!(r.error().0, "timeout");
    let _ = release.send(());
}

pub(super) async fn send_owned(app: Router, req: Request<Body>) -> Reply {
    send(&app, req).await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_renders_all_succeed() {
    let limits = Limits {
        queue_depth: 16,
        ..test_limits()
    };
    let app = app(state_with(
        limits,
        RenderBackends::cpu_only(Box::new(PlaceholderBackend)),
    ));
    let tasks: Vec<_> = (0..12)
        .map(|i| tokio::spawn(send_owned(app.clone(), render_req(i as f32 * 30.0))))
        .collect();
    let mut bodies = Vec::new();
    for t in tasks {
        let r = t.await.unwrap();
        assert_eq!(r.status, StatusCode::OK);
        bodies.push(r.body);
    }
    // Each reply is the frame for its own request.
    for (i, b) in bodies.iter().enumerate() {
        let again = send(&app, render_req(i as f32 * 30.0)).await;
        assert_eq!(&again.body, b);
    }
}

#[tokio::test]
async fn backend_panics_and_missing_renderers_are_errors() {
    let app1 = app(state_with(
        test_limits(),
        RenderBackends::cpu_only(Box::new(PanickingBackend)),
    ));
    for _ in 0..2 {
        // Twice: the worker survives the first panic.
        let r = send(&app1, render_req(0.0)).await;
        assert_eq!(r.status, StatusCode::INTERNAL_SERVER_ERROR);
        assert_eq!(r.error().0, "render_failed");
    }
    let app2 = app(state_with(
        test_limits(),
        RenderBackends::cpu_only(Box::new(UnavailableBackend)),
    ));
    let r = send(&app2, render_req(0.0)).await;
    assert_eq!(r.status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(r.error().0, "render_unsupported");
}

// ---------------------------------------------------------------------------------------------------------------
// Real listener

async fn http(addr: std::net::SocketAddr, request: String) -> (u16, String, Vec<u8>) {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
    s.write_all(request.as_bytes()).await.unwrap();
    let mut buf = Vec::new();
    s.read_to_end(&mut buf).await.unwrap();
    let split = buf.windows(4).position(|w| w == b"\r\n\r\n").expect("header end") + 4;
    let head = String::from_utf8_lossy(&buf[..split]).to_string();
    let status = head.split_whitespace().nth(1).unwrap().parse().unwrap();
    (status, head, buf[split..].to_vec())
}

/// The test app served over a real listener on 127.0.0.1:0 with the default connection limits: its address, the
/// sender that shuts it down, and the server task.
pub(super) async fn spawn_server() -> (
    std::net::SocketAddr,
    tokio::sync::oneshot::Sender<()>,
    tokio::task::JoinHandle<std::io::Result<()>>,
) {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(crate::serve::serve(
        listener,
        app(test_state()),
        crate::config::ConnectionLimits::default(),
        async {
            let _ = stop_rx.await;
        },
    ));
    (addr, stop_tx, server)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn serves_over_a_real_listener_and_shuts_down() {
    let (addr, stop_tx, server) = spawn_server().await;

    let (status, _, body) = http(
        addr,
        "GET /health HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n".into(),
    )
    .await;
    assert_eq!(status, 200);
    let v: Value = serde_json::from_slice(&body).unwrap();
    assert_eq!(v["status"], "ok");

    let json = json!({"dataset": "cube", "width": 20, "height": 10}).to_string();
    let req = format!(
        "POST /api/v1/render HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\nContent-Type: application/json\r\n\
         Content-Length: {}\r\n\r\n{json}",
        json.len()
    );
    let (status, head, body) = http(addr, req).await;
    assert_eq!(status, 200);
    assert!(head.to_ascii_lowercase().contains("content-type: image/png"));
    assert_eq!(png_size(&body), (20, 10));

    let raw = [1u8; 8];
    let req = format!(
        "POST /api/v1/datasets?name=tcp&dims=2,2,2&dtype=u8 HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\
         Content-Type: application/octet-stream\r\nContent-Length: {}\r\n\r\n",
        raw.len()
    );
    let mut bytes = req.into_bytes();
    bytes.extend_from_slice(&raw);
    let (status, _, body) = http(addr, String::from_utf8(bytes).unwrap()).await;
    assert_eq!(status, 201, "{}", String::from_utf8_lossy(&body));

    stop_tx.send(()).unwrap();
    server.await.unwrap().unwrap();
}

#[tokio::test]
async fn evicted_builtin_is_regenerated_on_render() {
    // The budget holds two of the 4 KiB built-ins and 4 KiB uploads.
    let limits = Limits {
        memory_budget_bytes: 9000,
        ..test_limits()
    };
    let state = state_with(limits, RenderBackends::cpu_only(Box::new(PlaceholderBackend)));
    state
        .store
        .register_builtin("cube2", Arc::new(|| Ok(sphere(16))))
        .unwrap();
    let app = app(state);
    let r = upload(&app, "name=big&dims=16,16,16&dtype=u8", vec![7; 4096]).await;
    assert_eq!(r.status, StatusCode::CREATED);
    let id = r.json()["id"].as_str().unwrap().to_string();
    assert_eq!(get(&app, "/health").await.json()["datasets_resident"], 2);
    let cube = get(&app, "/api/v1/datasets/cube").await.json();
    assert_eq!(
        (cube["resident"].clone(), cube["dims"].clone()),
        (json!(false), json!([16, 16, 16]))
    );

    let r = post_json(
        &app,
        "/api/v1/render",
        json!({"dataset": "cube", "width": 4, "height": 4}).to_string(),
    )
    .await;
    assert_eq!(r.status, StatusCode::OK);
    assert_eq!(get(&app, "/api/v1/datasets/cube").await.json()["resident"], true);
    // The other built-in made room; the upload, which has no other copy, is kept.
    assert_eq!(get(&app, "/api/v1/datasets/cube2").await.json()["resident"], false);
    assert_eq!(
        get(&app, &format!("/api/v1/datasets/{id}")).await.json()["resident"],
        true
    );

    // An upload larger than the whole budget is refused up front.
    let r = upload(&app, "name=huge&dims=16,16,40&dtype=u8", vec![0; 10240]).await;
    assert_eq!(r.status, StatusCode::PAYLOAD_TOO_LARGE);
    // One the budget could hold alone, but not next to the pinned upload and room for a built-in: 507.
    let r = upload(&app, "name=more&dims=16,16,16&dtype=u8", vec![0; 4096]).await;
    assert_eq!(r.status, StatusCode::INSUFFICIENT_STORAGE);
    assert_eq!(r.error().0, "memory_budget_full");
}

// ---------------------------------------------------------------------------------------------------------------
// Output formats and the frame cache

fn render_body(extra: Value) -> String {
    let mut b = json!({"dataset": "cube", "width": 24, "height": 16,
        "camera": {"azimuth_deg": 30, "elevation_deg": 10, "distance": 3}});
    if let (Some(b), Some(extra)) = (b.as_object_mut(), extra.as_object()) {
        for (k, v) in extra {
            b.insert(k.clone(), v.clone());
        }
    }
    b.to_string()
}

async fn post_with(app: &Router, body: String, if_none_match: Option<&str>) -> Reply {
    let mut req = Request::post("/api/v1/render").header(header::CONTENT_TYPE, "application/json");
    if let Some(tag) = if_none_match {
        req = req.header(header::IF_NONE_MATCH, tag);
    }
    send(app, req.body(Body::from(body)).unwrap()).await
}

fn frame_cache_entries(v: &Value) -> u64 {
    v["frame_cache"]["entries"].as_u64().unwrap()
}

/// Counts renders, to see which answers did not render.
struct CountingBackend(Arc<std::sync::atomic::AtomicUsize>);

impl crate::service::backend::RenderBackend for CountingBackend {
    fn name(&self) -> String {
        "cpu".into()
    }
    fn is_cpu_fallback(&self) -> bool {
        true
    }
    fn render(
        &mut self,
        job: &crate::service::job::RenderJob,
        _dataset: &crate::service::datasets::DatasetHandle,
    ) -> Result<crate::service::backend::RgbImageBytes, crate::service::backend::RenderFailure> {
        self.0.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        Ok(placeholder_image(job))
    }
}

fn counting(limits: Limits) -> (Router, Arc<std::sync::atomic::AtomicUsize>) {
    let n = Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let app = app(state_with(
        limits,
        RenderBackends::cpu_only(Box::new(CountingBackend(n.clone()))),
    ));
    (app, n)
}

fn renders(n: &std::sync::atomic::AtomicUsize) -> usize {
    n.load(std::sync::atomic::Ordering::SeqCst)
}

#[tokio::test]
async fn shade_at_is_part_of_the_frame_key() {
    let app = app(test_state());
    let mut frames = Vec::new();
    for at in ["segment_midpoint", "sample_points"] {
        let r = post_json(
            &app,
            "/api/v1/render",
            render_body(json!({"step": 2, "lighting": {"shade_at": at}})),
        )
        .await;
        assert_eq!(r.status, StatusCode::OK, "{at}: {:?}", r.body);
        frames.push(r.headers[header::ETAG].to_str().unwrap().to_string());
    }
    let default = post_json(&app, "/api/v1/render", render_body(json!({"step": 2}))).await;
    assert_eq!(
        default.headers[header::ETAG].to_str().unwrap(),
        frames[0],
        "the midpoint is the default"
    );
    // (The pixels are the real renderers': tests/tests/service.rs.)
    assert_ne!(frames[0], frames[1], "another frame, another tag");
}

#[tokio::test]
async fn formats_set_the_content_type_and_settings() {
    let app = app(test_state());
    let mut etags = Vec::new();
    for (extra, ty, quality) in [
        (json!({}), "image/png", None),
        (json!({"format": "png"}), "image/png", None),
        (json!({"format": "jpeg"}), "image/jpeg", Some(85)),
        (json!({"format": "jpeg", "quality": 50}), "image/jpeg", Some(50)),
        (json!({"format": "jpeg", "quality": 90}), "image/jpeg", Some(90)),
        (json!({"format": "webp"}), "image/webp", None),
    ] {
        let r = post_json(&app, "/api/v1/render", render_body(extra.clone())).await;
        assert_eq!(r.status, StatusCode::OK, "{extra}: {:?}", r.body);
        assert_eq!(r.headers[header::CONTENT_TYPE], ty, "{extra}");
        let settings: RenderSettings = serde_json::from_str(r.headers["x-settings"].to_str().unwrap()).unwrap();
        assert_eq!(settings.format.content_type(), ty, "{extra}");
        assert_eq!(settings.quality, quality, "{extra}");
        let img = image::load_from_memory(&r.body).unwrap();
        assert_eq!((img.width(), img.height()), (24, 16), "{extra}");
        etags.push(r.headers[header::ETAG].to_str().unwrap().to_string());
    }
    // `png` is the default: the same frame. Every other encoding is another frame with another tag.
    assert_eq!(etags[0], etags[1]);
    let mut distinct = etags[1..].to_vec();
    distinct.sort();
    distinct.dedup();
    assert_eq!(distinct.len(), 5, "{etags:?}");
    // The GET form takes the same fields.
    let r = get(
        &app,
        "/api/v1/render?dataset=cube&width=24&height=16&azimuth=30&elevation=10&distance=3&format=jpeg&quality=50",
    )
    .await;
    assert_eq!(r.headers[header::CONTENT_TYPE], "image/jpeg");
    assert_eq!(r.headers[header::ETAG], etags[3].as_str());
    assert_eq!(r.headers["x-cache"], "hit");
}

#[tokio::test]
async fn identical_requests_are_answered_from_the_cache() {
    let (app, n) = counting(test_limits());
    let a = post_json(&app, "/api/v1/render", render_body(json!({}))).await;
    assert_eq!(a.status, StatusCode::OK);
    assert_eq!(a.headers["x-cache"], "miss");
    let etag = a.headers[header::ETAG].to_str().unwrap().to_string();
    assert!(etag.starts_with('"') && !etag.starts_with("W/"), "strong: {etag}");
    // A built-in's content is fixed by its id: the frame can be cached for good.
    assert_eq!(a.headers[header::CACHE_CONTROL], "public, max-age=86400");

    let b = post_json(&app, "/api/v1/render", render_body(json!({}))).await;
    assert_eq!(b.headers["x-cache"], "hit");
    assert_eq!((&b.body, &b.headers[header::ETAG]), (&a.body, &a.headers[header::ETAG]));
    for h in ["x-settings", "x-renderer", "x-render-time-ms", "x-encode-time-ms"] {
        assert_eq!(b.headers[h], a.headers[h], "{h}");
    }
    assert_eq!(renders(&n), 1);
    // The key is the resolved job: defaults spelled out and the GET form are the same frame.
    let spelled = render_body(json!({"step": 0.5, "bands": 31, "mode": "rgba", "format": "png",
        "camera": {"azimuth_deg": 30, "elevation_deg": 10, "distance": 3, "fov_deg": 30}}));
    assert_eq!(
        post_json(&app, "/api/v1/render", spelled).await.headers["x-cache"],
        "hit"
    );
    let g = get(
        &app,
        "/api/v1/render?dataset=cube&width=24&height=16&azimuth=30&elevation=10&distance=3",
    )
    .await;
    assert_eq!((g.headers["x-cache"].to_str().unwrap(), &g.body), ("hit", &a.body));
    assert_eq!(renders(&n), 1);

    // Another camera, size or setting is another frame.
    for extra in [
        json!({"camera": {"azimuth_deg": 31, "elevation_deg": 10, "distance": 3}}),
        json!({"width": 25}),
        json!({"step": 0.25}),
        json!({"background": "white"}),
    ] {
        let r = post_json(&app, "/api/v1/render", render_body(extra.clone())).await;
        assert_eq!(r.headers["x-cache"], "miss", "{extra}");
        assert_ne!(r.headers[header::ETAG], a.headers[header::ETAG], "{extra}");
    }
    assert_eq!(renders(&n), 5);
    let health = get(&app, "/health").await.json();
    assert_eq!(frame_cache_entries(&health), 5);
    assert_eq!(health["frame_cache"]["hits"], 3);
}

#[tokio::test]
async fn if_none_match_answers_304_without_rendering() {
    // With the cache off, so the 304 cannot come from a stored frame.
    let (app, n) = counting(Limits {
        frame_cache_bytes: 0,
        ..test_limits()
    });
    let a = post_json(&app, "/api/v1/render", render_body(json!({}))).await;
    let etag = a.headers[header::ETAG].to_str().unwrap().to_string();
    assert_eq!(renders(&n), 1);
    for tag in [
        etag.clone(),
        format!("W/{etag}"),
        format!("\"other\", {etag}"),
        "*".to_string(),
    ] {
        let r = post_with(&app, render_body(json!({})), Some(&tag)).await;
        assert_eq!(r.status, StatusCode::NOT_MODIFIED, "{tag}");
        assert!(r.body.is_empty(), "{tag}");
        assert_eq!(r.headers[header::ETAG], etag.as_str());
        assert_eq!(r.headers[header::CACHE_CONTROL], a.headers[header::CACHE_CONTROL]);
    }
    let q = "/api/v1/render?dataset=cube&width=24&height=16&azimuth=30&elevation=10&distance=3";
    let r = send(
        &app,
        Request::get(q)
            .header(header::IF_NONE_MATCH, &etag)
            .body(Body::empty())
            .unwrap(),
    )
    .await;
    assert_eq!(r.status, StatusCode::NOT_MODIFIED);
    assert_eq!(renders(&n), 1);
    // A tag of another frame renders: the cache is off, so every 200 is a miss.
    let r = post_with(&app, render_body(json!({"width": 25})), Some(&etag)).await;
    assert_eq!(
        (r.status, r.headers["x-cache"].to_str().unwrap()),
        (StatusCode::OK, "miss")
    );
    let r = post_with(&app, render_body(json!({})), None).await;
    assert_eq!(
        (r.status, r.headers["x-cache"].to_str().unwrap()),
        (StatusCode::OK, "miss")
    );
    assert_eq!(
        r.headers[header::ETAG],
        etag.as_str(),
        "same frame, same tag without the cache"
    );
    assert_eq!(renders(&n), 3);
    assert_eq!(frame_cache_entries(&get(&app, "/health").await.json()), 0);
    // Invalid requests stay errors whatever the client holds.
    let r = post_with(&app, render_body(json!({"quality": 5})), Some("*")).await;
    assert_eq!(r.error(), ("invalid_value".into(), Some("quality".into())));
}

#[tokio::test]
async fn deleting_or_evicting_a_dataset_purges_its_frames() {
    // The budget holds two 4 KiB built-ins, or one and a 4 KiB upload.
    let n = Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let state = state_with(
        Limits {
            memory_budget_bytes: 9000,
            ..test_limits()
        },
        RenderBackends::cpu_only(Box::new(CountingBackend(n.clone()))),
    );
    let store = state.store.clone();
    let app = app(state);
    let upload_one = |name: &'static str| {
        let app = app.clone();
        async move {
            let r = upload(&app, &format!("name={name}&dims=16,16,16&dtype=u8"), vec![7; 4096]).await;
            assert_eq!(r.status, StatusCode::CREATED);
            r.json()["id"].as_str().unwrap().to_string()
        }
    };
    let render_of = |id: &str| json!({"dataset": id, "width": 8, "height": 8}).to_string();
    let id = upload_one("a").await;
    let first = post_json(&app, "/api/v1/render", render_of(&id)).await;
    assert_eq!(first.headers["x-cache"], "miss");
    // An upload's id names other data after a restart: browsers revalidate.
    assert_eq!(first.headers[header::CACHE_CONTROL], "no-cache");
    assert_eq!(
        post_json(&app, "/api/v1/render", render_of(&id)).await.headers["x-cache"],
        "hit"
    );
    post_json(&app, "/api/v1/render", render_body(json!({}))).await; // a frame of the built-in
    assert_eq!(frame_cache_entries(&get(&app, "/health").await.json()), 2);

    let r = delete(&app, &format!("/api/v1/datasets/{id}")).await;
    assert_eq!(r.status, StatusCode::NO_CONTENT);
    assert_eq!(frame_cache_entries(&get(&app, "/health").await.json()), 1);
    let r = post_with(
        &app,
        render_of(&id),
        Some(first.headers[header::ETAG].to_str().unwrap()),
    )
    .await;
    assert_eq!(r.status, StatusCode::NOT_FOUND);

    // The same data again under the same name: a new id, a new frame, another tag.
    let again = upload_one("a").await;
    assert_ne!(again, id);
    let r = post_json(&app, "/api/v1/render", render_of(&again)).await;
    assert_eq!(r.headers["x-cache"], "miss");
    assert_ne!(r.headers[header::ETAG], first.headers[header::ETAG]);
    assert_eq!(frame_cache_entries(&get(&app, "/health").await.json()), 2);

    // Another built-in evicts the first one's voxels (least recently used; the upload is pinned): its frames go
    // with them, and its next frame is rendered from the regenerated voxels.
    store.register_builtin("cube2", Arc::new(|| Ok(sphere(16)))).unwrap();
    assert_eq!(get(&app, "/api/v1/datasets/cube").await.json()["resident"], false);
    assert_eq!(frame_cache_entries(&get(&app, "/health").await.json()), 1);
    let before = renders(&n);
    let r = post_json(&app, "/api/v1/render", render_body(json!({}))).await;
    assert_eq!(
        (r.status, r.headers["x-cache"].to_str().unwrap()),
        (StatusCode::OK, "miss")
    );
    assert_eq!(renders(&n), before + 1);
    // Regenerating the built-in evicted the other one, not the upload, whose frame stays; the new frame is cached
    // under the regenerated content.
    assert_eq!(get(&app, "/api/v1/datasets/cube2").await.json()["resident"], false);
    assert_eq!(
        get(&app, &format!("/api/v1/datasets/{again}")).await.status,
        StatusCode::OK
    );
    let health = get(&app, "/health").await.json();
    assert_eq!(frame_cache_entries(&health), 2, "{health}");
    let hit = post_json(&app, "/api/v1/render", render_body(json!({}))).await;
    assert_eq!(hit.headers["x-cache"], "hit");
    assert_eq!(hit.headers[header::ETAG], r.headers[header::ETAG]);
    assert_eq!(renders(&n), before + 1);
}

#[tokio::test]
async fn the_byte_bound_evicts_least_recently_used_frames() {
    // Room for two and a half frames (placeholder frames of one size differ by a few bytes between views).
    let probe = app(test_state());
    post_json(&probe, "/api/v1/render", render_body(json!({}))).await;
    let one = get(&probe, "/health").await.json()["frame_cache"]["bytes"]
        .as_u64()
        .unwrap();
    let budget = 2 * one + one / 2;
    let (app, n) = counting(Limits {
        frame_cache_bytes: budget,
        ..test_limits()
    });
    let view = |az: u32| render_body(json!({"camera": {"azimuth_deg": az, "elevation_deg": 10, "distance": 3}}));
    for az in [0, 1, 2] {
        assert_eq!(
            post_json(&app, "/api/v1/render", view(az)).await.headers["x-cache"],
            "miss"
        );
    }
    let stats = get(&app, "/health").await.json()["frame_cache"].clone();
    assert_eq!(stats["entries"], 2, "{stats}");
    assert!(stats["bytes"].as_u64().unwrap() <= budget, "{stats}");
    assert_eq!(stats["budget_bytes"], budget);
    // The oldest went first; the two newest are still there.
    for (az, expected) in [(2, "hit"), (1, "hit"), (0, "miss")] {
        assert_eq!(
            post_json(&app, "/api/v1/render", view(az)).await.headers["x-cache"],
            expected,
            "{az}"
        );
    }
    assert_eq!(renders(&n), 4);
}

#[test]
fn size_limits_of_the_formats() {
    let limits = Limits {
        max_width: 70000,
        max_height: 70000,
        max_pixels: u64::MAX,
        ..test_limits()
    };
    let mut req = RenderRequest::new("cube", 20000, 8);
    assert!(req.validate(&limits).is_ok());
    req.format = OutputFormat::Webp;
    assert_eq!(req.validate(&limits).unwrap_err().field, "width");
    req.format = OutputFormat::Jpeg;
    assert!(req.validate(&limits).is_ok());
    req.height = 66000;
    assert_eq!(req.validate(&limits).unwrap_err().field, "height");
}

/// `renderer: auto` serves from a hardware GPU, but from the CPU renderer where the only adapter is a software one;
/// `/health` and `X-Renderer` say which. An explicit `gpu` still gets the software adapter.
#[tokio::test]
async fn auto_prefers_the_cpu_renderer_over_a_software_adapter() {
    use crate::service::testing::{state_with, AdapterKindBackend};
    for (kind, auto) in [("hardware", "hardware test adapter"), ("software", "cpu")] {
        let backends = RenderBackends {
            gpu: Some(Box::new(AdapterKindBackend(kind))),
            cpu: Some(Box::new(PlaceholderBackend)),
        };
        let app = app(state_with(test_limits(), backends));
        let health = get(&app, "/health").await.json();
        assert_eq!(health["adapter_kind"], kind);
        let want = if kind == "software" { "cpu" } else { "gpu" };
        assert_eq!(health["auto_renderer"], want, "{kind}");
        let r = get(&app, "/api/v1/render?dataset=cube&width=8&height=8").await;
        assert_eq!(r.status, StatusCode::OK);
        assert_eq!(r.headers["x-renderer"], auto, "{kind}");
        let r = get(&app, "/api/v1/render?dataset=cube&width=8&height=8&renderer=gpu").await;
        assert_eq!(r.headers["x-renderer"], format!("{kind} test adapter"));
    }
}

/// `/health/live` always answers; `/health/ready` answers 503 `gpu_unavailable` while the GPU is lost, and the idle
/// worker rebuilds it; a dead worker makes it 503 `worker_stopped` and `/health` degraded.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn readiness_follows_the_gpu_and_the_worker() {
    use crate::service::testing::{LostGpuBackend, WorkerKillingBackend};
    let lost = RenderBackends {
        gpu: Some(Box::new(LostGpuBackend { recoveries_needed: 1 })),
        cpu: Some(Box::new(PlaceholderBackend)),
    };
    let app = app(state_with(test_limits(), lost));
    assert_eq!(get(&app, "/health/live").await.status, StatusCode::OK);
    let r = get(&app, "/health/ready").await;
    assert_eq!(r.status, StatusCode::SERVICE_UNAVAILABLE);
    assert_eq!(r.error().0, "gpu_unavailable");
    assert!(r.headers.contains_key(header::RETRY_AFTER));
    let h = get(&app, "/health").await.json();
    assert_eq!(
        (h["status"].clone(), h["problems"].clone()),
        (json!("degraded"), json!(["gpu_unavailable"]))
    );
    // The idle worker retries the GPU (every 5 s) and readiness recovers.
    let t0 = std::time::Instant::now();
    while get(&app, "/health/ready").await.status != StatusCode::OK {
        assert!(t0.elapsed() < Duration::from_secs(15), "the lost GPU was never rebuilt");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert_eq!(get(&app, "/health").await.json()["status"], "ok");

    let killing = RenderBackends {
        gpu: Some(Box::new(WorkerKillingBackend { rendered: false })),
        cpu: Some(Box::new(PlaceholderBackend)),
    };
    let app = crate::app(state_with(test_limits(), killing));
    assert_eq!(get(&app, "/health/ready").await.status, StatusCode::OK);
    let r = get(&app, "/api/v1/render?dataset=cube&width=8&height=8&renderer=gpu").await;
    assert_eq!(r.status, StatusCode::OK);
    let t0 = std::time::Instant::now();
    loop {
        let r = get(&app, "/health/ready").await;
        if r.status == StatusCode::SERVICE_UNAVAILABLE {
            assert_eq!(r.error().0, "worker_stopped");
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(5), "the dead worker went unnoticed");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert_eq!(get(&app, "/health").await.json()["problems"], json!(["worker_stopped"]));
    assert_eq!(get(&app, "/health/live").await.status, StatusCode::OK);
}

/// `--max-json-bytes` is the JSON body limit in both directions: above axum's 2 MiB default a larger body is taken,
/// and one over the configured limit is 413.
#[tokio::test]
async fn the_json_limit_is_the_configured_one_above_two_mib() {
    let limits = Limits {
        max_json_bytes: 4 << 20,
        ..test_limits()
    };
    let app = app(state_with(
        limits,
        RenderBackends::cpu_only(Box::new(PlaceholderBackend)),
    ));
    let body = |pad: usize| {
        format!(
            "{{\"dataset\": \"cube\", \"width\": 8, \"height\": 8}}{}",
            " ".repeat(pad)
        )
    };
    let r = post_json(&app, "/api/v1/render", body(3 << 20)).await;
    assert_eq!(r.status, StatusCode::OK, "{:?}", r.body.get(..200));
    let r = post_json(&app, "/api/v1/render", body(5 << 20)).await;
    assert_eq!(r.status, StatusCode::PAYLOAD_TOO_LARGE);
    assert_eq!(r.error().0, "payload_too_large");
}

/// Every response carries `X-Request-Id`: the client's when it is a plain token, else a fresh one (errors too).
#[tokio::test]
async fn request_ids_are_echoed_or_generated() {
    let app = app(test_state());
    let with = |id: &'static str| {
        Request::get("/health")
            .header("x-request-id", id)
            .body(Body::empty())
            .unwrap()
    };
    let r = send(&app, with("abc-123")).await;
    assert_eq!(r.headers["x-request-id"], "abc-123");
    let r = send(&app, with("two words")).await;
    assert_ne!(r.headers["x-request-id"], "two words");
    let (a, b) = (get(&app, "/health").await, get(&app, "/api/v1/datasets/nope").await);
    assert_eq!(b.status, StatusCode::NOT_FOUND);
    let (ia, ib) = (&a.headers["x-request-id"], &b.headers["x-request-id"]);
    assert!(!ia.is_empty() && ia != ib, "{ia:?} {ib:?}");
}

/// A deleted dataset is forgotten by the backends' caches (their scenes and volumes), not only by the store.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn deleted_datasets_leave_the_renderers_caches() {
    use crate::service::testing::ForgetfulBackend;
    let forgotten = Arc::new(std::sync::Mutex::new(Vec::new()));
    let app = app(state_with(
        test_limits(),
        RenderBackends::cpu_only(Box::new(ForgetfulBackend(forgotten.clone()))),
    ));
    let body: Vec<u8> = (0..32u8).collect();
    let r = upload(&app, "name=ramp&dims=4,4,2&dtype=u8&spacing=1,1,1", body).await;
    let id = r.json()["id"].as_str().unwrap().to_string();
    let r = get(&app, &format!("/api/v1/render?dataset={id}&width=8&height=8")).await;
    assert_eq!(r.status, StatusCode::OK);
    let r = delete(&app, &format!("/api/v1/datasets/{id}")).await;
    assert_eq!(r.status, StatusCode::NO_CONTENT);
    let t0 = std::time::Instant::now();
    while !forgotten.lock().unwrap().contains(&id) {
        assert!(t0.elapsed() < Duration::from_secs(10), "the worker never forgot {id}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

#[tokio::test]
async fn surface_styles_and_lighting_are_validated_by_field() {
    let app = app(test_state());
    let base = json!({"dataset": "cube", "width": 16, "height": 16});
    let cases = [
        (
            json!({"style": "isosurface", "mode": "spectral_refractive", "bands": 4, "isosurfaces": [], "materials": {"points": [
                {"value": 255, "material": {"k": [0.1, 0.1, 0.1, 0.1], "s": [0.1, 0.1, 0.1, 0.1], "ior": 1.5}}]}}),
            "isosurfaces",
        ),
        (json!({"style": "isosurface", "isosurfaces": []}), "isosurfaces"),
        (
            json!({"style": "mixed", "isosurfaces": [{"value": 1}, {"value": 2}, {"value": 3}, {"value": 4}, {"value": 5}]}),
            "isosurfaces",
        ),
        (
            json!({"style": "isosurface", "isosurfaces": [{"value": 0.5, "alpha": 2}]}),
            "isosurfaces[0].alpha",
        ),
        (
            json!({"style": "isosurface", "isosurfaces": [{"value": 0.5}, {"value": 0.6, "rgb": [0, 0, -1]}]}),
            "isosurfaces[1].rgb",
        ),
        (
            json!({"style": "isosurface", "mode": "spectral", "isosurfaces": [{"value": 0.5, "material": "unobtainium"}]}),
            "isosurfaces[0].material",
        ),
        (json!({"lighting": {"shininess": 2000}}), "lighting.shininess"),
        (json!({"lighting": {"specular": -0.1}}), "lighting.specular"),
        (
            json!({"lighting": {"light": {"direction": [0, 0, 0]}}}),
            "lighting.light.direction",
        ),
        (
            json!({"lighting": {"light": {"spectrum": [1, 1]}}}),
            "lighting.light.spectrum",
        ),
        (
            json!({"mode": "spectral", "bands": 4, "lighting": {"light": {"spectrum": [1, 1]}}}),
            "lighting.light.spectrum",
        ),
        (json!({"lighting": {"shadows": true}}), "lighting.shadows"),
        (
            json!({"style": "isosurface", "shading": false, "lighting": {"shadows": true}}),
            "lighting.shadows",
        ),
        (
            json!({"lighting": {"light": {"space": "screen"}}}),
            "lighting.light.space",
        ),
        (json!({"lighting": {"shade_at": "centre"}}), "lighting.shade_at"),
        (
            json!({"mode": "spectral_refractive", "lighting": {"shade_at": "sample_points"}}),
            "lighting.shade_at",
        ),
        (json!({"style": "surface"}), "style"),
    ];
    for (extra, field) in cases {
        let mut body = base.clone();
        for (k, v) in extra.as_object().unwrap() {
            body[k] = v.clone();
        }
        let r = post_json(&app, "/api/v1/render", body.to_string()).await;
        assert_eq!(r.status, StatusCode::UNPROCESSABLE_ENTITY, "{body}: {:?}", r.body);
        assert_eq!(r.error().1.as_deref(), Some(field), "{body}");
    }
    // The same fields through the query of GET.
    let r = get(
        &app,
        "/api/v1/render?dataset=cube&width=16&height=16&style=isosurface&lighting=%7B%22shininess%22%3A2000%7D",
    )
    .await;
    assert_eq!(r.error().1.as_deref(), Some("lighting.shininess"));
    let ok = get(
        &app,
        "/api/v1/render?dataset=cube&width=16&height=16&style=mixed&isosurfaces=%5B%7B%22value%22%3A0.4%7D%5D&lighting=%7B%22shadows%22%3Atrue%7D",
    )
    .await;
    assert_eq!(ok.status, StatusCode::OK, "{:?}", ok.body);
    let settings: RenderSettings = serde_json::from_str(ok.headers["x-settings"].to_str().unwrap()).unwrap();
    assert_eq!((settings.style, settings.isosurfaces), (RenderStyle::Mixed, Some(1)));
}
