//! `GET /api/v1/datasets`, `GET` and `DELETE /api/v1/datasets/{id}`.

use crate::api::error::ApiError;
use crate::service::datasets::{DatasetMeta, SourceDtype, StoreError};
use crate::service::job::{default_isosurfaces, fallback_transfer_function};
use crate::service::request::IsosurfaceSpec;
use crate::service::state::AppState;
use axum::extract::{Path, State};
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::Serialize;
use serde_json::json;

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
pub(crate) struct DatasetView<'a> {
    #[serde(flatten)]
    meta: &'a DatasetMeta,
    resident: bool,
    /// The isosurfaces the surface styles show when a request names none and gives no transfer function (a
    /// built-in's own; other datasets' one where their default transfer function turns visible), so that a client
    /// can show what it will get.
    default_isosurfaces: Vec<IsosurfaceSpec>,
}

impl<'a> DatasetView<'a> {
    pub(crate) fn new(meta: &'a DatasetMeta, resident: bool) -> Self {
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

pub async fn list(State(state): State<AppState>) -> Json<serde_json::Value> {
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

pub async fn get(State(state): State<AppState>, Path(id): Path<String>) -> Result<Response, ApiError> {
    let meta = state.store.meta(&id).ok_or_else(|| dataset_not_found(&id))?;
    let view = DatasetView::new(&meta, state.store.is_resident(&id));
    Ok(Json(view).into_response())
}

pub async fn delete(State(state): State<AppState>, Path(id): Path<String>) -> Result<StatusCode, ApiError> {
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
