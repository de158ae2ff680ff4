//! The wgpu renderer as a render backend. Datasets stay resident on the GPU between frames: at most
//! [`RESIDENT_VOLUMES`] and, beyond the frame's own dataset, no more GPU memory than the budget, least recently
//! used evicted first. After a device loss or another fatal error the renderer is dropped and rebuilt on the next
//! request, and the datasets are uploaded again, without restarting the process.

use std::collections::hash_map::DefaultHasher;
use std::hash::{Hash, Hasher};
use std::sync::Arc;

use crate::gpu::device::{AdapterSummary, GpuConfig};
use crate::gpu::renderer::GpuRenderer;
use crate::gpu::GpuError;
use crate::service::backend::{RenderBackend, RenderFailure, RenderFailureKind, RgbImageBytes};
use crate::service::datasets::DatasetHandle;
use crate::service::job::RenderJob;
use crate::service::materials::OpticsLibrary;
use crate::service::scene::SceneFactory;

/// Volumes kept on the GPU at once.
pub const RESIDENT_VOLUMES: usize = 4;

pub struct GpuBackend {
    config: GpuConfig,
    renderer: Option<GpuRenderer>,
    name: String,
    api: String,
    adapter: AdapterSummary,
    scenes: SceneFactory,
    /// Resident volume keys, least recently used first, with their dataset ids.
    resident: Vec<(u64, String)>,
    /// GPU memory the renderer may hold after a frame (volumes, gradients, tables).
    budget_bytes: u64,
}

fn failure(e: GpuError) -> RenderFailure {
    let kind = match e {
        GpuError::OutOfMemory(_) => RenderFailureKind::OutOfMemory,
        GpuError::Stopped => RenderFailureKind::Stopped,
        GpuError::Timeout(_) => RenderFailureKind::DeviceTimeout,
        GpuError::InvalidScene(_) | GpuError::TooLarge(_) | GpuError::Unsupported(_) => RenderFailureKind::Unsupported,
        _ if e.is_fatal() => RenderFailureKind::Device,
        _ => RenderFailureKind::Internal,
    };
    RenderFailure::new(kind, e.to_string())
}

/// Whether `e` means the device can no longer be trusted, so that the renderer and every resident volume are
/// dropped and rebuilt. A wait that timed out is not that: the GPU is busy (a long chunk, another process), the
/// frame fails but the renderer and its volumes are kept; a real loss shows as [`GpuError::DeviceLost`] (the
/// device-lost callback) or a failed poll or map, and is handled then.
pub fn drops_renderer(e: &GpuError) -> bool {
    e.is_fatal() && !matches!(e, GpuError::Timeout(_))
}

impl GpuBackend {
    /// A GPU backend on the adapter the environment selects (`WGPU_BACKEND`, `WGPU_ADAPTER_NAME`,
    /// `WGPU_POWER_PREF`), or why there is none.
    pub fn from_env(library: Arc<OpticsLibrary>, budget_bytes: u64) -> Result<Self, GpuError> {
        Self::new(GpuConfig::from_env(), library, budget_bytes)
    }

    /// Evicts least recently used volumes, never the most recent one, while over the memory budget.
    fn enforce_budget(&mut self) {
        let Some(r) = self.renderer.as_mut() else { return };
        while self.resident.len() > 1 && r.memory_used_bytes() > self.budget_bytes {
            let (key, id) = self.resident.remove(0);
            r.evict_volume(key);
            tracing::info!(dataset = %id, "evicted from the GPU (memory budget)");
        }
    }

    pub fn new(config: GpuConfig, library: Arc<OpticsLibrary>, budget_bytes: u64) -> Result<Self, GpuError> {
        let renderer = GpuRenderer::new(&config)?;
        let info = renderer.context().adapter_info();
        let (name, api) = (info.name.clone(), info.backend.clone());
        let adapter = info.clone();
        for w in adapter.warnings() {
            tracing::warn!("{w}");
        }
        Ok(Self {
            config,
            renderer: Some(renderer),
            name,
            api,
            adapter,
            // Host-side derived data (precomputed gradients, packed central differences) under the same budget;
            // their GPU copies count in `memory_used_bytes` against it too.
            scenes: SceneFactory::new(library)
                .with_derived_budget(budget_bytes)
                .with_packed_central_differences(),
            resident: Vec::new(),
            budget_bytes,
        })
    }

    /// Identity of a dataset's voxels on the GPU: a regenerated or replaced dataset gets a new key.
    fn volume_key(dataset: &DatasetHandle) -> u64 {
        let mut h = DefaultHasher::new();
        dataset.meta.id.hash(&mut h);
        (Arc::as_ptr(&dataset.voxels) as usize).hash(&mut h);
        h.finish()
    }

    fn renderer(&mut self) -> Result<&mut GpuRenderer, RenderFailure> {
        if self.renderer.as_ref().is_some_and(GpuRenderer::is_lost) {
            self.renderer = None;
        }
        if self.renderer.is_none() {
            tracing::warn!(adapter = %self.name, "rebuilding the GPU renderer");
            self.resident.clear();
            self.renderer = Some(GpuRenderer::new(&self.config).map_err(failure)?);
        }
        self.renderer
            .as_mut()
            .ok_or_else(|| RenderFailure::new(RenderFailureKind::Device, "no GPU renderer"))
    }

    /// Marks `key` as most recently used and evicts what falls out of the residency limit, or older versions of
    /// the same dataset.
    fn touch(&mut self, key: u64, id: &str) {
        self.resident.retain(|(k, _)| *k != key);
        let mut evict: Vec<u64> = self.resident.iter().filter(|(_, i)| i == id).map(|(k, _)| *k).collect();
        self.resident.retain(|(_, i)| i != id);
        while self.resident.len() + 1 > RESIDENT_VOLUMES {
            evict.push(self.resident.remove(0).0);
        }
        self.resident.push((key, id.to_string()));
        if let Some(r) = self.renderer.as_mut() {
            for k in evict {
                r.evict_volume(k);
            }
        }
    }
}

impl RenderBackend for GpuBackend {
    fn name(&self) -> String {
        self.name.clone()
    }

    fn is_cpu_fallback(&self) -> bool {
        false
    }

    fn backend_api(&self) -> String {
        self.api.clone()
    }

    fn healthy(&self) -> bool {
        self.renderer.as_ref().is_some_and(|r| !r.is_lost())
    }

    fn forget_datasets(&mut self, ids: &[String]) {
        self.scenes.forget(ids);
        let gone: Vec<u64> = self
            .resident
            .iter()
            .filter(|(_, id)| ids.contains(id))
            .map(|(k, _)| *k)
            .collect();
        self.resident.retain(|(_, id)| !ids.contains(id));
        if let Some(r) = self.renderer.as_mut() {
            for key in gone {
                r.evict_volume(key);
            }
        }
    }

    fn recover(&mut self) {
        match self.renderer() {
            Ok(_) => tracing::info!(adapter = %self.name, "GPU renderer rebuilt"),
            Err(e) => tracing::warn!(adapter = %self.name, "GPU renderer still unavailable: {}", e.message),
        }
    }

    fn adapter_kind(&self) -> &'static str {
        if self.adapter.is_software() {
            "software"
        } else {
            "hardware"
        }
    }

    fn warnings(&self) -> Vec<String> {
        self.adapter.warnings()
    }

    fn gpu_memory_used(&self) -> Option<u64> {
        self.renderer.as_ref().map(GpuRenderer::memory_used_bytes)
    }

    fn render(&mut self, job: &RenderJob, dataset: &DatasetHandle) -> Result<RgbImageBytes, RenderFailure> {
        self.render_until(job, dataset, &|| false)
    }

    fn render_until(
        &mut self,
        job: &RenderJob,
        dataset: &DatasetHandle,
        stop: &(dyn Fn() -> bool + Sync),
    ) -> Result<RgbImageBytes, RenderFailure> {
        let scene = self.scenes.build(job, dataset)?;
        let key = Self::volume_key(dataset);
        self.touch(key, &dataset.meta.id);
        let result = self.renderer()?.render_scene_until(&scene, key, stop);
        self.enforce_budget();
        match result {
            Ok(image) => {
                job.progress.set(image.height);
                Ok(RgbImageBytes {
                    width: image.width,
                    height: image.height,
                    data: image.to_rgb8(),
                })
            }
            Err(e) => {
                if drops_renderer(&e) {
                    tracing::error!("GPU failure, the renderer will be rebuilt: {e}");
                    self.renderer = None;
                } else if matches!(e, GpuError::Timeout(_)) {
                    tracing::warn!("GPU wait timed out; the frame fails, the renderer and its volumes are kept: {e}");
                }
                Err(failure(e))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Limits;
    use crate::gpu::device::list_adapters;
    use crate::gpu::test_support::pinned_config;
    use crate::service::datasets::DatasetStore;
    use crate::service::job::Availability;
    use crate::service::request::{RenderRequest, RendererChoice};
    use std::time::Duration;

    #[test]
    fn only_a_real_device_loss_drops_the_renderer() {
        assert!(!drops_renderer(&GpuError::Timeout(Duration::from_secs(60))));
        for lost in [
            GpuError::DeviceLost("x".into()),
            GpuError::Poll("x".into()),
            GpuError::Map("x".into()),
            GpuError::Uncaptured("x".into()),
        ] {
            assert!(drops_renderer(&lost), "{lost}");
        }
        for kept in [
            GpuError::Stopped,
            GpuError::OutOfMemory("x".into()),
            GpuError::Validation("x".into()),
        ] {
            assert!(!drops_renderer(&kept), "{kept}");
        }
        assert_eq!(
            failure(GpuError::Timeout(Duration::from_secs(1))).kind,
            RenderFailureKind::DeviceTimeout
        );
        assert_eq!(
            failure(GpuError::DeviceLost("x".into())).kind,
            RenderFailureKind::Device
        );
    }

    /// A real timeout: with a poll timeout of zero every wait for the GPU times out. The frame fails with a
    /// timeout, and the renderer and the volume it uploaded stay.
    #[test]
    fn a_gpu_timeout_keeps_the_renderer_and_its_volumes() {
        if list_adapters(wgpu::Backends::all()).is_empty() {
            eprintln!("SKIP: no GPU adapter at all on this machine");
            return;
        }
        let library = Arc::new(OpticsLibrary::default());
        let config = GpuConfig {
            poll_timeout: Duration::ZERO,
            ..pinned_config()
        };
        let mut backend = GpuBackend::new(config, library.clone(), 1 << 30).expect("the pinned adapter");
        let store = DatasetStore::new(1 << 20);
        store
            .register_builtin("cube", Arc::new(|| Ok(crate::service::testing::sphere(16))))
            .unwrap();
        let meta = store.meta("cube").unwrap();
        let mut req = RenderRequest::new("cube", 16, 16);
        req.renderer = RendererChoice::Gpu;
        let available = Availability { gpu: true, cpu: true };
        let job = RenderJob::prepare(req, &meta, library.as_ref(), &Limits::default(), available).unwrap();
        let dataset = store.get("cube").unwrap();
        for _ in 0..2 {
            let err = backend.render_until(&job, &dataset, &|| false).unwrap_err();
            assert_eq!(err.kind, RenderFailureKind::DeviceTimeout, "{err}");
            assert!(backend.healthy());
            let renderer = backend.renderer.as_ref().expect("the renderer is kept");
            assert_eq!(renderer.resident_volumes(), vec![GpuBackend::volume_key(&dataset)]);
            assert!(backend.gpu_memory_used().unwrap_or(0) >= 4096);
        }
    }
}
