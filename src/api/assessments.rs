//! `POST /api/v1/apps/{app}/assessments` (pre-mission specific competency
//! assessment, report §4.7.1) and `GET /api/v1/apps/{app}/assessments/{id}`.
//!
//! A request names a scenario, the outcomes of interest with the user's competency
//! thresholds ([`OutcomeRequest`]) and a Monte-Carlo sample count. The samples are
//! closed-loop world-model forecasts (`forecaster: "pwm"`, the default; the model is
//! the one the forecasts resource loaded and shares) or episodes of the
//! application's own stochastic simulator (`"simulator"`, the ground-truth reference).
//! The answer is the [`crate::competency::Assessment`] (GOA per outcome, label,
//! probability of meeting the threshold with its finite-sample interval, expected
//! value with a bootstrap interval, plain-language statements that quote the sample
//! count), the link of a fan chart of the forecast (drawn by the forecasts resource,
//! kept in memory for its last 64 forecasts), and the stored record's `id`.
//! Forecasting runs on the blocking pool, never on the async executor.

use axum::extract::{Path, State};
use axum::http::StatusCode;
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::forecasts::ForecastService;
use super::{ApiError, AppState, Json};
use crate::app::{AppError, Application};
use crate::competency::forecasters::SimulatorForecaster;
use crate::competency::{
    AssessConfig, CompetencyError, Forecaster, History, OutcomeRequest, ProportionInterval, assess,
    resolve_requests,
};
use crate::pwm::{ForecastOptions, ModelKind};
use crate::store::{NewRecord, RecordKind};
use crate::traj::Scenario;

/// Most Monte-Carlo samples from the world models per assessment.
pub const MAX_PWM_SAMPLES: usize = 5000;
/// Most Monte-Carlo samples from the simulator per assessment (each is a whole episode).
pub const MAX_SIMULATOR_SAMPLES: usize = 500;

/// Routes of this resource (nested under `/api/v1`).
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(create_assessment))
        .routes(routes!(get_assessment))
}

impl From<CompetencyError> for ApiError {
    fn from(e: CompetencyError) -> Self {
        match e {
            CompetencyError::InvalidField { field, message } => {
                ApiError::invalid_field(field, message)
            }
            CompetencyError::Forecast(m) if m.contains("world model unavailable") => {
                ApiError::unavailable(m)
            }
            CompetencyError::Forecast(m) => ApiError::internal(format!("forecast failed: {m}")),
        }
    }
}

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

/// Body of `POST /apps/{app}/assessments`.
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

/// A world-model error as an API error (invalid field → 422, no model → 503).
pub(crate) fn pwm_error(e: crate::pwm::PwmError) -> ApiError {
    use crate::pwm::PwmError;
    match e {
        PwmError::Invalid(field, msg) => ApiError::invalid_field(field, msg),
        PwmError::Model(m) => ApiError::unavailable(format!("world model unavailable: {m}")),
        other => ApiError::internal(other),
    }
}

/// Prefixes a scenario error's field with `scenario.`.
pub(crate) fn scenario_error(e: AppError) -> ApiError {
    match e {
        AppError::InvalidField { field, message } => {
            ApiError::invalid_field(format!("scenario.{field}"), message)
        }
        other => other.into(),
    }
}

/// Checks the scenario against the path's application.
pub(crate) fn check_scenario(app: &dyn Application, scenario: &Scenario) -> Result<(), ApiError> {
    let id = &app.spec().app;
    if &scenario.app != id {
        return Err(ApiError::invalid_field(
            "scenario.app",
            format!("is `{}`, but this is the `{id}` application", scenario.app),
        ));
    }
    app.validate_scenario(scenario).map_err(scenario_error)
}

/// Checks a policy name against the application.
pub(crate) fn check_policy(app: &dyn Application, policy: &str) -> Result<(), ApiError> {
    app.agent(policy).map(|_| ()).map_err(|e| match e {
        AppError::InvalidField { message, .. } => ApiError::invalid_field("policy", message),
        other => other.into(),
    })
}

/// Pre-mission competency assessment of a scenario: GOA per outcome, labels,
/// statements with confidence intervals and the sample count, a fan-chart link.
#[utoipa::path(
    post,
    path = "/apps/{app}/assessments",
    tag = "assessments",
    params(("app" = String, Path, description = "Application id, e.g. `pusher`")),
    request_body = AssessmentRequest,
    responses(
        (status = 201, description = "The stored assessment: `id`, `assessment` (GOA, labels, statements, intervals), `fan_chart`", body = Object),
        (status = 404, description = "Unknown application", body = crate::error::ErrorBody),
        (status = 422, description = "Invalid field (named in `details.field`): unknown metric, thresholds out of order, wrong scenario, sample cap", body = crate::error::ErrorBody),
        (status = 503, description = "No trained world model", body = crate::error::ErrorBody)
    ),
    security(("bearer" = []))
)]
async fn create_assessment(
    State(st): State<AppState>,
    Path(app_id): Path<String>,
    Json(req): Json<AssessmentRequest>,
) -> Result<(StatusCode, Json<Value>), ApiError> {
    let app = crate::app::get(&app_id)?;
    let resolved = resolve_requests(&req.outcomes, &app.outcome_metrics())?;
    let samples = req.samples.unwrap_or(100);
    let cap = match req.forecaster {
        SampleSource::Pwm => MAX_PWM_SAMPLES,
        SampleSource::Simulator => MAX_SIMULATOR_SAMPLES,
    };
    if !(2..=cap).contains(&samples) {
        return Err(ApiError::invalid_field(
            "samples",
            format!(
                "must be between 2 and {cap} with the {:?} forecaster, got {samples}",
                req.forecaster
            )
            .to_lowercase(),
        ));
    }
    let cfg = AssessConfig {
        confidence: req.confidence.unwrap_or(0.9),
        interval: req.interval.unwrap_or_default(),
        ..AssessConfig::default()
    };
    cfg.validate()?;
    let policy = req.policy.clone().unwrap_or_else(|| "agent".into());
    let kind = req.kind.unwrap_or_default();
    let seed = req.seed.unwrap_or(0);
    let scenario = req.scenario;
    let source = req.forecaster;
    let service = st.ext.get_or_init(ForecastService::default);
    let spec = app.spec().clone();
    let (assessment, fan_id, model_version, seconds) = {
        let app = app.clone();
        let scenario = scenario.clone();
        let policy = policy.clone();
        let service = service.clone();
        crate::telemetry::spawn_blocking_with_span(move || -> Result<_, ApiError> {
            check_scenario(app.as_ref(), &scenario)?;
            check_policy(app.as_ref(), &policy)?;
            let t0 = std::time::Instant::now();
            match source {
                SampleSource::Pwm => {
                    let fc = service.shared_forecaster(app.clone(), scenario.stochastic)?;
                    let opts = ForecastOptions {
                        samples,
                        seed,
                        kind,
                        policy: (policy != "agent").then(|| policy.clone()),
                        ..ForecastOptions::default()
                    };
                    let (f, version) = {
                        let fc = fc.lock().unwrap_or_else(|p| p.into_inner());
                        let f = fc
                            .forecast_with(&scenario, None, &opts)
                            .map_err(pwm_error)?;
                        (f, fc.meta().version.clone())
                    };
                    let a = assess(&f.outcomes, &resolved, &cfg)?;
                    let fan = service.remember(&spec, &f);
                    Ok((a, Some(fan), Some(version), t0.elapsed().as_secs_f64()))
                }
                SampleSource::Simulator => {
                    let obs = app.initial_observation(&scenario).map_err(scenario_error)?;
                    let mut f = SimulatorForecaster::new(app.clone(), scenario.clone(), &policy);
                    let s = f.forecast(&History::new(obs.state, obs.task), samples)?;
                    let a = assess(&s.outcomes, &resolved, &cfg)?;
                    Ok((a, None, None, t0.elapsed().as_secs_f64()))
                }
            }
        })
        .await
        .map_err(ApiError::internal)??
    };
    let fan_chart = fan_id
        .as_ref()
        .map(|id| format!("/api/v1/apps/{app_id}/forecasts/{id}/image.svg"));
    let mut doc = json!({
        "kind": "pre_mission",
        "app": app_id,
        "scenario": scenario,
        "forecaster": source,
        "model": {"kind": kind, "version": model_version},
        "policy": policy,
        "samples": samples,
        "seed": seed,
        "seconds": seconds,
        "assessment": assessment,
        "statements": assessment.statements,
        "forecast_id": fan_id,
        "fan_chart": fan_chart,
    });
    let id = st
        .store
        .insert_record(RecordKind::Assessment, NewRecord::new(&app_id, &doc))
        .await?;
    if let Some(o) = doc.as_object_mut() {
        o.insert("id".into(), Value::String(id.clone()));
    }
    st.hub.publish(
        &format!("apps/{app_id}/assessments"),
        "assessment",
        json!({"id": id, "statements": doc["statements"]}),
    );
    Ok((StatusCode::CREATED, Json(doc)))
}

/// A stored pre-mission assessment (the document the POST answered, with `created_at`).
#[utoipa::path(
    get,
    path = "/apps/{app}/assessments/{id}",
    tag = "assessments",
    params(
        ("app" = String, Path, description = "Application id"),
        ("id" = String, Path, description = "Assessment id from the POST")
    ),
    responses(
        (status = 200, description = "The assessment", body = Object),
        (status = 404, description = "Unknown application or assessment", body = crate::error::ErrorBody)
    )
)]
async fn get_assessment(
    State(st): State<AppState>,
    Path((app_id, id)): Path<(String, String)>,
) -> Result<Json<Value>, ApiError> {
    crate::app::get(&app_id)?;
    let rec = st.store.get_record(RecordKind::Assessment, &id).await?;
    if rec.app != app_id {
        return Err(ApiError::not_found("assessment", &id));
    }
    let mut doc = rec.data;
    if let Some(o) = doc.as_object_mut() {
        o.insert("id".into(), Value::String(rec.id));
        o.insert("created_at".into(), Value::String(rec.created_at));
    }
    Ok(Json(doc))
}
