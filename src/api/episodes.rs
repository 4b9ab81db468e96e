//! `POST /api/v1/apps/{app}/episodes`: simulate episodes of any registered
//! application with its trained agent or a random policy, store the trajectories in
//! SQLite and answer with them. Small batches (≤ [`DIRECT_MAX`] episodes) are run on
//! the blocking pool and answered directly (201); larger ones become a job (202)
//! whose progress is published on `jobs/{id}` and whose result lists the stored ids.
//!
//! Parse → call → render: the body is a [`crate::service::episodes::EpisodesRequest`]
//! (shared with `alpaca simulate`), validated into a plan and run by
//! [`crate::service::episodes`].

use axum::extract::{Path, State};
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use serde::Serialize;
use serde_json::{Value, json};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::jobs::JobStarted;
use super::{ApiError, AppState, Json};
use crate::app::Trajectory;
use crate::service::episodes::{EpisodePlan, JOB_KIND, JobPart, summarize};
pub use crate::service::episodes::{EpisodesRequest, MAX_EPISODES};
use crate::telemetry::spawn_blocking_with_span;

/// Largest batch answered directly; bigger ones run as a job.
pub const DIRECT_MAX: usize = 32;

/// Routes of this resource (nested under `/api/v1`).
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(create_episodes))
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
        (status = 404, description = "Unknown application", body = crate::api::error::ErrorBody),
        (status = 422, description = "Invalid field", body = crate::api::error::ErrorBody),
        (status = 503, description = "The agent's model is unavailable", body = crate::api::error::ErrorBody),
    ),
    security(("bearer" = []))
)]
async fn create_episodes(
    State(state): State<AppState>,
    Path(app_id): Path<String>,
    Json(req): Json<EpisodesRequest>,
) -> Result<Response, ApiError> {
    let app = crate::service::resolve_app(&app_id)?;
    // What a worker node plans the batch from again, when one runs it.
    let req_doc = serde_json::to_value(&req).map_err(ApiError::internal)?;
    let plan: EpisodePlan = spawn_blocking_with_span(move || req.plan(app))
        .await
        .map_err(|e| ApiError::internal(format!("validation task: {e}")))??;
    let n = plan.len();
    let store = state.store.clone();
    let rt = tokio::runtime::Handle::current();
    if n <= DIRECT_MAX {
        let (plan, trajs) = spawn_blocking_with_span(move || {
            let mut out = Vec::with_capacity(n);
            plan.run_stored(&store, &rt, n, &mut |chunk, _| {
                out.extend(chunk);
                Ok(())
            })
            .map(|_| (plan, out))
        })
        .await
        .map_err(|e| ApiError::internal(format!("simulation task: {e}")))??;
        let ids = trajs.iter().filter_map(|t| t.id.clone()).collect();
        let summary = summarize(plan.app.as_ref(), &trajs);
        let body = EpisodesResponse {
            app: app_id,
            ids,
            trajectories: trajs,
            summary,
        };
        return Ok((StatusCode::CREATED, Json(body)).into_response());
    }
    let params = json!({"episodes": n, "policy": plan.requests[0].policy, "store": plan.store});
    let id = match crate::service::run_queue::dispatch_episodes(
        &state.services,
        &app_id,
        params.clone(),
        &req_doc,
        n,
    )
    .await?
    {
        Some(id) => id,
        None => {
            state
                .jobs
                .spawn(JOB_KIND, Some(&app_id), params, move |ctx| {
                    plan.run_job(&ctx, &store, &rt, &JobPart::Whole)
                })
                .await?
        }
    };
    Ok((StatusCode::ACCEPTED, Json(JobStarted::new(id))).into_response())
}
