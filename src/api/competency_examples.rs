//! The drill-down of a competency statement over HTTP (issue 22):
//! `GET /api/v1/apps/{app}/competency-models/{id}/statements/{sid}/trajectories`
//! pages the stored trajectories in the statement's leaf (its condition holds for
//! their scenario and, for a statement about a strategy, they follow it), and
//! `GET …/statements/{sid}/tree.svg` draws the statement's tree with the path from
//! the root to its leaf highlighted. Handlers only:
//! [`crate::service::competency_examples`] does the matching.

use axum::extract::{Path, Query, State};
use axum::http::header;
use axum::response::{IntoResponse, Response};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::{ApiError, AppState, Json};
pub use crate::service::competency_examples::{ExampleTrajectories, ExamplesQuery};

/// Routes of this resource (nested under `/api/v1`).
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(statement_trajectories))
        .routes(routes!(statement_tree_svg))
}

/// The stored trajectories in a statement's leaf, newest first, a page at a time:
/// those whose scenario satisfies the statement's condition (the model's
/// `matching`, condition features computed as its build computed them) and, for a
/// statement about a strategy, that the model's strategy model labels with it.
/// The most recent 2,000 stored trajectories of the application are examined
/// (`scanned`); `matched` counts the leaf's over all pages.
#[utoipa::path(
    get,
    path = "/apps/{app}/competency-models/{id}/statements/{sid}/trajectories",
    tag = "competency models",
    params(
        ("app" = String, Path, description = "Application id"),
        ("id" = String, Path, description = "Model id"),
        ("sid" = String, Path, description = "Statement id (`{model}.s{index}`) or index"),
        ExamplesQuery
    ),
    responses(
        (status = 200, description = "One page of the leaf's trajectories", body = ExampleTrajectories),
        (status = 400, description = "Malformed query (unknown parameter, not a number)", body = crate::api::error::ErrorBody),
        (status = 404, description = "Unknown application, model or statement", body = crate::api::error::ErrorBody),
        (status = 422, description = "Invalid `limit` or `cursor` (named in `details.field`)", body = crate::api::error::ErrorBody)
    )
)]
async fn statement_trajectories(
    State(st): State<AppState>,
    Path((app, id, sid)): Path<(String, String, String)>,
    Query(q): Query<ExamplesQuery>,
) -> Result<Json<ExampleTrajectories>, ApiError> {
    Ok(Json(
        crate::service::competency_examples::examples(&st.store, &app, &id, &sid, q).await?,
    ))
}

/// The statement's tree as SVG with the path from the root to its leaf
/// highlighted (thick dashed edges, thick borders and ▶ on the path's boxes, the
/// leaf ringed; the marked elements have `class="path"`).
#[utoipa::path(
    get,
    path = "/apps/{app}/competency-models/{id}/statements/{sid}/tree.svg",
    tag = "competency models",
    params(
        ("app" = String, Path, description = "Application id"),
        ("id" = String, Path, description = "Model id"),
        ("sid" = String, Path, description = "Statement id (`{model}.s{index}`) or index"),
    ),
    responses(
        (status = 200, description = "SVG image", content_type = "image/svg+xml", body = String),
        (status = 404, description = "Unknown application, model, statement or tree", body = crate::api::error::ErrorBody)
    )
)]
async fn statement_tree_svg(
    State(st): State<AppState>,
    Path((app, id, sid)): Path<(String, String, String)>,
) -> Result<Response, ApiError> {
    let svg =
        crate::service::competency_examples::statement_tree_svg(&st.store, &app, &id, &sid).await?;
    Ok(([(header::CONTENT_TYPE, "image/svg+xml")], svg).into_response())
}
