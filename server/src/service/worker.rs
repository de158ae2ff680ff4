//! The render worker: one OS thread that owns the backends and renders queued jobs in order. HTTP handlers never
//! render on the async runtime; they queue a job with a oneshot reply channel and await the reply.

use crate::service::backend::{RenderBackend, RenderBackends, RenderFailure, RenderFailureKind, RgbImageBytes};
use crate::service::datasets::{DatasetStore, StoreError};
use crate::service::error::ServiceError;
use crate::service::job::{Availability, RenderJob};
use crate::service::request::RendererChoice;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::sync::oneshot;

/// A finished frame.
#[derive(Debug, Clone)]
pub struct RenderOutput {
    pub image: RgbImageBytes,
    /// Time inside the backend (excludes queueing and PNG encoding).
    pub render_time: Duration,
    /// Adapter name, or `cpu`.
    pub renderer: String,
    /// `gpu` or `cpu`: which backend ran.
    pub backend_kind: &'static str,
    /// [`crate::service::datasets::ContentId::version`] of the voxels rendered.
    pub content: u64,
}

pub type RenderReply = Result<RenderOutput, ServiceError>;

struct WorkItem {
    job: RenderJob,
    deadline: Instant,
    reply: oneshot::Sender<RenderReply>,
}

/// What the worker's backends are, captured at start-up (the backends themselves live on the worker thread).
#[derive(Debug)]
pub struct WorkerInfo {
    pub adapter: String,
    pub backend_api: String,
    /// `hardware`, `software` (a software GPU adapter) or `cpu`, of the backend `auto` uses.
    pub adapter_kind: &'static str,
    /// What an operator should know about the backends (e.g. a lavapipe known to leak).
    pub warnings: Vec<String>,
    pub cpu_fallback: bool,
    /// The backend `renderer: auto` serves from: `gpu`, `cpu` or `none` ([`RenderBackends::auto_kind`]).
    pub auto_renderer: &'static str,
    pub available: Availability,
    gpu_memory_used: AtomicU64,
    pending: AtomicUsize,
    pub queue_depth: usize,
    /// False once the worker thread has ended (it should not; a panic outside a render would end it).
    alive: AtomicBool,
    /// False while the GPU backend cannot render (device lost, rebuild failed); the worker retries when idle.
    gpu_healthy: AtomicBool,
    /// Jobs dropped or stopped because nobody waited for them any more (client gone, deadline passed).
    cancelled: AtomicU64,
    /// Times the GPU backend went from healthy to unable to render.
    device_losses: AtomicU64,
}

/// Why the service cannot serve renders now (`/health/ready` answers 503 with it, `/health` lists it).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Unreadiness {
    WorkerStopped,
    GpuUnavailable,
    /// The store directory (`--store-dir`) cannot be written: uploads would fail, stored datasets may not load.
    StoreUnavailable,
}

impl Unreadiness {
    pub fn code(self) -> &'static str {
        match self {
            Unreadiness::WorkerStopped => "worker_stopped",
            Unreadiness::GpuUnavailable => "gpu_unavailable",
            Unreadiness::StoreUnavailable => "store_unavailable",
        }
    }
    pub fn message(self) -> &'static str {
        match self {
            Unreadiness::WorkerStopped => "the render worker has stopped",
            Unreadiness::GpuUnavailable => "the GPU renderer is lost and not rebuilt yet (retried while idle)",
            Unreadiness::StoreUnavailable => "the store directory (--store-dir) is missing or cannot be written",
        }
    }
}

impl WorkerInfo {
    /// What keeps the service from serving renders now; empty when ready.
    pub fn unreadiness(&self) -> Vec<Unreadiness> {
        let mut out = Vec::new();
        if !self.alive.load(Ordering::Relaxed) {
            out.push(Unreadiness::WorkerStopped);
        }
        if !self.gpu_healthy.load(Ordering::Relaxed) {
            out.push(Unreadiness::GpuUnavailable);
        }
        out
    }

    pub fn gpu_memory_used(&self) -> Option<u64> {
        match self.gpu_memory_used.load(Ordering::Relaxed) {
            u64::MAX => None,
            v => Some(v),
        }
    }

    /// Jobs waiting in the queue (not counting the one rendering).
    pub fn pending(&self) -> usize {
        self.pending.load(Ordering::Relaxed)
    }

    /// Jobs dropped or stopped since start-up because nobody waited for them any more.
    pub fn cancelled(&self) -> u64 {
        self.cancelled.load(Ordering::Relaxed)
    }

    /// GPU device losses since start-up.
    pub fn device_losses(&self) -> u64 {
        self.device_losses.load(Ordering::Relaxed)
    }
}

/// Handle to the worker thread. Dropping the last handle closes the queue; the thread finishes the queued jobs
/// whose clients still wait and exits.
pub struct RenderWorker {
    tx: SyncSender<WorkItem>,
    info: Arc<WorkerInfo>,
}

impl RenderWorker {
    /// Starts the worker thread. `queue_depth` (>= 1) jobs may wait behind the running one.
    pub fn spawn(backends: RenderBackends, store: Arc<DatasetStore>, queue_depth: usize) -> std::io::Result<Self> {
        let primary = backends.primary();
        let info = Arc::new(WorkerInfo {
            adapter: primary.map_or_else(|| "none".to_string(), |b| b.name()),
            backend_api: primary.map_or_else(|| "none".to_string(), |b| b.backend_api()),
            adapter_kind: primary.map_or("none", |b| b.adapter_kind()),
            warnings: [&backends.gpu, &backends.cpu]
                .into_iter()
                .flatten()
                .flat_map(|b| b.warnings())
                .collect(),
            cpu_fallback: primary.is_none_or(|b| b.is_cpu_fallback()),
            auto_renderer: backends.auto_kind().unwrap_or("none"),
            available: Availability {
                gpu: backends.gpu.is_some(),
                cpu: backends.cpu.is_some(),
            },
            gpu_memory_used: AtomicU64::new(primary.and_then(|b| b.gpu_memory_used()).unwrap_or(u64::MAX)),
            pending: AtomicUsize::new(0),
            queue_depth: queue_depth.max(1),
            alive: AtomicBool::new(true),
            gpu_healthy: AtomicBool::new(backends.gpu.as_ref().is_none_or(|g| g.healthy())),
            cancelled: AtomicU64::new(0),
            device_losses: AtomicU64::new(0),
        });
        // A sync_channel of capacity 0 would be a rendezvous, refusing every job while one renders.
        let (tx, rx) = sync_channel(queue_depth.max(1));
        let thread_info = info.clone();
        // Datasets that leave the store (deleted, evicted): the worker drops the backends' caches of them.
        let dropped: Arc<Mutex<Vec<String>>> = Arc::default();
        let mailbox = dropped.clone();
        store.on_drop(Arc::new(move |id: &str| {
            mailbox.lock().unwrap_or_else(|e| e.into_inner()).push(id.to_string());
        }));
        std::thread::Builder::new()
            .name("render-worker".into())
            .spawn(move || worker_loop(backends, store, rx, thread_info, dropped))?;
        Ok(RenderWorker { tx, info })
    }

    pub fn info(&self) -> &WorkerInfo {
        &self.info
    }

    /// Queues a job without blocking; a full queue is [`ServiceError::QueueFull`].
    pub fn submit(&self, job: RenderJob, deadline: Instant) -> Result<oneshot::Receiver<RenderReply>, ServiceError> {
        let (reply, rx) = oneshot::channel();
        self.info.pending.fetch_add(1, Ordering::Relaxed);
        match self.tx.try_send(WorkItem { job, deadline, reply }) {
            Ok(()) => Ok(rx),
            Err(e) => {
                self.info.pending.fetch_sub(1, Ordering::Relaxed);
                Err(match e {
                    TrySendError::Full(_) => ServiceError::QueueFull {
                        depth: self.info.queue_depth,
                    },
                    TrySendError::Disconnected(_) => ServiceError::WorkerStopped,
                })
            }
        }
    }
}

/// Marks the worker dead when its thread ends, by return or by panic.
struct AliveGuard(Arc<WorkerInfo>);

impl Drop for AliveGuard {
    fn drop(&mut self) {
        self.0.alive.store(false, Ordering::Relaxed);
        tracing::error!("the render worker has stopped");
    }
}

/// How long the worker waits for a job before retrying a lost GPU.
const GPU_RECOVERY_INTERVAL: Duration = Duration::from_secs(5);

/// Hands the datasets that left the store since the last call to every backend to forget.
fn forget_dropped(backends: &mut RenderBackends, dropped: &Mutex<Vec<String>>) {
    let ids = std::mem::take(&mut *dropped.lock().unwrap_or_else(|e| e.into_inner()));
    if !ids.is_empty() {
        for b in [&mut backends.gpu, &mut backends.cpu].into_iter().flatten() {
            b.forget_datasets(&ids);
        }
    }
}

fn worker_loop(
    mut backends: RenderBackends,
    store: Arc<DatasetStore>,
    rx: Receiver<WorkItem>,
    info: Arc<WorkerInfo>,
    dropped: Arc<Mutex<Vec<String>>>,
) {
    tracing::info!(adapter = %info.adapter, cpu_fallback = info.cpu_fallback, "render worker started");
    let _alive = AliveGuard(info.clone());
    loop {
        forget_dropped(&mut backends, &dropped);
        let item = match rx.recv_timeout(GPU_RECOVERY_INTERVAL) {
            Ok(item) => item,
            Err(RecvTimeoutError::Timeout) => {
                // Idle: a lost GPU is rebuilt now rather than by the next request, so readiness recovers.
                if let Some(g) = backends.gpu.as_mut().filter(|g| !g.healthy()) {
                    g.recover();
                    info.gpu_healthy.store(g.healthy(), Ordering::Relaxed);
                }
                continue;
            }
            Err(RecvTimeoutError::Disconnected) => break,
        };
        info.pending.fetch_sub(1, Ordering::Relaxed);
        // Skip work nobody waits for: the client disconnected or the request already timed out.
        if item.reply.is_closed() {
            tracing::debug!(dataset = %item.job.dataset, "skipping render: client gone");
            info.cancelled.fetch_add(1, Ordering::Relaxed);
            continue;
        }
        if Instant::now() >= item.deadline {
            let _ = item.reply.send(Err(ServiceError::Timeout));
            info.cancelled.fetch_add(1, Ordering::Relaxed);
            continue;
        }
        // Stop a frame whose client has gone or whose deadline has passed: nobody waits for it any more.
        let (reply, deadline) = (&item.reply, item.deadline);
        let stop = move || reply.is_closed() || Instant::now() >= deadline;
        let result = run_job(&mut backends, &store, &item.job, &stop);
        if result.is_err() && stop() {
            info.cancelled.fetch_add(1, Ordering::Relaxed);
        }
        // The receiver may have given up meanwhile; nothing to do then.
        let _ = item.reply.send(result);
        if let Some(mem) = backends.primary().and_then(|b| b.gpu_memory_used()) {
            info.gpu_memory_used.store(mem, Ordering::Relaxed);
        }
        let healthy = backends.gpu.as_ref().is_none_or(|g| g.healthy());
        if info.gpu_healthy.swap(healthy, Ordering::Relaxed) && !healthy {
            info.device_losses.fetch_add(1, Ordering::Relaxed);
        }
    }
    tracing::info!("render worker stopped");
}

fn run_job(
    backends: &mut RenderBackends,
    store: &DatasetStore,
    job: &RenderJob,
    stop: &(dyn Fn() -> bool + Sync),
) -> RenderReply {
    let dataset = store.get(&job.dataset).map_err(|e| match e {
        StoreError::NotFound(id) => ServiceError::DatasetNotFound(id),
        other => ServiceError::Internal(other.to_string()),
    })?;
    let (backend, kind): (&mut Box<dyn RenderBackend>, &'static str) = match job.renderer {
        RendererChoice::Auto => match (backends.auto_kind(), &mut backends.gpu, &mut backends.cpu) {
            (Some("cpu"), _, Some(c)) => (c, "cpu"),
            (Some(_), Some(g), _) => (g, "gpu"),
            _ => return Err(ServiceError::RendererUnavailable),
        },
        RendererChoice::Gpu => (backends.gpu.as_mut().ok_or(ServiceError::RendererUnavailable)?, "gpu"),
        RendererChoice::Cpu => (backends.cpu.as_mut().ok_or(ServiceError::RendererUnavailable)?, "cpu"),
    };
    let started = Instant::now();
    // A backend panic becomes a 500 for this request instead of killing the worker (and every later render).
    let result = catch_unwind(AssertUnwindSafe(|| backend.render_until(job, &dataset, stop)))
        .unwrap_or_else(|_| Err(RenderFailure::new(RenderFailureKind::Internal, "renderer panicked")));
    let render_time = started.elapsed();
    let image = result.map_err(|f| match f.kind {
        RenderFailureKind::Stopped => ServiceError::Timeout,
        _ => ServiceError::Render(f),
    })?;
    if !image.is_consistent() || image.width != job.width || image.height != job.height {
        return Err(ServiceError::Internal(format!(
            "renderer returned a {}x{} image with {} bytes for a {}x{} request",
            image.width,
            image.height,
            image.data.len(),
            job.width,
            job.height
        )));
    }
    tracing::debug!(dataset = %job.dataset, ms = render_time.as_secs_f64() * 1e3, "rendered");
    Ok(RenderOutput {
        image,
        render_time,
        renderer: backend.name(),
        backend_kind: kind,
        content: dataset.content,
    })
}
