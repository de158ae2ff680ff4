//! The HTTP layer: routes, the error type, extractors, the OpenAPI document, frame encoding (PNG, JPEG, WebP).

pub mod access;
pub mod datasets;
pub mod encode;
pub mod error;
pub mod extract;
pub mod health;
pub mod materials;
pub mod metrics;
pub mod openapi;
pub mod png;
pub mod presets;
pub mod render;
pub mod request_id;
pub mod routes;
pub mod scene_file;
pub mod static_files;
pub mod text;
pub mod upload;

#[cfg(test)]
mod abuse_tests;
#[cfg(test)]
mod limits_tests;
#[cfg(test)]
mod replica_tests;
#[cfg(test)]
mod tests;

pub use error::ApiError;
pub use routes::app;
