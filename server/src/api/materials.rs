//! `GET /api/v1/materials`: the material library.

use crate::service::state::AppState;
use axum::extract::State;
use axum::Json;

pub async fn list(State(state): State<AppState>) -> Json<serde_json::Value> {
    Json(state.materials.list_json())
}
