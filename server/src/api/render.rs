//! `GET` and `POST /api/v1/render`, `POST /api/v1/datasets/{id}/render`: request -> job -> frame -> encoded
//! body, answered from the frame cache where the same frame was rendered before.

use crate::api::encode::encode_frame;
use crate::api::error::ApiError;
use crate::api::extract::{render_request_for_dataset, JsonBody, QueryParams, ValidJson};
use crate::api::upload::missing;
use crate::service::frame_cache::{CachedFrame, FrameKey};
use crate::service::job::RenderJob;
use crate::service::request::{
    Background, CameraSpec, FrameEncoding, LookAtCamera, OrbitCamera, RenderMode, RenderRequest, RenderSettings,
    RenderStyle, DEFAULT_BANDS, DEFAULT_DISPERSION_TOLERANCE, DEFAULT_MAX_REFLECTIONS, DEFAULT_STEP,
};
use crate::service::state::AppState;
use crate::service::worker::RenderOutput;
use axum::extract::{Path, RawQuery, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use std::sync::Arc;

/// `POST /api/v1/render`.
pub async fn post(
    State(state): State<AppState>,
    headers: HeaderMap,
    ValidJson(req): ValidJson<RenderRequest>,
) -> Result<Response, ApiError> {
    let encoding = req.encoding();
    let job = state.prepare(req)?;
    render_response(&state, job, encoding, &headers).await
}

/// `POST /api/v1/datasets/{id}/render`: the body of `POST /api/v1/render`, the dataset named by the path (so that a
/// router can send every request for a dataset to the same replica without parsing JSON).
pub async fn post_for_dataset(
    State(state): State<AppState>,
    Path(id): Path<String>,
    headers: HeaderMap,
    JsonBody(body): JsonBody,
) -> Result<Response, ApiError> {
    let req = render_request_for_dataset(&body, &id, &state.limits)?;
    let encoding = req.encoding();
    let job = state.prepare(req)?;
    render_response(&state, job, encoding, &headers).await
}

/// `GET /api/v1/render?dataset=..&width=..&height=..&azimuth=..` for `<img src>`.
pub async fn get(
    State(state): State<AppState>,
    headers: HeaderMap,
    RawQuery(query): RawQuery,
) -> Result<Response, ApiError> {
    let req = render_request_from_query(query.as_deref())?;
    let encoding = req.encoding();
    let job = state.prepare(req).map_err(|e| camera_field_to_query(e.into()))?;
    render_response(&state, job, encoding, &headers).await
}

/// The query parameters of `GET /api/v1/render` (the OpenAPI document lists the same; tested).
pub const RENDER_QUERY_PARAMS: &[&str] = &[
    "dataset",
    "width",
    "height",
    "azimuth",
    "elevation",
    "distance",
    "target",
    "eye",
    "up",
    "fov",
    "orthographic",
    "mode",
    "step",
    "bands",
    "renderer",
    "shading",
    "gradient",
    "precomputed_gradients",
    "transfer_function",
    "preset",
    "materials",
    "background",
    "max_reflections",
    "dispersion_tolerance",
    "km_sampling",
    "km_composition",
    "filtering",
    "format",
    "quality",
    "style",
    "isosurfaces",
    "lighting",
];

/// Builds a [`RenderRequest`] from query parameters; the camera is an orbit unless `eye` is given.
pub fn render_request_from_query(query: Option<&str>) -> Result<RenderRequest, ApiError> {
    let mut q = QueryParams::parse(query)?;
    let mut req = RenderRequest::new(q.require_str("dataset")?, q.require("width")?, q.require("height")?);
    let target = q.take_list::<f32, 3>("target")?;
    let fov_deg = q.take::<f32>("fov")?;
    let orthographic_given = q.take_bool("orthographic")?;
    let orthographic = orthographic_given.unwrap_or(false);
    let (azimuth, elevation, distance) = (
        q.take::<f32>("azimuth")?,
        q.take::<f32>("elevation")?,
        q.take("distance")?,
    );
    if let Some(eye) = q.take_list::<f32, 3>("eye")? {
        if let Some(name) = [("azimuth", azimuth), ("elevation", elevation), ("distance", distance)]
            .iter()
            .find_map(|(n, v)| v.map(|_| *n))
        {
            return Err(ApiError::invalid(
                name,
                format!("`{name}` cannot be combined with `eye`"),
            ));
        }
        let target = target.ok_or_else(|| missing("target"))?;
        let up = q.take_list::<f32, 3>("up")?.ok_or_else(|| missing("up"))?;
        req.camera = Some(CameraSpec::LookAt(LookAtCamera {
            eye,
            target,
            up,
            fov_deg,
            orthographic,
        }));
    } else {
        if q.take_str("up").is_some() {
            return Err(ApiError::invalid("up", "`up` needs `eye` (look-at camera)"));
        }
        let CameraSpec::Orbit(d) = CameraSpec::default() else {
            return Err(ApiError::internal("default camera is not an orbit"));
        };
        // No camera parameter at all: the dataset's default view.
        let any = azimuth.is_some()
            || elevation.is_some()
            || distance.is_some()
            || target.is_some()
            || fov_deg.is_some()
            || orthographic_given.is_some();
        req.camera = any.then_some(CameraSpec::Orbit(OrbitCamera {
            azimuth_deg: azimuth.unwrap_or(d.azimuth_deg),
            elevation_deg: elevation.unwrap_or(d.elevation_deg),
            distance: distance.unwrap_or(d.distance),
            target,
            fov_deg,
            orthographic,
        }));
    }
    req.mode = q.take_enum("mode")?.unwrap_or_default();
    req.step = q.take("step")?.unwrap_or(DEFAULT_STEP);
    req.bands = q.take("bands")?.unwrap_or(DEFAULT_BANDS);
    req.renderer = q.take_enum("renderer")?.unwrap_or_default();
    req.shading = q.take_bool("shading")?.unwrap_or(true);
    req.gradient = q.take_enum("gradient")?.unwrap_or_default();
    req.precomputed_gradients = q.take_bool("precomputed_gradients")?.unwrap_or(false);
    req.transfer_function = q.take_json("transfer_function")?;
    req.preset = q.take_str("preset");
    req.materials = q.take_json("materials")?;
    if let Some(bg) = q.take_str("background") {
        req.background = Some(Background::parse(&bg).ok_or_else(|| {
            ApiError::invalid(
                "background",
                "`background` must be r,g,b or squares, checker, white, black",
            )
        })?);
    }
    req.max_reflections = q.take("max_reflections")?.unwrap_or(DEFAULT_MAX_REFLECTIONS);
    req.dispersion_tolerance = q.take("dispersion_tolerance")?.unwrap_or(DEFAULT_DISPERSION_TOLERANCE);
    req.km_sampling = q.take_enum("km_sampling")?.unwrap_or_default();
    req.km_composition = q.take_enum("km_composition")?.unwrap_or_default();
    req.filtering = q.take_enum("filtering")?.unwrap_or_default();
    req.format = q.take_enum("format")?.unwrap_or_default();
    req.quality = q.take("quality")?;
    req.style = q.take_enum("style")?.unwrap_or_default();
    req.isosurfaces = q.take_json("isosurfaces")?;
    req.lighting = q.take_json("lighting")?.unwrap_or_default();
    q.finish()?;
    Ok(req)
}

/// Validation names JSON paths (`camera.distance`); the query form calls those parameters `distance` etc.
fn camera_field_to_query(mut e: ApiError) -> ApiError {
    if let Some(field) = &e.field {
        let mapped = [
            ("camera.azimuth_deg", "azimuth"),
            ("camera.elevation_deg", "elevation"),
            ("camera.distance", "distance"),
            ("camera.fov_deg", "fov"),
            ("camera.target", "target"),
            ("camera.eye", "eye"),
            ("camera.up", "up"),
        ]
        .iter()
        .find(|(json, _)| field.starts_with(json))
        .map(|(_, q)| q.to_string());
        if let Some(m) = mapped {
            e.field = Some(m);
        }
    }
    e
}

/// `Cache-Control` of frames of a dataset whose content is fixed by its id (built-ins): the URL names the frame.
/// A day, not forever: a built-in's content is fixed, but a server upgrade may render it differently, and the URL
/// carries no version.
const CACHE_IMMUTABLE: &str = "public, max-age=86400";
/// Everything else (uploads, whose ids start again after a restart; data-directory files, which may change): a
/// browser keeps the frame but asks again with `If-None-Match`, answered by a `304` without rendering.
const CACHE_REVALIDATE: &str = "no-cache";

/// Whether an `If-None-Match` header matches `etag` (weak comparison, as RFC 9110 has it for this header).
fn if_none_match(headers: &HeaderMap, etag: &str) -> bool {
    headers
        .get_all(header::IF_NONE_MATCH)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(','))
        .map(str::trim)
        .any(|tag| tag == "*" || tag.strip_prefix("W/").unwrap_or(tag) == etag)
}

/// A render: `304 Not Modified` when the client's `If-None-Match` names this frame, the cached frame when there
/// is one (`X-Cache: hit`), else rendered on the worker, encoded on a blocking thread and cached (`miss`).
async fn render_response(
    state: &AppState,
    job: RenderJob,
    encoding: FrameEncoding,
    headers: &HeaderMap,
) -> Result<Response, ApiError> {
    let content = state.store.content(&job.dataset).ok_or_else(|| {
        ApiError::not_found("dataset_not_found", format!("no dataset `{}`", job.dataset)).with_field("dataset")
    })?;
    let mut key = FrameKey::new(&job, encoding, content).map_err(ApiError::internal)?;
    let mut etag = state.frames.etag(&key);
    let cache_control = if content.immutable {
        CACHE_IMMUTABLE
    } else {
        CACHE_REVALIDATE
    };
    let validators = |h: &mut HeaderMap, etag: &str| {
        if let Ok(v) = HeaderValue::from_str(etag) {
            h.insert(header::ETAG, v);
        }
        h.insert(header::CACHE_CONTROL, HeaderValue::from_static(cache_control));
    };
    if if_none_match(headers, &etag) {
        let mut resp = StatusCode::NOT_MODIFIED.into_response();
        validators(resp.headers_mut(), &etag);
        return Ok(resp);
    }
    if let Some(frame) = state.frames.get(&key) {
        let mut resp = frame_response(&frame, "hit");
        validators(resp.headers_mut(), &etag);
        return Ok(resp);
    }

    let settings = RenderSettings {
        mode: job.mode,
        bands: job.bands,
        step: job.step,
        renderer: String::new(),
        width: job.width,
        height: job.height,
        dispersion_tolerance: (job.mode == RenderMode::SpectralRefractive).then_some(job.dispersion_tolerance),
        km_sampling: (job.mode != RenderMode::Rgba).then_some(job.km_sampling),
        km_composition: (job.mode != RenderMode::Rgba).then_some(job.km_composition),
        format: encoding.format,
        quality: encoding.quality,
        materials: job.materials_source,
        style: job.style,
        isosurfaces: (job.style != RenderStyle::Volume).then_some(job.isosurfaces.len()),
    };
    let out: RenderOutput = state.render(job).await?;
    if out.content != key.content {
        // The worker regenerated the voxels (evicted since the key was made): the frame is of the new content.
        key.content = out.content;
        etag = state.frames.etag(&key);
    }
    let render_ms = out.render_time.as_secs_f64() * 1e3;
    let settings = RenderSettings {
        renderer: out.backend_kind.to_string(),
        ..settings
    };
    let renderer = out.renderer.clone();
    // Encoding is CPU work too; a blocking thread keeps it off the runtime and off the render worker.
    let (body, encode_ms) = tokio::task::spawn_blocking(move || {
        let started = std::time::Instant::now();
        encode_frame(&out.image, encoding).map(|b| (b, started.elapsed().as_secs_f64() * 1e3))
    })
    .await
    .map_err(|e| ApiError::internal(format!("encoding task failed: {e}")))?
    .map_err(|e| ApiError::internal(format!("{} encoding failed: {e}", encoding.format.name())))?;

    let frame = Arc::new(CachedFrame {
        body: body.into(),
        content_type: encoding.format.content_type(),
        render_ms,
        encode_ms,
        renderer,
        settings: serde_json::to_string(&settings).unwrap_or_default(),
    });
    let store = &state.store;
    let (dataset, version) = (key.dataset.clone(), key.content);
    state
        .frames
        .insert(key, frame.clone(), || store.is_current(&dataset, version));
    let mut resp = frame_response(&frame, "miss");
    validators(resp.headers_mut(), &etag);
    Ok(resp)
}

/// A `200` with the frame and its `Content-Type`, `X-Render-Time-Ms`, `X-Encode-Time-Ms`, `X-Renderer`,
/// `X-Settings` (as first rendered) and `X-Cache`.
fn frame_response(frame: &CachedFrame, cache: &'static str) -> Response {
    let mut resp = (StatusCode::OK, frame.body.clone()).into_response();
    let h = resp.headers_mut();
    h.insert(header::CONTENT_TYPE, HeaderValue::from_static(frame.content_type));
    for (name, ms) in [
        ("x-render-time-ms", frame.render_ms),
        ("x-encode-time-ms", frame.encode_ms),
    ] {
        if let Ok(v) = HeaderValue::from_str(&format!("{ms:.2}")) {
            h.insert(name, v);
        }
    }
    // Adapter names are plain ASCII in practice; anything else is replaced rather than dropped.
    let safe: String = frame
        .renderer
        .chars()
        .map(|c| if c.is_ascii_graphic() || c == ' ' { c } else { '?' })
        .collect();
    if let Ok(v) = HeaderValue::from_str(&safe) {
        h.insert("x-renderer", v);
    }
    if let Ok(v) = HeaderValue::from_str(&frame.settings) {
        if !v.is_empty() {
            h.insert("x-settings", v);
        }
    }
    h.insert("x-cache", HeaderValue::from_static(cache));
    resp
}
