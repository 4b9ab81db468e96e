//! `GET /api/v1/trajectories/{id}` (one stored trajectory) and
//! `GET /api/v1/trajectories/{id}/image.svg` (its picture, drawn by the
//! application's `render_svg`).

use axum::extract::{Path, State};
use axum::http::header;
use axum::response::IntoResponse;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::{ApiError, AppState, Json};
use crate::app::Trajectory;

/// Routes of this resource (nested under `/api/v1`).
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(get_trajectory))
        .routes(routes!(get_trajectory_svg))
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
