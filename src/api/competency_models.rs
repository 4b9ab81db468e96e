//! General competency models (report §4.6) over HTTP: start a build (a job whose
//! statements stream on `apps/{app}/statements` and `jobs/{id}`), list and read
//! models, page their statements, draw their trees, export a model as one JSON
//! document and import it on another server. Handlers parse, call
//! [`crate::service::competency_models`] and render.

use axum::extract::{Path, Query, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::{ApiError, AppState, Json};
use crate::competency::model::CompetencyModel;
use crate::service::competency_models::{
    self as svc, BuildRequest, BuildStarted, ModelSummary, StatementsPage, StatementsQuery,
};

/// Routes of this resource (nested under `/api/v1`).
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(start_build, list_models))
        .routes(routes!(import_model))
        .routes(routes!(get_model))
        .routes(routes!(list_statements))
        .routes(routes!(export_model))
        .routes(routes!(tree_svg))
}

/// Query of the model listing.
#[derive(Debug, Default, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct ListModelsQuery {
    /// At most this many models, newest first (1–1000, default 100).
    #[param(minimum = 1, maximum = 1000)]
    pub limit: Option<usize>,
}

/// Starts building a general competency model of the application from its stored
/// trajectories (newest first, up to `limit`) plus, with `imagined`, trajectories
/// the served world model forecasts from sampled scenarios. The request is checked
/// at once (422 naming the field; `world_model_version` when that version is not
/// the served one), then a job runs the strategy pipeline and the trees; progress
/// is published on `jobs/{id}`, each statement as it is produced on
/// `apps/{app}/statements` and `jobs/{id}` (kind `statement`). The model (id = job
/// id) becomes visible, with all its statements, when the job succeeds.
#[utoipa::path(
    post,
    path = "/apps/{app}/competency-models",
    tag = "competency models",
    params(("app" = String, Path, description = "Application id")),
    request_body = BuildRequest,
    responses(
        (status = 202, description = "Build started", body = BuildStarted),
        (status = 404, description = "Unknown application", body = crate::api::error::ErrorBody),
        (status = 422, description = "Invalid field (or no stored trajectories: `episodes`)", body = crate::api::error::ErrorBody),
    ),
    security(("bearer" = []))
)]
async fn start_build(
    State(state): State<AppState>,
    Path(app): Path<String>,
    Json(req): Json<BuildRequest>,
) -> Result<(StatusCode, Json<BuildStarted>), ApiError> {
    let started = svc::start_build(&state, &app, req).await?;
    Ok((StatusCode::ACCEPTED, Json(started)))
}

/// The application's finished competency models, newest first (summaries; a
/// build that is running or was interrupted is not listed).
#[utoipa::path(
    get,
    path = "/apps/{app}/competency-models",
    tag = "competency models",
    params(("app" = String, Path, description = "Application id"), ListModelsQuery),
    responses(
        (status = 200, body = Vec<ModelSummary>),
        (status = 404, description = "Unknown application", body = crate::api::error::ErrorBody),
        (status = 422, description = "Invalid `limit`", body = crate::api::error::ErrorBody),
    )
)]
async fn list_models(
    State(state): State<AppState>,
    Path(app): Path<String>,
    Query(q): Query<ListModelsQuery>,
) -> Result<Json<Vec<ModelSummary>>, ApiError> {
    Ok(Json(
        svc::list(&state.store, &state.models, &app, q.limit.unwrap_or(100)).await?,
    ))
}

/// One finished model in short: data counts, world model (and whether its version
/// is still served), strategies, trees with their SVG links, statement count.
#[utoipa::path(
    get,
    path = "/apps/{app}/competency-models/{id}",
    tag = "competency models",
    params(("app" = String, Path, description = "Application id"), ("id" = String, Path, description = "Model id")),
    responses(
        (status = 200, body = ModelSummary),
        (status = 404, description = "Unknown application or model, a model of another application, or a build that has not finished", body = crate::api::error::ErrorBody),
    )
)]
async fn get_model(
    State(state): State<AppState>,
    Path((app, id)): Path<(String, String)>,
) -> Result<Json<ModelSummary>, ApiError> {
    let model = svc::get(&state.store, &app, &id).await?;
    Ok(Json(svc::summary(&state.models, &model, svc::READY)))
}

/// The model's statements in model order, a page at a time (`{items,
/// next_cursor}`; follow `next_cursor` until it is null). Filters: `strategy`
/// (`any`, a category id or a strategy id: 422 when the model has none of that
/// id), `min_n`, `tree`. While the build runs, the statements stored so far.
#[utoipa::path(
    get,
    path = "/apps/{app}/competency-models/{id}/statements",
    tag = "competency models",
    params(("app" = String, Path, description = "Application id"), ("id" = String, Path, description = "Model id"), StatementsQuery),
    responses(
        (status = 200, body = StatementsPage),
        (status = 404, description = "Unknown application or model", body = crate::api::error::ErrorBody),
        (status = 422, description = "Unknown `strategy` or `tree`, invalid `limit`, `cursor` beyond the end", body = crate::api::error::ErrorBody),
    )
)]
async fn list_statements(
    State(state): State<AppState>,
    Path((app, id)): Path<(String, String)>,
    Query(q): Query<StatementsQuery>,
) -> Result<Json<StatementsPage>, ApiError> {
    Ok(Json(svc::statements(&state, &app, &id, q).await?))
}

/// The whole model as one JSON document (world model reference, strategy model,
/// feature layout, trees, statements) — what `…/competency-models/import` takes.
#[utoipa::path(
    get,
    path = "/apps/{app}/competency-models/{id}/export",
    tag = "competency models",
    params(("app" = String, Path, description = "Application id"), ("id" = String, Path, description = "Model id")),
    responses(
        (status = 200, body = CompetencyModel),
        (status = 404, description = "Unknown application or model", body = crate::api::error::ErrorBody),
    )
)]
async fn export_model(
    State(state): State<AppState>,
    Path((app, id)): Path<(String, String)>,
) -> Result<Json<CompetencyModel>, ApiError> {
    Ok(Json(svc::get(&state.store, &app, &id).await?))
}

/// Stores an exported model document (e.g. built on another server) under its
/// id: 422 naming the field when it does not parse or fails the checks (format
/// version, statement ids and trees, another application's model: `app`), 409
/// when the id exists.
#[utoipa::path(
    post,
    path = "/apps/{app}/competency-models/import",
    tag = "competency models",
    params(("app" = String, Path, description = "Application id")),
    request_body = CompetencyModel,
    responses(
        (status = 201, description = "Imported", body = ModelSummary),
        (status = 404, description = "Unknown application", body = crate::api::error::ErrorBody),
        (status = 409, description = "A model with this id exists", body = crate::api::error::ErrorBody),
        (status = 422, description = "Malformed document (the field is named)", body = crate::api::error::ErrorBody),
    ),
    security(("bearer" = []))
)]
async fn import_model(
    State(state): State<AppState>,
    Path(app): Path<String>,
    Json(doc): Json<CompetencyModel>,
) -> Result<(StatusCode, Json<ModelSummary>), ApiError> {
    let s = svc::import(&state.store, &state.models, &app, doc).await?;
    Ok((StatusCode::CREATED, Json(s)))
}

/// One tree of the model (by id, e.g. `strategy:c1` URL-encoded, or by index) as SVG.
#[utoipa::path(
    get,
    path = "/apps/{app}/competency-models/{id}/trees/{tree}/image.svg",
    tag = "competency models",
    params(
        ("app" = String, Path, description = "Application id"),
        ("id" = String, Path, description = "Model id"),
        ("tree" = String, Path, description = "Tree id or index"),
    ),
    responses(
        (status = 200, description = "SVG image", content_type = "image/svg+xml", body = String),
        (status = 404, description = "Unknown application, model or tree", body = crate::api::error::ErrorBody),
    )
)]
async fn tree_svg(
    State(state): State<AppState>,
    Path((app, id, tree)): Path<(String, String, String)>,
) -> Result<Response, ApiError> {
    let svg = svc::tree_svg(&state.store, &app, &id, &tree).await?;
    Ok(([(header::CONTENT_TYPE, "image/svg+xml")], svg).into_response())
}
