//! V&V runs (report §5.1): a [`RunRequest`] (body of `POST /runs`, or what `alpaca
//! vv run` builds from its flags) is validated whole into a [`RunPlan`] before
//! anything is stored (a run never half-starts), then executed as a job:
//!
//! for each trajectory slot, **before** its episode runs, the specific assessment of
//! its scenario ([`predict`]: success probability, strategy probabilities, metric
//! intervals, under the expectations) is stored with its `made_at`; then the
//! episode runs with the expectations fed to the agent (the reliability mechanism),
//! the trajectory is stored linked to the run, its actual strategy is labelled by
//! the strategy classifier, and the comparison is stored; one `trajectory` event per
//! finished slot and running `metrics` every N on `runs/{id}`. [`predict`] takes the
//! plan and the scenario only: it cannot read the outcome it predicts.
//!
//! Modes: `condition` (N per named condition, or per parameter-constraint
//! condition), `replication` (a full or partial scenario, or a stored trajectory's,
//! K times; K noise seeds in the stochastic variant), `range` (uniform or Halton
//! inside per-parameter ranges), `boundary` (adaptive cross-entropy-style batches
//! towards the least confident / most wrong predictions, `vv::sampling`).
//!
//! A run interrupted (restart, crash) resumes from what it stored: slots with an
//! actual outcome are skipped, a slot with only a prediction keeps that prediction
//! (it was made before the episode) and is simulated, the rest are predicted and
//! run; the scenarios are re-derived from the stored request (seeded), the boundary
//! batches from the stored outcomes of earlier batches.

use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use super::episodes::{EpisodePlan, check_policy, resolve_range, sample_scenarios};
use super::strategy_models::{self, Resolved};
use super::{ModelRegistry, ServiceError, Services};
use crate::app::{Application, EpisodeRequest, Expectations, Scenario, ScenarioRange, Trajectory};
use crate::competency::forecasters::sample_seed;
use crate::config::RunSettings;
use crate::contract::Outcome;
use crate::hub::StreamHub;
use crate::pwm::{CalibrationMap, ForecastOptions, ModelKind};
use crate::store::{RunItem, Store};
use crate::strategy::StrategyModel;
use crate::traj::Interval;
use crate::vv::{
    Actual, Baseline, CoverageInput, CrossEntropySampler, ItemRecord, MetricPrediction, Prediction,
    Report, StrategyPrediction, compute_report, halton_point, interest_score,
};

/// Slots predicted, then simulated together.
const CHUNK: usize = 8;

fn agent() -> String {
    "agent".into()
}

/// The run's harness mode.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// N trajectories per named (or constraint-given) condition.
    Condition,
    /// One scenario replicated K times.
    Replication,
    /// Scenarios sampled inside per-parameter ranges.
    Range,
    /// Adaptive sampling towards uncertain / wrong predictions.
    Boundary,
}

/// How the range mode draws its scenarios.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Sampling {
    /// Independent uniform draws (the application's sampler).
    #[default]
    Uniform,
    /// The Halton low-discrepancy sequence over the ranged parameters.
    Halton,
}

/// Where the prediction's Monte-Carlo samples come from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum PredictionSource {
    /// Closed-loop world-model forecasts (default).
    #[default]
    Pwm,
    /// Episodes of the stochastic simulator with other noise seeds than the run's.
    Simulator,
}

/// The operator's expectations of a run or an assessment.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ExpectationsBody {
    /// Minimum speed the agent should keep (m/s); met when the outcome metric
    /// `min_speed` is at least this.
    #[serde(default)]
    pub min_speed: Option<f32>,
    /// A strategy id (`c1.s2`) the agent should maintain, or `predicted` (the
    /// strategy the model predicts for the scenario, in `category`).
    #[serde(default)]
    pub maintain_strategy: Option<String>,
    /// Category of `predicted` (default: the first category with strategies).
    #[serde(default)]
    pub category: Option<String>,
    /// Weight of the expectation terms in the agent's planner (default 1).
    #[serde(default)]
    pub weight: Option<f32>,
}

impl ExpectationsBody {
    /// True when nothing is expected.
    pub fn is_empty(&self) -> bool {
        self.min_speed.is_none() && self.maintain_strategy.is_none()
    }

    /// Checks the values against the strategy model (`prefix` names the field).
    pub fn validate(
        &self,
        strategy: Option<&StrategyModel>,
        prefix: &str,
    ) -> Result<(), ServiceError> {
        let e = Expectations {
            min_speed: self.min_speed,
            weight: self.weight,
            ..Default::default()
        };
        e.validate()
            .map_err(|e| ServiceError::from(e).renamed_prefix(prefix))?;
        if let Some(s) = &self.maintain_strategy {
            let Some(m) = strategy else {
                return Err(ServiceError::field(
                    format!("{prefix}.maintain_strategy"),
                    "no strategy model is available for this application",
                ));
            };
            if s != "predicted" && crate::strategy::maintain::category_of(m, s).is_none() {
                let known: Vec<&str> = m
                    .categories
                    .iter()
                    .flat_map(|c| c.strategies.iter().map(|s| s.id.as_str()))
                    .collect();
                return Err(ServiceError::field(
                    format!("{prefix}.maintain_strategy"),
                    format!(
                        "unknown strategy `{s}` (known: predicted, {})",
                        known.join(", ")
                    ),
                ));
            }
            if let Some(c) = &self.category
                && !m
                    .categories
                    .iter()
                    .any(|k| &k.id == c && !k.strategies.is_empty())
            {
                return Err(ServiceError::field(
                    format!("{prefix}.category"),
                    format!("unknown strategy category `{c}`"),
                ));
            }
        }
        Ok(())
    }
}

trait RenamePrefix {
    fn renamed_prefix(self, prefix: &str) -> Self;
}

impl RenamePrefix for ServiceError {
    /// `expectations.x` → `<prefix>.x`.
    fn renamed_prefix(self, prefix: &str) -> Self {
        match self {
            ServiceError::InvalidField { path, reason } => {
                ServiceError::field(path.replacen("expectations", prefix, 1), reason)
            }
            other => other,
        }
    }
}

/// Settings of the per-trajectory prediction.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct AssessOptions {
    /// Monte-Carlo samples per prediction (default 30, 2..=1000).
    #[serde(default)]
    pub samples: Option<usize>,
    /// `pwm` (default) or `simulator`.
    #[serde(default)]
    pub forecaster: PredictionSource,
    /// World-model family with `pwm` (`vae` default, `ensemble`, `baseline`).
    #[serde(default)]
    pub kind: Option<ModelKind>,
    /// Outcome metrics to predict intervals of (default: every non-binary metric).
    #[serde(default)]
    pub outcomes: Option<Vec<String>>,
}

/// A replication target: a full or partial scenario (missing parameters sampled).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PartialScenario {
    /// Parameter values; the others are sampled from the default range.
    pub params: BTreeMap<String, f64>,
    /// Seed of the full scenario (default: drawn from the run's seed).
    #[serde(default)]
    pub seed: Option<u64>,
}

/// Body of `POST /runs` (and what `alpaca vv run` fills from its flags).
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct RunRequest {
    /// Application id.
    pub app: String,
    /// `condition`, `replication`, `range` or `boundary`.
    pub mode: String,
    /// The agent/policy under test (default `agent`).
    #[serde(default = "agent")]
    pub policy: String,
    /// Trajectories: per condition (condition), replications K (replication), in
    /// all (range, boundary). Default 10.
    #[serde(default)]
    pub episodes: Option<i64>,
    /// Seed of the scenario sampling.
    #[serde(default)]
    pub seed: u64,
    /// Stochastic variant of the simulator.
    #[serde(default)]
    pub stochastic: bool,
    /// Condition mode: named conditions of the application (default: every one).
    #[serde(default)]
    pub conditions: Option<Vec<String>>,
    /// Condition mode: conditions given as parameter constraints, by name.
    #[serde(default)]
    pub constraints: Option<BTreeMap<String, ScenarioRange>>,
    /// Range / boundary mode: per-parameter min/max (overlaid on the default range;
    /// boundary: the parameters searched, default every parameter).
    #[serde(default)]
    pub range: Option<ScenarioRange>,
    /// Range mode: `uniform` (default) or `halton`.
    #[serde(default)]
    pub sampling: Sampling,
    /// Replication: a full or partial scenario.
    #[serde(default)]
    pub scenario: Option<PartialScenario>,
    /// Replication: the id of a stored trajectory whose scenario to replicate.
    #[serde(default)]
    pub trajectory_id: Option<String>,
    /// Boundary: trajectories per adaptive batch (default 10).
    #[serde(default)]
    pub batch: Option<usize>,
    /// Competency model id (default: the latest stored for the application; else
    /// the strategy model file; else none).
    #[serde(default)]
    pub competency_model: Option<String>,
    /// Operator expectations given to the agent (and the predictions).
    #[serde(default)]
    pub expectations: Option<ExpectationsBody>,
    /// Also fly every scenario without the expectations (reliability baseline).
    #[serde(default)]
    pub baseline: bool,
    /// Prediction settings.
    #[serde(default)]
    pub assess: Option<AssessOptions>,
    /// Running metrics every this many trajectories (default 10).
    #[serde(default)]
    pub metrics_every: Option<usize>,
}

/// One planned slot (non-boundary modes).
#[derive(Clone, Debug)]
pub struct Slot {
    /// Its condition, if any.
    pub condition: Option<String>,
    /// Its scenario.
    pub scenario: Scenario,
}

/// The boundary mode's search.
#[derive(Clone, Debug)]
pub struct BoundaryPlan {
    /// Trajectories in all.
    pub total: usize,
    /// Per batch.
    pub batch: usize,
    /// The searched parameters and their intervals.
    pub params: Vec<(String, Interval)>,
    /// The whole range (others sampled inside it).
    pub range: ScenarioRange,
}

/// A validated run.
#[derive(Clone)]
pub struct RunPlan {
    /// The application.
    pub app: Arc<dyn Application>,
    /// The request as given (stored; a resume re-plans from it).
    pub request: RunRequest,
    /// The mode.
    pub mode: Mode,
    /// Slots (non-boundary modes).
    pub slots: Vec<Slot>,
    /// The boundary search.
    pub boundary: Option<BoundaryPlan>,
    /// Expectations.
    pub expectations: ExpectationsBody,
    /// Samples per prediction.
    pub samples: usize,
    /// Prediction source.
    pub source: PredictionSource,
    /// World-model family.
    pub kind: ModelKind,
    /// Metrics predicted.
    pub metrics: Vec<String>,
    /// Strategy model and statements.
    pub models: Resolved,
    /// Running metrics cadence.
    pub metrics_every: usize,
}

impl RunPlan {
    /// Trajectory slots in all.
    pub fn total(&self) -> usize {
        self.boundary.as_ref().map_or(self.slots.len(), |b| b.total)
    }
}

fn parse_mode(s: &str) -> Result<Mode, ServiceError> {
    match s {
        "condition" => Ok(Mode::Condition),
        "replication" => Ok(Mode::Replication),
        "range" => Ok(Mode::Range),
        "boundary" => Ok(Mode::Boundary),
        other => Err(ServiceError::field(
            "mode",
            format!("unknown mode `{other}` (known: condition, replication, range, boundary)"),
        )),
    }
}

fn count(
    v: Option<i64>,
    field: &str,
    default: i64,
    caps: &RunSettings,
) -> Result<usize, ServiceError> {
    let n = v.unwrap_or(default);
    let max = caps.max_per_request;
    if !(1..=max).contains(&n) {
        return Err(ServiceError::field(
            field,
            format!("must be between 1 and {max}, got {n} (settings key runs.max_per_request)"),
        ));
    }
    Ok(n as usize)
}

/// Caps that refuse nothing: re-planning a run that was accepted when it started.
fn no_caps() -> RunSettings {
    RunSettings {
        max_trajectories: i64::MAX,
        max_per_request: i64::MAX,
        max_prediction_samples: usize::MAX,
    }
}

/// Checks a range's intervals: finite, non-empty (min < max), named parameters of
/// the application; `field` prefixes the paths.
fn check_range(
    app: &dyn Application,
    range: &ScenarioRange,
    field: &str,
) -> Result<(), ServiceError> {
    let def = app.default_range();
    for (k, iv) in &range.params {
        let path = format!("{field}.params.{k}");
        let Some(d) = def.params.get(k) else {
            let known: Vec<&str> = def.params.keys().map(String::as_str).collect();
            return Err(ServiceError::field(
                path,
                format!("unknown parameter (known: {})", known.join(", ")),
            ));
        };
        if !(iv.min.is_finite() && iv.max.is_finite()) {
            return Err(ServiceError::field(path, "min and max must be finite"));
        }
        if iv.min >= iv.max {
            return Err(ServiceError::field(
                path,
                format!(
                    "empty or inverted interval [{}, {}] (min must be below max)",
                    iv.min, iv.max
                ),
            ));
        }
        if iv.min < d.min - 1e-9 || iv.max > d.max + 1e-9 {
            return Err(ServiceError::field(
                path,
                format!(
                    "[{}, {}] is outside the application's [{}, {}]",
                    iv.min, iv.max, d.min, d.max
                ),
            ));
        }
    }
    Ok(())
}

fn point_range(params: &[(String, Interval)], point: &[f64]) -> ScenarioRange {
    ScenarioRange {
        params: params
            .iter()
            .zip(point)
            .map(|((k, iv), u)| {
                let v = iv.min + (iv.max - iv.min) * u;
                (k.clone(), Interval { min: v, max: v })
            })
            .collect(),
    }
}

/// A scenario at a unit-cube point of `params` (others sampled in `range`);
/// tries the next points of `next` when the application rejects one.
fn scenario_at(
    app: &dyn Application,
    rng: &mut ChaCha8Rng,
    range: &ScenarioRange,
    params: &[(String, Interval)],
    mut next: impl FnMut(&mut ChaCha8Rng) -> Vec<f64>,
    stochastic: bool,
) -> Result<Scenario, ServiceError> {
    let mut last = None;
    for _ in 0..50 {
        let p = next(rng);
        match app.sample_scenario(rng, &range.overlay(&point_range(params, &p)), stochastic) {
            Ok(s) => return Ok(s),
            Err(e) => last = Some(e),
        }
    }
    Err(last
        .map(ServiceError::from)
        .unwrap_or_else(|| ServiceError::field("range", "no scenario")))
}

impl RunRequest {
    /// Validates the whole request into a plan (async: it may read a stored
    /// trajectory and competency model) under the default caps. Nothing is stored.
    pub async fn plan(
        self,
        store: &Store,
        registry: &Arc<ModelRegistry>,
    ) -> Result<RunPlan, ServiceError> {
        self.plan_with(store, registry, &RunSettings::default())
            .await
    }

    /// [`RunRequest::plan`] under the configured caps (`[runs]` settings).
    pub async fn plan_with(
        self,
        store: &Store,
        registry: &Arc<ModelRegistry>,
        caps: &RunSettings,
    ) -> Result<RunPlan, ServiceError> {
        let app = super::resolve_app(&self.app).map_err(|e| match e {
            ServiceError::UnknownApp(id) => {
                ServiceError::field("app", format!("unknown application `{id}`"))
            }
            other => other,
        })?;
        let mode = parse_mode(&self.mode)?;
        let models = strategy_models::resolve(
            store,
            registry,
            &self.app,
            self.competency_model.as_deref(),
            "competency_model",
        )
        .await?;
        let stored = match (&self.trajectory_id, mode) {
            (Some(id), Mode::Replication) => match store.get_trajectory(id).await {
                Ok(t) => Some(t.scenario),
                Err(crate::store::StoreError::NotFound { .. }) => {
                    return Err(ServiceError::field(
                        "trajectory_id",
                        format!("no trajectory `{id}`"),
                    ));
                }
                Err(e) => return Err(e.into()),
            },
            (Some(_), _) => {
                return Err(ServiceError::field(
                    "trajectory_id",
                    "only the replication mode replicates a trajectory",
                ));
            }
            _ => None,
        };
        let caps = caps.clone();
        crate::telemetry::spawn_blocking_with_span(move || {
            self.plan_blocking(app, mode, models, stored, &caps)
        })
        .await
        .map_err(|e| ServiceError::Internal(e.to_string()))?
    }

    fn plan_blocking(
        self,
        app: Arc<dyn Application>,
        mode: Mode,
        models: Resolved,
        stored: Option<Scenario>,
        caps: &RunSettings,
    ) -> Result<RunPlan, ServiceError> {
        let a = app.as_ref();
        check_policy(a, &self.policy)?;
        let expectations = self.expectations.clone().unwrap_or_default();
        expectations.validate(models.strategy.as_deref(), "expectations")?;
        if self.baseline && expectations.is_empty() {
            return Err(ServiceError::field(
                "baseline",
                "a baseline needs expectations to compare with",
            ));
        }
        let opts = self.assess.clone().unwrap_or_default();
        let samples = opts.samples.unwrap_or(30);
        if !(2..=caps.max_prediction_samples).contains(&samples) {
            return Err(ServiceError::field(
                "assess.samples",
                format!(
                    "must be between 2 and {}, got {samples} (settings key runs.max_prediction_samples)",
                    caps.max_prediction_samples
                ),
            ));
        }
        let all_metrics: Vec<String> = a
            .outcome_metrics()
            .into_iter()
            .filter(|m| !m.binary)
            .map(|m| m.name)
            .collect();
        let metrics = match &opts.outcomes {
            None => all_metrics,
            Some(list) => {
                for (i, m) in list.iter().enumerate() {
                    if !all_metrics.contains(m) {
                        return Err(ServiceError::field(
                            format!("assess.outcomes[{i}]"),
                            format!("unknown metric `{m}` (known: {})", all_metrics.join(", ")),
                        ));
                    }
                }
                list.clone()
            }
        };
        let metrics_every = self.metrics_every.unwrap_or(10);
        if metrics_every == 0 {
            return Err(ServiceError::field("metrics_every", "must be at least 1"));
        }
        for (field, present, ok) in [
            (
                "conditions",
                self.conditions.is_some(),
                mode == Mode::Condition,
            ),
            (
                "constraints",
                self.constraints.is_some(),
                mode == Mode::Condition,
            ),
            (
                "scenario",
                self.scenario.is_some(),
                mode == Mode::Replication,
            ),
            (
                "range",
                self.range.is_some(),
                matches!(mode, Mode::Range | Mode::Boundary),
            ),
            ("batch", self.batch.is_some(), mode == Mode::Boundary),
        ] {
            if present && !ok {
                return Err(ServiceError::field(
                    field,
                    format!("is not used by the {:?} mode", mode).to_lowercase(),
                ));
            }
        }
        let mut slots = Vec::new();
        let mut boundary = None;
        match mode {
            Mode::Condition => {
                let n = count(self.episodes, "episodes", 10, caps)?;
                let mut conds: Vec<(String, ScenarioRange)> = Vec::new();
                let named = match (&self.conditions, &self.constraints) {
                    (None, None) => Some(
                        a.conditions()
                            .into_iter()
                            .map(|c| c.name)
                            .collect::<Vec<_>>(),
                    ),
                    (c, _) => c.clone(),
                };
                for (i, name) in named.unwrap_or_default().iter().enumerate() {
                    let r = resolve_range(a, None, Some(name))
                        .map_err(|e| e.renamed(&format!("conditions[{i}]")))?;
                    conds.push((name.clone(), r));
                }
                for (name, r) in self.constraints.clone().unwrap_or_default() {
                    check_range(a, &r, &format!("constraints.{name}"))?;
                    conds.push((name, r));
                }
                if conds.is_empty() {
                    return Err(ServiceError::field(
                        "conditions",
                        "must name at least one condition",
                    ));
                }
                if (conds.len() * n) as i64 > caps.max_trajectories {
                    return Err(ServiceError::field(
                        "episodes",
                        format!(
                            "{} conditions × {n} exceeds the cap of {} trajectories (settings key runs.max_trajectories)",
                            conds.len(),
                            caps.max_trajectories
                        ),
                    ));
                }
                for (ci, (name, r)) in conds.iter().enumerate() {
                    let seed = sample_seed(self.seed, 1, ci as u64);
                    let sc = sample_scenarios(a, n, seed, r, self.stochastic)
                        .map_err(|e| e.prefixed(&format!("conditions.{name}.")))?;
                    slots.extend(sc.into_iter().map(|scenario| Slot {
                        condition: Some(name.clone()),
                        scenario,
                    }));
                }
            }
            Mode::Replication => {
                let k = count(self.episodes, "episodes", 10, caps)?;
                let base = match (stored, &self.scenario) {
                    (Some(s), None) => s,
                    (None, Some(p)) => {
                        let def = a.default_range();
                        for (name, v) in &p.params {
                            let path = format!("scenario.params.{name}");
                            let Some(d) = def.params.get(name) else {
                                return Err(ServiceError::field(path, "unknown parameter"));
                            };
                            if !v.is_finite() || *v < d.min - 1e-9 || *v > d.max + 1e-9 {
                                return Err(ServiceError::field(
                                    path,
                                    format!(
                                        "{v} is outside the application's [{}, {}]",
                                        d.min, d.max
                                    ),
                                ));
                            }
                        }
                        let r = ScenarioRange {
                            params: p
                                .params
                                .iter()
                                .map(|(k, v)| (k.clone(), Interval { min: *v, max: *v }))
                                .collect(),
                        };
                        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
                        let mut s = a
                            .sample_scenario(&mut rng, &r, self.stochastic)
                            .map_err(|e| ServiceError::from(e).renamed("scenario"))?;
                        if let Some(seed) = p.seed {
                            s.seed = seed;
                        }
                        s
                    }
                    (Some(_), Some(_)) => {
                        return Err(ServiceError::field(
                            "scenario",
                            "give a scenario or a trajectory_id, not both",
                        ));
                    }
                    (None, None) => {
                        return Err(ServiceError::field(
                            "scenario",
                            "the replication mode needs a scenario or a trajectory_id",
                        ));
                    }
                };
                a.validate_scenario(&base)
                    .map_err(|e| ServiceError::from(e).prefixed("scenario."))?;
                for i in 0..k {
                    let mut s = base.clone();
                    if self.stochastic {
                        s.stochastic = true;
                        s.seed = sample_seed(base.seed, 2, i as u64);
                    }
                    slots.push(Slot {
                        condition: None,
                        scenario: s,
                    });
                }
            }
            Mode::Range | Mode::Boundary => {
                let n = count(self.episodes, "episodes", 10, caps)?;
                let range = self.range.clone().unwrap_or_default();
                check_range(a, &range, "range")?;
                let full = a.default_range().overlay(&range);
                let params: Vec<(String, Interval)> = if range.params.is_empty() {
                    // Every parameter the application lets one pin (a derived one —
                    // the Pusher's `ball_x` next to `ball_dist`/`ball_angle` — cannot
                    // be pinned alone and is left to the application's sampler).
                    let mut probe = ChaCha8Rng::seed_from_u64(self.seed);
                    full.params
                        .iter()
                        .filter(|(_, iv)| iv.max > iv.min)
                        .filter(|(k, iv)| {
                            let mid = 0.5 * (iv.min + iv.max);
                            let one = ScenarioRange {
                                params: [((*k).clone(), Interval { min: mid, max: mid })]
                                    .into_iter()
                                    .collect(),
                            };
                            a.sample_scenario(&mut probe, &one, self.stochastic).is_ok()
                        })
                        .map(|(k, v)| (k.clone(), *v))
                        .collect()
                } else {
                    range.params.iter().map(|(k, v)| (k.clone(), *v)).collect()
                };
                if mode == Mode::Boundary {
                    let batch = self.batch.unwrap_or(10);
                    if batch == 0 || batch > n {
                        return Err(ServiceError::field(
                            "batch",
                            format!("must be between 1 and episodes ({n})"),
                        ));
                    }
                    // Check the first batch can be drawn (a run never half-starts).
                    let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
                    let ce = CrossEntropySampler::new(params.len());
                    scenario_at(
                        a,
                        &mut rng,
                        &range,
                        &params,
                        |r| ce.sample(r),
                        self.stochastic,
                    )
                    .map_err(|e| e.prefixed("range."))?;
                    boundary = Some(BoundaryPlan {
                        total: n,
                        batch,
                        params,
                        range,
                    });
                } else if self.sampling == Sampling::Halton {
                    let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
                    let mut index = self.seed % 1024;
                    for _ in 0..n {
                        let s = scenario_at(
                            a,
                            &mut rng,
                            &range,
                            &params,
                            |_| {
                                index += 1;
                                halton_point(index, params.len())
                            },
                            self.stochastic,
                        )
                        .map_err(|e| e.prefixed("range."))?;
                        slots.push(Slot {
                            condition: None,
                            scenario: s,
                        });
                    }
                } else {
                    let sc = sample_scenarios(a, n, self.seed, &range, self.stochastic)
                        .map_err(|e| e.prefixed("range."))?;
                    slots.extend(sc.into_iter().map(|scenario| Slot {
                        condition: None,
                        scenario,
                    }));
                }
            }
        }
        Ok(RunPlan {
            app,
            mode,
            slots,
            boundary,
            expectations,
            samples,
            source: opts.forecaster,
            kind: opts.kind.unwrap_or_default(),
            metrics,
            models,
            metrics_every,
            request: self,
        })
    }
}

/// Samples (as trajectories, truncated at their end) of a scenario under
/// expectations: world-model forecasts or stochastic-simulator episodes. Reads
/// the plan and the scenario only.
fn prediction_samples(
    models: &ModelRegistry,
    plan: &RunPlan,
    scenario: &Scenario,
    expect: &Expectations,
    seed: u64,
) -> Result<(Vec<Trajectory>, Option<CalibrationMap>), ServiceError> {
    let app = &plan.app;
    match plan.source {
        PredictionSource::Pwm => {
            let fc = models.forecaster(app.clone(), scenario.stochastic)?;
            let opts = ForecastOptions {
                samples: plan.samples,
                seed,
                kind: plan.kind,
                policy: (plan.request.policy != "agent").then(|| plan.request.policy.clone()),
                expectations: (!expect.is_empty()).then(|| expect.clone()),
                ..ForecastOptions::default()
            };
            let (f, calibration) = {
                let fc = fc.lock();
                let f = fc.forecast_with(scenario, None, &opts)?;
                (
                    f,
                    fc.calibration_for(plan.kind, scenario.stochastic).cloned(),
                )
            };
            Ok((
                forecast_trajectories(scenario, &plan.request.policy, &f),
                calibration,
            ))
        }
        PredictionSource::Simulator => {
            let reqs: Vec<EpisodeRequest> = (0..plan.samples as u64)
                .map(|k| {
                    let mut s = scenario.clone();
                    s.stochastic = true;
                    s.seed = sample_seed(seed, 3, k);
                    EpisodeRequest {
                        scenario: s,
                        policy: plan.request.policy.clone(),
                        expectations: expect.clone(),
                    }
                })
                .collect();
            let samples = crate::app::run_episodes_parallel(app.as_ref(), &reqs)
                .into_iter()
                .map(|r| r.map_err(ServiceError::from))
                .collect::<Result<Vec<_>, _>>()?;
            Ok((samples, None))
        }
    }
}

/// World-model forecast samples as trajectories (states, tasks and actions up to
/// each sample's end; no events: the world models predict states only).
pub fn forecast_trajectories(
    scenario: &Scenario,
    policy: &str,
    f: &crate::pwm::Forecast,
) -> Vec<Trajectory> {
    (0..f.samples.len())
        .map(|i| {
            let out: Outcome = f.outcomes[i].clone();
            let steps = out
                .steps
                .clamp(1, f.actions[i].len().max(1))
                .min(f.actions[i].len());
            Trajectory {
                id: None,
                app: scenario.app.clone(),
                scenario: scenario.clone(),
                policy: format!("forecast:{policy}"),
                states: f.samples[i][..=steps].to_vec(),
                tasks: f.tasks[i][..=steps].to_vec(),
                actions: f.actions[i][..steps].to_vec(),
                rewards: vec![0.0; steps],
                events: Vec::new(),
                outcome: out,
            }
        })
        .collect()
}

/// Strategy probabilities (with 90 % Wilson intervals) of labelled samples.
pub fn strategy_distribution(
    model: &StrategyModel,
    app: &dyn Application,
    samples: &[Trajectory],
) -> Result<BTreeMap<String, BTreeMap<String, StrategyPrediction>>, ServiceError> {
    let labels = model
        .label(app, samples)
        .map_err(|e| ServiceError::Internal(format!("labelling the forecast samples: {e}")))?;
    let n = labels.len();
    let mut out: BTreeMap<String, BTreeMap<String, StrategyPrediction>> = BTreeMap::new();
    for c in model.categories.iter().filter(|c| !c.strategies.is_empty()) {
        let m = out.entry(c.id.clone()).or_default();
        for s in &c.strategies {
            let k = labels
                .iter()
                .filter(|l| l.labels.get(&c.id) == Some(&s.id))
                .count();
            let [lo, hi] = crate::competency::stats::proportion_ci(
                k,
                n.max(1),
                0.9,
                crate::competency::ProportionInterval::Wilson,
            );
            m.insert(
                s.id.clone(),
                StrategyPrediction {
                    p: k as f64 / n.max(1) as f64,
                    lo,
                    hi,
                },
            );
        }
    }
    Ok(out)
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    crate::competency::stats::quantile_sorted(sorted, q)
}

/// The expectations the agent flies a slot's episode under: those of
/// [`agent_expectations`] for the slot's prediction, with the strategy the
/// prediction was made under maintained (what `prediction.expectations` records).
/// One function for in-process runs and cluster workers.
pub(super) fn episode_expectations(
    plan: &RunPlan,
    scenario: &Scenario,
    prediction: &Prediction,
) -> Result<Expectations, ServiceError> {
    let (mut e, _) = agent_expectations(plan, scenario, Some(prediction))?;
    if let Some(s) = prediction.expectations["maintain_strategy"].as_str()
        && e.strategy.as_deref() != Some(s)
        && let Some(m) = plan.models.strategy.as_deref()
    {
        let task = plan
            .app
            .initial_observation(scenario)
            .map_err(ServiceError::from)?
            .task;
        e.strategy_score = Some(
            crate::strategy::maintain::state_score(m, plan.app.clone(), scenario, s, task)
                .map_err(|e| ServiceError::Internal(e.to_string()))?,
        );
        e.strategy = Some(s.to_string());
    }
    Ok(e)
}

/// The expectations given to the agent for one scenario: `predicted` resolved to
/// the strategy of `top` (the most likely strategy of the category), and the
/// maintain-strategy score built from the strategy model.
pub(super) fn agent_expectations(
    plan: &RunPlan,
    scenario: &Scenario,
    top: Option<&Prediction>,
) -> Result<(Expectations, Option<String>), ServiceError> {
    let e = &plan.expectations;
    let mut out = Expectations {
        min_speed: e.min_speed,
        weight: e.weight,
        ..Default::default()
    };
    let mut strategy = None;
    if let (Some(s), Some(m)) = (&e.maintain_strategy, plan.models.strategy.as_deref()) {
        let id = if s == "predicted" {
            let cat = e.category.clone().or_else(|| {
                m.categories
                    .iter()
                    .find(|c| !c.strategies.is_empty())
                    .map(|c| c.id.clone())
            });
            cat.and_then(|c| top.and_then(|p| p.top_strategy(&c).map(str::to_string)))
        } else {
            Some(s.clone())
        };
        if let Some(id) = id {
            let task = plan
                .app
                .initial_observation(scenario)
                .map_err(|e| ServiceError::from(e).prefixed("scenario."))?
                .task;
            out.strategy_score = Some(
                crate::strategy::maintain::state_score(m, plan.app.clone(), scenario, &id, task)
                    .map_err(|e| ServiceError::Internal(e.to_string()))?,
            );
            out.strategy = Some(id.clone());
            strategy = Some(id);
        }
    }
    Ok((out, strategy))
}

/// The specific assessment of one scenario under the run's expectations, made
/// from the plan and the scenario alone (it cannot see the outcome): success
/// probability, strategy probabilities (when a strategy model is available) and
/// predicted metric intervals. Blocking.
pub fn predict(
    models: &ModelRegistry,
    plan: &RunPlan,
    idx: usize,
    scenario: &Scenario,
) -> Result<Prediction, ServiceError> {
    let seed = sample_seed(plan.request.seed, 4, idx as u64);
    // `predicted` needs the strategy predicted without it first.
    let first = if plan.expectations.maintain_strategy.as_deref() == Some("predicted") {
        let e = Expectations {
            min_speed: plan.expectations.min_speed,
            weight: plan.expectations.weight,
            ..Default::default()
        };
        let (samples, calibration) = prediction_samples(models, plan, scenario, &e, seed)?;
        Some(summarise(plan, &samples, calibration.as_ref(), &e, None)?)
    } else {
        None
    };
    let (expect, strategy) = agent_expectations(plan, scenario, first.as_ref())?;
    let (samples, calibration) = prediction_samples(models, plan, scenario, &expect, seed)?;
    summarise(plan, &samples, calibration.as_ref(), &expect, strategy)
}

fn summarise(
    plan: &RunPlan,
    samples: &[Trajectory],
    calibration: Option<&CalibrationMap>,
    expect: &Expectations,
    strategy: Option<String>,
) -> Result<Prediction, ServiceError> {
    let n = samples.len().max(1);
    let p_raw = samples.iter().filter(|t| t.outcome.success).count() as f64 / n as f64;
    // The same map `POST …/assessments` applies (pwm::Forecaster::calibration_for).
    let p_success = calibration.map_or(p_raw, |m| m.apply(p_raw));
    let mut metrics = BTreeMap::new();
    for m in &plan.metrics {
        let mut v: Vec<f64> = samples
            .iter()
            .filter_map(|t| t.outcome.metrics.get(m).copied())
            .filter(|x| x.is_finite())
            .collect();
        if v.is_empty() {
            continue;
        }
        v.sort_by(f64::total_cmp);
        metrics.insert(
            m.clone(),
            MetricPrediction {
                mean: v.iter().sum::<f64>() / v.len() as f64,
                lo: quantile(&v, 0.05),
                hi: quantile(&v, 0.95),
            },
        );
    }
    let intervals = match plan.models.strategy.as_deref() {
        Some(m) => strategy_distribution(m, plan.app.as_ref(), samples)?,
        None => BTreeMap::new(),
    };
    Ok(Prediction {
        p_success,
        p_success_raw: Some(p_raw),
        calibration: calibration.map(CalibrationMap::describe),
        strategies: intervals
            .iter()
            .map(|(c, m)| (c.clone(), m.iter().map(|(s, p)| (s.clone(), p.p)).collect()))
            .collect(),
        strategy_intervals: intervals,
        metrics,
        expectations: json!({
            "min_speed": expect.min_speed,
            "maintain_strategy": strategy,
            "weight": expect.weight,
        }),
        samples: samples.len(),
        source: match plan.source {
            PredictionSource::Pwm => "pwm".into(),
            PredictionSource::Simulator => "simulator".into(),
        },
        made_at: String::new(),
    })
}

/// Which expectations a trajectory met (`min_speed` against the application's
/// [`Application::expectation_speed`] — the UAV's `min_speed` metric, the Pusher's
/// peak ball speed; `maintain_strategy` against its strategy label).
pub(super) fn expectation_met(
    app: &dyn Application,
    expect: &Expectations,
    t: &Trajectory,
    labels: &BTreeMap<String, String>,
    model: Option<&StrategyModel>,
) -> BTreeMap<String, bool> {
    let mut out = BTreeMap::new();
    if let (Some(v), Some(m)) = (expect.min_speed, app.expectation_speed(t)) {
        out.insert("min_speed".into(), m + 1e-6 >= f64::from(v));
    }
    if let (Some(s), Some(model)) = (&expect.strategy, model)
        && let Some(c) = crate::strategy::maintain::category_of(model, s)
    {
        out.insert("maintain_strategy".into(), labels.get(c) == Some(s));
    }
    out
}

pub(super) fn labels_of(plan: &RunPlan, t: &Trajectory) -> BTreeMap<String, String> {
    plan.models
        .strategy
        .as_deref()
        .and_then(|m| m.label(plan.app.as_ref(), std::slice::from_ref(t)).ok())
        .and_then(|mut v| v.pop())
        .map(|l| l.labels)
        .unwrap_or_default()
}

/// What a run reports while it works: progress and cancellation (the job's
/// context on the server, a plain counter on the CLI).
pub trait RunSink {
    /// Progress in [0, 1] with a message.
    fn progress(&self, fraction: f64, message: &str);
    /// True once the run should stop.
    fn cancelled(&self) -> bool;
}

impl RunSink for crate::jobs::JobCtx {
    fn progress(&self, fraction: f64, message: &str) {
        crate::jobs::JobCtx::progress(self, fraction, message.to_string());
    }
    fn cancelled(&self) -> bool {
        self.is_cancelled()
    }
}

/// The item records of finished slots.
pub fn item_records(items: &[RunItem]) -> Vec<ItemRecord> {
    items
        .iter()
        .filter_map(|it| {
            let actual: Actual = serde_json::from_value(it.actual.clone()?).ok()?;
            let mut prediction: Prediction = serde_json::from_value(it.prediction.clone()).ok()?;
            prediction.made_at = it.made_at_text();
            Some(ItemRecord {
                idx: it.idx,
                condition: it.condition.clone(),
                prediction,
                actual,
            })
        })
        .collect()
}

/// The statements of the run's competency model with the run's observations in
/// their condition region (empty without a competency model).
pub fn coverage_inputs(plan: &RunPlan, items: &[RunItem]) -> Vec<CoverageInput> {
    match &plan.models.model {
        Some(m) => coverage_from_model(m, plan.app.as_ref(), items),
        None => Vec::new(),
    }
}

/// The statements of a competency model checked against a run's finished slots:
/// each statement's condition region (`CompetencyModel::matching` on the slot's
/// scenario), then the observed measure there — the share following the
/// statement's strategy for strategy-category statements, else the performance
/// metric (success 0/1 or the metric), over the region's slots that follow the
/// statement's strategy when it names one.
pub fn coverage_from_model(
    model: &crate::competency::model::CompetencyModel,
    app: &dyn Application,
    items: &[RunItem],
) -> Vec<CoverageInput> {
    let mut values: Vec<Vec<f64>> = vec![Vec::new(); model.statements.len()];
    let pos: HashMap<&str, usize> = model
        .statements
        .iter()
        .enumerate()
        .map(|(i, s)| (s.id.as_str(), i))
        .collect();
    for it in items {
        let (Some(actual), Ok(sc)) = (
            it.actual
                .as_ref()
                .and_then(|a| serde_json::from_value::<Actual>(a.clone()).ok()),
            serde_json::from_value::<Scenario>(it.scenario.clone()),
        ) else {
            continue;
        };
        let Ok(matched) = model.matching(app, &sc) else {
            continue;
        };
        for st in matched {
            let Some(&i) = pos.get(st.id.as_str()) else {
                continue;
            };
            let follows = st
                .strategy
                .as_ref()
                .map(|r| actual.strategies.get(&r.category) == Some(&r.strategy));
            if let Some(r) = &st.strategy
                && r.share.is_some()
            {
                values[i].push(f64::from(u8::from(follows == Some(true))));
                continue;
            }
            if follows == Some(false) {
                continue;
            }
            let v = if st.performance.metric == "success" {
                Some(f64::from(u8::from(actual.success)))
            } else {
                actual.metrics.get(&st.performance.metric).copied()
            };
            if let Some(v) = v.filter(|v| v.is_finite()) {
                values[i].push(v);
            }
        }
    }
    model
        .statements
        .iter()
        .zip(values)
        .map(|(st, values)| {
            let share = st
                .strategy
                .as_ref()
                .and_then(|r| r.share.map(|s| (s, r.lo, r.hi)));
            let (metric, binary, mean, lo, hi) = match share {
                Some((s, lo, hi)) => (
                    format!(
                        "share of {}",
                        st.strategy.as_ref().map_or("", |r| r.strategy.as_str())
                    ),
                    true,
                    s,
                    lo.unwrap_or(s),
                    hi.unwrap_or(s),
                ),
                None => (
                    st.performance.metric.clone(),
                    st.performance.binary,
                    st.performance.mean,
                    st.performance.lo,
                    st.performance.hi,
                ),
            };
            CoverageInput {
                id: st.id.clone(),
                text: st.text.clone(),
                metric,
                binary,
                claimed_mean: mean,
                claimed_lo: lo,
                claimed_hi: hi,
                values,
            }
        })
        .collect()
}

/// The metrics of a run from its stored items.
pub fn report_of(plan: &RunPlan, items: &[RunItem]) -> Report {
    compute_report(&item_records(items), &coverage_inputs(plan, items))
}

fn boundary_batch(
    plan: &RunPlan,
    b: &BoundaryPlan,
    batch: usize,
    items: &HashMap<i64, RunItem>,
) -> Result<Vec<Scenario>, ServiceError> {
    let app = plan.app.as_ref();
    let mut ce = CrossEntropySampler::new(b.params.len());
    for prev in 0..batch {
        let mut pts = Vec::new();
        let mut scores = Vec::new();
        for i in prev * b.batch..((prev + 1) * b.batch).min(b.total) {
            let Some(it) = items.get(&(i as i64)) else {
                continue;
            };
            let (Some(actual), Ok(s)) = (
                &it.actual,
                serde_json::from_value::<Scenario>(it.scenario.clone()),
            ) else {
                continue;
            };
            let p = it.prediction["p_success"].as_f64().unwrap_or(0.5);
            let success = actual["success"].as_bool().unwrap_or(false);
            pts.push(
                b.params
                    .iter()
                    .map(|(k, iv)| {
                        ((s.params.get(k).copied().unwrap_or(iv.min) - iv.min) / (iv.max - iv.min))
                            .clamp(0.0, 1.0)
                    })
                    .collect::<Vec<f64>>(),
            );
            scores.push(interest_score(p, success));
        }
        ce.update(&pts, &scores, 0.2, 0.7);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(sample_seed(plan.request.seed, 5, batch as u64));
    let n = b.batch.min(b.total - batch * b.batch);
    (0..n)
        .map(|_| {
            scenario_at(
                app,
                &mut rng,
                &b.range,
                &b.params,
                |r| ce.sample(r),
                plan.request.stochastic,
            )
        })
        .collect()
}

/// Runs (or resumes) a run whose row exists: every slot not finished yet is
/// predicted (unless its prediction is stored), simulated, labelled and compared.
/// Blocking: `rt` runs the store calls. Returns the final report document.
pub fn execute(
    store: &Store,
    hub: &StreamHub,
    models: &ModelRegistry,
    rt: &tokio::runtime::Handle,
    run_id: &str,
    plan: &RunPlan,
    sink: &dyn RunSink,
) -> Result<Value, ServiceError> {
    let topic = format!("runs/{run_id}");
    let total = plan.total();
    let mut items: HashMap<i64, RunItem> = rt
        .block_on(store.list_run_items(run_id))?
        .into_iter()
        .map(|i| (i.idx, i))
        .collect();
    let mut done = items.values().filter(|i| i.actual.is_some()).count();
    let chunk = plan.boundary.as_ref().map_or(CHUNK, |b| b.batch);
    let mut start = 0;
    let mut since_metrics = 0;
    while start < total {
        if sink.cancelled() {
            return Err(ServiceError::Conflict("cancelled".into()));
        }
        let end = (start + chunk).min(total);
        let scenarios: Vec<(Option<String>, Scenario)> = match &plan.boundary {
            Some(b) => boundary_batch(plan, b, start / b.batch, &items)?
                .into_iter()
                .map(|s| (None, s))
                .collect(),
            None => plan.slots[start..end]
                .iter()
                .map(|s| (s.condition.clone(), s.scenario.clone()))
                .collect(),
        };
        let mut todo = Vec::new();
        for (k, (cond, sc)) in scenarios.into_iter().enumerate() {
            let idx = start + k;
            match items.get(&(idx as i64)) {
                Some(it) if it.actual.is_some() => continue,
                Some(it) => {
                    // Predicted before an interruption: keep that prediction, and the
                    // scenario it was made for.
                    let p: Prediction = serde_json::from_value(it.prediction.clone())
                        .map_err(|e| ServiceError::Internal(e.to_string()))?;
                    let s: Scenario = serde_json::from_value(it.scenario.clone())
                        .map_err(|e| ServiceError::Internal(e.to_string()))?;
                    todo.push((idx, it.condition.clone(), s, p, it.made_at));
                }
                None => {
                    if sink.cancelled() {
                        return Err(ServiceError::Conflict("cancelled".into()));
                    }
                    let p = predict(models, plan, idx, &sc)?;
                    let made_at = rt.block_on(
                        store.insert_run_prediction(
                            run_id,
                            idx as i64,
                            cond.as_deref(),
                            &serde_json::to_value(&sc)
                                .map_err(|e| ServiceError::Internal(e.to_string()))?,
                            &serde_json::to_value(&p)
                                .map_err(|e| ServiceError::Internal(e.to_string()))?,
                        ),
                    )?;
                    todo.push((idx, cond, sc, p, made_at));
                }
            }
        }
        if !todo.is_empty() {
            let mut reqs = Vec::new();
            let mut expects = Vec::new();
            for (_, _, sc, p, _) in &todo {
                let e = episode_expectations(plan, sc, p)?;
                reqs.push(EpisodeRequest {
                    scenario: sc.clone(),
                    policy: plan.request.policy.clone(),
                    expectations: e.clone(),
                });
                expects.push(e);
            }
            let ep = EpisodePlan {
                app: plan.app.clone(),
                requests: reqs.clone(),
                store: true,
            };
            let mut trajs = Vec::new();
            ep.run_stored_in(Some(run_id), store, rt, reqs.len(), &mut |c, _| {
                trajs.extend(c);
                Ok(())
            })?;
            let mut base = Vec::new();
            if plan.request.baseline {
                let bp = EpisodePlan {
                    app: plan.app.clone(),
                    requests: reqs
                        .iter()
                        .map(|r| EpisodeRequest {
                            scenario: r.scenario.clone(),
                            policy: r.policy.clone(),
                            expectations: Expectations::default(),
                        })
                        .collect(),
                    store: true,
                };
                bp.run_stored_in(Some(run_id), store, rt, reqs.len(), &mut |c, _| {
                    base.extend(c);
                    Ok(())
                })?;
            }
            for (j, ((idx, cond, sc, p, made_at), t)) in todo.into_iter().zip(&trajs).enumerate() {
                let model = plan.models.strategy.as_deref();
                let labels = labels_of(plan, t);
                let met = expectation_met(plan.app.as_ref(), &expects[j], t, &labels, model);
                let baseline = base.get(j).map(|b| {
                    let bl = labels_of(plan, b);
                    Baseline {
                        success: b.outcome.success,
                        expectation_met: expectation_met(
                            plan.app.as_ref(),
                            &expects[j],
                            b,
                            &bl,
                            model,
                        ),
                        trajectory_id: b.id.clone(),
                    }
                });
                let actual = Actual {
                    success: t.outcome.success,
                    strategies: labels,
                    metrics: t.outcome.metrics.clone(),
                    expectation_met: met,
                    baseline,
                    reason: t.outcome.reason.clone(),
                };
                let av = serde_json::to_value(&actual)
                    .map_err(|e| ServiceError::Internal(e.to_string()))?;
                let completed =
                    rt.block_on(store.complete_run_item(run_id, idx as i64, t.id.as_deref(), &av))?;
                let mut pv =
                    serde_json::to_value(&p).map_err(|e| ServiceError::Internal(e.to_string()))?;
                pv["made_at"] = json!(crate::store::rfc3339(made_at));
                hub.publish(
                    &topic,
                    "trajectory",
                    json!({"idx": idx, "trajectory_id": t.id, "condition": cond, "scenario": sc,
                           "prediction": pv, "actual": av}),
                );
                items.insert(
                    idx as i64,
                    RunItem {
                        run_id: run_id.into(),
                        idx: idx as i64,
                        condition: cond,
                        scenario: serde_json::to_value(&sc).unwrap_or(Value::Null),
                        prediction: pv,
                        made_at,
                        trajectory_id: t.id.clone(),
                        actual: Some(av),
                        completed_at: Some(completed),
                    },
                );
                done += 1;
                since_metrics += 1;
                if since_metrics >= plan.metrics_every {
                    since_metrics = 0;
                    let mut list: Vec<RunItem> = items.values().cloned().collect();
                    list.sort_by_key(|i| i.idx);
                    hub.publish(
                        &topic,
                        "metrics",
                        json!({"done": done, "total": total,
                               "metrics": compute_report(&item_records(&list), &[])}),
                    );
                }
            }
        }
        sink.progress(
            done as f64 / total.max(1) as f64,
            &format!("{done}/{total} trajectories"),
        );
        start = end;
    }
    let mut list: Vec<RunItem> = items.into_values().collect();
    list.sort_by_key(|i| i.idx);
    let report = report_of(plan, &list);
    let doc = json!({"done": done, "total": total, "metrics": report});
    hub.publish(&topic, "metrics", doc.clone());
    Ok(doc)
}

/// Run statuses the store holds.
pub mod status {
    /// Planned and stored, job not started yet.
    pub const QUEUED: &str = "queued";
    /// The job works on it.
    pub const RUNNING: &str = "running";
    /// Every slot finished.
    pub const SUCCEEDED: &str = "succeeded";
    /// Stopped by a user.
    pub const CANCELLED: &str = "cancelled";
    /// Stopped by a shutdown or crash; resumable.
    pub const INTERRUPTED: &str = "interrupted";
    /// Failed; resumable.
    pub const FAILED: &str = "failed";
}

/// Stores a planned run (status `queued`) and starts its job; answers the run id
/// and the job id. On a failed start the run row is removed.
pub async fn start(services: &Services, plan: RunPlan) -> Result<(String, String), ServiceError> {
    let params = json!({"request": plan.request, "strategy_source": plan.models.source,
                        "competency_model": plan.models.competency_model,
                        "competency_model_file": plan.models.shipped_file, "total": plan.total()});
    let run_id = services
        .store
        .create_run(
            &plan.request.app,
            &plan.request.mode,
            status::QUEUED,
            &params,
        )
        .await?;
    match spawn_job(services, &run_id, plan).await {
        Ok(job) => Ok((run_id, job)),
        Err(e) => {
            let _ = services.store.delete_run(&run_id).await;
            Err(e)
        }
    }
}

async fn spawn_job(
    services: &Services,
    run_id: &str,
    plan: RunPlan,
) -> Result<String, ServiceError> {
    // A cluster API node queues the run's chunks for the workers (issue 23).
    if let Some(job) = super::run_queue::dispatch(
        services,
        run_id,
        &plan.request.app,
        plan.total(),
        plan.boundary.is_some(),
    )
    .await?
    {
        return Ok(job);
    }
    let s = services.clone();
    let id = run_id.to_string();
    let app = plan.request.app.clone();
    let job = services
        .jobs
        .spawn(
            "vv_run",
            Some(&app),
            json!({"run_id": run_id}),
            move |ctx| {
                let rt = tokio::runtime::Handle::current();
                let _ = rt.block_on(s.store.update_run(&id, status::RUNNING, None));
                s.hub.publish(
                    &format!("runs/{id}"),
                    "status",
                    json!({"status": status::RUNNING}),
                );
                let r = execute(&s.store, &s.hub, &s.models, &rt, &id, &plan, &ctx);
                let (st, result) = match &r {
                    Ok(doc) => (status::SUCCEEDED, Some(doc.clone())),
                    Err(_) if ctx.is_cancelled() => {
                        // A user's cancel marked the run first; else a shutdown stopped it.
                        let now = rt
                            .block_on(s.store.get_run(&id))
                            .map(|r| r.status)
                            .unwrap_or_default();
                        (
                            if now == status::CANCELLED {
                                status::CANCELLED
                            } else {
                                status::INTERRUPTED
                            },
                            None,
                        )
                    }
                    Err(_) => (status::FAILED, None),
                };
                let _ = rt.block_on(s.store.update_run(&id, st, result.as_ref()));
                s.hub
                    .publish(&format!("runs/{id}"), "status", json!({"status": st}));
                match r {
                    Ok(doc) => Ok(json!({"run_id": id, "metrics": doc["metrics"]})),
                    Err(_) if ctx.is_cancelled() => Err(crate::jobs::Cancelled.into()),
                    Err(e) => Err(anyhow::anyhow!("{e}")),
                }
            },
        )
        .await?;
    services.store.set_run_job(run_id, &job).await?;
    Ok(job)
}

/// A run's status as clients see it: a run left `running`/`queued` whose job is no
/// longer active (the server restarted or crashed) is `interrupted`.
pub async fn effective_status(
    services: &Services,
    run: &crate::store::RunRecord,
) -> Result<String, ServiceError> {
    if run.status != status::RUNNING && run.status != status::QUEUED {
        return Ok(run.status.clone());
    }
    let active = match services.store.run_job(&run.id).await? {
        Some(j) => matches!(
            services.jobs.get(&j).await.map(|r| r.status),
            Ok(crate::store::JobStatus::Running | crate::store::JobStatus::Queued)
        ),
        None => false,
    };
    Ok(if active {
        run.status.clone()
    } else {
        status::INTERRUPTED.into()
    })
}

/// Re-plans a stored run from its request (the same scenarios: seeded).
pub async fn replan(
    store: &Store,
    registry: &Arc<ModelRegistry>,
    run: &crate::store::RunRecord,
) -> Result<RunPlan, ServiceError> {
    let req: RunRequest = serde_json::from_value(run.params["request"].clone())
        .map_err(|e| ServiceError::Internal(format!("stored request of run {}: {e}", run.id)))?;
    let mut plan = req.plan_with(store, registry, &no_caps()).await?;
    // Keep the model the run started with.
    if let Some(id) = run.params["competency_model"].as_str() {
        plan.models =
            strategy_models::resolve(store, registry, &run.app, Some(id), "competency_model")
                .await?;
    }
    Ok(plan)
}

/// Resumes an interrupted, cancelled or failed run: a new job continues from what
/// is stored. A running or finished run is a conflict.
pub async fn resume(services: &Services, run_id: &str) -> Result<String, ServiceError> {
    let run = services.store.get_run(run_id).await.map_err(|e| match e {
        crate::store::StoreError::NotFound { .. } => ServiceError::NotFound {
            what: "run",
            id: run_id.into(),
        },
        other => other.into(),
    })?;
    let st = effective_status(services, &run).await?;
    if st == status::RUNNING || st == status::QUEUED || st == status::SUCCEEDED {
        return Err(ServiceError::Conflict(format!(
            "run {run_id} is {st}; only an interrupted, cancelled or failed run resumes"
        )));
    }
    let plan = replan(&services.store, &services.models, &run).await?;
    services
        .store
        .update_run(run_id, status::QUEUED, None)
        .await?;
    spawn_job(services, run_id, plan).await
}

/// Cancels a running run (its slots stored so far stay; it can be resumed).
pub async fn cancel(services: &Services, run_id: &str) -> Result<(), ServiceError> {
    let run = services.store.get_run(run_id).await.map_err(|e| match e {
        crate::store::StoreError::NotFound { .. } => ServiceError::NotFound {
            what: "run",
            id: run_id.into(),
        },
        other => other.into(),
    })?;
    let st = effective_status(services, &run).await?;
    if st != status::RUNNING && st != status::QUEUED {
        return Err(ServiceError::Conflict(format!(
            "run {run_id} is {st}, not running"
        )));
    }
    services
        .store
        .update_run(run_id, status::CANCELLED, None)
        .await?;
    if let Some(j) = services.store.run_job(run_id).await? {
        let _ = services.jobs.cancel(&j).await;
    }
    Ok(())
}

/// One item as the API answers it.
pub fn item_document(it: &RunItem) -> Value {
    let mut p = it.prediction.clone();
    p["made_at"] = json!(it.made_at_text());
    let actual = it.actual.clone().map(|mut a| {
        if let Some(c) = it.completed_at {
            a["recorded_at"] = json!(crate::store::rfc3339(c));
        }
        a
    });
    json!({
        "idx": it.idx,
        "condition": it.condition,
        "scenario": it.scenario,
        "trajectory_id": it.trajectory_id,
        "prediction": p,
        "actual": actual,
    })
}

/// A run as the API answers it: the stored row, its effective status, counts and
/// (once there are finished slots) the running metrics.
pub async fn run_document(
    services: &Services,
    run: &crate::store::RunRecord,
) -> Result<Value, ServiceError> {
    let st = effective_status(services, run).await?;
    let (predicted, done) = services.store.count_run_items(&run.id).await?;
    let job = services.store.run_job(&run.id).await?;
    Ok(json!({
        "id": run.id,
        "app": run.app,
        "mode": run.mode,
        "status": st,
        "job_id": job,
        "params": run.params,
        "total": run.params["total"],
        "predicted": predicted,
        "done": done,
        "result": run.result,
        "created_at": run.created_at,
        "updated_at": run.updated_at,
        "topic": format!("runs/{}", run.id),
    }))
}

/// The report of a stored run (recomputed from its stored items).
pub async fn report(
    store: &Store,
    run_id: &str,
) -> Result<(crate::store::RunRecord, Report, Vec<String>), ServiceError> {
    let run = store.get_run(run_id).await.map_err(|e| match e {
        crate::store::StoreError::NotFound { .. } => ServiceError::NotFound {
            what: "run",
            id: run_id.into(),
        },
        other => other.into(),
    })?;
    let items = store.list_run_items(run_id).await?;
    let model = match run.params["competency_model"].as_str() {
        Some(id) => match super::competency_models::load(store, &run.app, Some(id)).await {
            Ok(m) => Some(m),
            // A shipped model (models/<app>/competency.json) is not in the store.
            Err(ServiceError::NotFound { .. })
                if run.params["competency_model_file"].is_string() =>
            {
                let path = std::path::PathBuf::from(
                    run.params["competency_model_file"]
                        .as_str()
                        .unwrap_or_default(),
                );
                strategy_models::competency_file(&path, &run.app)?.filter(|m| m.id == id)
            }
            Err(e) => return Err(e),
        },
        None => None,
    };
    let app = super::resolve_app(&run.app)?;
    let report = crate::telemetry::spawn_blocking_with_span(move || {
        let cov = model
            .as_ref()
            .map(|m| coverage_from_model(m, app.as_ref(), &items))
            .unwrap_or_default();
        compute_report(&item_records(&items), &cov)
    })
    .await
    .map_err(|e| ServiceError::Internal(e.to_string()))?;
    let mut notes = vec![format!(
        "strategy model: {}",
        run.params["strategy_source"].as_str().unwrap_or("unknown")
    )];
    if run.params["competency_model"].is_null() {
        notes.push("no competency model: no general statements were checked (coverage is empty); strategy predictions come from the strategy model alone".into());
    }
    Ok((run, report, notes))
}

/// What the offline (CLI) path needs: no job runner, so the jobs of a server on
/// the same database are left alone.
pub struct Offline<'a> {
    /// The store.
    pub store: &'a Store,
    /// A hub (events reach only in-process subscribers).
    pub hub: &'a StreamHub,
    /// The models.
    pub models: &'a Arc<ModelRegistry>,
}

/// Stores a planned run and executes it on the calling thread (the CLI's offline
/// path into the configured SQLite; no job). Blocking: `rt` runs the store calls.
/// Answers the run id and the final document.
pub fn run_inline(
    deps: &Offline<'_>,
    rt: &tokio::runtime::Handle,
    plan: RunPlan,
    sink: &dyn RunSink,
) -> Result<(String, Value), ServiceError> {
    let params = json!({"request": plan.request, "strategy_source": plan.models.source,
                        "competency_model": plan.models.competency_model,
                        "competency_model_file": plan.models.shipped_file, "total": plan.total()});
    let run_id = rt.block_on(deps.store.create_run(
        &plan.request.app,
        &plan.request.mode,
        status::RUNNING,
        &params,
    ))?;
    let r = execute_and_finish(deps, rt, &run_id, &plan, sink);
    r.map(|doc| (run_id, doc))
}

/// Resumes a stored run on the calling thread (CLI); see [`resume`].
pub fn resume_inline(
    deps: &Offline<'_>,
    rt: &tokio::runtime::Handle,
    run_id: &str,
    sink: &dyn RunSink,
) -> Result<Value, ServiceError> {
    let run = rt
        .block_on(deps.store.get_run(run_id))
        .map_err(|e| match e {
            crate::store::StoreError::NotFound { .. } => ServiceError::NotFound {
                what: "run",
                id: run_id.into(),
            },
            other => other.into(),
        })?;
    if run.status == status::SUCCEEDED {
        return Err(ServiceError::Conflict(format!(
            "run {run_id} already succeeded"
        )));
    }
    let plan = rt.block_on(replan(deps.store, deps.models, &run))?;
    rt.block_on(deps.store.update_run(run_id, status::RUNNING, None))?;
    execute_and_finish(deps, rt, run_id, &plan, sink)
}

fn execute_and_finish(
    deps: &Offline<'_>,
    rt: &tokio::runtime::Handle,
    run_id: &str,
    plan: &RunPlan,
    sink: &dyn RunSink,
) -> Result<Value, ServiceError> {
    let r = execute(deps.store, deps.hub, deps.models, rt, run_id, plan, sink);
    let (st, result) = match &r {
        Ok(doc) => (status::SUCCEEDED, Some(doc)),
        Err(_) if sink.cancelled() => (status::INTERRUPTED, None),
        Err(_) => (status::FAILED, None),
    };
    rt.block_on(deps.store.update_run(run_id, st, result))?;
    r
}
