//! General competency models (report §4.6) as a use case: build one from an
//! application's trajectories (a job on the HTTP API, a command on the CLI),
//! store it with its statements, list, page, export and import them.
//!
//! Start from [`load`] (a stored model by id, or an application's latest one).

use super::ServiceError;
use crate::competency::model::CompetencyModel;
use crate::store::{JsonRecord, RecordFilter, RecordKind, Store, StoreError};

/// Status of a model (and of its statements) once its build finished.
pub const READY: &str = "ready";
/// Status while a build runs (hidden from listings; removed when the build fails).
pub const BUILDING: &str = "building";

/// Parses a stored model row.
pub fn from_record(rec: &JsonRecord) -> Result<CompetencyModel, ServiceError> {
    serde_json::from_value(rec.data.clone()).map_err(|e| {
        ServiceError::Internal(format!(
            "stored competency model {} is unreadable: {e}",
            rec.id
        ))
    })
}

/// The stored, finished model `id` of `app`, or (without `id`) the application's
/// most recent finished model. A model of another application is an invalid
/// `model_id`; an unknown id, or one whose build has not finished (or was
/// interrupted), is not found.
#[tracing::instrument(skip(store))]
pub async fn load(
    store: &Store,
    app: &str,
    id: Option<&str>,
) -> Result<CompetencyModel, ServiceError> {
    let rec = match id {
        Some(id) => {
            let rec = store
                .get_record(RecordKind::Model, id)
                .await
                .map_err(|e| not_found(e, id))?;
            if rec.app != app {
                return Err(ServiceError::field(
                    "model_id",
                    format!(
                        "competency model `{id}` belongs to application `{}`, not `{app}`",
                        rec.app
                    ),
                ));
            }
            if rec.status != READY {
                return Err(ServiceError::NotFound {
                    what: "competency model",
                    id: id.to_string(),
                });
            }
            rec
        }
        None => store
            .latest_record(RecordKind::Model, &RecordFilter::app(app).status(READY))
            .await?
            .ok_or_else(|| ServiceError::NotFound {
                what: "competency model",
                id: format!("(latest of `{app}`)"),
            })?,
    };
    from_record(&rec)
}

fn not_found(e: StoreError, id: &str) -> ServiceError {
    match e {
        StoreError::NotFound { .. } => ServiceError::NotFound {
            what: "competency model",
            id: id.to_string(),
        },
        other => other.into(),
    }
}

// ---------------------------------------------------------------------------
// Build
// ---------------------------------------------------------------------------

use std::sync::Arc;

use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use super::Services;
use super::models::ModelRegistry;
use crate::app::{Application, ScenarioRange, Trajectory};
use crate::competency::CompetencyError;
use crate::competency::general::{self, BuildHooks, BuildInput, GeneralConfig, Imagined};
use crate::competency::model::{GeneralStatement, WorldModelRef};
use crate::jobs::JobCtx;
use crate::store::NewRecord;

/// Job kind of a model build.
pub const JOB_KIND: &str = "competency_model";

/// Body of `POST /apps/{app}/competency-models` (every field optional); the CLI
/// fills the same request from its flags.
#[derive(Clone, Debug, Default, Deserialize, Serialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct BuildRequest {
    /// Imagined trajectories to add (world-model forecasts from sampled
    /// scenarios; default 0, at most 20000).
    #[serde(default)]
    pub imagined: Option<usize>,
    /// Forecast samples per sampled scenario (default 10, 1–100).
    #[serde(default)]
    pub samples_per_scenario: Option<usize>,
    /// World model variant of the imagined data: `stochastic` (default) or
    /// `deterministic`.
    #[serde(default)]
    pub world_model: Option<String>,
    /// Expected version of the served world model: the build is refused (422)
    /// when another version is served, rather than silently using it.
    #[serde(default)]
    pub world_model_version: Option<String>,
    /// Use at most this many stored trajectories, newest first (default 10000).
    #[serde(default)]
    pub limit: Option<usize>,
    /// Maximum tree depth (default 3, 1–6).
    #[serde(default)]
    pub max_depth: Option<usize>,
    /// Minimum trajectories per tree leaf (default 20).
    #[serde(default)]
    pub min_leaf: Option<usize>,
    /// Smallest support of a stated leaf (default 30).
    #[serde(default)]
    pub min_n: Option<usize>,
    /// Seed of the imagined-scenario sampling and forecasts (default 0).
    #[serde(default)]
    pub seed: Option<u64>,
    /// Run the strategy pipeline (default true).
    #[serde(default)]
    pub strategies: Option<bool>,
    /// Fit per-strategy performance trees (default true).
    #[serde(default)]
    pub per_strategy: Option<bool>,
    /// Time limit of each strategy formula search in seconds (default 20, 0.1–120).
    #[serde(default)]
    pub formula_timeout_s: Option<f64>,
    /// Honest estimation (default true): trees grown and stated leaves chosen on
    /// a random half of the trajectories, every reported value and interval
    /// estimated on the other half.
    #[serde(default)]
    pub honest: Option<bool>,
    /// Where the strategy model comes from: `pipeline` (default: run the strategy
    /// pipeline on the real trajectories) or `shipped` (the application's
    /// `models/<app>/strategy.json`; its classifier labels the trajectories).
    #[serde(default)]
    pub strategy_model: Option<String>,
}

/// A checked build request (no data yet).
#[derive(Clone)]
pub struct BuildPlan {
    /// The application.
    pub app: Arc<dyn Application>,
    /// Tree and statement options.
    pub config: GeneralConfig,
    /// Imagined trajectories wanted.
    pub imagined: usize,
    /// Samples per sampled scenario.
    pub samples_per_scenario: usize,
    /// Stochastic world model (`pwm-stochastic`) or not.
    pub stochastic: bool,
    /// The served world model version checked at planning time (with imagined data).
    pub world_model_version: Option<String>,
    /// Stored trajectories to load.
    pub limit: usize,
}

impl BuildRequest {
    /// Validates the request against `app` and, when imagined data is asked for,
    /// against the registry's served world model. Errors name the field.
    pub fn plan(
        self,
        app: Arc<dyn Application>,
        models: &ModelRegistry,
    ) -> Result<BuildPlan, ServiceError> {
        let mut cfg = GeneralConfig {
            max_depth: self.max_depth.unwrap_or(3),
            min_leaf: self.min_leaf.unwrap_or(20),
            min_n: self.min_n.unwrap_or(30),
            seed: self.seed.unwrap_or(0),
            per_strategy: self.per_strategy.unwrap_or(true),
            honest: self.honest.unwrap_or(true),
            ..GeneralConfig::default()
        };
        cfg.validate()?;
        match self.strategy_model.as_deref().unwrap_or("pipeline") {
            "pipeline" => {}
            "shipped" if self.strategies == Some(false) => {
                return Err(ServiceError::field(
                    "strategy_model",
                    "`shipped` contradicts `strategies: false`",
                ));
            }
            "shipped" => {
                let app_id = app.spec().app.clone();
                match models.strategy_model_file(&app_id) {
                    Ok(Some(sm)) => cfg.strategy_model = Some(sm),
                    Ok(None) => {
                        return Err(ServiceError::field(
                            "strategy_model",
                            format!(
                                "`{app_id}` ships no strategy model (models/{app_id}/strategy.json)"
                            ),
                        ));
                    }
                    Err(e) => {
                        return Err(ServiceError::field(
                            "strategy_model",
                            format!("the shipped strategy model cannot be read: {e}"),
                        ));
                    }
                }
            }
            other => {
                return Err(ServiceError::field(
                    "strategy_model",
                    format!("`{other}` is not `pipeline` or `shipped`"),
                ));
            }
        }
        if self.strategies == Some(false) {
            cfg.strategy = None;
        } else if let (Some(t), Some(bc)) = (self.formula_timeout_s, cfg.strategy.as_mut()) {
            if !(0.1..=120.0).contains(&t) {
                return Err(ServiceError::field(
                    "formula_timeout_s",
                    "must be in [0.1, 120]",
                ));
            }
            bc.formula_timeout = std::time::Duration::from_secs_f64(t);
        }
        let imagined = self.imagined.unwrap_or(0);
        if imagined > 20_000 {
            return Err(ServiceError::field("imagined", "must be at most 20000"));
        }
        let per = self.samples_per_scenario.unwrap_or(10);
        if !(1..=100).contains(&per) {
            return Err(ServiceError::field(
                "samples_per_scenario",
                "must be in 1..=100",
            ));
        }
        let stochastic = match self.world_model.as_deref().unwrap_or("stochastic") {
            "stochastic" => true,
            "deterministic" => false,
            other => {
                return Err(ServiceError::field(
                    "world_model",
                    format!("`{other}` is not `stochastic` or `deterministic`"),
                ));
            }
        };
        let limit = self.limit.unwrap_or(10_000);
        if limit == 0 || limit > 100_000 {
            return Err(ServiceError::field("limit", "must be between 1 and 100000"));
        }
        let app_id = app.spec().app.clone();
        let served = models
            .served_meta(&app_id, stochastic)
            .and_then(|m| m.get("version").and_then(Value::as_str).map(str::to_string));
        if let Some(want) = &self.world_model_version
            && served.as_deref() != Some(want.as_str())
        {
            return Err(ServiceError::field(
                "world_model_version",
                match &served {
                    Some(s) => format!("version `{want}` is no longer served (served: `{s}`)"),
                    None => {
                        format!("version `{want}` is not served: `{app_id}` has no world model")
                    }
                },
            ));
        }
        if imagined > 0 && served.is_none() {
            return Err(ServiceError::field(
                "imagined",
                format!(
                    "`{app_id}` has no served {} world model to imagine trajectories with",
                    crate::pwm::artefact_name(stochastic)
                ),
            ));
        }
        Ok(BuildPlan {
            app,
            config: cfg,
            imagined,
            samples_per_scenario: per,
            stochastic,
            world_model_version: if imagined > 0 { served } else { None },
            limit,
        })
    }
}

impl BuildPlan {
    /// The effective settings (what a job records as its parameters).
    pub fn params(&self, real: usize) -> Value {
        json!({
            "real": real, "imagined": self.imagined,
            "samples_per_scenario": self.samples_per_scenario,
            "world_model": if self.stochastic { "stochastic" } else { "deterministic" },
            "world_model_version": self.world_model_version,
            "max_depth": self.config.max_depth, "min_leaf": self.config.min_leaf,
            "min_n": self.config.min_n, "seed": self.config.seed,
            "strategies": self.config.strategy.is_some(), "per_strategy": self.config.per_strategy,
            "honest": self.config.honest,
            "strategy_model": if self.config.strategy_model.is_some() { "shipped" } else { "pipeline" },
        })
    }

    /// Forecasts the imagined trajectories: `ceil(imagined / samples_per_scenario)`
    /// scenarios sampled from the application's default range (stochastic
    /// variant, seed `seed`), each forecast from its start by the served world
    /// model in closed loop with the agent. Blocking. Refuses (422
    /// `world_model_version`) when the served version changed since planning.
    pub fn imagine(
        &self,
        models: &ModelRegistry,
        cancelled: &dyn Fn() -> bool,
        progress: &mut dyn FnMut(f64, &str),
    ) -> Result<Option<Imagined>, ServiceError> {
        if self.imagined == 0 {
            return Ok(None);
        }
        let n_scen = self.imagined.div_ceil(self.samples_per_scenario);
        let scenarios = super::episodes::sample_scenarios(
            self.app.as_ref(),
            n_scen,
            self.config.seed,
            &ScenarioRange::default(),
            true,
        )?;
        let f = models.forecaster(self.app.clone(), self.stochastic)?;
        let mut trajectories = Vec::with_capacity(self.imagined);
        let mut members = Vec::with_capacity(self.imagined);
        let mut version = None;
        for (i, sc) in scenarios.iter().enumerate() {
            if cancelled() {
                return Err(ServiceError::Conflict("cancelled".into()));
            }
            let k = self
                .samples_per_scenario
                .min(self.imagined - trajectories.len());
            let fc =
                f.lock()
                    .forecast(sc, None, k, None, self.config.seed.wrapping_add(i as u64))?;
            if let Some(want) = &self.world_model_version
                && &fc.model_version != want
            {
                return Err(ServiceError::field(
                    "world_model_version",
                    format!(
                        "version `{want}` is no longer served (served: `{}`)",
                        fc.model_version
                    ),
                ));
            }
            version.get_or_insert_with(|| fc.model_version.clone());
            for s in 0..fc.samples.len() {
                trajectories.push(Trajectory {
                    id: None,
                    app: fc.app.clone(),
                    scenario: sc.clone(),
                    policy: "imagined".into(),
                    states: fc.samples[s].clone(),
                    tasks: fc.tasks.get(s).cloned().unwrap_or_default(),
                    actions: fc.actions.get(s).cloned().unwrap_or_default(),
                    rewards: Vec::new(),
                    events: Vec::new(),
                    outcome: fc.outcomes[s].clone(),
                });
                members.push(fc.members.get(s).copied().unwrap_or(0));
            }
            progress(
                0.02 + 0.1 * (i + 1) as f64 / n_scen as f64,
                &format!(
                    "imagined {} of {} trajectories",
                    trajectories.len(),
                    self.imagined
                ),
            );
        }
        Ok(Some(Imagined {
            trajectories,
            members,
            world_model: WorldModelRef {
                variant: if self.stochastic {
                    "stochastic".into()
                } else {
                    "deterministic".into()
                },
                version: version.unwrap_or_default(),
            },
            scenarios: n_scen,
        }))
    }

    /// Imagines (if asked) and builds the model from `real`. Blocking.
    pub fn run(
        &self,
        models: &ModelRegistry,
        id: &str,
        real: &[Trajectory],
        statement: &mut dyn FnMut(&GeneralStatement) -> Result<(), CompetencyError>,
        progress: &mut dyn FnMut(f64, &str),
        cancelled: &dyn Fn() -> bool,
    ) -> Result<CompetencyModel, ServiceError> {
        let t0 = std::time::Instant::now();
        let imagined = self.imagine(models, cancelled, progress)?;
        let imagine_s = t0.elapsed().as_secs_f64();
        let mut hooks = BuildHooks {
            statement,
            progress,
            cancelled,
        };
        let mut model = general::build(
            BuildInput {
                app: self.app.as_ref(),
                id,
                created_at: crate::store::rfc3339(crate::store::now_micros()),
                real,
                imagined: imagined.as_ref(),
            },
            &self.config,
            &mut hooks,
        )?;
        // The build trajectories' labels are not needed to label new ones.
        if let Some(sm) = model.strategy_model.as_mut() {
            sm.trajectories.clear();
        }
        model.seconds.insert("imagine".into(), imagine_s);
        model
            .seconds
            .insert("total".into(), t0.elapsed().as_secs_f64());
        Ok(model)
    }
}

/// A started build job.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct BuildStarted {
    /// Job id, also the id of the model it builds.
    pub id: String,
    /// Stream topic of its progress and statements, `jobs/{id}`.
    pub topic: String,
    /// Topic every statement of the application is published on, `apps/{app}/statements`.
    pub statements_topic: String,
    /// Where to poll the job.
    pub job_url: String,
    /// Where the model will be.
    pub url: String,
    /// Real trajectories it starts from.
    pub real: usize,
}

/// The topic every statement of `app` is published on.
pub fn statements_topic(app: &str) -> String {
    format!("apps/{app}/statements")
}

/// Checks the request, loads the stored trajectories and starts the build job:
/// the model row (status `building`, id = job id) is written first; each
/// statement is stored (status `building`) and published on
/// `apps/{app}/statements` and `jobs/{id}` (kind `statement`) as it is produced;
/// at the end the model and its statements become `ready` in one transaction. A
/// failed or cancelled build is deleted; one interrupted by a restart stays
/// `building`, hidden, with its job `interrupted`.
#[tracing::instrument(skip(services, req))]
pub async fn start_build(
    services: &Services,
    app_id: &str,
    req: BuildRequest,
) -> Result<BuildStarted, ServiceError> {
    let request = serde_json::to_value(&req).map_err(|e| ServiceError::Internal(e.to_string()))?;
    let build = PreparedBuild::prepare(&services.store, &services.models, app_id, req).await?;
    let params = build.plan.params(build.real.len());
    let n_real = build.real.len();
    let id = match super::run_queue::dispatch_job(
        services,
        JOB_KIND,
        Some(app_id),
        params.clone(),
        &request,
        &[(0, 1)],
    )
    .await?
    {
        Some(id) => id,
        None => {
            let (store, models) = (services.store.clone(), services.models.clone());
            let handle = tokio::runtime::Handle::current();
            services
                .jobs
                .spawn(JOB_KIND, Some(app_id), params, move |ctx| {
                    build.run(&ctx, &store, &models, &handle)
                })
                .await?
        }
    };
    Ok(BuildStarted {
        topic: format!("jobs/{id}"),
        statements_topic: statements_topic(app_id),
        job_url: format!("/api/v1/jobs/{id}"),
        url: format!("/api/v1/apps/{app_id}/competency-models/{id}"),
        id,
        real: n_real,
    })
}

/// A checked build request with the stored trajectories it starts from: what
/// [`start_build`] runs in-process, and what a worker node rebuilds from the
/// job's stored request (`cluster::jobs`).
pub struct PreparedBuild {
    app: String,
    plan: BuildPlan,
    real: Vec<Trajectory>,
}

impl PreparedBuild {
    /// Checks the request and loads the stored trajectories (422 naming the
    /// field when there are none or too few).
    pub async fn prepare(
        store: &Store,
        models: &ModelRegistry,
        app_id: &str,
        req: BuildRequest,
    ) -> Result<PreparedBuild, ServiceError> {
        let app = super::resolve_app(app_id)?;
        let plan = req.plan(app, models)?;
        let real = store.list_trajectories(app_id, plan.limit).await?;
        if real.is_empty() {
            return Err(ServiceError::field(
                "episodes",
                format!("no stored trajectories of `{app_id}`: simulate some first"),
            ));
        }
        let need = plan.config.min_n.max(2 * plan.config.min_leaf);
        if real.len() + plan.imagined < need {
            return Err(ServiceError::field(
                "min_leaf",
                format!(
                    "{} trajectories are fewer than the {need} min_n / min_leaf need",
                    real.len() + plan.imagined
                ),
            ));
        }
        Ok(PreparedBuild {
            app: app_id.to_string(),
            plan,
            real,
        })
    }

    /// The build job's body (blocking; `handle` runs the store calls): the
    /// model row `ctx.id()` is written first, each statement is stored and
    /// published as it is produced, and at the end the model becomes `ready`
    /// (a failed or cancelled build is discarded). Answers the job's result.
    pub fn run(
        self,
        ctx: &JobCtx,
        store: &Store,
        models: &ModelRegistry,
        handle: &tokio::runtime::Handle,
    ) -> anyhow::Result<Value> {
        let PreparedBuild {
            app: app_s,
            plan,
            real,
        } = self;
        let id = ctx.id().to_string();
        let stub = json!({"id": id, "app": app_s, "status": BUILDING});
        handle.block_on(store.insert_record(
            RecordKind::Model,
            NewRecord::new(&app_s, &stub).status(BUILDING).with_id(&id),
        ))?;
        let topic = statements_topic(&app_s);
        let mut statement = |s: &GeneralStatement| -> Result<(), CompetencyError> {
            let doc =
                serde_json::to_value(s).map_err(|e| CompetencyError::Forecast(e.to_string()))?;
            handle
                .block_on(
                    store.insert_record(
                        RecordKind::Statement,
                        NewRecord::new(&app_s, &doc)
                            .model(&id)
                            .status(BUILDING)
                            .with_id(&s.id),
                    ),
                )
                .map_err(|e| CompetencyError::Forecast(format!("storing a statement: {e}")))?;
            let event = json!({"model_id": id, "statement": doc});
            ctx.publish(&topic, "statement", event.clone());
            ctx.publish(&ctx.topic(), "statement", event);
            Ok(())
        };
        let built = plan.run(
            models,
            &id,
            &real,
            &mut statement,
            &mut |f, m| ctx.progress(f, m),
            &|| ctx.is_cancelled(),
        );
        match built {
            Ok(model) => {
                let doc = serde_json::to_value(&model)?;
                handle.block_on(store.publish_competency_model(&id, &doc))?;
                let summary = json!({
                    "model_id": id, "statements": model.statements.len(),
                    "trees": model.trees.len(), "data": model.data,
                    "url": format!("/api/v1/apps/{app_s}/competency-models/{id}"),
                });
                ctx.publish(&topic, "model_ready", summary.clone());
                Ok(summary)
            }
            Err(e) => {
                if let Err(d) = handle.block_on(store.discard_competency_model(&id)) {
                    tracing::warn!(error = %d, "could not discard a failed competency model");
                }
                Err(e.into())
            }
        }
    }
}

// ---------------------------------------------------------------------------
// Reading, paging, export and import
// ---------------------------------------------------------------------------

use crate::competency::model::{DataSummary, TreeKind};
use crate::store::JobStatus;

/// One tree of a model, without its nodes.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct TreeSummary {
    /// Tree id (`strategy:c1`, `success`, `final_distance|c1.s2` …).
    pub id: String,
    /// Position in the model's tree list (also accepted in tree URLs).
    pub index: usize,
    /// What it predicts.
    pub kind: TreeKind,
    /// Category (strategy trees, per-strategy trees).
    pub category: Option<String>,
    /// Strategy (per-strategy trees).
    pub strategy: Option<String>,
    /// Performance measure.
    pub metric: String,
    /// Trajectories it was fitted on.
    pub n: usize,
    /// Leaves.
    pub leaves: usize,
    /// Its SVG.
    pub svg_url: String,
}

/// A strategy of a model, in short.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct StrategySummary {
    /// Category id.
    pub category: String,
    /// Strategy id.
    pub id: String,
    /// English.
    pub english: String,
    /// Build trajectories in its cluster.
    pub count: usize,
}

/// A stored model in short (what listings and `GET …/{id}` answer; the full
/// document is `GET …/{id}/export`).
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct ModelSummary {
    /// Model id.
    pub id: String,
    /// Application.
    pub app: String,
    /// `ready` (or `building` while its build runs).
    pub status: String,
    /// Created (RFC 3339).
    pub created_at: String,
    /// The world model of the imagined data.
    pub world_model: Option<WorldModelRef>,
    /// Whether that world model version is still the served one (null without imagined data).
    pub world_model_served: Option<bool>,
    /// Data counts.
    pub data: DataSummary,
    /// Number of statements.
    pub statements: usize,
    /// The strategies.
    pub strategies: Vec<StrategySummary>,
    /// The trees.
    pub trees: Vec<TreeSummary>,
    /// Seconds per stage.
    pub seconds: std::collections::BTreeMap<String, f64>,
    /// Notes of the build.
    pub notes: Vec<String>,
    /// Its statements (paged).
    pub statements_url: String,
}

/// Whether `model`'s world model is the one `models` serves now (null without one).
pub fn world_model_served(models: &ModelRegistry, model: &CompetencyModel) -> Option<bool> {
    model.world_model.as_ref().map(|w| {
        models
            .served_meta(&model.app, w.variant == "stochastic")
            .and_then(|m| m.get("version").and_then(Value::as_str).map(str::to_string))
            .is_some_and(|v| v == w.version)
    })
}

/// Refuses a model whose world model version is no longer served (422
/// `model_id`, saying which version is served): what an assessment that relies
/// on the model's imagined data must check first.
pub fn require_served_world_model(
    models: &ModelRegistry,
    model: &CompetencyModel,
) -> Result<(), ServiceError> {
    if world_model_served(models, model) == Some(false)
        && let Some(w) = &model.world_model
    {
        let served = models
            .served_meta(&model.app, w.variant == "stochastic")
            .and_then(|m| m.get("version").and_then(Value::as_str).map(str::to_string));
        return Err(ServiceError::field(
            "model_id",
            format!(
                "competency model `{}` was built with world model version `{}`, which is no longer served ({})",
                model.id,
                w.version,
                served.map_or("none is".to_string(), |s| format!("`{s}` is"))
            ),
        ));
    }
    Ok(())
}

/// The summary of a model.
pub fn summary(models: &ModelRegistry, model: &CompetencyModel, status: &str) -> ModelSummary {
    let base = format!("/api/v1/apps/{}/competency-models/{}", model.app, model.id);
    ModelSummary {
        id: model.id.clone(),
        app: model.app.clone(),
        status: status.to_string(),
        created_at: model.created_at.clone(),
        world_model: model.world_model.clone(),
        world_model_served: world_model_served(models, model),
        data: model.data.clone(),
        statements: model.statements.len(),
        strategies: model
            .strategy_model
            .iter()
            .flat_map(|sm| &sm.categories)
            .flat_map(|c| {
                c.strategies.iter().map(|s| StrategySummary {
                    category: c.id.clone(),
                    id: s.id.clone(),
                    english: s.english.clone(),
                    count: s.count,
                })
            })
            .collect(),
        trees: model
            .trees
            .iter()
            .enumerate()
            .map(|(i, t)| TreeSummary {
                id: t.id.clone(),
                index: i,
                kind: t.kind,
                category: t.category.clone(),
                strategy: t.strategy.clone(),
                metric: t.metric.clone(),
                n: t.n,
                leaves: t.tree.leaves().len(),
                svg_url: format!("{base}/trees/{i}/image.svg"),
            })
            .collect(),
        seconds: model.seconds.clone(),
        notes: model.notes.clone(),
        statements_url: format!("{base}/statements"),
    }
}

/// The finished models of `app`, newest first (at most `limit`, 1–1000).
pub async fn list(
    store: &Store,
    models: &ModelRegistry,
    app: &str,
    limit: usize,
) -> Result<Vec<ModelSummary>, ServiceError> {
    super::resolve_app(app)?;
    if !(1..=1000).contains(&limit) {
        return Err(ServiceError::field("limit", "must be in 1..=1000"));
    }
    let recs = store
        .list_records(
            RecordKind::Model,
            &RecordFilter::app(app).status(READY),
            limit,
        )
        .await?;
    recs.iter()
        .map(|r| Ok(summary(models, &from_record(r)?, &r.status)))
        .collect()
}

/// Model `id` of `app` as a route sees it: unknown, of another application, or
/// not finished → 404 (a model of another application says so).
pub async fn get(store: &Store, app: &str, id: &str) -> Result<CompetencyModel, ServiceError> {
    super::resolve_app(app)?;
    load(store, app, Some(id)).await.map_err(|e| match e {
        ServiceError::InvalidField { .. } => ServiceError::NotFound {
            what: "competency model",
            id: format!("{id}` of application `{app}"),
        },
        other => other,
    })
}

/// Query of `GET …/competency-models/{id}/statements`.
#[derive(Debug, Default, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct StatementsQuery {
    /// `any` (statements about all strategies), a category id (`c1`: its
    /// statements) or a strategy id (`c1.s2`).
    pub strategy: Option<String>,
    /// Only statements with at least this support.
    pub min_n: Option<usize>,
    /// Only statements of this tree (a tree id of the model).
    pub tree: Option<String>,
    /// Page size, 1–1000 (default 50).
    #[param(minimum = 1, maximum = 1000)]
    pub limit: Option<usize>,
    /// `next_cursor` of the previous page (omit for the first page).
    pub cursor: Option<String>,
}

/// One page of statements, in model order.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct StatementsPage {
    /// The statements of this page.
    pub items: Vec<GeneralStatement>,
    /// Pass as `cursor` for the next page; `null` on the last page.
    pub next_cursor: Option<String>,
    /// Statements matching the filters, over all pages.
    pub total: usize,
    /// `ready`, or `building` while the build runs (more may follow).
    pub status: String,
}

/// The statements of model `id` of `app`, filtered and paged (model order). A
/// model whose build is still running answers the statements stored so far (so a
/// client that subscribed late catches up); an interrupted or failed build is not
/// found.
pub async fn statements(
    services: &Services,
    app: &str,
    id: &str,
    q: StatementsQuery,
) -> Result<StatementsPage, ServiceError> {
    super::resolve_app(app)?;
    let rec = services
        .store
        .get_record(RecordKind::Model, id)
        .await
        .map_err(|e| not_found(e, id))?;
    if rec.app != app {
        return Err(ServiceError::NotFound {
            what: "competency model",
            id: format!("{id}` of application `{app}"),
        });
    }
    let known: Option<CompetencyModel> = if rec.status == READY {
        Some(from_record(&rec)?)
    } else {
        let running = services
            .jobs
            .get(id)
            .await
            .is_ok_and(|j| matches!(j.status, JobStatus::Running | JobStatus::Queued));
        if !running {
            return Err(ServiceError::NotFound {
                what: "competency model",
                id: id.to_string(),
            });
        }
        None
    };
    let limit = q.limit.unwrap_or(50);
    if !(1..=1000).contains(&limit) {
        return Err(ServiceError::field("limit", "must be in 1..=1000"));
    }
    if let (Some(s), Some(m)) = (&q.strategy, &known) {
        m.check_strategy_id(s)?;
    }
    if let (Some(t), Some(m)) = (&q.tree, &known)
        && !m.trees.iter().any(|x| &x.id == t)
    {
        return Err(ServiceError::field(
            "tree",
            format!("`{t}` is not a tree of this model"),
        ));
    }
    let rows = services
        .store
        .list_records(
            RecordKind::Statement,
            &RecordFilter::app(app).model(id),
            1_000_000,
        )
        .await?;
    let mut all: Vec<GeneralStatement> = rows
        .iter()
        .map(|r| {
            serde_json::from_value(r.data.clone())
                .map_err(|e| ServiceError::Internal(format!("stored statement {}: {e}", r.id)))
        })
        .collect::<Result<_, _>>()?;
    all.sort_by_key(|s| s.index);
    let keep = |s: &GeneralStatement| {
        let by_strategy = match q.strategy.as_deref() {
            None => true,
            Some("any") => s.strategy.is_none(),
            Some(x) => s
                .strategy
                .as_ref()
                .is_some_and(|st| st.category == x || st.strategy == x),
        };
        by_strategy
            && q.min_n.is_none_or(|m| s.n >= m)
            && q.tree.as_deref().is_none_or(|t| s.tree == t)
    };
    let filtered: Vec<GeneralStatement> = all.into_iter().filter(keep).collect();
    let total = filtered.len();
    let start = match q.cursor.as_deref() {
        None => 0,
        Some(c) => {
            let at: usize = c.parse().map_err(|_| {
                ServiceError::field("cursor", "not a cursor of this listing (use next_cursor)")
            })?;
            if at >= total {
                return Err(ServiceError::field(
                    "cursor",
                    format!("{at} is beyond the end ({total} statements match)"),
                ));
            }
            at
        }
    };
    let end = (start + limit).min(total);
    Ok(StatementsPage {
        items: filtered[start..end].to_vec(),
        next_cursor: (end < total).then(|| end.to_string()),
        total,
        status: rec.status,
    })
}

/// The SVG of tree `tree` (its id or its index) of model `id`.
pub async fn tree_svg(
    store: &Store,
    app: &str,
    id: &str,
    tree: &str,
) -> Result<String, ServiceError> {
    let model = get(store, app, id).await?;
    let t = model
        .trees
        .iter()
        .enumerate()
        .find(|(i, t)| t.id == tree || i.to_string() == tree)
        .map(|(_, t)| t)
        .ok_or_else(|| ServiceError::NotFound {
            what: "tree",
            id: format!("{tree}` of competency model `{id}"),
        })?;
    Ok(crate::conditions::tree_svg(&t.tree))
}

/// Stores an exported model document under `app`: checked ([`CompetencyModel::validate`],
/// its application must be `app`, its id free: 409 otherwise) and written with
/// its statements, visible once complete. Returns its summary.
pub async fn import(
    store: &Store,
    models: &ModelRegistry,
    app: &str,
    model: CompetencyModel,
) -> Result<ModelSummary, ServiceError> {
    super::resolve_app(app)?;
    if model.app != app {
        return Err(ServiceError::field(
            "app",
            format!("the document is a model of `{}`, not `{app}`", model.app),
        ));
    }
    model.validate()?;
    match store.get_record(RecordKind::Model, &model.id).await {
        Ok(_) => {
            return Err(ServiceError::Conflict(format!(
                "a competency model `{}` already exists",
                model.id
            )));
        }
        Err(StoreError::NotFound { .. }) => {}
        Err(e) => return Err(e.into()),
    }
    let stub = json!({"id": model.id, "app": app, "status": BUILDING});
    store
        .insert_record(
            RecordKind::Model,
            NewRecord::new(app, &stub)
                .status(BUILDING)
                .with_id(&model.id),
        )
        .await?;
    let docs: Vec<Value> = model
        .statements
        .iter()
        .map(serde_json::to_value)
        .collect::<Result<_, _>>()
        .map_err(|e| ServiceError::Internal(e.to_string()))?;
    let recs: Vec<NewRecord<'_>> = docs
        .iter()
        .zip(&model.statements)
        .map(|(d, s)| {
            NewRecord::new(app, d)
                .model(&model.id)
                .status(BUILDING)
                .with_id(&s.id)
        })
        .collect();
    let written = async {
        store.insert_records(RecordKind::Statement, &recs).await?;
        let doc = serde_json::to_value(&model)?;
        store.publish_competency_model(&model.id, &doc).await
    }
    .await;
    if let Err(e) = written {
        let _ = store.discard_competency_model(&model.id).await;
        return Err(match e {
            // A statement id already taken (by another model) is the document's fault.
            StoreError::Db(sqlx::Error::Database(d)) if d.is_unique_violation() => {
                ServiceError::Conflict("a statement id of the document already exists".into())
            }
            other => other.into(),
        });
    }
    Ok(summary(models, &model, READY))
}
