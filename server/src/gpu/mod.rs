//! Headless wgpu ray caster (compute shaders), usable on lavapipe and real GPUs.
//!
//! [`device`] selects the adapter and owns the device, [`shaders`] generates the WGSL variants, [`scene`] turns a
//! `shared::render::Scene` into GPU inputs ([`GpuRenderer::render_scene`]; the CPU reference's conventions are the
//! GPU's), [`resources`] lays the scene's tables out in buffers, [`readback`] brings the image back, [`renderer`]
//! owns pipelines, resident volumes and cached buffers.

pub mod device;
pub mod readback;
pub mod renderer;
pub mod resources;
pub mod scene;
pub mod shaders;
#[doc(hidden)]
pub mod test_support;

/// The wgpu this renderer is built with (for adapter configuration by callers).
pub use wgpu;

use std::time::Duration;

pub use device::{AdapterSummary, GpuConfig, GpuContext};
pub use readback::GpuImage;
pub use renderer::{FrameStats, GpuRenderer};
pub use scene::{frame_params, variant_for};
pub use shaders::{GradientMode, ShaderMode, ShaderVariant};

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GpuError {
    #[error("no GPU adapter matching {wanted:?} on backends {backends}; available: [{available}]")]
    NoAdapter {
        wanted: String,
        backends: String,
        available: String,
    },
    #[error("device request failed: {0}")]
    RequestDevice(String),
    #[error("GPU device lost: {0}")]
    DeviceLost(String),
    #[error("GPU out of memory: {0}")]
    OutOfMemory(String),
    #[error("GPU validation error: {0}")]
    Validation(String),
    #[error("GPU error outside any error scope: {0}")]
    Uncaptured(String),
    #[error("GPU did not finish within {0:?}")]
    Timeout(Duration),
    #[error("device poll failed: {0}")]
    Poll(String),
    #[error("buffer mapping failed: {0}")]
    Map(String),
    #[error("invalid scene: {0}")]
    InvalidScene(String),
    #[error("exceeds device limits: {0}")]
    TooLarge(String),
    #[error("not supported by this adapter: {0}")]
    Unsupported(String),
    /// A shader variant's WGSL could not be assembled (a malformed `//#` directive in the sources).
    #[error("shader source: {0}")]
    Shader(String),
    #[error("internal renderer error: {0}")]
    Internal(String),
    /// The caller asked the frame to stop (nobody waits for it any more); not a device problem.
    #[error("the frame was stopped: nobody waits for it")]
    Stopped,
}

impl GpuError {
    /// Errors after which the context should be dropped and rebuilt. A failed poll or buffer map means the device
    /// can no longer be trusted (a destroyed device fails its polls before any device-lost callback arrives).
    pub fn is_fatal(&self) -> bool {
        matches!(
            self,
            GpuError::DeviceLost(_)
                | GpuError::Timeout(_)
                | GpuError::Uncaptured(_)
                | GpuError::Poll(_)
                | GpuError::Map(_)
        )
    }
}
