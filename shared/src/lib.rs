//! The optical model of *Spectral Volume Rendering using GPU-based Raycasting* (Strengert et al.) and a CPU
//! reference renderer built on it. This crate is the one source of truth for every table and formula: the GPU
//! renderer and the service take spectra, colour conversions, Kubelka-Munk tables, materials, cameras and transfer
//! functions from here. It has no GPU, async or HTTP dependency.

pub mod camera;
pub mod color;
pub mod material;
pub mod metric;
pub mod optics;
pub mod presets;
pub mod profiling;
pub mod render;
pub mod spectrum;
#[cfg(test)]
mod test_rng;
pub mod transfer;
pub mod volume;
mod windows;
