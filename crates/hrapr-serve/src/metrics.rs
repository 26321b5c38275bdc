//! The service's Prometheus metrics: requests by route and status, latency by route, the two
//! queues' depths, batch sizes and the time of each stage, as `GET /metrics` serves them.

use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::{exponential_buckets, Histogram};
use prometheus_client::registry::Registry;
use std::time::Duration;

/// A request's route (`localize`, `score`, `health`, `metrics`, `other`) and answer status.
#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
struct RequestLabels {
    route: String,
    status: String,
}

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
struct RouteLabels {
    route: String,
}

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
struct StageLabels {
    stage: String,
}

fn seconds_histogram() -> Histogram {
    // 0.5 ms … ~33 s.
    Histogram::new(exponential_buckets(0.0005, 2.0, 17))
}

/// Every metric the service keeps.
pub struct Metrics {
    registry: Registry,
    requests: Family<RequestLabels, Counter>,
    latency: Family<RouteLabels, Histogram, fn() -> Histogram>,
    stages: Family<StageLabels, Histogram, fn() -> Histogram>,
    queue_depth: Gauge,
    refine_queue_depth: Gauge,
    batch_size: Histogram,
    refine_steps: Histogram,
}

impl Default for Metrics {
    fn default() -> Self {
        Self::new()
    }
}

impl Metrics {
    /// Metrics at zero.
    pub fn new() -> Self {
        let mut registry = Registry::with_prefix("hrapr");
        let requests = Family::<RequestLabels, Counter>::default();
        registry.register(
            "requests",
            "HTTP requests answered, by route and status",
            requests.clone(),
        );
        let latency = Family::new_with_constructor(seconds_histogram as fn() -> Histogram);
        registry.register(
            "request_duration_seconds",
            "Time from a request's arrival to its answer, by route",
            latency.clone(),
        );
        let stages = Family::new_with_constructor(seconds_histogram as fn() -> Histogram);
        registry.register(
            "stage_duration_seconds",
            "Time of each stage: queue (waiting for a batch), decode, apr (E and the APR, per batch), score (per batch), refine_queue, refine (per query)",
            stages.clone(),
        );
        let queue_depth = Gauge::default();
        registry.register(
            "queue_depth",
            "Requests waiting for E and the APR",
            queue_depth.clone(),
        );
        let refine_queue_depth = Gauge::default();
        registry.register(
            "refine_queue_depth",
            "Requests waiting for refinement",
            refine_queue_depth.clone(),
        );
        let batch_size = Histogram::new([1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0]);
        registry.register(
            "batch_size",
            "Images per pass of E and the APR",
            batch_size.clone(),
        );
        let refine_steps = Histogram::new([0.0, 5.0, 10.0, 20.0, 30.0, 50.0, 100.0, 200.0]);
        registry.register(
            "refine_steps",
            "Refinement steps taken per refined query",
            refine_steps.clone(),
        );
        Metrics {
            registry,
            requests,
            latency,
            stages,
            queue_depth,
            refine_queue_depth,
            batch_size,
            refine_steps,
        }
    }

    /// Counts one answered request.
    pub fn request(&self, route: &str, status: u16, elapsed: Duration) {
        self.requests
            .get_or_create(&RequestLabels {
                route: route.into(),
                status: status.to_string(),
            })
            .inc();
        self.latency
            .get_or_create(&RouteLabels {
                route: route.into(),
            })
            .observe(elapsed.as_secs_f64());
    }

    /// Records one stage's time.
    pub fn stage(&self, stage: &str, elapsed: Duration) {
        self.stages
            .get_or_create(&StageLabels {
                stage: stage.into(),
            })
            .observe(elapsed.as_secs_f64());
    }

    /// Records a batch's size.
    pub fn batch(&self, size: usize) {
        self.batch_size.observe(size as f64);
    }

    /// Records a refinement's steps.
    pub fn refined(&self, steps: usize) {
        self.refine_steps.observe(steps as f64);
    }

    /// Sets the queues' depths.
    pub fn queues(&self, apr: usize, refine: usize) {
        self.queue_depth.set(apr as i64);
        self.refine_queue_depth.set(refine as i64);
    }

    /// The Prometheus text exposition of every metric.
    pub fn render(&self) -> String {
        let mut out = String::new();
        // Writing into a String cannot fail.
        let _ = prometheus_client::encoding::text::encode(&mut out, &self.registry);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_requests_by_route_and_status() {
        let m = Metrics::new();
        m.request("localize", 200, Duration::from_millis(3));
        m.request("localize", 200, Duration::from_millis(5));
        m.request("localize", 503, Duration::from_millis(1));
        m.queues(4, 1);
        let text = m.render();
        assert!(text.contains("hrapr_requests_total{route=\"localize\",status=\"200\"} 2"));
        assert!(text.contains("hrapr_requests_total{route=\"localize\",status=\"503\"} 1"));
        assert!(text.contains("hrapr_request_duration_seconds_count{route=\"localize\"} 3"));
        assert!(text.contains("hrapr_queue_depth 4"));
        assert!(text.contains("hrapr_refine_queue_depth 1"));
    }
}
