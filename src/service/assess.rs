//! Pre-mission specific competency assessment (report §4.7.1): a scenario, the
//! outcomes of interest with the user's competency thresholds and a Monte-Carlo
//! sample count → GOA per outcome, labels, probabilities with finite-sample
//! intervals and plain-language statements ([`crate::competency::Assessment`]).
//!
//! The samples are closed-loop world-model forecasts (`pwm`, the default; the model
//! comes from the [`ModelRegistry`]) or episodes of the application's stochastic
//! simulator (`simulator`, the ground-truth reference). One code path for
//! `POST /apps/{app}/assessments` and `alpaca assess`.

use std::sync::Arc;

use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use super::{ModelRegistry, ServiceError, Services};
use crate::app::Application;
use crate::competency::forecasters::SimulatorForecaster;
use crate::competency::{
    AssessConfig, Assessment, Forecaster, History, OutcomeRequest, ProportionInterval,
    ResolvedOutcome, assess as goa_assess, resolve_requests,
};
use crate::pwm::{Forecast, ForecastOptions, ModelKind};
use crate::store::{NewRecord, RecordKind};
use crate::traj::Scenario;

/// Most Monte-Carlo samples from the world models per assessment.
pub const MAX_PWM_SAMPLES: usize = 5000;
/// Most Monte-Carlo samples from the simulator per assessment (each is a whole episode).
pub const MAX_SIMULATOR_SAMPLES: usize = 500;

/// Where the Monte-Carlo samples come from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum SampleSource {
    /// Closed-loop forecasts of the probabilistic world models (default).
    #[default]
    Pwm,
    /// Episodes of the application's stochastic simulator with the policy (ground truth).
    Simulator,
}

/// Body of `POST /apps/{app}/assessments` (`alpaca assess` fills the same fields).
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct AssessmentRequest {
    /// The scenario to assess (`scenario.app` must be the path's application).
    pub scenario: Scenario,
    /// Outcomes of interest with the user's competency thresholds, e.g.
    /// `[{"metric":"success"},{"metric":"time_to_goal","threshold":15}]`.
    pub outcomes: Vec<OutcomeRequest>,
    /// Monte-Carlo samples (default 100; 2..=5000 from the world models, 2..=500 from the simulator).
    #[serde(default)]
    pub samples: Option<usize>,
    /// Confidence level of every interval (default 0.9).
    #[serde(default)]
    pub confidence: Option<f64>,
    /// Interval for probabilities (`wilson`, default, or `clopper_pearson`).
    #[serde(default)]
    pub interval: Option<ProportionInterval>,
    /// Source of the samples (default `pwm`).
    #[serde(default)]
    pub forecaster: SampleSource,
    /// World-model family with `pwm` (`vae`, default, `ensemble`, `baseline`).
    #[serde(default)]
    pub kind: Option<ModelKind>,
    /// Seed of the forecast (default 0): the same request gives the same answer.
    #[serde(default)]
    pub seed: Option<u64>,
    /// The policy in the loop (default `agent`, the application's trained agent).
    #[serde(default)]
    pub policy: Option<String>,
}

/// A validated assessment.
pub struct AssessPlan {
    /// The application.
    pub app: Arc<dyn Application>,
    /// The scenario (checked against the application).
    pub scenario: Scenario,
    /// The outcomes, resolved against the application's metrics.
    pub requests: Vec<ResolvedOutcome>,
    /// Monte-Carlo samples.
    pub samples: usize,
    /// Interval settings.
    pub cfg: AssessConfig,
    /// Sample source.
    pub source: SampleSource,
    /// World-model family (with `pwm`).
    pub kind: ModelKind,
    /// Forecast seed.
    pub seed: u64,
    /// The policy in the loop.
    pub policy: String,
}

/// Checks a scenario against the application: `scenario.app` must match, and the
/// application's own checks apply (errors name `scenario.…`).
pub fn check_scenario(app: &dyn Application, scenario: &Scenario) -> Result<(), ServiceError> {
    let id = &app.spec().app;
    if &scenario.app != id {
        return Err(ServiceError::field(
            "scenario.app",
            format!("is `{}`, but this is the `{id}` application", scenario.app),
        ));
    }
    app.validate_scenario(scenario)
        .map_err(|e| ServiceError::from(e).prefixed("scenario."))
}

impl AssessmentRequest {
    /// Validates the request against `app` (blocking: it may load the agent).
    #[tracing::instrument(skip_all, fields(app = %app.spec().app))]
    pub fn plan(self, app: Arc<dyn Application>) -> Result<AssessPlan, ServiceError> {
        let requests = resolve_requests(&self.outcomes, &app.outcome_metrics())?;
        let samples = self.samples.unwrap_or(100);
        let cap = match self.forecaster {
            SampleSource::Pwm => MAX_PWM_SAMPLES,
            SampleSource::Simulator => MAX_SIMULATOR_SAMPLES,
        };
        if !(2..=cap).contains(&samples) {
            return Err(ServiceError::field(
                "samples",
                format!(
                    "must be between 2 and {cap} with the {:?} forecaster, got {samples}",
                    self.forecaster
                )
                .to_lowercase(),
            ));
        }
        let cfg = AssessConfig {
            confidence: self.confidence.unwrap_or(0.9),
            interval: self.interval.unwrap_or_default(),
            ..AssessConfig::default()
        };
        cfg.validate()?;
        let policy = self.policy.unwrap_or_else(|| "agent".into());
        check_scenario(app.as_ref(), &self.scenario)?;
        super::episodes::check_policy(app.as_ref(), &policy)?;
        Ok(AssessPlan {
            app,
            scenario: self.scenario,
            requests,
            samples,
            cfg,
            source: self.forecaster,
            kind: self.kind.unwrap_or_default(),
            seed: self.seed.unwrap_or(0),
            policy,
        })
    }
}

/// An assessment with what produced it.
pub struct AssessOutcome {
    /// The assessment.
    pub assessment: Assessment,
    /// The world-model forecast behind it (`pwm` only; for fan charts).
    pub forecast: Option<Forecast>,
    /// Version of the world model used (`pwm` only).
    pub model_version: Option<String>,
    /// Compute time, seconds.
    pub seconds: f64,
}

/// Runs the assessment. Blocking (libtorch or the simulator): call it off the executor.
#[tracing::instrument(skip_all, fields(app = %plan.app.spec().app, samples = plan.samples))]
pub fn assess(models: &ModelRegistry, plan: &AssessPlan) -> Result<AssessOutcome, ServiceError> {
    let t0 = std::time::Instant::now();
    match plan.source {
        SampleSource::Pwm => {
            let fc = models.forecaster(plan.app.clone(), plan.scenario.stochastic)?;
            let opts = ForecastOptions {
                samples: plan.samples,
                seed: plan.seed,
                kind: plan.kind,
                policy: (plan.policy != "agent").then(|| plan.policy.clone()),
                ..ForecastOptions::default()
            };
            let (f, version) = {
                let fc = fc.lock();
                let f = fc.forecast_with(&plan.scenario, None, &opts)?;
                (f, fc.meta().version.clone())
            };
            let assessment = goa_assess(&f.outcomes, &plan.requests, &plan.cfg)?;
            Ok(AssessOutcome {
                assessment,
                forecast: Some(f),
                model_version: Some(version),
                seconds: t0.elapsed().as_secs_f64(),
            })
        }
        SampleSource::Simulator => {
            let obs = plan
                .app
                .initial_observation(&plan.scenario)
                .map_err(|e| ServiceError::from(e).prefixed("scenario."))?;
            let mut f =
                SimulatorForecaster::new(plan.app.clone(), plan.scenario.clone(), &plan.policy);
            let s = f.forecast(&History::new(obs.state, obs.task), plan.samples)?;
            let assessment = goa_assess(&s.outcomes, &plan.requests, &plan.cfg)?;
            Ok(AssessOutcome {
                assessment,
                forecast: None,
                model_version: None,
                seconds: t0.elapsed().as_secs_f64(),
            })
        }
    }
}

/// The stored document of a pre-mission assessment (what `GET …/assessments/{id}`
/// answers, without `id` and `created_at`). `forecast_id`/`fan_chart` name the
/// front end's fan-chart picture, when it keeps one.
pub fn document(
    plan: &AssessPlan,
    out: &AssessOutcome,
    forecast_id: Option<&str>,
    fan_chart: Option<&str>,
) -> Value {
    json!({
        "kind": "pre_mission",
        "app": plan.app.spec().app,
        "scenario": plan.scenario,
        "forecaster": plan.source,
        "model": {"kind": plan.kind, "version": out.model_version},
        "policy": plan.policy,
        "samples": plan.samples,
        "seed": plan.seed,
        "seconds": out.seconds,
        "assessment": out.assessment,
        "statements": out.assessment.statements,
        "forecast_id": forecast_id,
        "fan_chart": fan_chart,
    })
}

/// Stores an assessment document and announces it on `apps/{app}/assessments`
/// (`{"id", "statements"}`); returns the record id.
#[tracing::instrument(skip(services, doc))]
pub async fn record(services: &Services, app: &str, doc: &Value) -> Result<String, ServiceError> {
    let id = services
        .store
        .insert_record(RecordKind::Assessment, NewRecord::new(app, doc))
        .await?;
    services.hub.publish(
        &format!("apps/{app}/assessments"),
        "assessment",
        json!({"id": id, "statements": doc["statements"]}),
    );
    Ok(id)
}
