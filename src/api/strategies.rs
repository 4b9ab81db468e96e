//! Strategy models (report §4.4) over HTTP: start a build over stored
//! trajectories (a job; progress on `jobs/{id}`), read a build, and draw a
//! strategy's member trajectories. Handlers parse, call
//! [`crate::service::strategies`] and render.

use axum::extract::{Path, Query, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::{ApiError, AppState, Json};
use crate::service::strategies::{
    self as svc, StrategiesRequest, StrategiesStarted, StrategyModelDoc,
};

/// Routes of this resource (nested under `/api/v1`).
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(start_build))
        .routes(routes!(get_build))
        .routes(routes!(strategy_svg))
}

/// Query of a strategy picture.
#[derive(Debug, Default, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct ImageQuery {
    /// How many member trajectories to draw over each other (1–12, default 5).
    #[param(minimum = 1, maximum = 12)]
    pub members: Option<usize>,
}

/// Starts the strategy pipeline over the application's stored trajectories
/// (newest first, up to `limit`) or exactly the listed `trajectory_ids`:
/// abstraction, feature scores (contextual, relevant via symmetry detection,
/// deliberate), categories, clustering under the chosen distance, formulas with
/// English and their member / non-member accuracy (binary SLTL, cluster against
/// the rest; for unclear clusters whose formulas fall short, the unsupervised
/// learner's partition when it scores better), and each category's
/// unconditional one-class description. The request and the
/// trajectories are checked at once (422 naming the field: an unknown
/// `distance`, `k_max` below 2, fewer than 20 trajectories, an id that is not
/// stored or belongs to another application — `trajectory_ids[i]`); then a job
/// runs the pipeline, publishing progress on `jobs/{id}`. The build (id = job
/// id) is readable at once with status `building`, with its model once `ready`;
/// a failed or cancelled build is deleted.
#[utoipa::path(
    post,
    path = "/apps/{app}/strategies",
    tag = "strategies",
    params(("app" = String, Path, description = "Application id")),
    request_body = StrategiesRequest,
    responses(
        (status = 202, description = "Build started", body = StrategiesStarted),
        (status = 400, description = "Malformed JSON body", body = crate::api::error::ErrorBody),
        (status = 404, description = "Unknown application", body = crate::api::error::ErrorBody),
        (status = 422, description = "Invalid field (named in `details.field`): `distance`, `k_max`, `deliberate`, `min_support`, `formula_timeout_s`, `limit` (also: too few stored trajectories), `trajectory_ids` / `trajectory_ids[i]` (too few, listed twice, not stored, another application's)", body = crate::api::error::ErrorBody),
        (status = 503, description = "The server is shutting down and starts no jobs", body = crate::api::error::ErrorBody),
    ),
    security(("bearer" = []))
)]
async fn start_build(
    State(state): State<AppState>,
    Path(app): Path<String>,
    Json(req): Json<StrategiesRequest>,
) -> Result<(StatusCode, Json<StrategiesStarted>), ApiError> {
    let started = svc::start(&state, &app, req).await?;
    Ok((StatusCode::ACCEPTED, Json(started)))
}

/// One strategy build: its settings, its status (`building`, then `ready`),
/// the links of its strategy pictures and, once ready, the whole model (feature
/// table with contextual / relevant / deliberate scores, symmetry results,
/// granularity, categories and strategies with formulas, English, support,
/// member / non-member accuracy and the learner that found them, the
/// unsupervised fallback's report where it ran, each category's unconditional
/// one-class description, and the build trajectories' labels).
#[utoipa::path(
    get,
    path = "/apps/{app}/strategies/{id}",
    tag = "strategies",
    params(("app" = String, Path, description = "Application id"), ("id" = String, Path, description = "Strategy model id (the build's job id)")),
    responses(
        (status = 200, body = StrategyModelDoc),
        (status = 404, description = "Unknown application or build, or a build of another application", body = crate::api::error::ErrorBody),
    )
)]
async fn get_build(
    State(state): State<AppState>,
    Path((app, id)): Path<(String, String)>,
) -> Result<Json<StrategyModelDoc>, ApiError> {
    Ok(Json(svc::get(&state.store, &app, &id).await?))
}

/// A few trajectories that follow strategy `sid` (e.g. `c1.s2`), the medoid's
/// first, each drawn with the application's renderer and stacked over each
/// other (the first opaque, the rest translucent), as one SVG.
#[utoipa::path(
    get,
    path = "/apps/{app}/strategies/{id}/strategies/{sid}/image.svg",
    tag = "strategies",
    params(
        ("app" = String, Path, description = "Application id"),
        ("id" = String, Path, description = "Strategy model id"),
        ("sid" = String, Path, description = "Strategy id, `c1.s2`"),
        ImageQuery,
    ),
    responses(
        (status = 200, description = "SVG image", content_type = "image/svg+xml", body = String),
        (status = 400, description = "Malformed query string", body = crate::api::error::ErrorBody),
        (status = 404, description = "Unknown application, build or strategy, a build still running, or no member trajectory still stored", body = crate::api::error::ErrorBody),
        (status = 422, description = "`members` outside 1–12", body = crate::api::error::ErrorBody),
    )
)]
async fn strategy_svg(
    State(state): State<AppState>,
    Path((app, id, sid)): Path<(String, String, String)>,
    Query(q): Query<ImageQuery>,
) -> Result<Response, ApiError> {
    let svg = svc::image(&state.store, &app, &id, &sid, q.members).await?;
    Ok(([(header::CONTENT_TYPE, "image/svg+xml")], svg).into_response())
}
