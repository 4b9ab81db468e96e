//! Durable live sessions over HTTP (issue 21, item 5): `GET /api/v1/apps/{app}/live`
//! lists an application's ET-GOA live sessions (running, ended, failed, interrupted)
//! newest first, and `GET /api/v1/apps/{app}/live/{id}/events` pages a session's
//! events in the order they were published on `live/{id}` — both in the
//! `{items, next_cursor}` shape of `GET /trajectories`. Handlers only: the store
//! and the ordering guarantee are [`crate::service::live::history`]'s.

use axum::extract::{Path, Query, State};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::{ApiError, AppState, Json};
pub use crate::service::live::history::{
    LiveEvent, LiveEventPage, LiveEventsQuery, LiveListQuery, LiveSessionPage, LiveSessionSummary,
};

/// Routes of this resource (nested under `/api/v1`).
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(list_live))
        .routes(routes!(list_live_events))
}

/// The application's live sessions, newest first, a page at a time (filter by
/// `status`; follow `next_cursor` until it is `null`). Sessions survive restarts: one
/// that was running when the server stopped is listed `interrupted`.
#[utoipa::path(
    get,
    path = "/apps/{app}/live",
    tag = "live",
    params(
        ("app" = String, Path, description = "Application id, e.g. `pusher`"),
        LiveListQuery
    ),
    responses(
        (status = 200, description = "One page of sessions", body = LiveSessionPage),
        (status = 400, description = "Malformed query (unknown parameter, not a number, unknown status)", body = crate::api::error::ErrorBody),
        (status = 404, description = "Unknown application", body = crate::api::error::ErrorBody),
        (status = 422, description = "Invalid `limit` or `cursor` (named in `details.field`)", body = crate::api::error::ErrorBody)
    )
)]
async fn list_live(
    State(st): State<AppState>,
    Path(app): Path<String>,
    Query(q): Query<LiveListQuery>,
) -> Result<Json<LiveSessionPage>, ApiError> {
    Ok(Json(st.live.list(&app, q).await?))
}

/// A live session's events in the order they were published (`seq` 1, 2, …): the
/// pre-mission assessment, each observation with its Surprise Index, triggers and
/// re-assessments, errors, the end — each `data` exactly as streamed on `live/{id}`.
/// Filter by `kind`; follow `next_cursor` until it is `null`. Every event is stored
/// before it is streamed, so a client joining a running session subscribes to
/// `live/{id}` first, reads this history, then applies streamed events with a larger
/// `data.seq`.
#[utoipa::path(
    get,
    path = "/apps/{app}/live/{id}/events",
    tag = "live",
    params(
        ("app" = String, Path, description = "Application id"),
        ("id" = String, Path, description = "Session id"),
        LiveEventsQuery
    ),
    responses(
        (status = 200, description = "One page of events, oldest first", body = LiveEventPage),
        (status = 400, description = "Malformed query (unknown parameter, not a number)", body = crate::api::error::ErrorBody),
        (status = 404, description = "Unknown application or session", body = crate::api::error::ErrorBody),
        (status = 422, description = "Invalid `limit`, `cursor` or `kind` (named in `details.field`)", body = crate::api::error::ErrorBody)
    )
)]
async fn list_live_events(
    State(st): State<AppState>,
    Path((app, id)): Path<(String, String)>,
    Query(q): Query<LiveEventsQuery>,
) -> Result<Json<LiveEventPage>, ApiError> {
    Ok(Json(st.live.events(&app, &id, q).await?))
}
