//! `POST /api/v1/datasets`: raw voxels or a whole NRRD, NIfTI or DICOM file, streamed through one bounded body
//! reader, decoded off the async runtime and acknowledged only once stored.

use crate::api::datasets::DatasetView;
use crate::api::error::ApiError;
use crate::api::extract::{require_media_type, QueryParams};
use crate::api::text::has_hidden_characters;
use crate::formats::raw::{decode_raw, DecodeError};
use crate::formats::{self, Format, FormatError, ReadLimits};
use crate::service::datasets::{DatasetMeta, DatasetStore, Endian, NewDataset, Reservation, SourceDtype, StoreError};
use crate::service::state::AppState;
use axum::body::Body;
use axum::extract::{RawQuery, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use http_body_util::BodyExt;
use std::sync::{Arc, Mutex};

/// `POST /api/v1/datasets?name=..&dims=X,Y,Z&dtype=..&spacing=..&endian=..` with raw voxels as the body, or
/// `?name=..&format=nrrd|nifti|dicom` with a whole file (for DICOM also a tar of a series' files) as the body.
pub async fn upload(
    State(state): State<AppState>,
    RawQuery(query): RawQuery,
    headers: HeaderMap,
    body: Body,
) -> Result<Response, ApiError> {
    let limits = &state.limits;
    // A non-simple content type: another site's form cannot send it without a CORS preflight.
    require_media_type(
        &headers,
        "application/octet-stream",
        "uploads take `Content-Type: application/octet-stream` (raw voxels or a whole NRRD, NIfTI or DICOM file)",
    )?;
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

    // Nothing beyond `expected` is ever buffered.
    let buf = read_body_bounded(body, expected, expected, |n| length_mismatch(expected, n)).await?;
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

/// The one body reader of uploads: streams `body` into memory with a running count and refuses it (`over`, given
/// the count) as soon as it passes `max` bytes. The buffer grows with the data from at most 16 MiB of `expected`
/// instead of reserving everything up front, so a client that never sends cannot pin memory.
async fn read_body_bounded(
    mut body: Body,
    expected: u64,
    max: u64,
    over: impl Fn(u64) -> ApiError,
) -> Result<Vec<u8>, ApiError> {
    let mut buf: Vec<u8> = Vec::with_capacity(expected.min(max).min(16 << 20) as usize);
    while let Some(frame) = body.frame().await {
        let frame = frame.map_err(|e| ApiError::bad_request("body_read_failed", format!("reading body: {e}")))?;
        if let Ok(data) = frame.into_data() {
            let n = buf.len() as u64 + data.len() as u64;
            if n > max {
                return Err(over(n));
            }
            buf.extend_from_slice(&data);
        }
    }
    Ok(buf)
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
    let buf = read_body_bounded(body, declared.unwrap_or(0), max, too_big).await?;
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
        let mut new = NewDataset::from_file(file, name);
        new.units = units.or(new.units);
        insert_upload(&store, new, Some(reservation), &ticket)
    })
    .await
    .map_err(|e| ApiError::internal(format!("upload task failed: {e}")))??;
    commit.answered();
    created(&meta)
}

/// Limits are 413; anything else wrong with the file is 422 naming the body.
fn format_error(e: FormatError) -> ApiError {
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

/// 422 for a required query parameter that is not there.
pub(crate) fn missing(name: &str) -> ApiError {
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
