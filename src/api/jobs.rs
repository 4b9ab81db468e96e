//! `GET /api/v1/jobs`, `GET /api/v1/jobs/{id}`, `POST /api/v1/jobs/{id}/cancel`.
//! Jobs are started by the resources that own the work (`state.jobs.spawn(...)`,
//! see [`crate::jobs`]); here they are inspected and cancelled.

use axum::extract::{Path, Query, State};
use axum::http::StatusCode;
use serde::Deserialize;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::{ApiError, AppState, Json};
use crate::store::{JobRecord, JobStatus};

/// Routes of this resource (nested under `/api/v1`).
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(list_jobs))
        .routes(routes!(get_job))
        .routes(routes!(cancel_job))
        .routes(routes!(start_self_test))
}

/// Body of `POST /jobs/self-test`.
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SelfTestRequest {
    /// Number of steps (1–10000); progress is reported after each.
    #[schema(minimum = 1, maximum = 10000)]
    pub steps: u32,
    /// Milliseconds each step sleeps (0–10000).
    #[serde(default)]
    #[schema(maximum = 10000)]
    pub step_ms: u64,
    /// Fail deliberately after this many steps (to see a `failed` job; 0–10000).
    #[serde(default)]
    #[schema(maximum = 10000)]
    pub fail_after: Option<u32>,
}

/// A started job.
#[derive(Debug, serde::Serialize, utoipa::ToSchema)]
pub struct JobStarted {
    /// Job id.
    pub id: String,
    /// Its stream topic, `jobs/{id}`.
    pub topic: String,
    /// Where to poll it.
    pub url: String,
}

impl JobStarted {
    /// Describes a freshly spawned job.
    pub fn new(id: String) -> Self {
        JobStarted {
            topic: format!("jobs/{id}"),
            url: format!("/api/v1/jobs/{id}"),
            id,
        }
    }
}

/// Starts the built-in self-test job: it counts through `steps` steps of `step_ms`
/// each, reporting progress and honouring cancellation — a way to exercise the job
/// runner, the stream and cancellation end to end (operators, tests). Its result is
/// `{"steps_done": n}`.
#[utoipa::path(
    post,
    path = "/jobs/self-test",
    tag = "jobs",
    request_body = SelfTestRequest,
    responses(
        (status = 202, description = "Job started", body = JobStarted),
        (status = 422, description = "Invalid field", body = crate::api::error::ErrorBody),
    ),
    security(("bearer" = []))
)]
async fn start_self_test(
    State(state): State<AppState>,
    Json(req): Json<SelfTestRequest>,
) -> Result<(StatusCode, Json<JobStarted>), ApiError> {
    if req.steps == 0 || req.steps > 10_000 {
        return Err(ApiError::invalid_field(
            "steps",
            "must be between 1 and 10000",
        ));
    }
    if req.step_ms > 10_000 {
        return Err(ApiError::invalid_field("step_ms", "must be at most 10000"));
    }
    if req.fail_after.is_some_and(|f| f > 10_000) {
        return Err(ApiError::invalid_field(
            "fail_after",
            "must be at most 10000",
        ));
    }
    let params = serde_json::json!({"steps": req.steps, "step_ms": req.step_ms, "fail_after": req.fail_after});
    let (steps, step_ms, fail_after) = (req.steps, req.step_ms, req.fail_after);
    let id = state
        .jobs
        .spawn("self_test", None, params, move |ctx| {
            for i in 0..steps {
                ctx.check_cancelled()?;
                if fail_after == Some(i) {
                    anyhow::bail!("self-test failed deliberately after {i} steps");
                }
                std::thread::sleep(std::time::Duration::from_millis(step_ms));
                ctx.progress(
                    f64::from(i + 1) / f64::from(steps),
                    format!("step {} of {steps}", i + 1),
                );
            }
            Ok(serde_json::json!({"steps_done": steps}))
        })
        .await?;
    Ok((StatusCode::ACCEPTED, Json(JobStarted::new(id))))
}

/// Filters of `GET /jobs`.
#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct JobQuery {
    /// Only jobs with this status.
    pub status: Option<JobStatus>,
    /// Only jobs of this application.
    pub app: Option<String>,
    /// At most this many (default 50, at most 1000).
    #[param(minimum = 1, maximum = 1000)]
    pub limit: Option<usize>,
}

/// Recent jobs, newest first.
#[utoipa::path(
    get,
    path = "/jobs",
    tag = "jobs",
    params(JobQuery),
    responses((status = 200, body = Vec<JobRecord>), (status = 400, body = crate::api::error::ErrorBody))
)]
async fn list_jobs(
    State(state): State<AppState>,
    Query(q): Query<JobQuery>,
) -> Result<Json<Vec<JobRecord>>, ApiError> {
    let limit = q.limit.unwrap_or(50);
    if limit == 0 || limit > 1000 {
        return Err(ApiError::invalid_field(
            "limit",
            "must be between 1 and 1000",
        ));
    }
    Ok(Json(
        state
            .store
            .list_jobs(q.status, q.app.as_deref(), limit)
            .await?,
    ))
}

/// One job: status, progress, result or error.
#[utoipa::path(
    get,
    path = "/jobs/{id}",
    tag = "jobs",
    params(("id" = String, Path, description = "Job id")),
    responses((status = 200, body = JobRecord), (status = 404, body = crate::api::error::ErrorBody))
)]
async fn get_job(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<JobRecord>, ApiError> {
    Ok(Json(state.jobs.get(&id).await?))
}

/// Requests cancellation of a queued or running job (202); the final `cancelled`
/// status follows on the job's stream topic `jobs/{id}`.
#[utoipa::path(
    post,
    path = "/jobs/{id}/cancel",
    tag = "jobs",
    params(("id" = String, Path, description = "Job id")),
    responses(
        (status = 202, description = "Cancellation requested", body = JobRecord),
        (status = 404, body = crate::api::error::ErrorBody),
        (status = 409, description = "The job already finished", body = crate::api::error::ErrorBody),
    ),
    security(("bearer" = []))
)]
async fn cancel_job(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<(StatusCode, Json<JobRecord>), ApiError> {
    let rec = state.jobs.cancel(&id).await?;
    tracing::info!(job_id = %id, "job cancellation requested");
    Ok((StatusCode::ACCEPTED, Json(rec)))
}
