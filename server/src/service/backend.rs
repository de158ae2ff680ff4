//! The renderer abstraction: the wgpu renderer (`service::gpu_backend` over `server/src/gpu/`) and the CPU
//! reference renderer (`service::cpu` over the shared crate) each implement [`RenderBackend`];
//! [`default_backends`] picks them at start-up. The render worker thread owns the backends, so they need `Send` but not `Sync`.

use std::sync::Arc;

use crate::service::cpu::CpuBackend;
use crate::service::datasets::DatasetHandle;
use crate::service::job::RenderJob;
use crate::service::materials::OpticsLibrary;
use std::fmt;

/// A rendered frame: 8-bit **sRGB-encoded** RGB, row-major, top row first, `data.len() == width * height * 3`.
/// Backends convert their linear radiance to sRGB; the service only encodes it (PNG, JPEG or WebP).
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

    /// [`Self::is_consistent`] as the error encoders report.
    pub fn check_consistent(&self) -> Result<(), String> {
        if self.is_consistent() {
            return Ok(());
        }
        Err(format!(
            "image buffer has {} bytes for {}x{} RGB",
            self.data.len(),
            self.width,
            self.height
        ))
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
    /// The device did not finish in time (busy, not lost; the backend keeps its state): 503, retry later.
    DeviceTimeout,
    /// A bug: 500.
    Internal,
    /// Stopped on request: the client went away or the deadline passed (504 if anyone still asks).
    Stopped,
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
    /// As [`Self::render`], but stops soon after `stop()` turns true (nobody waits for the frame any more), with
    /// [`RenderFailureKind::Stopped`]. Backends that cannot stop render the whole frame.
    fn render_until(
        &mut self,
        job: &RenderJob,
        dataset: &DatasetHandle,
        stop: &(dyn Fn() -> bool + Sync),
    ) -> Result<RgbImageBytes, RenderFailure> {
        let _ = stop;
        self.render(job, dataset)
    }
    /// Graphics API in use (`vulkan`, `gl`, ...) or `cpu`.
    fn backend_api(&self) -> String {
        if self.is_cpu_fallback() {
            "cpu".into()
        } else {
            "unknown".into()
        }
    }
    /// `hardware` or `software` for a GPU backend (a software adapter runs on the CPU's cores), `cpu` for the CPU
    /// reference renderer.
    fn adapter_kind(&self) -> &'static str {
        "cpu"
    }
    /// What an operator should know about this backend (logged at start-up, listed by `/health`).
    fn warnings(&self) -> Vec<String> {
        Vec::new()
    }
    /// False while the backend cannot render (a GPU whose device is lost and not rebuilt); `/health/ready` says so.
    fn healthy(&self) -> bool {
        true
    }
    /// Tries to become healthy again (called by the idle worker while [`Self::healthy`] is false).
    fn recover(&mut self) {}
    /// Drops whatever this backend caches for the datasets `ids`, which left the store (deleted or evicted).
    fn forget_datasets(&mut self, ids: &[String]) {
        let _ = ids;
    }
    /// Device memory currently allocated by this backend, if it knows.
    fn gpu_memory_used(&self) -> Option<u64> {
        None
    }
}

/// The backends the worker owns: a GPU one when an adapter exists, and the CPU one. `renderer: auto` follows
/// [`RenderBackends::auto_kind`].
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

    /// The GPU backend when there is one, else the CPU one: whose adapter `/health` describes.
    pub fn primary(&self) -> Option<&dyn RenderBackend> {
        self.gpu.as_deref().or(self.cpu.as_deref())
    }

    /// Which backend `renderer: auto` serves from (`"gpu"` or `"cpu"`), by a documented rule: the GPU when its
    /// adapter is hardware; the CPU renderer where the only adapter is a software one (wgpu's `DeviceType::Cpu`,
    /// e.g. lavapipe), since that runs on the same cores and the CPU renderer is faster there (docs/peer.md, same
    /// run); otherwise whichever exists.
    pub fn auto_kind(&self) -> Option<&'static str> {
        match (&self.gpu, &self.cpu) {
            (Some(g), Some(_)) if g.adapter_kind() == "software" => Some("cpu"),
            (Some(_), _) => Some("gpu"),
            (None, Some(_)) => Some("cpu"),
            (None, None) => None,
        }
    }
}

/// Chooses the backends at start-up (`gpu_budget_bytes`: the GPU memory datasets may keep resident, and each
/// backend's host memory for derived data such as precomputed gradients): the wgpu
/// renderer when an adapter exists (configured by `WGPU_BACKEND`,
/// `WGPU_ADAPTER_NAME`, `WGPU_POWER_PREF`), and always the CPU reference renderer, which `renderer: auto` falls
/// back to when there is no GPU.
pub fn default_backends(library: Arc<OpticsLibrary>, gpu_budget_bytes: u64) -> RenderBackends {
    let gpu = crate::service::gpu_backend::GpuBackend::from_env(library.clone(), gpu_budget_bytes);
    match &gpu {
        Ok(g) => tracing::info!(adapter = %g.name(), backend = %g.backend_api(), "GPU renderer ready"),
        Err(e) => tracing::warn!("no GPU renderer ({e}): rendering on the CPU reference renderer"),
    }
    RenderBackends {
        gpu: gpu.ok().map(|g| Box::new(g) as Box<dyn RenderBackend>),
        cpu: Some(Box::new(CpuBackend::new(library).with_derived_budget(gpu_budget_bytes))),
    }
}
