//! Response schemas of the documents a handler assembles as JSON (a stored record,
//! a report the CLI prints too) rather than serialising one Rust type.
//!
//! Each type here is the exact shape of what its handler answers — field for field,
//! the same names, the same optionality — and exists so the OpenAPI document
//! describes it (`responses(... body = RunStarted)`) instead of an untyped `Object`.
//! Nothing deserialises into them; they are checked against real answers by the
//! contract test (`scripts/contract.sh`: schemathesis' `response_schema_conformance`
//! on every operation it reaches) and by `tests/api/contract.rs`. Nested parts that
//! are open by design (a stored request echoed back, per-application parameters)
//! stay objects.

use std::collections::BTreeMap;

use serde::Serialize;
use utoipa::ToSchema;

use crate::competency::Assessment;
use crate::pwm::{MetricSummary, ModelKind, StepSummary};
use crate::traj::{Outcome, Scenario};

/// `POST /runs` (202): the stored run and its job.
#[derive(Serialize, ToSchema)]
pub struct RunStarted {
    /// Run id (`GET /runs/{id}`).
    pub id: String,
    /// The job that executes it (`GET /jobs/{id}`).
    pub job_id: String,
    /// Stream topic of its events (`runs/{id}`).
    pub topic: String,
    /// `/api/v1/runs/{id}`.
    pub url: String,
    /// Trajectory slots it will run.
    pub total: u64,
}

/// `POST /runs/{id}/resume` (202): the new job that continues the run.
#[derive(Serialize, ToSchema)]
pub struct RunResumed {
    /// Run id.
    pub id: String,
    /// The new job.
    pub job_id: String,
    /// Stream topic of its events (`runs/{id}`).
    pub topic: String,
}

/// `POST /runs/{id}/cancel` (202).
#[derive(Serialize, ToSchema)]
pub struct RunCancelled {
    /// Run id.
    pub id: String,
    /// Always `cancelled`.
    pub status: String,
}

/// A run as `GET /runs/{id}` answers it.
#[derive(Serialize, ToSchema)]
pub struct RunDocument {
    /// Run id.
    pub id: String,
    /// Application id.
    pub app: String,
    /// Run mode.
    pub mode: String,
    /// `queued`, `running`, `succeeded`, `cancelled`, `interrupted` or `failed`.
    pub status: String,
    /// The job that ran it last (`null` before it was started).
    pub job_id: Option<String>,
    /// The validated request as stored (with `total`).
    #[schema(value_type = Object)]
    pub params: serde_json::Value,
    /// Trajectory slots.
    #[schema(value_type = Option<u64>)]
    pub total: serde_json::Value,
    /// Slots predicted so far.
    pub predicted: u64,
    /// Slots simulated and labelled so far.
    pub done: u64,
    /// The final metrics once the run finished.
    #[schema(value_type = Option<Object>)]
    pub result: serde_json::Value,
    /// RFC 3339.
    pub created_at: String,
    /// RFC 3339.
    pub updated_at: String,
    /// Stream topic (`runs/{id}`).
    pub topic: String,
}

/// `GET /runs`: `{items, next_cursor}` (the shape every list route shares).
#[derive(Serialize, ToSchema)]
pub struct RunsPage {
    /// Runs, newest first.
    pub items: Vec<RunDocument>,
    /// The cursor of the next page (a run id); `null` on the last page.
    pub next_cursor: Option<String>,
}

/// One trajectory slot of a run.
#[derive(Serialize, ToSchema)]
pub struct RunItemDocument {
    /// Slot index.
    pub idx: i64,
    /// The condition it was sampled from (`null`: none).
    pub condition: Option<String>,
    /// The scenario it runs.
    pub scenario: Scenario,
    /// Stored trajectory once simulated.
    pub trajectory_id: Option<String>,
    /// The prediction made before the episode ran (`p_success`, `strategies`,
    /// `metrics`, `made_at`, …).
    #[schema(value_type = Object)]
    pub prediction: serde_json::Value,
    /// The observed outcome (`null` until simulated).
    #[schema(value_type = Option<Object>)]
    pub actual: serde_json::Value,
}

/// `GET /runs/{id}/trajectories`.
#[derive(Serialize, ToSchema)]
pub struct RunItemsPage {
    /// Slots in order.
    pub items: Vec<RunItemDocument>,
    /// Pass as `cursor` for the next page; `null` at the end.
    pub next_cursor: Option<String>,
}

/// `GET /runs/{id}/report`.
#[derive(Serialize, ToSchema)]
pub struct RunReport {
    /// Run id.
    pub run_id: String,
    /// Application id.
    pub app: String,
    /// Run mode.
    pub mode: String,
    /// Effective status.
    pub status: String,
    /// The Table 2 metrics recomputed from the stored slots.
    pub metrics: crate::vv::Report,
    /// Remarks on what could not be computed.
    pub notes: Vec<String>,
}

/// The world model behind an assessment.
#[derive(Serialize, ToSchema)]
pub struct AssessmentModel {
    /// Model family.
    pub kind: ModelKind,
    /// Version (`null` for `forecaster: "simulator"`).
    pub version: Option<String>,
}

/// A pre-mission assessment (`POST /apps/{app}/assessments`, 201; `GET …/{id}` adds
/// `created_at`).
#[derive(Serialize, ToSchema)]
pub struct AssessmentDocument {
    /// Record id (`GET /apps/{app}/assessments/{id}`).
    pub id: String,
    /// RFC 3339 (only on `GET`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub created_at: Option<String>,
    /// Always `pre_mission`.
    pub kind: String,
    /// Application id.
    pub app: String,
    /// The scenario assessed.
    pub scenario: Scenario,
    /// Where the samples came from.
    pub forecaster: crate::service::assess::SampleSource,
    /// The world model used.
    pub model: AssessmentModel,
    /// The agent's policy.
    pub policy: String,
    /// Monte-Carlo samples.
    pub samples: u64,
    /// Seed.
    pub seed: u64,
    /// Compute time, seconds.
    pub seconds: f64,
    /// GOA per outcome, labels, probabilities with intervals, statements.
    pub assessment: Assessment,
    /// The plain-language statements (as in `assessment`).
    pub statements: Vec<String>,
    /// The expectations the agent ran under.
    #[schema(value_type = Object)]
    pub expectations: serde_json::Value,
    /// Strategy outcomes, or why there are none.
    #[schema(value_type = Object)]
    pub strategy_outcomes: serde_json::Value,
    /// Id of the kept forecast (`null` for `forecaster: "simulator"`).
    pub forecast_id: Option<String>,
    /// Link of its fan chart (`null` for `forecaster: "simulator"`).
    pub fan_chart: Option<String>,
}

/// The samples of a forecast (with `trajectories: true`).
#[derive(Serialize, ToSchema)]
pub struct ForecastSamples {
    /// Predicted states `[N][T+1][S]`.
    pub states: Vec<Vec<Vec<f32>>>,
    /// The agent's actions `[N][T][A]`.
    pub actions: Vec<Vec<Vec<f32>>>,
    /// Ensemble member of each sample.
    pub members: Vec<u64>,
    /// Outcome of each sample.
    pub outcomes: Vec<Outcome>,
}

/// A forecast (`POST /apps/{app}/forecasts`, 201): the same JSON as `alpaca forecast`
/// with the `id` of its fan chart.
#[derive(Serialize, ToSchema)]
pub struct ForecastDocument {
    /// Fan chart id (`GET /apps/{app}/forecasts/{id}/image.svg`).
    pub id: String,
    /// Application id.
    pub app: String,
    /// World-model version.
    pub model_version: String,
    /// Model family.
    pub kind: ModelKind,
    /// Samples drawn.
    pub samples: u64,
    /// Control step of the first forecast state.
    pub start_step: u64,
    /// Steps forecast.
    pub horizon: u64,
    /// Probability of success (calibrated when a map applies).
    pub p_success: f64,
    /// Raw fraction of successful samples.
    pub p_success_raw: f64,
    /// The calibration map applied (`null`: raw).
    pub calibration: Option<String>,
    /// Probabilities of binary metrics and requested thresholds, by label.
    pub probabilities: BTreeMap<String, f64>,
    /// Distribution of each outcome metric.
    pub metrics: BTreeMap<String, MetricSummary>,
    /// Per-step statistics and the aleatoric/epistemic split.
    pub summary: StepSummary,
    /// The samples (only with `trajectories: true`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub trajectories: Option<ForecastSamples>,
}

/// `GET /apps/{app}/world-models`.
#[derive(Serialize, ToSchema)]
pub struct WorldModels {
    /// Application id.
    pub app: String,
    /// Metadata of the default stochastic model (`null`: none).
    #[schema(value_type = Option<Object>)]
    pub stochastic: serde_json::Value,
    /// Metadata of the default deterministic model (`null`: none).
    #[schema(value_type = Option<Object>)]
    pub deterministic: serde_json::Value,
    /// The version the database records as served, per variant (`stochastic`,
    /// `deterministic`: `{"version", "node", "installed_at", "pinned"}` or `null`
    /// when no install through the service was recorded): the last install on any
    /// node of the cluster; `pinned` is true where this node serves exactly that
    /// version (cluster roles `api` / `worker`).
    pub served: ServedVersions,
}

/// The recorded served versions of `GET /apps/{app}/world-models`.
#[derive(Serialize, ToSchema)]
pub struct ServedVersions {
    /// Stochastic variant (`null`: none recorded).
    #[schema(value_type = Option<Object>)]
    pub stochastic: serde_json::Value,
    /// Deterministic variant (`null`: none recorded).
    #[schema(value_type = Option<Object>)]
    pub deterministic: serde_json::Value,
}
