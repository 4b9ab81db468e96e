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
use crate::competency::{
    AssessConfig, Assessment, OutcomeRequest, ProportionInterval, ResolvedOutcome,
    assess as goa_assess, resolve_requests,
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
    /// The operator's expectations (`min_speed`, `maintain_strategy`, `weight`): the
    /// forecast runs the agent under them, as the mission will be flown.
    #[serde(default)]
    pub expectations: Option<super::runs::ExpectationsBody>,
    /// Add strategy outcomes (default true when a strategy model is available): the
    /// samples labelled by the strategy classifier, per category the probability of
    /// each strategy with its interval and a sentence, and success conditioned on it.
    #[serde(default)]
    pub strategies: Option<bool>,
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
    /// The operator's expectations (checked against the strategy model in [`assess`]).
    pub expectations: super::runs::ExpectationsBody,
    /// Strategy outcomes asked for (`None`: when a strategy model is available).
    pub strategies: Option<bool>,
    /// The strategy model to label samples with (`None`: the application's
    /// `strategy.json` in the models directory, when there is one).
    pub strategy_model: Option<Arc<crate::strategy::StrategyModel>>,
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
            expectations: self.expectations.unwrap_or_default(),
            strategies: self.strategies,
            strategy_model: None,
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
    /// Strategy outcomes (see [`AssessmentRequest::strategies`]), or why there are none.
    pub strategy_outcomes: Value,
    /// The expectations the forecast ran the agent under.
    pub expectations: Value,
}

/// Runs the assessment under the plan's expectations, with strategy outcomes when
/// a strategy model is available. Blocking (libtorch or the simulator): call it
/// off the executor.
#[tracing::instrument(skip_all, fields(app = %plan.app.spec().app, samples = plan.samples))]
pub fn assess(models: &ModelRegistry, plan: &AssessPlan) -> Result<AssessOutcome, ServiceError> {
    let t0 = std::time::Instant::now();
    let app_id = plan.app.spec().app.clone();
    let strategy = match &plan.strategy_model {
        Some(m) => Some(m.clone()),
        None if plan.strategies != Some(false) || plan.expectations.maintain_strategy.is_some() => {
            super::strategy_models::from_file(models, &app_id)?.map(Arc::new)
        }
        None => None,
    };
    plan.expectations
        .validate(strategy.as_deref(), "expectations")?;
    if plan.expectations.maintain_strategy.as_deref() == Some("predicted") {
        return Err(ServiceError::field(
            "expectations.maintain_strategy",
            "`predicted` is for V&V runs; name the strategy to maintain",
        ));
    }
    if plan.strategies == Some(true) && strategy.is_none() {
        return Err(ServiceError::field(
            "strategies",
            format!("no strategy model is available for `{app_id}`"),
        ));
    }
    let mut expect = crate::app::Expectations {
        min_speed: plan.expectations.min_speed,
        weight: plan.expectations.weight,
        ..Default::default()
    };
    if let (Some(s), Some(m)) = (&plan.expectations.maintain_strategy, strategy.as_deref()) {
        let task = plan
            .app
            .initial_observation(&plan.scenario)
            .map_err(|e| ServiceError::from(e).prefixed("scenario."))?
            .task;
        expect.strategy_score = Some(
            crate::strategy::maintain::state_score(m, plan.app.clone(), &plan.scenario, s, task)
                .map_err(|e| ServiceError::Internal(e.to_string()))?,
        );
        expect.strategy = Some(s.clone());
    }
    let expectations = json!({
        "min_speed": expect.min_speed,
        "maintain_strategy": expect.strategy,
        "weight": expect.weight,
    });
    let (outcomes, trajs, forecast, version) = match plan.source {
        SampleSource::Pwm => {
            let fc = models.forecaster(plan.app.clone(), plan.scenario.stochastic)?;
            let opts = ForecastOptions {
                samples: plan.samples,
                seed: plan.seed,
                kind: plan.kind,
                policy: (plan.policy != "agent").then(|| plan.policy.clone()),
                expectations: (!expect.is_empty()).then(|| expect.clone()),
                ..ForecastOptions::default()
            };
            let (f, version) = {
                let fc = fc.lock();
                let f = fc.forecast_with(&plan.scenario, None, &opts)?;
                (f, fc.meta().version.clone())
            };
            let trajs = if strategy.is_some() {
                super::runs::forecast_trajectories(&plan.scenario, &plan.policy, &f)
            } else {
                Vec::new()
            };
            (f.outcomes.clone(), trajs, Some(f), Some(version))
        }
        SampleSource::Simulator => {
            plan.app
                .initial_observation(&plan.scenario)
                .map_err(|e| ServiceError::from(e).prefixed("scenario."))?;
            // The stochastic simulator's episodes with the seeds of
            // `SimulatorForecaster`'s first call, kept whole for labelling.
            let reqs: Vec<crate::app::EpisodeRequest> = (0..plan.samples as u64)
                .map(|k| {
                    let mut s = plan.scenario.clone();
                    s.stochastic = true;
                    s.seed = crate::competency::forecasters::sample_seed(plan.scenario.seed, 1, k);
                    crate::app::EpisodeRequest {
                        scenario: s,
                        policy: plan.policy.clone(),
                        expectations: expect.clone(),
                    }
                })
                .collect();
            let trajs: Vec<crate::traj::Trajectory> =
                crate::app::run_episodes_parallel(plan.app.as_ref(), &reqs)
                    .into_iter()
                    .collect::<Result<_, _>>()?;
            (
                trajs.iter().map(|t| t.outcome.clone()).collect(),
                trajs,
                None,
                None,
            )
        }
    };
    let assessment = goa_assess(&outcomes, &plan.requests, &plan.cfg)?;
    let strategy_outcomes = match strategy.as_deref() {
        Some(m) if plan.strategies != Some(false) => strategy_outcomes(m, plan, &trajs)?,
        _ if plan.strategies == Some(false) => json!({"note": "not asked for"}),
        _ => {
            json!({"note": format!("no strategy model for `{app_id}` (no competency model, no strategy.json): no strategy outcomes")})
        }
    };
    Ok(AssessOutcome {
        assessment,
        forecast,
        model_version: version,
        seconds: t0.elapsed().as_secs_f64(),
        strategy_outcomes,
        expectations,
    })
}

/// Strategy outcomes of labelled samples (report §4.7.1): per category, each
/// strategy's probability with its interval and sentence, and success given it.
pub fn strategy_outcomes(
    model: &crate::strategy::StrategyModel,
    plan: &AssessPlan,
    samples: &[crate::traj::Trajectory],
) -> Result<Value, ServiceError> {
    labelled_strategy_outcomes(
        model,
        plan.app.as_ref(),
        samples,
        plan.cfg.confidence,
        plan.cfg.interval,
    )
}

/// [`strategy_outcomes`] for any application, confidence and interval kind (live
/// sessions label each re-assessment's forecast samples with it).
pub fn labelled_strategy_outcomes(
    model: &crate::strategy::StrategyModel,
    app: &dyn crate::app::Application,
    samples: &[crate::traj::Trajectory],
    conf: f64,
    kind: crate::competency::ProportionInterval,
) -> Result<Value, ServiceError> {
    use crate::competency::stats::proportion_ci;
    let labels = model
        .label(app, samples)
        .map_err(|e| ServiceError::Internal(format!("labelling the samples: {e}")))?;
    let n = labels.len();
    let pc = |v: f64| (v * 100.0).round();
    let mut cats = Vec::new();
    for c in model.categories.iter().filter(|c| !c.strategies.is_empty()) {
        let mut rows = Vec::new();
        for s in &c.strategies {
            let members: Vec<usize> = labels
                .iter()
                .filter(|l| l.labels.get(&c.id) == Some(&s.id))
                .map(|l| l.index)
                .collect();
            let k = members.len();
            let [lo, hi] = proportion_ci(k, n.max(1), conf, kind);
            let p = k as f64 / n.max(1) as f64;
            let ks = members
                .iter()
                .filter(|&&i| samples[i].outcome.success)
                .count();
            let success = if k > 0 {
                let [slo, shi] = proportion_ci(ks, k, conf, kind);
                json!({"p": ks as f64 / k as f64, "lo": slo, "hi": shi, "n": k})
            } else {
                Value::Null
            };
            let mut metrics = serde_json::Map::new();
            for m in app.outcome_metrics().iter().filter(|m| !m.binary) {
                let v: Vec<f64> = members
                    .iter()
                    .filter_map(|&i| samples[i].outcome.metrics.get(&m.name).copied())
                    .filter(|x| x.is_finite())
                    .collect();
                if !v.is_empty() {
                    metrics.insert(
                        m.name.clone(),
                        json!(v.iter().sum::<f64>() / v.len() as f64),
                    );
                }
            }
            rows.push(json!({
                "strategy": s.id,
                "english": s.english,
                "p": p, "lo": lo, "hi": hi, "n": n,
                "statement": format!(
                    "{}% confident that the agent follows strategy {} of category {} — {} ({}% CI {}–{}%, n={n})",
                    pc(p), s.id, c.id, s.english, pc(conf), pc(lo), pc(hi)
                ),
                "success_given_strategy": success,
                "metrics_given_strategy": metrics,
            }));
        }
        cats.push(json!({"category": c.id, "features": c.features, "strategies": rows}));
    }
    Ok(json!({"samples": n, "categories": cats}))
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
        "expectations": out.expectations,
        "strategy_outcomes": out.strategy_outcomes,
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
