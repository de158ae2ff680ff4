//! Shared application state and the render pipeline: request -> job -> worker -> frame.

use crate::api::encode::encode_frame;
use crate::api::error::ApiError;
use crate::api::extract::parse_json;
use crate::api::types::RenderRequest;
use crate::config::Limits;
use crate::service::backend::RenderBackends;
use crate::service::datasets::DatasetStore;
use crate::service::frame_cache::FrameCache;
use crate::service::job::RenderJob;
use crate::service::materials::MaterialLibrary;
use crate::service::metrics::Metrics;
use crate::service::worker::{timeout_error, RenderOutput, RenderWorker};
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
    pub fn prepare(&self, req: RenderRequest) -> Result<RenderJob, ApiError> {
        let meta = self.store.meta(&req.dataset).ok_or_else(|| {
            ApiError::not_found("dataset_not_found", format!("no dataset `{}`", req.dataset)).with_field("dataset")
        })?;
        RenderJob::prepare(
            req,
            &meta,
            self.materials.as_ref(),
            &self.limits,
            self.worker.info().available,
        )
    }

    /// Renders on the worker, waiting at most the request timeout (from now, queueing included).
    pub async fn render(&self, job: RenderJob) -> Result<RenderOutput, ApiError> {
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
            Ok(Err(_)) => Err(ApiError::internal("the render worker dropped the job")),
            Err(_) => Err(timeout_error()),
        }
    }

    /// The `render` command: a JSON scene (a render request body) to image bytes (PNG unless the scene gives
    /// `format`), blocking.
    pub fn render_scene_blocking(&self, scene: &[u8]) -> Result<(RenderOutput, Vec<u8>), ApiError> {
        self.render_scene_with_progress(scene, &crate::service::job::Progress::default())
    }

    /// As [`Self::render_scene_blocking`], reporting finished rows to `progress`.
    pub fn render_scene_with_progress(
        &self,
        scene: &[u8],
        progress: &crate::service::job::Progress,
    ) -> Result<(RenderOutput, Vec<u8>), ApiError> {
        let req: RenderRequest = parse_json(scene)?;
        let encoding = req.encoding();
        let mut job = self.prepare(req)?;
        job.progress = progress.clone();
        let out = self.render_blocking(job)?;
        let bytes = encode_frame(&out.image, encoding).map_err(ApiError::internal)?;
        Ok((out, bytes))
    }

    /// Blocking variant for code outside the async runtime (the `render` command): no request timeout applies, the
    /// caller waits as long as the frame takes (a frame is stopped only when nobody waits for it).
    pub fn render_blocking(&self, job: RenderJob) -> Result<RenderOutput, ApiError> {
        let deadline = Instant::now() + Duration::from_secs(100 * 365 * 86_400);
        let rx = self.worker.submit(job, deadline)?;
        rx.blocking_recv()
            .map_err(|_| ApiError::internal("the render worker dropped the job"))?
    }
}

#[cfg(test)]
mod tests {
    use crate::service::testing::test_state;

    #[test]
    fn render_scene_outside_the_runtime() {
        let state = test_state();
        let (out, png) = state
            .render_scene_blocking(br#"{"dataset": "cube", "width": 12, "height": 7}"#)
            .unwrap();
        assert_eq!((out.image.width, out.image.height), (12, 7));
        assert_eq!(image::load_from_memory(&png).unwrap().width(), 12);
        let err = state
            .render_scene_blocking(br#"{"dataset": "cube", "width": 0, "height": 7}"#)
            .unwrap_err();
        assert_eq!(err.field.as_deref(), Some("width"));
        let (_, jpeg) = state
            .render_scene_blocking(br#"{"dataset": "cube", "width": 12, "height": 7, "format": "jpeg"}"#)
            .unwrap();
        assert_eq!(image::guess_format(&jpeg).unwrap(), image::ImageFormat::Jpeg);
    }
}
