//! Headless wgpu ray caster (compute shaders), usable on lavapipe and real GPUs.
//!
//! [`device`] selects the adapter and owns the device, [`shaders`] generates the WGSL variants, [`resources`] and
//! [`frame`] define the plain-data scene interface ([`GpuScene`]) and its upload, [`readback`] brings the image back,
//! [`renderer`] ties it together with caches.

pub mod shaders;
