//! The replay of a stored trajectory as pictures:
//! `GET /api/v1/trajectories/{id}/steps/{t}/image.svg` draws it as it stood at
//! control step `t` — the application's renderer ([`crate::app::Application::render_svg_at`]):
//! the Pusher arm and ball where they were at `t`, the UAV's path up to `t` in the
//! whole episode's frame. The dashboard's time slider steps through these.

use axum::extract::{Path, State};
use axum::http::header;
use axum::response::{IntoResponse, Response};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::{ApiError, AppState};
use crate::service::ServiceError;

/// Routes of this resource (nested under `/api/v1`).
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(trajectory_svg_at))
}

/// A stored trajectory's picture at control step `t` (0 = the start, the
/// trajectory's step count = its end, the same picture as `…/image.svg`).
#[utoipa::path(
    get,
    path = "/trajectories/{id}/steps/{t}/image.svg",
    tag = "trajectories",
    params(
        ("id" = String, Path, description = "Trajectory id"),
        ("t" = usize, Path, description = "Control step, 0 to the trajectory's number of steps (at most 1,000,000)", minimum = 0, maximum = 1000000),
    ),
    responses(
        (status = 200, description = "SVG image", content_type = "image/svg+xml", body = String),
        (status = 400, description = "`t` is not a whole number", body = crate::api::error::ErrorBody),
        (status = 404, description = "No such trajectory", body = crate::api::error::ErrorBody),
        (status = 422, description = "`t` beyond the trajectory's end (named in `details.field`)", body = crate::api::error::ErrorBody),
    )
)]
async fn trajectory_svg_at(
    State(state): State<AppState>,
    Path((id, t)): Path<(String, usize)>,
) -> Result<Response, ApiError> {
    let traj = state.store.get_trajectory(&id).await?;
    let n = traj.actions.len();
    if t > n {
        return Err(ServiceError::field(
            "t",
            format!("0 to {n} (the trajectory's steps), got {t}"),
        )
        .into());
    }
    let app = crate::app::get(&traj.app)?;
    let svg = crate::telemetry::spawn_blocking_with_span(move || app.render_svg_at(&traj, t))
        .await
        .map_err(|e| ApiError::internal(format!("render task: {e}")))?;
    Ok(([(header::CONTENT_TYPE, "image/svg+xml")], svg).into_response())
}
