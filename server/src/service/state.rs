//! Shared application state and the render pipeline: request -> job -> worker -> frame.

use crate::config::Limits;
use crate::service::backend::RenderBackends;
use crate::service::datasets::DatasetStore;
use crate::service::error::ServiceError;
use crate::service::frame_cache::FrameCache;
use crate::service::job::{JobError, RenderJob};
use crate::service::materials::MaterialLibrary;
use crate::service::metrics::Metrics;
use crate::service::request::RenderRequest;
use crate::service::worker::{RenderOutput, RenderWorker};
use axum::http::HeaderValue;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Cheap to clone; every handler gets one.
#[derive(Clone)]
pub struct AppState {
    pub limits: Arc<Limits>,
    pub store: Arc<DatasetStore>,
    pub worker: Arc<RenderWorker>,
    pub materials: Arc<dyn MaterialLibrary>,
    /// Encoded frames of recent renders (`--frame-cache-bytes`); purged per dataset by the store.
    pub frames: Arc<FrameCache>,
    /// What `/metrics` exports.
    pub metrics: Arc<Metrics>,
    pub started: Instant,
    /// `X-Served-By` on every response (`--served-by`): which replica answered.
    pub served_by: Option<HeaderValue>,
}

impl AppState {
    /// Starts the render worker with `backends`. Register built-in datasets in `store` before or after.
    pub fn new(
        limits: Limits,
        store: Arc<DatasetStore>,
        backends: RenderBackends,
        materials: Arc<dyn MaterialLibrary>,
    ) -> std::io::Result<Self> {
        let worker = RenderWorker::spawn(backends, store.clone(), limits.queue_depth)?;
        let frames = FrameCache::attached_to(&store, limits.frame_cache_bytes);
        Ok(AppState {
            limits: Arc::new(limits),
            store,
            worker: Arc::new(worker),
            materials,
            frames,
            metrics: Arc::new(Metrics::default()),
            started: Instant::now(),
            served_by: None,
        })
    }

    /// Names this server in every response's `X-Served-By`; an empty name sends none.
    pub fn with_served_by(mut self, name: &str) -> Result<Self, String> {
        self.served_by = if name.is_empty() {
            None
        } else {
            Some(HeaderValue::from_str(name).map_err(|_| format!("served-by `{name}` is not a valid header value"))?)
        };
        Ok(self)
    }

    /// What keeps the service from serving now (`/health/ready` answers 503 with the first): the worker, the GPU,
    /// and with `--store-dir` whether the directory can be written.
    pub fn unreadiness(&self) -> Vec<crate::service::worker::Unreadiness> {
        let mut out = self.worker.info().unreadiness();
        if let Some(dir) = self.store.store_dir() {
            if let Err(e) = dir.check_writable() {
                tracing::warn!(dir = %dir.root().display(), "store directory unavailable: {e}");
                out.push(crate::service::worker::Unreadiness::StoreUnavailable);
            }
        }
        out
    }

    /// Validates and resolves a request into a job.
    pub fn prepare(&self, req: RenderRequest) -> Result<RenderJob, JobError> {
        let meta = self
            .store
            .meta(&req.dataset)
            .ok_or_else(|| JobError::DatasetNotFound(req.dataset.clone()))?;
        RenderJob::prepare(
            req,
            &meta,
            self.materials.as_ref(),
            &self.limits,
            self.worker.info().available,
        )
    }

    /// Renders on the worker, waiting at most the request timeout (from now, queueing included).
    pub async fn render(&self, job: RenderJob) -> Result<RenderOutput, ServiceError> {
        let submitted = Instant::now();
        let deadline = submitted + self.limits.request_timeout;
        let mode = job.mode;
        let rx = self.worker.submit(job, deadline)?;
        match tokio::time::timeout_at(deadline.into(), rx).await {
            Ok(Ok(reply)) => {
                if let Ok(out) = &reply {
                    let waited = submitted.elapsed().saturating_sub(out.render_time);
                    self.metrics
                        .render(mode.name(), out.backend_kind, out.render_time, waited);
                }
                reply
            }
            Ok(Err(_)) => Err(ServiceError::Internal("the render worker dropped the job".into())),
            Err(_) => Err(ServiceError::Timeout),
        }
    }

    /// Blocking variant for code outside the async runtime (the `render` command): no request timeout applies, the
    /// caller waits as long as the frame takes (a frame is stopped only when nobody waits for it).
    pub fn render_blocking(&self, job: RenderJob) -> Result<RenderOutput, ServiceError> {
        let deadline = Instant::now() + Duration::from_secs(100 * 365 * 86_400);
        let rx = self.worker.submit(job, deadline)?;
        rx.blocking_recv()
            .map_err(|_| ServiceError::Internal("the render worker dropped the job".into()))?
    }
}
