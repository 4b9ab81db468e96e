//! `GET /api/v1/trajectories/{id}` (one stored trajectory),
//! `GET /api/v1/trajectories/{id}/image.svg` (its picture, drawn by the
//! application's `render_svg`), `GET /api/v1/trajectories` (paged listing) and
//! `POST /api/v1/apps/{app}/trajectories` (bring your own agent: upload trajectories
//! in the shape `alpaca simulate` writes, checked against the application's spec by
//! [`crate::service::trajectories`]).

use axum::extract::{Path, Query, State};
use axum::http::{StatusCode, header};
use axum::response::IntoResponse;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::{ApiError, AppState, Json};
use crate::app::Trajectory;
use crate::service::trajectories::{ListQuery, TrajectoryPage, UploadRequest, Uploaded};

/// Routes of this resource (nested under `/api/v1`).
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(get_trajectory))
        .routes(routes!(get_trajectory_svg))
        .routes(routes!(list_trajectories))
        .routes(routes!(upload_trajectories))
}

/// Uploads trajectories of your own agent: `{"agent": "my-ppo", "trajectories":
/// [...]}` with trajectories in the shape `alpaca simulate` writes (`app`,
/// `scenario`, `states` T+1 rows, `tasks` T+1, `actions` T, `rewards` T, `events`,
/// `outcome`). Each is checked against the application's spec — dimensions, finite
/// numbers, states = actions + 1, at most the horizon, events within the episode,
/// `outcome.steps` = actions — and all are stored (or none) with the policy
/// `external:<agent>`; ids are assigned here. They then appear in
/// `GET /trajectories` and feed analyses over stored trajectories (conditions).
#[utoipa::path(
    post,
    path = "/apps/{app}/trajectories",
    tag = "trajectories",
    params(("app" = String, Path, description = "Application id")),
    request_body = UploadRequest,
    responses(
        (status = 201, description = "Stored", body = Uploaded),
        (status = 404, description = "Unknown application", body = crate::api::error::ErrorBody),
        (status = 413, description = "Body over `server.body_limit_bytes`", body = crate::api::error::ErrorBody),
        (status = 422, description = "Invalid trajectory: `details.field` names it, e.g. `trajectories[2].states[7][3]`", body = crate::api::error::ErrorBody),
    ),
    security(("bearer" = []))
)]
async fn upload_trajectories(
    State(state): State<AppState>,
    Path(app): Path<String>,
    Json(req): Json<UploadRequest>,
) -> Result<(StatusCode, Json<Uploaded>), ApiError> {
    let plan = req.plan(&app)?;
    let stored = plan.store(&state.store).await?;
    Ok((StatusCode::CREATED, Json(stored)))
}

/// Stored trajectories, newest first, a page at a time (summaries: no matrices —
/// fetch one with `GET /trajectories/{id}`). Filter by `app`, `policy`
/// (`external:my-ppo` for uploads) and `success`; follow `next_cursor` until it is
/// `null`.
#[utoipa::path(
    get,
    path = "/trajectories",
    tag = "trajectories",
    params(ListQuery),
    responses(
        (status = 200, body = TrajectoryPage),
        (status = 400, description = "Malformed query", body = crate::api::error::ErrorBody),
        (status = 404, description = "Unknown application", body = crate::api::error::ErrorBody),
        (status = 422, description = "Invalid `limit` or `cursor`", body = crate::api::error::ErrorBody),
    )
)]
async fn list_trajectories(
    State(state): State<AppState>,
    Query(q): Query<ListQuery>,
) -> Result<Json<TrajectoryPage>, ApiError> {
    Ok(Json(
        crate::service::trajectories::list(&state.store, q).await?,
    ))
}

/// One stored trajectory.
#[utoipa::path(
    get,
    path = "/trajectories/{id}",
    tag = "trajectories",
    params(("id" = String, Path, description = "Trajectory id")),
    responses(
        (status = 200, body = Trajectory),
        (status = 404, description = "No such trajectory", body = crate::api::error::ErrorBody),
    )
)]
async fn get_trajectory(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<Trajectory>, ApiError> {
    Ok(Json(state.store.get_trajectory(&id).await?))
}

/// A picture of a stored trajectory (SVG).
#[utoipa::path(
    get,
    path = "/trajectories/{id}/image.svg",
    tag = "trajectories",
    params(("id" = String, Path, description = "Trajectory id")),
    responses(
        (status = 200, description = "SVG image", content_type = "image/svg+xml", body = String),
        (status = 404, description = "No such trajectory", body = crate::api::error::ErrorBody),
    )
)]
async fn get_trajectory_svg(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<impl IntoResponse, ApiError> {
    let t = state.store.get_trajectory(&id).await?;
    let app = crate::app::get(&t.app)?;
    let svg = crate::telemetry::spawn_blocking_with_span(move || app.render_svg(&t))
        .await
        .map_err(|e| ApiError::internal(format!("render task: {e}")))?;
    Ok(([(header::CONTENT_TYPE, "image/svg+xml")], svg))
}
