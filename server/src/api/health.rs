//! `GET /health`, `/health/live` and `/health/ready`: what a load balancer, an orchestrator or a person asks.

use crate::api::error::ApiError;
use crate::service::state::AppState;
use axum::extract::State;
use axum::Json;
use serde_json::json;

/// Liveness: the process answers HTTP (an orchestrator restarts it when this fails).
pub async fn live() -> Json<serde_json::Value> {
    Json(json!({ "status": "live" }))
}

/// Readiness: 200 while renders can be served; 503 (`worker_stopped`, `gpu_unavailable`) while not, so a load
/// balancer sends requests elsewhere.
pub async fn ready(State(state): State<AppState>) -> Result<Json<serde_json::Value>, ApiError> {
    match state.unreadiness().first() {
        None => Ok(Json(json!({ "status": "ready" }))),
        Some(why) => Err(ApiError::service_unavailable(why.code(), why.message(), 5)),
    }
}

/// Everything about the server's state: adapter, warnings, budget, caches, queue.
pub async fn health(State(state): State<AppState>) -> Json<serde_json::Value> {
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
