//! The CPU reference renderer as a render backend: the fallback where no GPU adapter exists, and `renderer: cpu`.

use std::sync::Arc;

use crate::service::backend::{RenderBackend, RenderFailure, RenderFailureKind, RgbImageBytes};
use crate::service::datasets::DatasetHandle;
use crate::service::job::RenderJob;
use crate::service::materials::OpticsLibrary;
use crate::service::scene::SceneFactory;

pub struct CpuBackend {
    scenes: SceneFactory,
}

impl CpuBackend {
    pub fn new(library: Arc<OpticsLibrary>) -> Self {
        Self {
            scenes: SceneFactory::new(library).with_packed_central_differences(),
        }
    }

    /// Keeps at most `bytes` of derived data (precomputed gradients; see [`SceneFactory::with_derived_budget`]).
    pub fn with_derived_budget(mut self, bytes: u64) -> Self {
        self.scenes = self.scenes.with_derived_budget(bytes);
        self
    }
}

impl RenderBackend for CpuBackend {
    fn name(&self) -> String {
        "cpu".into()
    }

    fn is_cpu_fallback(&self) -> bool {
        true
    }

    fn render(&mut self, job: &RenderJob, dataset: &DatasetHandle) -> Result<RgbImageBytes, RenderFailure> {
        self.render_until(job, dataset, &|| false)
    }

    fn forget_datasets(&mut self, ids: &[String]) {
        self.scenes.forget(ids);
    }

    fn render_until(
        &mut self,
        job: &RenderJob,
        dataset: &DatasetHandle,
        stop: &(dyn Fn() -> bool + Sync),
    ) -> Result<RgbImageBytes, RenderFailure> {
        let scene = self.scenes.build(job, dataset)?;
        let frame = spectravol_shared::render::render_until(&scene, |rows| job.progress.set(rows), stop)
            .ok_or_else(|| RenderFailure::new(RenderFailureKind::Stopped, "stopped: nobody waits for the frame"))?;
        Ok(RgbImageBytes {
            width: frame.width,
            height: frame.height,
            data: frame.srgb8.into_raw(),
        })
    }
}
