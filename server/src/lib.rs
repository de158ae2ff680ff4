//! The `spectravol` HTTP service and CLI: request types and validation (`api`), state, datasets and the render
//! worker (`service`), configuration (`config`). Renderers plug in behind [`service::backend::RenderBackend`].

pub use spectravol_shared as shared;

pub mod api;
pub mod config;
pub mod service;

pub use api::app;
pub use service::state::AppState;
