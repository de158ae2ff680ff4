//! What `/metrics` exports (Prometheus text): counters and histograms recorded as requests and renders happen,
//! and gauges read from the store and the worker when scraped.

use std::time::Duration;

use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::{ConstCounter, Counter};
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::{ConstGauge, Gauge};
use prometheus_client::metrics::histogram::{exponential_buckets, Histogram};
use prometheus_client::registry::Registry;

use crate::service::datasets::StoreStats;
use crate::service::worker::WorkerInfo;

/// Labels of `spectravol_http_requests_total`.
#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct RequestLabels {
    /// The route's pattern (`/api/v1/datasets/{id}`), or `unmatched`: never the raw path, so ids and probes do not
    /// grow the label set.
    pub route: String,
    pub method: String,
    pub status: u16,
}

/// Labels of the render histogram.
#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct RenderLabels {
    pub mode: String,
    /// `gpu` or `cpu`.
    pub renderer: String,
}

type HistogramFamily<L> = Family<L, Histogram, fn() -> Histogram>;

/// Render and queue times from 1 ms to about 65 s.
fn seconds_histogram() -> Histogram {
    Histogram::new(exponential_buckets(0.001, 2.0, 17))
}

/// The service's metrics.
pub struct Metrics {
    requests: Family<RequestLabels, Counter>,
    render_seconds: HistogramFamily<RenderLabels>,
    queue_wait_seconds: Histogram,
}

impl Default for Metrics {
    fn default() -> Self {
        Self {
            requests: Family::default(),
            render_seconds: Family::new_with_constructor(seconds_histogram),
            queue_wait_seconds: seconds_histogram(),
        }
    }
}

impl Metrics {
    /// One answered HTTP request.
    pub fn request(&self, route: &str, method: &str, status: u16) {
        self.requests
            .get_or_create(&RequestLabels {
                route: route.to_string(),
                method: method.to_string(),
                status,
            })
            .inc();
    }

    /// One rendered frame: its time in the backend and its wait before it (queue and hand-over).
    pub fn render(&self, mode: &str, renderer: &str, render: Duration, waited: Duration) {
        self.render_seconds
            .get_or_create(&RenderLabels {
                mode: mode.to_string(),
                renderer: renderer.to_string(),
            })
            .observe(render.as_secs_f64());
        self.queue_wait_seconds.observe(waited.as_secs_f64());
    }

    /// The Prometheus text exposition of everything, with the gauges as `store` and `worker` say now.
    /// `ready`: whether `/health/ready` answers 200.
    pub fn encode(&self, store: &StoreStats, worker: &WorkerInfo, ready: bool) -> Result<String, std::fmt::Error> {
        let mut r = Registry::with_prefix("spectravol");
        r.register(
            "http_requests",
            "HTTP requests answered, by route, method and status",
            self.requests.clone(),
        );
        r.register(
            "render_seconds",
            "Time of a frame in the render backend, by mode and renderer",
            self.render_seconds.clone(),
        );
        r.register(
            "render_queue_wait_seconds",
            "Time a render request waited before its frame started (queue and hand-over)",
            self.queue_wait_seconds.clone(),
        );
        let gauge = |v: u64| ConstGauge::new(i64::try_from(v).unwrap_or(i64::MAX));
        r.register(
            "render_queue_depth",
            "Render jobs waiting behind the one rendering",
            gauge(worker.pending() as u64),
        );
        r.register(
            "render_queue_capacity",
            "Render jobs that may wait before requests are shed with 503",
            gauge(worker.queue_depth as u64),
        );
        r.register("datasets", "Datasets listed", gauge(store.datasets as u64));
        r.register(
            "datasets_resident",
            "Datasets with voxels in memory",
            gauge(store.resident as u64),
        );
        r.register(
            "resident_bytes",
            "Bytes of voxels in memory",
            gauge(store.resident_bytes),
        );
        r.register(
            "pinned_bytes",
            "Of the resident bytes, uploads without another copy (no --store-dir), never evicted",
            gauge(store.pinned_bytes),
        );
        r.register(
            "reserved_bytes",
            "Bytes of the memory budget held for uploads in progress",
            gauge(store.reserved_bytes),
        );
        r.register(
            "memory_budget_bytes",
            "The voxel memory budget (--memory-budget-mib)",
            gauge(store.budget_bytes),
        );
        r.register(
            "renders_cancelled",
            "Render jobs dropped or stopped because nobody waited for them any more",
            ConstCounter::new(worker.cancelled()),
        );
        r.register(
            "gpu_device_losses",
            "Times the GPU backend became unable to render",
            ConstCounter::new(worker.device_losses()),
        );
        let ready_gauge = Gauge::<i64, std::sync::atomic::AtomicI64>::default();
        ready_gauge.set(i64::from(ready));
        r.register("ready", "1 when /health/ready answers 200", ready_gauge);
        let mut out = String::new();
        prometheus_client::encoding::text::encode(&mut out, &r)?;
        Ok(out)
    }
}
