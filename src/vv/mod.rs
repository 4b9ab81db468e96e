//! V&V harness core (report §5.1, Table 2): the per-trajectory record a run stores
//! ([`item`]: the prediction made before the episode and the actual outcome), the
//! scenario samplers of the range and boundary modes ([`sampling`]: uniform,
//! Halton, and an adaptive cross-entropy-style sampler), the Table 2 metrics over
//! stored records ([`metrics`]: correctness, fidelity, reliability, coverage) and the
//! report ([`report`]: JSON and a self-contained HTML page with inline SVG).
//!
//! Application-agnostic: it reads scenarios, outcomes and strategy labels as data,
//! never names an application. The orchestration (jobs, store, world models) is
//! `service::runs`'.

pub mod cli;
pub mod item;
pub mod metrics;
pub mod report;
pub mod sampling;

pub use item::{Actual, Baseline, ItemRecord, MetricPrediction, Prediction, StrategyPrediction};
pub use metrics::{
    CoverageInput, Proportion, Report, Verdict, compute_report, proportion, verdict_of,
};
pub use sampling::{CrossEntropySampler, halton, halton_point, interest_score};
