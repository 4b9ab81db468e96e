//! `POST /api/v1/apps/{app}/conditions` (a background job: experience features of
//! the application's stored trajectories → decision tree → statements),
//! `GET /api/v1/apps/{app}/conditions/{id}` (the job and, once done, its result)
//! and `GET /api/v1/apps/{app}/conditions/{id}/image.svg` (the tree as SVG).

use axum::extract::{Path, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Serialize;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::{ApiError, AppState, Json};
use crate::conditions::{Tree, tree_svg};
pub use crate::service::conditions::ConditionsRequest;
use crate::service::conditions::prepare;
use crate::store::JobStatus;

const JOB_KIND: &str = "conditions";

/// Routes of this resource (nested under `/api/v1`).
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(start_conditions))
        .routes(routes!(get_conditions))
        .routes(routes!(get_conditions_svg))
}

/// A started conditions job.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct ConditionsStarted {
    /// Job id (also the id of the result).
    pub id: String,
    /// Stream topic of its progress, `jobs/{id}`.
    pub topic: String,
    /// Where to poll it.
    pub url: String,
    /// Trajectories it analyses.
    pub trajectories: usize,
}

/// A conditions job and, when it succeeded, its analysis (tree, statements,
/// held-out score, feature counts).
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct ConditionsResult {
    /// Job id.
    pub id: String,
    /// Application.
    pub app: String,
    /// Job status.
    pub status: JobStatus,
    /// Progress in [0, 1].
    pub progress: f64,
    /// Parameters.
    #[schema(value_type = Object)]
    pub params: serde_json::Value,
    /// The analysis (succeeded jobs).
    #[schema(value_type = Option<Object>)]
    pub result: Option<serde_json::Value>,
    /// The error (failed jobs).
    pub error: Option<String>,
}

/// Starts a conditions analysis over the application's stored trajectories: the
/// label, the performance measure and the tree limits are checked at once (422
/// naming the field), the trajectories loaded (422 when there are none), then the
/// features and the tree are computed in a background job.
#[utoipa::path(
    post,
    path = "/apps/{app}/conditions",
    tag = "conditions",
    params(("app" = String, Path, description = "Application id")),
    request_body = ConditionsRequest,
    responses(
        (status = 202, description = "Job started", body = ConditionsStarted),
        (status = 404, description = "Unknown application", body = crate::api::error::ErrorBody),
        (status = 422, description = "Invalid field", body = crate::api::error::ErrorBody),
    ),
    security(("bearer" = []))
)]
async fn start_conditions(
    State(state): State<AppState>,
    Path(app_id): Path<String>,
    Json(req): Json<ConditionsRequest>,
) -> Result<(StatusCode, Json<ConditionsStarted>), ApiError> {
    let app = crate::service::resolve_app(&app_id)?;
    let plan = prepare(&state.store, app, req).await?;
    let n = plan.len();
    let params = plan.params.clone();
    let id = state
        .jobs
        .spawn(JOB_KIND, Some(&app_id), params, move |ctx| {
            let analysis = plan.analyse(&mut |f, m| ctx.progress(f, m), &|| ctx.is_cancelled())?;
            Ok(serde_json::to_value(&analysis)?)
        })
        .await?;
    let url = format!("/api/v1/apps/{app_id}/conditions/{id}");
    Ok((
        StatusCode::ACCEPTED,
        Json(ConditionsStarted {
            topic: format!("jobs/{id}"),
            url,
            id,
            trajectories: n,
        }),
    ))
}

async fn load(state: &AppState, app: &str, id: &str) -> Result<crate::store::JobRecord, ApiError> {
    crate::service::resolve_app(app)?;
    let rec = state.jobs.get(id).await?;
    if rec.kind != JOB_KIND || rec.app.as_deref() != Some(app) {
        return Err(ApiError::not_found("conditions", id));
    }
    Ok(rec)
}

/// A conditions job: its status and, once succeeded, the analysis.
#[utoipa::path(
    get,
    path = "/apps/{app}/conditions/{id}",
    tag = "conditions",
    params(("app" = String, Path, description = "Application id"), ("id" = String, Path, description = "Job id")),
    responses((status = 200, body = ConditionsResult), (status = 404, body = crate::api::error::ErrorBody))
)]
async fn get_conditions(
    State(state): State<AppState>,
    Path((app, id)): Path<(String, String)>,
) -> Result<Json<ConditionsResult>, ApiError> {
    let rec = load(&state, &app, &id).await?;
    Ok(Json(ConditionsResult {
        id: rec.id,
        app,
        status: rec.status,
        progress: rec.progress,
        params: rec.params,
        result: rec.result,
        error: rec.error,
    }))
}

/// The tree of a succeeded conditions job as SVG (409 while it is not done).
#[utoipa::path(
    get,
    path = "/apps/{app}/conditions/{id}/image.svg",
    tag = "conditions",
    params(("app" = String, Path, description = "Application id"), ("id" = String, Path, description = "Job id")),
    responses(
        (status = 200, description = "SVG image", content_type = "image/svg+xml", body = String),
        (status = 404, body = crate::api::error::ErrorBody),
        (status = 409, description = "Job not finished or failed", body = crate::api::error::ErrorBody),
    )
)]
async fn get_conditions_svg(
    State(state): State<AppState>,
    Path((app, id)): Path<(String, String)>,
) -> Result<Response, ApiError> {
    let rec = load(&state, &app, &id).await?;
    let tree = rec
        .result
        .as_ref()
        .and_then(|r| r.get("tree"))
        .ok_or_else(|| {
            ApiError::conflict(format!(
                "conditions job {id} is {}: no tree yet",
                rec.status
            ))
        })?;
    let tree: Tree = serde_json::from_value(tree.clone()).map_err(ApiError::internal)?;
    Ok(([(header::CONTENT_TYPE, "image/svg+xml")], tree_svg(&tree)).into_response())
}
