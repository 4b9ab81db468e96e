//! Live monitoring with ET-GOA (report §4.7.2): `POST /api/v1/apps/{app}/live`
//! starts a monitored episode, `GET …/live/{id}` tells its status,
//! `POST …/live/{id}/observations` feeds an external session, `POST …/live/{id}/stop`
//! ends one. Events go to the stream topic `live/{id}`.
//!
//! Two modes:
//! - `simulated` (default): our simulator and agent play the scenario, in real time
//!   (`speed: 1`), accelerated (`speed: 10` = ten times faster) or unpaced
//!   (`speed: 0`). The episode waits up to `wait_for_subscriber_secs` (default 2)
//!   for a subscriber on `live/{id}` before its first step, so a client that
//!   subscribes right after the POST sees every event.
//! - `external`: the client plays the episode and sends each observation, over HTTP
//!   (`POST …/observations`, answered with the step's report) or over the websocket
//!   (`{"op":"publish","topic":"live/{id}","data":{"t":1,"state":[…],"action":[…]}}`,
//!   answered `accepted` or `error`; like the POST it needs the bearer token, see
//!   [`crate::api::stream`]). A bad observation (wrong dimension, out of
//!   time order, not finite) is refused with the field named; the session goes on.
//!   The session ends on `stop`, at the application's horizon, or after
//!   [`IDLE_SECS`] without an observation; its actual outcome is then evaluated from
//!   the observed states (`Application::evaluate`).
//!
//! Events on `live/{id}` (`kind`, `data`): `assessment` (t, reason, GOA per outcome
//! with label and statements; the pre-mission one has `t: 0`), `observation` (t,
//! state, task, action), `si` (t, Surprise Index, most surprising dimension),
//! `trigger` (t, reason: SI ≤ δ), `error` (a message the session refused or a
//! failed re-forecast), `end` (reason, the actual outcome and whether each requested
//! outcome met its threshold, counts, the stored trajectory id for simulated runs).
//!
//! Handlers only: the sessions themselves (their threads, the ET-GOA monitor, the
//! limits [`MAX_ACTIVE`] and [`KEEP_ENDED`], shutdown) are
//! [`crate::service::live`]'s. Sessions are durable (their status and every event
//! are stored; `GET …/live`, `GET …/live/{id}/events` in [`crate::api::live_history`]);
//! a simulated episode's trajectory, an external session's observed trajectory and
//! each session's final summary are stored; a server shutdown ends running sessions
//! with reason `shutdown` (status `interrupted`).

use axum::extract::{Path, State};
use axum::http::StatusCode;
use serde_json::{Value, json};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::{ApiError, AppState, Json};
use crate::competency::{ObservedStep, StepReport};
use crate::service::ServiceError;
pub use crate::service::live::{
    IDLE_SECS, KEEP_ENDED, LiveMode, LiveRequest, LiveStatus, MAX_ACTIVE, MAX_SAMPLES, QUEUE,
};

/// Routes of this resource (nested under `/api/v1`).
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(create_live))
        .routes(routes!(get_live))
        .routes(routes!(post_observation))
        .routes(routes!(stop_live))
}

/// Starts a monitored episode: makes the pre-mission assessment, then (simulated)
/// plays the episode or (external) waits for observations. 201 with the id, the
/// stream topic and the pre-mission assessment.
#[utoipa::path(
    post,
    path = "/apps/{app}/live",
    tag = "live",
    params(("app" = String, Path, description = "Application id, e.g. `pusher`")),
    request_body = LiveRequest,
    responses(
        (status = 201, description = "Session started: `id`, `topic` (`live/{id}`), `assessment` (pre-mission)", body = Object),
        (status = 404, description = "Unknown application", body = crate::api::error::ErrorBody),
        (status = 422, description = "Invalid field (named in `details.field`)", body = crate::api::error::ErrorBody),
        (status = 503, description = "No trained world model, or too many live sessions", body = crate::api::error::ErrorBody)
    ),
    security(("bearer" = []))
)]
async fn create_live(
    State(st): State<AppState>,
    Path(app_id): Path<String>,
    Json(req): Json<LiveRequest>,
) -> Result<(StatusCode, Json<Value>), ApiError> {
    let app = crate::service::resolve_app(&app_id)?;
    let (session, pre) = st.live.start(app, req).await?;
    let mut body = session.status_json();
    if let Some(o) = body.as_object_mut() {
        o.insert("assessment".into(), json!(pre));
    }
    Ok((StatusCode::CREATED, Json(body)))
}

/// A live session's status: counts, the current assessment, the end summary, and
/// `monitor`, the resolved ET-GOA settings (trigger kind with its δ or period, samples).
/// Sessions are durable: after a restart (or once it left memory) the stored status
/// answers, `interrupted` for a session that was running when the server stopped.
#[utoipa::path(
    get,
    path = "/apps/{app}/live/{id}",
    tag = "live",
    params(
        ("app" = String, Path, description = "Application id"),
        ("id" = String, Path, description = "Session id")
    ),
    responses(
        (status = 200, description = "Status", body = Object),
        (status = 404, description = "Unknown session", body = crate::api::error::ErrorBody)
    )
)]
async fn get_live(
    State(st): State<AppState>,
    Path((app, id)): Path<(String, String)>,
) -> Result<Json<Value>, ApiError> {
    Ok(Json(st.live.status_doc(&app, &id).await?))
}

/// Feeds an external session one observation; answers its step report (Surprise
/// Index, whether it triggered a re-assessment, the new assessment). The same
/// events go to `live/{id}`.
#[utoipa::path(
    post,
    path = "/apps/{app}/live/{id}/observations",
    tag = "live",
    params(
        ("app" = String, Path, description = "Application id"),
        ("id" = String, Path, description = "Session id")
    ),
    request_body = ObservedStep,
    responses(
        (status = 200, description = "The step report", body = StepReport),
        (status = 404, description = "Unknown session", body = crate::api::error::ErrorBody),
        (status = 409, description = "The session ended, or is not external", body = crate::api::error::ErrorBody),
        (status = 422, description = "Bad observation: wrong dimension, out of time order, not finite (field named); the session goes on", body = crate::api::error::ErrorBody),
        (status = 429, description = "Too many queued observations", body = crate::api::error::ErrorBody)
    ),
    security(("bearer" = []))
)]
async fn post_observation(
    State(st): State<AppState>,
    Path((app, id)): Path<(String, String)>,
    Json(obs): Json<ObservedStep>,
) -> Result<Json<StepReport>, ApiError> {
    let session = st.live.get(&app, &id)?;
    let (tx, rx) = tokio::sync::oneshot::channel();
    session.submit(obs, Some(tx))?;
    match rx.await {
        Ok(r) => Ok(Json(r.map_err(ServiceError::from)?)),
        Err(_) => Err(ApiError::conflict(format!(
            "live session `{id}` ended before this observation was processed"
        ))),
    }
}

/// Stops a session (202); its `end` event follows on the stream.
#[utoipa::path(
    post,
    path = "/apps/{app}/live/{id}/stop",
    tag = "live",
    params(
        ("app" = String, Path, description = "Application id"),
        ("id" = String, Path, description = "Session id")
    ),
    responses(
        (status = 202, description = "Stopping", body = Object),
        (status = 404, description = "Unknown session", body = crate::api::error::ErrorBody),
        (status = 409, description = "Already ended", body = crate::api::error::ErrorBody)
    ),
    security(("bearer" = []))
)]
async fn stop_live(
    State(st): State<AppState>,
    Path((app, id)): Path<(String, String)>,
) -> Result<(StatusCode, Json<Value>), ApiError> {
    st.live.stop(&app, &id)?;
    Ok((
        StatusCode::ACCEPTED,
        Json(json!({"id": id, "status": "stopping"})),
    ))
}
