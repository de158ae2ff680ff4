//! Everything behind the HTTP layer: state, dataset store, render jobs, the worker thread and the backend seam.

pub mod backend;
pub mod builtins;
pub mod cpu;
pub mod datasets;
pub mod derived;
pub mod error;
pub mod frame_cache;
pub mod gpu_backend;
pub mod job;
pub mod materials;
pub mod metrics;
pub mod presets;
pub mod request;
pub mod scene;
pub mod state;
pub mod store_dir;
pub mod worker;

#[cfg(test)]
mod look_alike_tests;
#[cfg(test)]
pub mod testing;
