//! The renderer abstraction. **This is where the real renderers plug in**: the wgpu renderer (`server/src/gpu/`)
//! and the CPU reference renderer (shared crate) each implement [`RenderBackend`]; [`default_backends`] picks
//! them at start-up. The render worker thread owns the backends, so they need `Send` but not `Sync`.

use crate::service::datasets::DatasetHandle;
use crate::service::job::RenderJob;
use std::fmt;

/// A rendered frame: 8-bit **sRGB-encoded** RGB, row-major, top row first, `data.len() == width * height * 3`.
/// Backends convert their linear radiance to sRGB; the service only encodes PNG.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RgbImageBytes {
    pub width: u32,
    pub height: u32,
    pub data: Vec<u8>,
}

impl RgbImageBytes {
    pub fn is_consistent(&self) -> bool {
        u64::from(self.width) * u64::from(self.height) * 3 == self.data.len() as u64
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RenderFailureKind {
    /// The backend cannot do what the job asks (a mode, a band count): 422.
    Unsupported,
    /// Out of GPU or host memory for this job: 503, retry later or smaller.
    OutOfMemory,
    /// Device lost or similar: 503.
    Device,
    /// A bug: 500.
    Internal,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RenderFailure {
    pub kind: RenderFailureKind,
    pub message: String,
}

impl RenderFailure {
    pub fn new(kind: RenderFailureKind, message: impl Into<String>) -> Self {
        RenderFailure {
            kind,
            message: message.into(),
        }
    }
}

impl fmt::Display for RenderFailure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:?}: {}", self.kind, self.message)
    }
}

/// One renderer. Called only from the render worker thread, one job at a time.
pub trait RenderBackend: Send + 'static {
    /// The adapter name (GPU), or `cpu`.
    fn name(&self) -> String;
    /// True for the CPU reference renderer.
    fn is_cpu_fallback(&self) -> bool;
    /// Renders one frame. `dataset` voxels are resident for the duration of the call.
    fn render(&mut self, job: &RenderJob, dataset: &DatasetHandle) -> Result<RgbImageBytes, RenderFailure>;
    /// Graphics API in use (`vulkan`, `gl`, ...) or `cpu`.
    fn backend_api(&self) -> String {
        if self.is_cpu_fallback() {
            "cpu".into()
        } else {
            "unknown".into()
        }
    }
    /// Device memory currently allocated by this backend, if it knows.
    fn gpu_memory_used(&self) -> Option<u64> {
        None
    }
}

/// The backends the worker owns: a GPU one when an adapter exists, and the CPU one. `renderer: auto` uses the GPU
/// when present, else the CPU.
#[derive(Default)]
pub struct RenderBackends {
    pub gpu: Option<Box<dyn RenderBackend>>,
    pub cpu: Option<Box<dyn RenderBackend>>,
}

impl RenderBackends {
    pub fn cpu_only(cpu: Box<dyn RenderBackend>) -> Self {
        RenderBackends {
            gpu: None,
            cpu: Some(cpu),
        }
    }

    /// The backend `auto` picks.
    pub fn primary(&self) -> Option<&dyn RenderBackend> {
        self.gpu.as_deref().or(self.cpu.as_deref())
    }
}

/// Stand-in until the real renderers are plugged in: every render fails with a clear 422 "unsupported" error, so
/// the service (datasets, health, validation) is usable meanwhile.
pub struct UnavailableBackend;

impl RenderBackend for UnavailableBackend {
    fn name(&self) -> String {
        "cpu".into()
    }
    fn is_cpu_fallback(&self) -> bool {
        true
    }
    fn render(&mut self, _job: &RenderJob, _dataset: &DatasetHandle) -> Result<RgbImageBytes, RenderFailure> {
        Err(RenderFailure::new(
            RenderFailureKind::Unsupported,
            "no renderer is built into this binary yet",
        ))
    }
}

/// Chooses the backends at start-up. PLUG-IN POINT: try the wgpu renderer first (`gpu: Some(..)` when an adapter
/// exists), and always provide the shared crate's CPU renderer as `cpu`; log when falling back to the CPU.
pub fn default_backends() -> RenderBackends {
    tracing::warn!("no GPU renderer available: using the CPU fallback (renderer not yet plugged in)");
    RenderBackends::cpu_only(Box::new(UnavailableBackend))
}
