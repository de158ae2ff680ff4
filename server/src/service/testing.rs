//! Test-only backends and fixtures (compiled under `cfg(test)` only).

use crate::config::Limits;
use crate::service::backend::{RenderBackend, RenderBackends, RenderFailure, RgbImageBytes};
use crate::service::datasets::{DatasetHandle, DatasetStore, NewDataset, SourceDtype, VoxelData};
use crate::service::job::RenderJob;
use crate::service::materials::StaticMaterialLibrary;
use crate::service::request::CameraSpec;
use crate::service::state::AppState;
use std::sync::mpsc::{Receiver, Sender};
use std::sync::{Arc, Mutex};

/// Draws a deterministic gradient that depends on the camera, so tests can tell views apart.
pub struct PlaceholderBackend;

pub fn placeholder_image(job: &RenderJob) -> RgbImageBytes {
    let angle = match &job.camera {
        CameraSpec::Orbit(c) => c.azimuth_deg,
        CameraSpec::LookAt(c) => c.eye[0] * 10.0,
    };
    let shift = (angle.rem_euclid(360.0) / 360.0 * 255.0) as u32;
    let mut data = Vec::with_capacity((job.width * job.height * 3) as usize);
    for y in 0..job.height {
        for x in 0..job.width {
            data.push(((x * 255 / job.width.max(1) + shift) % 256) as u8);
            data.push((y * 255 / job.height.max(1)) as u8);
            data.push(shift as u8);
        }
    }
    RgbImageBytes {
        width: job.width,
        height: job.height,
        data,
    }
}

impl RenderBackend for PlaceholderBackend {
    fn name(&self) -> String {
        "cpu".into()
    }
    fn is_cpu_fallback(&self) -> bool {
        true
    }
    fn render(&mut self, job: &RenderJob, _dataset: &DatasetHandle) -> Result<RgbImageBytes, RenderFailure> {
        Ok(placeholder_image(job))
    }
}

/// Signals when a render starts and waits for a go-ahead before finishing: makes queue tests deterministic.
pub struct GatedBackend {
    pub started: Sender<()>,
    pub release: Arc<Mutex<Receiver<()>>>,
}

impl RenderBackend for GatedBackend {
    fn name(&self) -> String {
        "Gated Test Adapter".into()
    }
    fn is_cpu_fallback(&self) -> bool {
        false
    }
    fn render(&mut self, job: &RenderJob, _dataset: &DatasetHandle) -> Result<RgbImageBytes, RenderFailure> {
        let _ = self.started.send(());
        if let Ok(rx) = self.release.lock() {
            let _ = rx.recv_timeout(std::time::Duration::from_secs(10));
        }
        Ok(placeholder_image(job))
    }
    fn backend_api(&self) -> String {
        "test".into()
    }
}

/// A panicking backend, to check the worker survives it.
pub struct PanickingBackend;

impl RenderBackend for PanickingBackend {
    fn name(&self) -> String {
        "cpu".into()
    }
    fn is_cpu_fallback(&self) -> bool {
        true
    }
    fn render(&mut self, _job: &RenderJob, _dataset: &DatasetHandle) -> Result<RgbImageBytes, RenderFailure> {
        panic!("backend bug")
    }
}

/// A small u8 sphere, registered as built-in `cube` by [`test_state`].
pub fn sphere(n: u32) -> NewDataset {
    let c = (n as f32 - 1.0) / 2.0;
    let mut v = Vec::with_capacity((n * n * n) as usize);
    for z in 0..n {
        for y in 0..n {
            for x in 0..n {
                let d = ((x as f32 - c).powi(2) + (y as f32 - c).powi(2) + (z as f32 - c).powi(2)).sqrt();
                v.push((255.0 * (1.0 - d / c).clamp(0.0, 1.0)) as u8);
            }
        }
    }
    NewDataset {
        name: "Test sphere".into(),
        dims: [n; 3],
        spacing: [1.0; 3],
        dtype: SourceDtype::U8,
        value_range: [0.0, 255.0],
        voxels: VoxelData::U8(v),
        default_transfer_function: None,
        default_materials: None,
        default_background: None,
        units: None,
        default_camera: None,
        orientation: None,
    }
}

pub fn test_library() -> Arc<StaticMaterialLibrary> {
    Arc::new(StaticMaterialLibrary::new(vec![
        ("glass".into(), serde_json::json!({ "ior": 1.5 })),
        ("tissue".into(), serde_json::json!({})),
        // The names the CT presets use.
        ("air".into(), serde_json::json!({})),
        ("soft-tissue".into(), serde_json::json!({})),
        ("bone".into(), serde_json::json!({})),
        ("haemoglobin".into(), serde_json::json!({})),
    ]))
}

pub fn test_limits() -> Limits {
    Limits {
        max_upload_bytes: 1 << 20,
        memory_budget_bytes: 8 << 20,
        queue_depth: 4,
        ..Limits::default()
    }
}

/// State with the placeholder backend and a built-in `cube` (16^3 sphere).
pub fn test_state() -> AppState {
    state_with(test_limits(), RenderBackends::cpu_only(Box::new(PlaceholderBackend)))
}

pub fn state_with(limits: Limits, backends: RenderBackends) -> AppState {
    let store = Arc::new(DatasetStore::new(limits.memory_budget_bytes).with_max_uploads(limits.max_datasets));
    store
        .register_builtin("cube", Arc::new(|| Ok(sphere(16))))
        .expect("test builtin");
    AppState::new(limits, store, backends, test_library()).expect("spawn worker")
}

/// Every render fails with 422 "unsupported" (a backend that cannot do what is asked).
pub struct UnavailableBackend;

impl crate::service::backend::RenderBackend for UnavailableBackend {
    fn name(&self) -> String {
        "cpu".into()
    }
    fn is_cpu_fallback(&self) -> bool {
        true
    }
    fn render(
        &mut self,
        _job: &crate::service::job::RenderJob,
        _dataset: &crate::service::datasets::DatasetHandle,
    ) -> Result<crate::service::backend::RgbImageBytes, crate::service::backend::RenderFailure> {
        Err(crate::service::backend::RenderFailure::new(
            crate::service::backend::RenderFailureKind::Unsupported,
            "this test backend renders nothing",
        ))
    }
}

/// A GPU-like backend whose adapter is of the given kind (`hardware` or `software`); renders the placeholder.
pub struct AdapterKindBackend(pub &'static str);

impl RenderBackend for AdapterKindBackend {
    fn name(&self) -> String {
        format!("{} test adapter", self.0)
    }
    fn is_cpu_fallback(&self) -> bool {
        false
    }
    fn adapter_kind(&self) -> &'static str {
        self.0
    }
    fn render(&mut self, job: &RenderJob, _dataset: &DatasetHandle) -> Result<RgbImageBytes, RenderFailure> {
        Ok(placeholder_image(job))
    }
}

/// A GPU-like backend that reports itself unhealthy (a lost device) until `recover` has been called
/// `recoveries_needed` times.
pub struct LostGpuBackend {
    pub recoveries_needed: u32,
}

impl RenderBackend for LostGpuBackend {
    fn name(&self) -> String {
        "lost test adapter".into()
    }
    fn is_cpu_fallback(&self) -> bool {
        false
    }
    fn healthy(&self) -> bool {
        self.recoveries_needed == 0
    }
    fn recover(&mut self) {
        self.recoveries_needed = self.recoveries_needed.saturating_sub(1);
    }
    fn render(&mut self, job: &RenderJob, _dataset: &DatasetHandle) -> Result<RgbImageBytes, RenderFailure> {
        Ok(placeholder_image(job))
    }
}

/// Renders, then panics outside the render (in its health check), which ends the worker thread: a stand-in for a
/// worker bug.
pub struct WorkerKillingBackend {
    pub rendered: bool,
}

impl RenderBackend for WorkerKillingBackend {
    fn name(&self) -> String {
        "worker-killing test adapter".into()
    }
    fn is_cpu_fallback(&self) -> bool {
        false
    }
    fn healthy(&self) -> bool {
        assert!(!self.rendered, "test: the worker dies here");
        true
    }
    fn render(&mut self, job: &RenderJob, _dataset: &DatasetHandle) -> Result<RgbImageBytes, RenderFailure> {
        self.rendered = true;
        Ok(placeholder_image(job))
    }
}

/// The placeholder renderer that records which datasets the worker told it to forget.
pub struct ForgetfulBackend(pub Arc<Mutex<Vec<String>>>);

impl RenderBackend for ForgetfulBackend {
    fn name(&self) -> String {
        "cpu".into()
    }
    fn is_cpu_fallback(&self) -> bool {
        true
    }
    fn render(&mut self, job: &RenderJob, _dataset: &DatasetHandle) -> Result<RgbImageBytes, RenderFailure> {
        Ok(placeholder_image(job))
    }
    fn forget_datasets(&mut self, ids: &[String]) {
        self.0.lock().unwrap_or_else(|e| e.into_inner()).extend_from_slice(ids);
    }
}

/// State like [`test_state`] whose uploads are durable in `dir` (`--store-dir`), answering with `X-Served-By:
/// served_by`: several of these over one directory are replicas sharing a store, one made again is a restart.
pub fn state_with_store_dir(dir: &std::path::Path, served_by: &str) -> AppState {
    let limits = test_limits();
    let store_dir = crate::service::store_dir::StoreDir::open(dir).expect("store dir");
    let store = Arc::new(
        DatasetStore::with_store_dir(limits.memory_budget_bytes, store_dir).with_max_uploads(limits.max_datasets),
    );
    store
        .register_builtin("cube", Arc::new(|| Ok(sphere(16))))
        .expect("test builtin");
    AppState::new(
        limits,
        store,
        RenderBackends::cpu_only(Box::new(PlaceholderBackend)),
        test_library(),
    )
    .expect("spawn worker")
    .with_served_by(served_by)
    .expect("served-by")
}
