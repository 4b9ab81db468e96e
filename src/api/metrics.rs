//! Prometheus metrics: per-route request counters and latency histograms (recorded
//! by the [`track`] middleware, labelled with the *matched* route so ids do not
//! explode the label set), job counts by status (from the store), stream counters.
//! Rendered as Prometheus text format 0.0.4 by [`render`] for `GET /metrics`.

use std::collections::BTreeMap;
use std::fmt::Write;
use std::time::Instant;

use axum::extract::{MatchedPath, Request, State};
use axum::middleware::Next;
use axum::response::Response;
use parking_lot::Mutex;

use super::AppState;

const BUCKETS: [f64; 11] = [
    0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0,
];

#[derive(Default)]
struct Histogram {
    counts: [u64; BUCKETS.len()],
    sum: f64,
    count: u64,
}

/// Request metrics (thread-safe).
#[derive(Default)]
pub struct Metrics {
    requests: Mutex<BTreeMap<(String, String, u16), u64>>,
    latency: Mutex<BTreeMap<(String, String), Histogram>>,
}

impl Metrics {
    /// Records one finished request.
    pub fn record(&self, method: &str, route: &str, status: u16, seconds: f64) {
        *self
            .requests
            .lock()
            .entry((method.into(), route.into(), status))
            .or_insert(0) += 1;
        let mut lat = self.latency.lock();
        let h = lat.entry((method.into(), route.into())).or_default();
        for (i, b) in BUCKETS.iter().enumerate() {
            if seconds <= *b {
                h.counts[i] += 1;
            }
        }
        h.sum += seconds;
        h.count += 1;
    }

    /// Total requests recorded for a route (any method/status); for tests.
    pub fn request_count(&self, route: &str) -> u64 {
        self.requests
            .lock()
            .iter()
            .filter(|((_, r, _), _)| r == route)
            .map(|(_, n)| n)
            .sum()
    }
}

/// Middleware recording every request.
pub async fn track(State(state): State<AppState>, req: Request, next: Next) -> Response {
    let start = Instant::now();
    let method = req.method().to_string();
    let route = req
        .extensions()
        .get::<MatchedPath>()
        .map(|p| p.as_str().to_string())
        .unwrap_or_else(|| "unmatched".into());
    let resp = next.run(req).await;
    state.metrics.record(
        &method,
        &route,
        resp.status().as_u16(),
        start.elapsed().as_secs_f64(),
    );
    resp
}

fn esc(s: &str) -> String {
    s.replace('\\', "\\\\")
        .replace('"', "\\\"")
        .replace('\n', "\\n")
}

/// The Prometheus text for this state.
pub async fn render(state: &AppState) -> String {
    let mut out = String::new();
    out.push_str(
        "# HELP alpaca_http_requests_total HTTP requests by method, matched route and status.\n",
    );
    out.push_str("# TYPE alpaca_http_requests_total counter\n");
    for ((m, r, s), n) in state.metrics.requests.lock().iter() {
        let _ = writeln!(
            out,
            "alpaca_http_requests_total{{method=\"{}\",route=\"{}\",status=\"{s}\"}} {n}",
            esc(m),
            esc(r)
        );
    }
    out.push_str("# HELP alpaca_http_request_duration_seconds HTTP request latency.\n");
    out.push_str("# TYPE alpaca_http_request_duration_seconds histogram\n");
    for ((m, r), h) in state.metrics.latency.lock().iter() {
        let labels = format!("method=\"{}\",route=\"{}\"", esc(m), esc(r));
        for (i, b) in BUCKETS.iter().enumerate() {
            let _ = writeln!(
                out,
                "alpaca_http_request_duration_seconds_bucket{{{labels},le=\"{b}\"}} {}",
                h.counts[i]
            );
        }
        let _ = writeln!(
            out,
            "alpaca_http_request_duration_seconds_bucket{{{labels},le=\"+Inf\"}} {}",
            h.count
        );
        let _ = writeln!(
            out,
            "alpaca_http_request_duration_seconds_sum{{{labels}}} {}",
            h.sum
        );
        let _ = writeln!(
            out,
            "alpaca_http_request_duration_seconds_count{{{labels}}} {}",
            h.count
        );
    }
    out.push_str("# HELP alpaca_jobs Jobs in the store by status.\n# TYPE alpaca_jobs gauge\n");
    match state.store.job_counts().await {
        Ok(counts) => {
            for (s, n) in counts {
                let _ = writeln!(out, "alpaca_jobs{{status=\"{s}\"}} {n}");
            }
        }
        Err(e) => tracing::warn!(error = %e, "metrics: cannot count jobs"),
    }
    let _ = writeln!(
        out,
        "# HELP alpaca_jobs_active Jobs queued or running in this process.\n# TYPE alpaca_jobs_active gauge\nalpaca_jobs_active {}",
        state.jobs.active_count()
    );
    let st = state.hub.stats();
    for (name, help, kind, v) in [
        (
            "alpaca_stream_clients",
            "Connected websocket clients.",
            "gauge",
            st.clients,
        ),
        (
            "alpaca_stream_topics",
            "Topics with subscribers.",
            "gauge",
            st.topics,
        ),
        (
            "alpaca_stream_events_published_total",
            "Events published on the hub.",
            "counter",
            st.published,
        ),
        (
            "alpaca_stream_events_delivered_total",
            "Events queued to clients.",
            "counter",
            st.delivered,
        ),
        (
            "alpaca_stream_events_lagged_total",
            "Events skipped by slow clients.",
            "counter",
            st.lagged,
        ),
    ] {
        let _ = writeln!(
            out,
            "# HELP {name} {help}\n# TYPE {name} {kind}\n{name} {v}"
        );
    }
    out
}
