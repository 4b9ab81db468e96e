//! `POST /api/v1/apps/{app}/episodes`: simulate episodes of any registered
//! application with its trained agent or a random policy, store the trajectories in
//! SQLite and answer with them. Small batches (≤ [`DIRECT_MAX`] episodes) are run on
//! the blocking pool and answered directly (201); larger ones become a job (202)
//! whose progress is published on `jobs/{id}` and whose result lists the stored ids.
//!
//! Scenarios come from the request (`scenarios`, validated one by one, errors name
//! `scenarios[i].params.x`) or are sampled from a seed inside `range` / a named
//! `condition` (overlaid on the application's default range), exactly like
//! `alpaca simulate`.

use axum::extract::{Path, State};
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::jobs::JobStarted;
use super::{ApiError, AppState, Json};
use crate::app::{
    AppError, Application, EpisodeRequest, Expectations, Scenario, ScenarioRange, Trajectory,
};

/// Largest batch answered directly; bigger ones run as a job.
pub const DIRECT_MAX: usize = 32;
/// Largest batch accepted at all.
pub const MAX_EPISODES: i64 = 100_000;

/// Routes of this resource (nested under `/api/v1`).
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(create_episodes))
}

fn default_policy() -> String {
    "agent".into()
}

fn yes() -> bool {
    true
}

/// Body of `POST /apps/{app}/episodes`.
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct EpisodesRequest {
    /// `agent` (the trained default), `random`, or an application-specific policy.
    #[serde(default = "default_policy")]
    pub policy: String,
    /// Number of scenarios to sample (ignored when `scenarios` is given; default 1).
    #[serde(default)]
    pub episodes: Option<i64>,
    /// Seed of the scenario sampler.
    #[serde(default)]
    pub seed: u64,
    /// Sample stochastic scenarios.
    #[serde(default)]
    pub stochastic: bool,
    /// Explicit scenarios to run instead of sampling.
    #[serde(default)]
    pub scenarios: Option<Vec<Scenario>>,
    /// Range overlaid on the default range when sampling.
    #[serde(default)]
    pub range: Option<ScenarioRange>,
    /// Named condition of the application, overlaid after `range`.
    #[serde(default)]
    pub condition: Option<String>,
    /// Operator expectations passed to the agent.
    #[serde(default)]
    pub expectations: Option<Expectations>,
    /// Store the trajectories (default true).
    #[serde(default = "yes")]
    pub store: bool,
}

/// Answer of a directly run batch.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct EpisodesResponse {
    /// Application id.
    pub app: String,
    /// Store ids, in order (empty when `store` was false).
    pub ids: Vec<String>,
    /// The trajectories (with their ids when stored).
    pub trajectories: Vec<Trajectory>,
    /// Counts, success rate, end reasons, behaviours, mean metrics.
    #[schema(value_type = Object)]
    pub summary: Value,
}

/// A batch validated into runnable requests.
struct Batch {
    reqs: Vec<EpisodeRequest>,
}

fn prefix(e: AppError, at: &str) -> ApiError {
    match e {
        AppError::InvalidField { field, message } => {
            ApiError::invalid_field(format!("{at}{field}"), message)
        }
        other => other.into(),
    }
}

fn build_batch(app: &dyn Application, req: EpisodesRequest) -> Result<Batch, ApiError> {
    app.agent(&req.policy).map_err(|e| prefix(e, ""))?;
    let expectations = req.expectations.unwrap_or_default();
    if let Some(v) = expectations.min_speed
        && (!v.is_finite() || v < 0.0)
    {
        return Err(ApiError::invalid_field(
            "expectations.min_speed",
            "must be a finite number ≥ 0",
        ));
    }
    let scenarios = match req.scenarios {
        Some(list) => {
            if list.is_empty() {
                return Err(ApiError::invalid_field("scenarios", "must not be empty"));
            }
            if list.len() as i64 > MAX_EPISODES {
                return Err(ApiError::invalid_field(
                    "scenarios",
                    format!("at most {MAX_EPISODES} scenarios"),
                ));
            }
            for (i, s) in list.iter().enumerate() {
                app.validate_scenario(s)
                    .map_err(|e| prefix(e, &format!("scenarios[{i}].")))?;
            }
            list
        }
        None => {
            let n = req.episodes.unwrap_or(1);
            if !(1..=MAX_EPISODES).contains(&n) {
                return Err(ApiError::invalid_field(
                    "episodes",
                    format!("must be between 1 and {MAX_EPISODES}, got {n}"),
                ));
            }
            let mut range = req.range.unwrap_or_default();
            if let Some(name) = &req.condition {
                let conds = app.conditions();
                let Some(c) = conds.iter().find(|c| &c.name == name) else {
                    let known: Vec<&str> = conds.iter().map(|c| c.name.as_str()).collect();
                    return Err(ApiError::invalid_field(
                        "condition",
                        format!("unknown condition `{name}` (known: {})", known.join(", ")),
                    ));
                };
                range = range.overlay(&c.range);
            }
            crate::app::cli::sample_scenarios(app, n as usize, req.seed, &range, req.stochastic)
                .map_err(|e| match e.downcast::<AppError>() {
                    Ok(a) => prefix(a, ""),
                    Err(other) => ApiError::internal(format!("{other:#}")),
                })?
        }
    };
    Ok(Batch {
        reqs: scenarios
            .into_iter()
            .map(|scenario| EpisodeRequest {
                scenario,
                policy: req.policy.clone(),
                expectations: expectations.clone(),
            })
            .collect(),
    })
}

/// Simulates episodes (small batches directly, large ones as a job) and stores them.
#[utoipa::path(
    post,
    path = "/apps/{app}/episodes",
    tag = "episodes",
    params(("app" = String, Path, description = "Application id, e.g. `pusher`")),
    request_body = EpisodesRequest,
    responses(
        (status = 201, description = "Episodes run and stored", body = EpisodesResponse),
        (status = 202, description = "Large batch: a job was started", body = JobStarted),
        (status = 404, description = "Unknown application", body = crate::error::ErrorBody),
        (status = 422, description = "Invalid field", body = crate::error::ErrorBody),
        (status = 503, description = "The agent's model is unavailable", body = crate::error::ErrorBody),
    ),
    security(("bearer" = []))
)]
async fn create_episodes(
    State(state): State<AppState>,
    Path(app_id): Path<String>,
    Json(req): Json<EpisodesRequest>,
) -> Result<Response, ApiError> {
    let app = crate::app::get(&app_id)?;
    let store_them = req.store;
    let batch = {
        let app = app.clone();
        crate::telemetry::spawn_blocking_with_span(move || build_batch(app.as_ref(), req))
            .await
            .map_err(|e| ApiError::internal(format!("validation task: {e}")))??
    };
    let n = batch.reqs.len();
    if n <= DIRECT_MAX {
        let app2 = app.clone();
        let reqs = batch.reqs;
        let results = crate::telemetry::spawn_blocking_with_span(move || {
            crate::app::run_episodes_parallel(app2.as_ref(), &reqs)
        })
        .await
        .map_err(|e| ApiError::internal(format!("simulation task: {e}")))?;
        let mut trajs = Vec::with_capacity(n);
        for r in results {
            trajs.push(r?);
        }
        let ids = if store_them {
            state.store.insert_trajectories(&trajs, None).await?
        } else {
            Vec::new()
        };
        for (t, id) in trajs.iter_mut().zip(&ids) {
            t.id = Some(id.clone());
        }
        let summary = crate::app::cli::summarize(app.as_ref(), &trajs);
        let body = EpisodesResponse {
            app: app_id,
            ids,
            trajectories: trajs,
            summary,
        };
        return Ok((StatusCode::CREATED, Json(body)).into_response());
    }
    let params = json!({"episodes": n, "policy": batch.reqs[0].policy, "store": store_them});
    let store = state.store.clone();
    let app_for_job = app.clone();
    let id = state
        .jobs
        .spawn("episodes", Some(&app_id), params, move |ctx| {
            let handle = tokio::runtime::Handle::current();
            let mut ids: Vec<String> = Vec::with_capacity(n);
            let mut successes = 0usize;
            const CHUNK: usize = 64;
            for (c, chunk) in batch.reqs.chunks(CHUNK).enumerate() {
                ctx.check_cancelled()?;
                let trajs: Vec<Trajectory> = crate::app::run_episodes_parallel(app_for_job.as_ref(), chunk)
                    .into_iter()
                    .collect::<Result<_, _>>()?;
                successes += trajs.iter().filter(|t| t.outcome.success).count();
                if store_them {
                    ids.extend(handle.block_on(store.insert_trajectories(&trajs, None))?);
                }
                let done = (c * CHUNK + chunk.len()).min(n);
                ctx.progress(done as f64 / n as f64, format!("{done} of {n} episodes"));
            }
            Ok(json!({"episodes": n, "successes": successes, "success_rate": successes as f64 / n as f64, "ids": ids}))
        })
        .await?;
    Ok((StatusCode::ACCEPTED, Json(JobStarted::new(id))).into_response())
}
