//! Prometheus metrics (`GET /metrics`, text exposition format): requests by route and status, submissions,
//! heaps measured and failed, the time to accept an upload, and the queue by state at scrape time.

use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::{Histogram, exponential_buckets};
use prometheus_client::registry::Registry;

/// A request's labels.
#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct RequestLabels {
    /// The route's pattern (`/api/heaps/{id}`), never the raw path.
    pub route: String,
    /// The HTTP method.
    pub method: String,
    /// The response's status code.
    pub status: u16,
}

/// A queue state's label.
#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct StateLabels {
    /// queued, running, done, failed.
    pub state: &'static str,
}

/// The service's metrics.
pub struct Metrics {
    registry: Registry,
    /// Requests answered.
    pub requests: Family<RequestLabels, Counter>,
    /// Heaps accepted (new, not idempotent repeats).
    pub submissions: Counter,
    /// Heaps measured by this process's workers.
    pub measured: Counter,
    /// Heap attempts that failed in this process's workers.
    pub failed: Counter,
    /// Seconds from a submission's first byte to its 202.
    pub accept_seconds: Histogram,
    /// Heaps in each state (read from the database at scrape time).
    pub heaps: Family<StateLabels, Gauge>,
}

impl Metrics {
    /// The metrics, registered under `heapscan_`.
    pub fn new() -> Self {
        let mut registry = Registry::with_prefix("heapscan");
        let requests = Family::<RequestLabels, Counter>::default();
        let submissions = Counter::default();
        let measured = Counter::default();
        let failed = Counter::default();
        let accept_seconds = Histogram::new(exponential_buckets(0.001, 2.0, 16));
        let heaps = Family::<StateLabels, Gauge>::default();
        registry.register("http_requests", "HTTP requests answered", requests.clone());
        registry.register("submissions", "Heaps accepted", submissions.clone());
        registry.register("heaps_measured", "Heaps measured by this process", measured.clone());
        registry.register(
            "heap_attempts_failed",
            "Heap attempts that failed in this process",
            failed.clone(),
        );
        registry.register("accept_seconds", "Seconds to accept an upload", accept_seconds.clone());
        registry.register("heaps", "Heaps by state", heaps.clone());
        Metrics { registry, requests, submissions, measured, failed, accept_seconds, heaps }
    }

    /// The text exposition.
    pub fn encode(&self) -> String {
        let mut out = String::new();
        // Writing into a String cannot fail.
        let _ = prometheus_client::encoding::text::encode(&mut out, &self.registry);
        out
    }
}

impl Default for Metrics {
    fn default() -> Self {
        Self::new()
    }
}
