//! The router, its middleware stack and the handlers.

use crate::api::encode::encode_frame;
use crate::api::error::ApiError;
use crate::api::extract::{render_request_for_dataset, JsonBody, QueryParams, ValidJson};
use crate::api::openapi;
use crate::api::text::has_hidden_characters;
use crate::api::types::{
    Background, CameraSpec, FrameEncoding, IsosurfaceSpec, LookAtCamera, OrbitCamera, RenderMode, RenderRequest,
    RenderSettings, RenderStyle, DEFAULT_BANDS, DEFAULT_DISPERSION_TOLERANCE, DEFAULT_MAX_REFLECTIONS, DEFAULT_STEP,
};
use crate::formats::{self, Format, FormatError, ReadLimits};
use crate::service::datasets::{
    decode_raw, DatasetMeta, DatasetStore, DecodeError, Endian, NewDataset, Reservation, SourceDtype, StoreError,
};
use crate::service::frame_cache::{CachedFrame, FrameKey};
use crate::service::job::{default_isosurfaces, fallback_transfer_function, RenderJob};
use crate::service::state::AppState;
use crate::service::worker::RenderOutput;
use axum::body::Body;
use axum::error_handling::HandleErrorLayer;
use axum::extract::{Path, RawQuery, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{middleware, Json, Router};
use http_body_util::BodyExt;
use serde::Serialize;
use serde_json::json;
use std::sync::{Arc, Mutex};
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
        .route("/health", get(health))
        .route("/health/live", get(health_live))
        .route("/health/ready", get(health_ready))
        .route("/metrics", get(crate::api::metrics::metrics))
        .layer(timeout(json_timeout));

    // JSON (and bodiless) routes: small bodies, the normal timeout.
    let json_routes = Router::new()
        .route("/api/v1/openapi.json", get(openapi_doc))
        .route("/api/v1/datasets", get(list_datasets))
        .route("/api/v1/datasets/{id}", get(get_dataset).delete(delete_dataset))
        .route("/api/v1/materials", get(materials))
        .route("/api/v1/presets", get(crate::api::presets::list_presets))
        .route("/api/v1/render", get(render_get).post(render_post))
        .route("/api/v1/datasets/{id}/render", post(render_dataset_post))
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
        .route("/api/v1/datasets", post(upload_dataset))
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

// ---------------------------------------------------------------------------------------------------------------

/// Liveness: the process answers HTTP (an orchestrator restarts it when this fails).
async fn health_live() -> Json<serde_json::Value> {
    Json(json!({ "status": "live" }))
}

/// Readiness: 200 while renders can be served; 503 (`worker_stopped`, `gpu_unavailable`) while not, so a load
/// balancer sends requests elsewhere.
async fn health_ready(State(state): State<AppState>) -> Result<Json<serde_json::Value>, ApiError> {
    match state.unreadiness().first() {
        None => Ok(Json(json!({ "status": "ready" }))),
        Some(why) => Err(ApiError::service_unavailable(why.code(), why.message(), 5)),
    }
}

async fn health(State(state): State<AppState>) -> Json<serde_json::Value> {
    let info = state.worker.info();
    let stats = state.store.stats();
    let problems: Vec<&str> = state.unreadiness().iter().map(|u| u.code()).collect();
    Json(json!({
        "status": if problems.is_empty() { "ok" } else { "degraded" },
        "problems": problems,
        "adapter": info.adapter,
        "backend": info.backend_api,
        "adapter_kind": info.adapter_kind,
        "warnings": info.warnings,
        "cpu_fallback": info.cpu_fallback,
        "auto_renderer": info.auto_renderer,
        "gpu_available": info.available.gpu,
        "datasets_resident": stats.resident,
        "datasets": stats,
        "memory": {
            "budget_bytes": stats.budget_bytes,
            "used_bytes": stats.used_bytes,
            "used_fraction": if stats.budget_bytes > 0 { stats.used_bytes as f64 / stats.budget_bytes as f64 } else { 0.0 },
            "pinned_bytes": stats.pinned_bytes,
            "reserved_bytes": stats.reserved_bytes,
        },
        "gpu_memory_used_bytes": info.gpu_memory_used(),
        "frame_cache": state.frames.stats(),
        "queue": { "depth": info.queue_depth, "pending": info.pending() },
        "uptime_s": state.started.elapsed().as_secs(),
    }))
}

async fn openapi_doc() -> Json<serde_json::Value> {
    Json(openapi::document())
}

async fn materials(State(state): State<AppState>) -> Json<serde_json::Value> {
    Json(state.materials.list_json())
}

/// A dataset in list form: everything but the histogram and default transfer functions.
#[derive(Serialize)]
pub struct DatasetSummary<'a> {
    pub id: &'a str,
    pub name: &'a str,
    pub dims: [u32; 3],
    pub spacing: [f32; 3],
    pub dtype: SourceDtype,
    pub value_range: [f64; 2],
    pub builtin: bool,
    pub resident: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub units: Option<&'a str>,
}

#[derive(Serialize)]
struct DatasetView<'a> {
    #[serde(flatten)]
    meta: &'a DatasetMeta,
    resident: bool,
    /// The isosurfaces the surface styles show when a request names none and gives no transfer function (a
    /// built-in's own; other datasets' one where their default transfer function turns visible), so that a client
    /// can show what it will get.
    default_isosurfaces: Vec<IsosurfaceSpec>,
}

impl<'a> DatasetView<'a> {
    fn new(meta: &'a DatasetMeta, resident: bool) -> Self {
        let tf = meta
            .default_transfer_function
            .clone()
            .unwrap_or_else(|| fallback_transfer_function(meta))
            .sorted();
        DatasetView {
            meta,
            resident,
            default_isosurfaces: default_isosurfaces(meta, &tf),
        }
    }
}

async fn list_datasets(State(state): State<AppState>) -> Json<serde_json::Value> {
    let all = state.store.list();
    let summaries: Vec<DatasetSummary> = all
        .iter()
        .map(|m| DatasetSummary {
            id: &m.id,
            name: &m.name,
            dims: m.dims,
            spacing: m.spacing,
            dtype: m.dtype,
            value_range: m.value_range,
            builtin: m.builtin,
            resident: state.store.is_resident(&m.id),
            units: m.units.as_deref(),
        })
        .collect();
    Json(json!({ "datasets": summaries }))
}

fn dataset_not_found(id: &str) -> ApiError {
    ApiError::not_found("dataset_not_found", format!("no dataset `{id}`")).with_field("id")
}

async fn get_dataset(State(state): State<AppState>, Path(id): Path<String>) -> Result<Response, ApiError> {
    let meta = state.store.meta(&id).ok_or_else(|| dataset_not_found(&id))?;
    let view = DatasetView::new(&meta, state.store.is_resident(&id));
    Ok(Json(view).into_response())
}

async fn delete_dataset(State(state): State<AppState>, Path(id): Path<String>) -> Result<StatusCode, ApiError> {
    match state.store.remove(&id) {
        Ok(_) => {
            tracing::info!(dataset = %id, "deleted dataset");
            Ok(StatusCode::NO_CONTENT)
        }
        Err(StoreError::Builtin(_)) => Err(ApiError::new(
            StatusCode::FORBIDDEN,
            "builtin_dataset",
            format!("dataset `{id}` is built in and cannot be deleted"),
        )
        .with_field("id")),
        Err(_) => Err(dataset_not_found(&id)),
    }
}

/// `POST /api/v1/datasets?name=..&dims=X,Y,Z&dtype=..&spacing=..&endian=..` with raw voxels as the body, or
/// `?name=..&format=nrrd|nifti|dicom` with a whole file (for DICOM also a tar of a series' files) as the body.
async fn upload_dataset(
    State(state): State<AppState>,
    RawQuery(query): RawQuery,
    headers: HeaderMap,
    body: Body,
) -> Result<Response, ApiError> {
    let limits = &state.limits;
    // A non-simple content type: another site's form cannot send it without a CORS preflight.
    let octet_stream = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.split(';').next())
        .is_some_and(|t| t.trim().eq_ignore_ascii_case("application/octet-stream"));
    if !octet_stream {
        return Err(ApiError::new(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "unsupported_media_type",
            "uploads take `Content-Type: application/octet-stream` (raw voxels or a whole NRRD, NIfTI or DICOM file)",
        ));
    }
    let mut q = QueryParams::parse(query.as_deref())?;
    let name = q.require_str("name")?;
    if name.trim().is_empty() || name.chars().count() > 128 || has_hidden_characters(&name) {
        return Err(ApiError::invalid(
            "name",
            "`name` must be 1..=128 printable characters (no control, format, bidi or zero-width characters)",
        ));
    }
    let format: Format = q.take_enum("format")?.unwrap_or(Format::Raw);
    let units = q.take_str("units");
    if units
        .as_ref()
        .is_some_and(|u| u.chars().count() > 32 || has_hidden_characters(u))
    {
        return Err(ApiError::invalid(
            "units",
            "`units` must be at most 32 printable characters (no control, format, bidi or zero-width characters)",
        ));
    }
    if format != Format::Raw {
        q.finish()?;
        return upload_file(state, name, format, units, headers, body).await;
    }
    let dims: [u32; 3] = q.take_list("dims")?.ok_or_else(|| missing("dims"))?;
    if dims.iter().any(|d| *d == 0 || *d > limits.max_dim) {
        return Err(ApiError::out_of_range(
            "dims",
            format!("each of `dims` must be in 1..={}", limits.max_dim),
        ));
    }
    let dtype_s = q.require_str("dtype")?;
    let dtype = SourceDtype::parse(&dtype_s)
        .ok_or_else(|| ApiError::invalid("dtype", format!("`dtype` must be u8, u16, i16 or f32, got `{dtype_s}`")))?;
    let spacing: [f32; 3] = q.take_list("spacing")?.unwrap_or([1.0; 3]);
    if spacing.iter().any(|s| !(*s > 0.0 && *s <= 1e6)) {
        return Err(ApiError::out_of_range(
            "spacing",
            "each of `spacing` must be in (0, 1e6] mm",
        ));
    }
    let endian: Endian = q.take_enum("endian")?.unwrap_or(Endian::Little);
    q.finish()?;

    // Checked: `max_dim` is configurable, and three large u32 factors overflow u64.
    let too_large = || ApiError::payload_too_large("dims x dtype size overflows");
    let voxels = dims
        .iter()
        .try_fold(1u64, |acc, d| acc.checked_mul(u64::from(*d)))
        .ok_or_else(too_large)?;
    let expected = voxels.checked_mul(dtype.size()).ok_or_else(too_large)?;
    if expected > limits.max_upload_bytes {
        return Err(ApiError::payload_too_large(format!(
            "dims x dtype = {expected} bytes exceeds the upload limit of {} bytes",
            limits.max_upload_bytes
        )));
    }
    let stored = voxels.saturating_mul(dtype.storage_size());
    let budget = state.store.stats().budget_bytes;
    if stored > budget {
        return Err(ApiError::payload_too_large(format!(
            "the dataset needs {stored} bytes, more than the memory budget of {budget} bytes"
        )));
    }
    // Held against the budget (and --max-datasets) before the body is read, so that uploads that each fit but not
    // together are refused as they start; given back if this one fails.
    let reservation = state.store.reserve(stored).map_err(store_error)?;
    let declared = headers
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse().ok());
    if let Some(declared) = declared {
        if declared != expected {
            return Err(length_mismatch(expected, declared));
        }
    }

    // Stream the body with a running count: nothing beyond `expected` is ever buffered. The buffer grows with the
    // data instead of reserving `expected` up front, so a client that never sends cannot pin memory.
    let mut buf: Vec<u8> = Vec::with_capacity(expected.min(16 << 20) as usize);
    let mut body = body;
    while let Some(frame) = body.frame().await {
        let frame = frame.map_err(|e| ApiError::bad_request("body_read_failed", format!("reading body: {e}")))?;
        if let Ok(data) = frame.into_data() {
            if buf.len() as u64 + data.len() as u64 > expected {
                return Err(length_mismatch(expected, buf.len() as u64 + data.len() as u64));
            }
            buf.extend_from_slice(&data);
        }
    }
    if buf.len() as u64 != expected {
        return Err(length_mismatch(expected, buf.len() as u64));
    }

    // Decoding (f32 min/max, histogram) is CPU work over possibly a gigabyte: keep it off the async runtime.
    let store = state.store.clone();
    let commit = UploadCommit::new(store.clone());
    let ticket = commit.ticket();
    let meta = tokio::task::spawn_blocking(move || {
        let (voxels, value_range) = decode_raw(buf, dtype, endian, voxels).map_err(|e| match e {
            DecodeError::NonFinite { index } => ApiError::new(
                StatusCode::UNPROCESSABLE_ENTITY,
                "not_finite",
                format!("voxel {index} is NaN or infinite; f32 data must be finite"),
            )
            .with_field("body"),
            e @ DecodeError::Length { .. } => {
                ApiError::bad_request("length_mismatch", e.to_string()).with_field("body")
            }
        })?;
        let new = NewDataset {
            name,
            dims,
            spacing,
            dtype,
            value_range,
            voxels,
            default_transfer_function: None,
            default_materials: None,
            default_background: None,
            units,
            default_camera: None,
            orientation: None,
        };
        insert_upload(&store, new, Some(reservation), &ticket)
    })
    .await
    .map_err(|e| ApiError::internal(format!("upload task failed: {e}")))??;
    commit.answered();
    created(&meta)
}

/// Inserts an upload's dataset if its request is still waiting for it (see [`UploadCommit`]).
fn insert_upload(
    store: &DatasetStore,
    new: NewDataset,
    reservation: Option<Reservation>,
    ticket: &CommitTicket,
) -> Result<Arc<DatasetMeta>, ApiError> {
    #[cfg(test)]
    let _gate = upload_gate::enter(&new.name);
    match store.insert_reserved(new, reservation, |id| ticket.claim(id)) {
        Ok(Some(meta)) => Ok(meta),
        // Nobody reads this: the request has already been answered.
        Ok(None) => Err(ApiError::internal(
            "the upload's request ended before its dataset was stored",
        )),
        Err(e) => Err(store_error(e)),
    }
}

/// What an upload's client sees of a store error.
fn store_error(e: StoreError) -> ApiError {
    match e {
        e @ StoreError::OverBudget { .. } => ApiError::payload_too_large(e.to_string()),
        e @ StoreError::BudgetFull { .. } => {
            ApiError::new(StatusCode::INSUFFICIENT_STORAGE, "memory_budget_full", e.to_string())
        }
        e @ StoreError::TooManyDatasets { .. } => {
            ApiError::new(StatusCode::INSUFFICIENT_STORAGE, "too_many_datasets", e.to_string())
        }
        e @ StoreError::Storage(_) => {
            tracing::error!("upload not stored: {e}");
            ApiError::new(
                StatusCode::INTERNAL_SERVER_ERROR,
                "store_write_failed",
                "the dataset could not be written to the store directory",
            )
        }
        other => ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, "invalid_dataset", other.to_string()),
    }
}

/// Ties an upload's insertion to its request. The voxels are decoded on a blocking thread, which the request
/// cannot stop; if the request ends without its 201 (the upload timeout answered 504, the client went away, a
/// panic), the thread's insertion is declined, and a dataset it inserted just before is removed again.
struct UploadCommit {
    state: Arc<Mutex<CommitState>>,
    store: Arc<DatasetStore>,
}

#[derive(Debug, Clone, PartialEq, Eq)]
enum CommitState {
    /// The request waits for the dataset.
    Open,
    /// Inserted under this id; the request has not answered yet.
    Inserted(String),
    /// Answered with 201: the dataset stays.
    Answered,
    /// The request ended without the dataset: nothing may be inserted.
    Abandoned,
}

/// The blocking thread's side of an [`UploadCommit`].
struct CommitTicket(Arc<Mutex<CommitState>>);

fn lock_commit(state: &Mutex<CommitState>) -> std::sync::MutexGuard<'_, CommitState> {
    // Every update is one assignment; a panic elsewhere cannot leave the state half-written.
    state.lock().unwrap_or_else(|e| e.into_inner())
}

impl UploadCommit {
    fn new(store: Arc<DatasetStore>) -> Self {
        UploadCommit {
            state: Arc::new(Mutex::new(CommitState::Open)),
            store,
        }
    }

    fn ticket(&self) -> CommitTicket {
        CommitTicket(self.state.clone())
    }

    /// The 201 goes out: the dataset stays.
    fn answered(self) {
        *lock_commit(&self.state) = CommitState::Answered;
    }
}

impl Drop for UploadCommit {
    fn drop(&mut self) {
        // The state's lock is released before the store's is taken: `claim` runs under the store's lock and takes
        // the state's, so holding both here could deadlock.
        let previous = std::mem::replace(&mut *lock_commit(&self.state), CommitState::Abandoned);
        if let CommitState::Inserted(id) = previous {
            if self.store.remove(&id).is_ok() {
                tracing::warn!(dataset = %id, "upload ended before its answer (timeout or client gone): removed");
            }
        }
    }
}

impl CommitTicket {
    /// Called by the store, under its lock, with the new dataset's id: whether it may be added.
    fn claim(&self, id: &str) -> bool {
        let mut state = lock_commit(&self.0);
        if *state == CommitState::Open {
            *state = CommitState::Inserted(id.to_string());
            true
        } else {
            false
        }
    }
}

/// Holds uploads of a given dataset name just before their insertion, where an upload timeout can overtake them.
#[cfg(test)]
pub(crate) mod upload_gate {
    use std::sync::mpsc::{channel, Receiver, Sender};
    use std::sync::Mutex;
    use std::time::Duration;

    type Gate = (String, Receiver<()>, Sender<()>);
    static GATES: Mutex<Vec<Gate>> = Mutex::new(Vec::new());

    /// The next upload named `name` waits before its insertion until `release` gets a message (at most 10 s);
    /// `passed` gets one once its insertion was attempted.
    pub fn hold(name: &str) -> (Sender<()>, Receiver<()>) {
        let (release_tx, release_rx) = channel();
        let (passed_tx, passed_rx) = channel();
        GATES
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push((name.to_string(), release_rx, passed_tx));
        (release_tx, passed_rx)
    }

    /// Waits at the gate for `name`, if there is one; the returned guard reports the passage when dropped.
    pub(super) fn enter(name: &str) -> Option<Passed> {
        let gate = {
            let mut gates = GATES.lock().unwrap_or_else(|e| e.into_inner());
            gates.iter().position(|g| g.0 == name).map(|i| gates.remove(i))
        };
        gate.map(|(_, release, passed)| {
            let _ = release.recv_timeout(Duration::from_secs(10));
            Passed(passed)
        })
    }

    pub(super) struct Passed(Sender<()>);

    impl Drop for Passed {
        fn drop(&mut self) {
            let _ = self.0.send(());
        }
    }
}

/// A whole NRRD, NIfTI or DICOM file (or a tar of DICOM files) as the body: streamed into a buffer bounded by the
/// upload limit, then parsed with read limits from the service limits (a gzip payload is bounded again by the sizes
/// in its header).
async fn upload_file(
    state: AppState,
    name: String,
    format: Format,
    units: Option<String>,
    headers: HeaderMap,
    body: Body,
) -> Result<Response, ApiError> {
    let max = state.limits.max_upload_bytes;
    let too_big =
        |n: u64| ApiError::payload_too_large(format!("body of {n} bytes exceeds the upload limit of {max} bytes"));
    let declared: Option<u64> = headers
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse().ok());
    if let Some(n) = declared.filter(|n| *n > max) {
        return Err(too_big(n));
    }
    // A place under --max-datasets now; the voxels' bytes are checked once the file is read.
    let reservation = state.store.reserve(0).map_err(store_error)?;
    let mut buf: Vec<u8> = Vec::with_capacity(declared.unwrap_or(0).min(16 << 20) as usize);
    let mut body = body;
    while let Some(frame) = body.frame().await {
        let frame = frame.map_err(|e| ApiError::bad_request("body_read_failed", format!("reading body: {e}")))?;
        if let Ok(data) = frame.into_data() {
            let n = buf.len() as u64 + data.len() as u64;
            if n > max {
                return Err(too_big(n));
            }
            buf.extend_from_slice(&data);
        }
    }
    let budget = state.store.stats().budget_bytes;
    let read_limits = ReadLimits {
        max_bytes: max,
        // Stored voxels are at most 2 bytes each.
        max_voxels: budget / 2,
        max_dim: state.limits.max_dim,
    };
    let store = state.store.clone();
    let commit = UploadCommit::new(store.clone());
    let ticket = commit.ticket();
    let meta = tokio::task::spawn_blocking(move || {
        let file = formats::read(format, buf, None, &read_limits).map_err(format_error)?;
        let mut new = file.into_dataset(name);
        new.units = units.or(new.units);
        insert_upload(&store, new, Some(reservation), &ticket)
    })
    .await
    .map_err(|e| ApiError::internal(format!("upload task failed: {e}")))??;
    commit.answered();
    created(&meta)
}

/// Limits are 413; anything else wrong with the file is 422 naming the body.
pub fn format_error(e: FormatError) -> ApiError {
    match e.root() {
        FormatError::Limit { .. } => ApiError::payload_too_large(e.to_string()),
        FormatError::Unsupported { .. } => {
            ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, "unsupported_file", e.to_string()).with_field("body")
        }
        other => ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, "invalid_file", other.to_string()).with_field("body"),
    }
}

fn created(meta: &DatasetMeta) -> Result<Response, ApiError> {
    tracing::info!(dataset = %meta.id, name = %meta.name, dims = ?meta.dims, "uploaded dataset");
    let mut resp = (StatusCode::CREATED, Json(DatasetView::new(meta, true))).into_response();
    if let Ok(loc) = HeaderValue::from_str(&format!("/api/v1/datasets/{}", meta.id)) {
        resp.headers_mut().insert(header::LOCATION, loc);
    }
    Ok(resp)
}

fn missing(name: &str) -> ApiError {
    ApiError::new(
        StatusCode::UNPROCESSABLE_ENTITY,
        "missing_field",
        format!("missing query parameter `{name}`"),
    )
    .with_field(name)
}

fn length_mismatch(expected: u64, actual: u64) -> ApiError {
    ApiError::bad_request(
        "length_mismatch",
        format!("body must be exactly dims x dtype size = {expected} bytes, got {actual}"),
    )
    .with_field("body")
}

// ---------------------------------------------------------------------------------------------------------------
// Render

async fn render_post(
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
async fn render_dataset_post(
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
async fn render_get(
    State(state): State<AppState>,
    headers: HeaderMap,
    RawQuery(query): RawQuery,
) -> Result<Response, ApiError> {
    let req = render_request_from_query(query.as_deref())?;
    let encoding = req.encoding();
    let job = state.prepare(req).map_err(camera_field_to_query)?;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::service::testing::sphere;

    #[test]
    fn an_upload_commit_keeps_only_answered_datasets() {
        let store = Arc::new(DatasetStore::new(1 << 20));
        // Inserted, then the request ended without its answer: removed again.
        let commit = UploadCommit::new(store.clone());
        let meta = insert_upload(&store, sphere(4), None, &commit.ticket()).unwrap();
        assert!(store.meta(&meta.id).is_some());
        drop(commit);
        assert!(store.meta(&meta.id).is_none());
        // The request ended first: the insertion is declined.
        let commit = UploadCommit::new(store.clone());
        let ticket = commit.ticket();
        drop(commit);
        assert!(insert_upload(&store, sphere(4), None, &ticket).is_err());
        assert!(store.list().is_empty());
        // Answered: the dataset stays.
        let commit = UploadCommit::new(store.clone());
        let meta = insert_upload(&store, sphere(4), None, &commit.ticket()).unwrap();
        commit.answered();
        assert!(store.meta(&meta.id).is_some());
    }
}
