//! `GET /api/v1/trajectories/{id}` (one stored trajectory),
//! `GET /api/v1/trajectories/{id}/image.svg` (its picture, drawn by the
//! application's `render_svg`), `GET /api/v1/trajectories` (paged listing) and
//! `POST /api/v1/apps/{app}/trajectories` (bring your own agent: upload trajectories
//! in the shape `alpaca simulate` writes, checked against the application's spec by
//! [`crate::service::trajectories`]), as one JSON document or as JSON lines
//! (`Content-Type: application/x-ndjson`, one trajectory a line, `?agent=`).
//! `GET /trajectories/{id}` answers the stored trajectory, or the Minari-like
//! episode ([`crate::app::gymnasium`]) with `?format=gymnasium`, or that episode as
//! JSON lines with `?format=ndjson` / `Accept: application/x-ndjson`.

use axum::extract::{FromRequest, Path, Query, Request, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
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
/// [...]}` — or the same trajectories as JSON lines (`Content-Type:
/// application/x-ndjson`, one trajectory a line as `alpaca simulate` writes them,
/// blank lines skipped, the agent in `?agent=`) — with trajectories in the shape `alpaca simulate` writes (`app`,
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
    params(
        ("app" = String, Path, description = "Application id"),
        UploadQuery
    ),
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
    Query(q): Query<UploadQuery>,
    req: Request,
) -> Result<(StatusCode, Json<Uploaded>), ApiError> {
    let mut req = if is_ndjson(req.headers().get(header::CONTENT_TYPE)) {
        let limit = state.settings.server.body_limit_bytes;
        let bytes = axum::body::to_bytes(req.into_body(), limit)
            .await
            .map_err(|_| {
                ApiError::new(
                    StatusCode::PAYLOAD_TOO_LARGE,
                    "payload_too_large",
                    "request body is larger than the server's limit",
                )
            })?;
        parse_ndjson(&bytes)?
    } else {
        let Json(r) = Json::<UploadRequest>::from_request(req, &state).await?;
        r
    };
    if req.agent.is_none() {
        req.agent = q.agent;
    }
    let plan = req.plan(&app)?;
    let stored = plan.store(&state.store).await?;
    Ok((StatusCode::CREATED, Json(stored)))
}

/// Stored trajectories, newest first, a page at a time (summaries: no matrices —
/// fetch one with `GET /trajectories/{id}`). Filter by `app`, `policy`
/// (`external:my-ppo` for uploads), `success`, `run` (a V&V run's) and `since`
/// (stored at or after an RFC 3339 instant); follow `next_cursor` until it is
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

/// One stored trajectory: as stored (`format=json`, the default), as a
/// Minari-like episode (`format=gymnasium`: `observations` = state ++ task, N+1
/// rows; `actions`, `rewards`, `terminations`, `truncations`, `infos`, N rows), or
/// that episode as JSON lines (`format=ndjson`, or `Accept: application/x-ndjson`
/// without `format`: a header line, then one line per transition with
/// `observation`, `action`, `reward`, `next_observation`, `terminated`,
/// `truncated`, `info`).
#[utoipa::path(
    get,
    path = "/trajectories/{id}",
    tag = "trajectories",
    params(("id" = String, Path, description = "Trajectory id"), TrajectoryFormatQuery),
    responses(
        (status = 200, description = "The trajectory in the asked format",
            content(
                (TrajectoryView = "application/json"),
                (String = "application/x-ndjson")
            )),
        (status = 404, description = "No such trajectory", body = crate::api::error::ErrorBody),
    )
)]
async fn get_trajectory(
    State(state): State<AppState>,
    Path(id): Path<String>,
    Query(q): Query<TrajectoryFormatQuery>,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    let t = state.store.get_trajectory(&id).await?;
    let format = q.format.unwrap_or_else(|| {
        if is_ndjson(headers.get(header::ACCEPT)) {
            TrajectoryFormat::Ndjson
        } else {
            TrajectoryFormat::Json
        }
    });
    Ok(match format {
        TrajectoryFormat::Json => Json(t).into_response(),
        TrajectoryFormat::Gymnasium => {
            Json(crate::app::gymnasium::minari_episode(0, &t)).into_response()
        }
        TrajectoryFormat::Ndjson => {
            let mut out = String::new();
            for line in crate::app::gymnasium::ndjson_lines(&t) {
                out.push_str(&line.to_string());
                out.push('\n');
            }
            ([(header::CONTENT_TYPE, NDJSON)], out).into_response()
        }
    })
}

/// The media type of JSON lines.
pub const NDJSON: &str = "application/x-ndjson";

/// True when a `Content-Type`/`Accept` value names [`NDJSON`] (or `application/jsonl`).
fn is_ndjson(v: Option<&axum::http::HeaderValue>) -> bool {
    v.and_then(|v| v.to_str().ok()).is_some_and(|v| {
        v.split(',').any(|part| {
            let mt = part.split(';').next().unwrap_or("").trim();
            mt.eq_ignore_ascii_case(NDJSON) || mt.eq_ignore_ascii_case("application/jsonl")
        })
    })
}

/// Query of the upload.
#[derive(Debug, Default, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct UploadQuery {
    /// The agent's name for a JSON-lines upload (a JSON body gives it as `agent`;
    /// there the body's wins).
    #[param(pattern = "^(external:)?[A-Za-z0-9_.-]{1,64}$")]
    pub agent: Option<String>,
}

/// The trajectories of a JSON-lines body (blank lines skipped); a line that is not
/// a trajectory is a 422 naming `trajectories[i]` (the i-th trajectory line) and its
/// line number.
fn parse_ndjson(bytes: &[u8]) -> Result<UploadRequest, ApiError> {
    let text = std::str::from_utf8(bytes)
        .map_err(|e| ApiError::bad_request(format!("the JSON-lines body is not UTF-8: {e}")))?;
    let mut trajectories = Vec::new();
    for (n, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let i = trajectories.len();
        match serde_json::from_str::<Trajectory>(line) {
            Ok(t) => trajectories.push(t),
            Err(e) => {
                return Err(ApiError::invalid_field(
                    format!("trajectories[{i}]"),
                    format!("line {}: {e}", n + 1),
                ));
            }
        }
    }
    Ok(UploadRequest {
        agent: None,
        trajectories,
    })
}

/// `format` of `GET /trajectories/{id}`.
#[derive(Clone, Copy, Debug, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum TrajectoryFormat {
    /// The stored trajectory.
    Json,
    /// The Minari-like episode.
    Gymnasium,
    /// The episode as JSON lines.
    Ndjson,
}

/// Query of `GET /trajectories/{id}`.
#[derive(Debug, Default, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct TrajectoryFormatQuery {
    /// `json` (default; `ndjson` when `Accept: application/x-ndjson`), `gymnasium`, `ndjson`.
    #[param(inline)]
    pub format: Option<TrajectoryFormat>,
}

/// What `GET /trajectories/{id}` answers as JSON: the stored trajectory, or (with
/// `format=gymnasium`) the Minari-like episode.
#[derive(serde::Serialize, utoipa::ToSchema)]
#[serde(untagged)]
#[allow(dead_code)]
pub enum TrajectoryView {
    /// `format=json`.
    Stored(Trajectory),
    /// `format=gymnasium`.
    Gymnasium(GymnasiumEpisode),
}

/// A Minari-like episode ([`crate::app::gymnasium::minari_episode`]).
#[derive(serde::Serialize, utoipa::ToSchema)]
#[allow(dead_code)]
pub struct GymnasiumEpisode {
    /// Episode index (0 for a single trajectory).
    pub id: u64,
    /// Transitions N.
    pub total_steps: u64,
    /// The scenario's seed.
    pub seed: u64,
    /// The scenario.
    pub scenario: crate::traj::Scenario,
    /// State ++ task, N+1 rows.
    pub observations: Vec<Vec<f32>>,
    /// N rows.
    pub actions: Vec<Vec<f32>>,
    /// N values.
    pub rewards: Vec<f32>,
    /// N flags (only the last can be true).
    pub terminations: Vec<bool>,
    /// N flags (only the last can be true).
    pub truncations: Vec<bool>,
    /// Per step: `{"events": [...]}`.
    #[schema(value_type = Vec<Object>)]
    pub infos: Vec<serde_json::Value>,
    /// The outcome.
    pub outcome: crate::traj::Outcome,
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
