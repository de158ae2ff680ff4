//! `GET /api/v1/presets`: the transfer-function and material presets, with the datasets each suits; with
//! `?dataset=ID`, each preset resolved for that dataset (its transfer function in data units and, for the CT
//! presets, its library material map).

use axum::extract::{RawQuery, State};
use axum::Json;
use serde_json::{json, Value};
use spectravol_shared::transfer::presets::Preset;

use crate::api::error::ApiError;
use crate::api::extract::QueryParams;
use crate::service::presets::resolve_preset;
use crate::service::state::AppState;

pub async fn list_presets(State(state): State<AppState>, RawQuery(query): RawQuery) -> Result<Json<Value>, ApiError> {
    let mut q = QueryParams::parse(query.as_deref())?;
    let dataset = q.take_str("dataset");
    q.finish()?;
    let focus = match &dataset {
        Some(id) => Some(state.store.meta(id).ok_or_else(|| {
            ApiError::not_found("dataset_not_found", format!("no dataset `{id}`")).with_field("dataset")
        })?),
        None => None,
    };
    let all = state.store.list();
    let mut presets = Vec::new();
    for preset in Preset::ALL {
        let datasets: Vec<&str> = all
            .iter()
            .filter(|m| preset.suits(m.data_kind))
            .map(|m| m.id.as_str())
            .collect();
        let mut entry = json!({
            "name": preset.name(),
            "description": preset.description(),
            "kind": preset.kind().map_or("any", |k| k.name()),
            "library_materials": preset.material_points().is_some(),
            "datasets": datasets,
        });
        if let (Some(meta), Some(obj)) = (&focus, entry.as_object_mut()) {
            obj.insert("suits".into(), json!(preset.suits(meta.data_kind)));
            obj.insert(
                "default".into(),
                json!(meta.default_preset.as_deref() == Some(preset.name())),
            );
            // A preset that cannot be made for this dataset (an inconsistent histogram) is listed without them.
            if let Ok(resolved) = resolve_preset(preset, meta) {
                obj.insert("transfer_function".into(), json!(resolved.transfer_function));
                if let Some(m) = resolved.materials {
                    obj.insert("materials".into(), json!(m));
                }
            }
        }
        presets.push(entry);
    }
    let mut body = json!({ "presets": presets });
    if let (Some(meta), Some(obj)) = (&focus, body.as_object_mut()) {
        obj.insert("dataset".into(), json!(meta.id));
        obj.insert("data_kind".into(), json!(meta.data_kind));
    }
    Ok(Json(body))
}
