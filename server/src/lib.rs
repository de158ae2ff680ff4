//! The `spectravol` renderer and service. Data flows request JSON (`api`) -> validated job and scene (`service`)
//! -> GPU resources and frame (`gpu`, or the CPU reference in `shared`) -> PNG (`api::png`). Configuration lives in
//! `config`; renderers plug in behind [`service::backend::RenderBackend`].

// The OpenAPI document is one large `json!` literal; its nesting needs more than the default 128.
#![recursion_limit = "256"]

pub use spectravol_shared as shared;

pub mod api;
pub mod bench_support;
pub mod config;
pub mod formats;
pub mod gpu;
pub mod health_check;
pub mod serve;
pub mod service;

pub use api::app;
pub use service::state::AppState;
