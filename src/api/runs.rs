//! V&V runs (report §5.1): `POST /api/v1/runs` (bearer token) validates the whole
//! request and starts the run as a job (202; a bad request is a 422 naming the
//! field and stores nothing), `GET /runs`, `GET /runs/{id}` (status, counts, the
//! final metrics), `GET /runs/{id}/trajectories?limit=&cursor=` (`{items,
//! next_cursor}`: each slot's prediction — made and stored before its episode ran —
//! and actual outcome), `GET /runs/{id}/report` (the Table 2 metrics recomputed
//! from the stored slots) and `/report.html` (a self-contained page with inline
//! SVG charts), `POST /runs/{id}/cancel` and `POST /runs/{id}/resume`. Events on
//! topic `runs/{id}`: `status`, one `trajectory` per finished slot, `metrics` every
//! `metrics_every` slots and at the end. The work is [`crate::service::runs`]'.

use axum::extract::{Path, Query, State};
use axum::http::{StatusCode, header};
use axum::response::IntoResponse;
use serde::Deserialize;
use serde_json::{Value, json};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::{ApiError, AppState, Json};
use crate::service::ServiceError;
use crate::service::runs::{self, RunRequest};

/// Routes of this resource (nested under `/api/v1`).
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(create_run, list_runs))
        .routes(routes!(get_run))
        .routes(routes!(list_run_trajectories))
        .routes(routes!(get_report))
        .routes(routes!(get_report_html))
        .routes(routes!(cancel_run))
        .routes(routes!(resume_run))
}

/// Starts a V&V run: every trajectory slot is assessed (stored) before it is
/// simulated, then run with the expectations, labelled and compared.
#[utoipa::path(
    post,
    path = "/runs",
    tag = "runs",
    request_body = RunRequest,
    responses(
        (status = 202, description = "The run is stored and its job started: `id`, `job_id`, `topic`, `url`, `total`", body = crate::api::schemas::RunStarted),
        (status = 422, description = "Invalid field (named in `details.field`): unknown app/mode/condition/strategy/competency model, empty/inverted/out-of-range ranges, missing trajectory, counts ≤ 0 or above the cap", body = crate::api::error::ErrorBody),
        (status = 503, description = "No trained world model", body = crate::api::error::ErrorBody)
    ),
    security(("bearer" = []))
)]
async fn create_run(
    State(st): State<AppState>,
    Json(req): Json<RunRequest>,
) -> Result<(StatusCode, Json<crate::api::schemas::RunStarted>), ApiError> {
    let plan = req
        .plan_with(&st.store, &st.models, &st.services.settings.runs)
        .await?;
    let total = plan.total();
    let (id, job) = runs::start(&st.services, plan).await?;
    Ok((
        StatusCode::ACCEPTED,
        Json(crate::api::schemas::RunStarted {
            topic: format!("runs/{id}"),
            url: format!("/api/v1/runs/{id}"),
            total: total as u64,
            id,
            job_id: job,
        }),
    ))
}

/// Query of `GET /runs`.
#[derive(Debug, Default, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct RunsQuery {
    /// Only this application.
    pub app: Option<String>,
    /// Page size (1–500, default 50).
    #[param(minimum = 1, maximum = 500)]
    pub limit: Option<usize>,
    /// `next_cursor` of the previous page.
    pub cursor: Option<String>,
}

/// Runs, newest first.
#[utoipa::path(
    get,
    path = "/runs",
    tag = "runs",
    params(RunsQuery),
    responses((status = 200, description = "`{items, next_cursor}`, newest first; `next_cursor` (a run id) fetches the next page, null on the last", body = crate::api::schemas::RunsPage),
        (status = 422, description = "Invalid `limit` or `cursor`", body = crate::api::error::ErrorBody)
    )
)]
async fn list_runs(
    State(st): State<AppState>,
    Query(q): Query<RunsQuery>,
) -> Result<Json<Value>, ApiError> {
    let limit = q.limit.unwrap_or(50);
    if !(1..=500).contains(&limit) {
        return Err(ApiError::invalid_field(
            "limit",
            "must be between 1 and 500",
        ));
    }
    // The cursor is the last run id of the previous page.
    let after = match &q.cursor {
        None => None,
        Some(c) => match st.store.run_created_micros(c).await? {
            Some(t) => Some((t, c.as_str())),
            None => {
                return Err(ApiError::invalid_field(
                    "cursor",
                    "not a cursor of this listing",
                ));
            }
        },
    };
    let (rows, more) = st.store.page_runs(q.app.as_deref(), after, limit).await?;
    let mut items = Vec::new();
    for r in &rows {
        items.push(runs::run_document(&st.services, r).await?);
    }
    let next = if more {
        rows.last().map(|r| r.id.clone())
    } else {
        None
    };
    Ok(Json(json!({"items": items, "next_cursor": next})))
}

async fn load(st: &AppState, id: &str) -> Result<crate::store::RunRecord, ApiError> {
    Ok(st.store.get_run(id).await?)
}

/// One run: status (`queued`, `running`, `succeeded`, `cancelled`, `interrupted`,
/// `failed`), counts of predicted and finished slots, the final metrics.
#[utoipa::path(
    get,
    path = "/runs/{id}",
    tag = "runs",
    params(("id" = String, Path, description = "Run id")),
    responses(
        (status = 200, body = crate::api::schemas::RunDocument),
        (status = 404, description = "No such run", body = crate::api::error::ErrorBody)
    )
)]
async fn get_run(
    State(st): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<Value>, ApiError> {
    let run = load(&st, &id).await?;
    Ok(Json(runs::run_document(&st.services, &run).await?))
}

/// Query of `GET /runs/{id}/trajectories`.
#[derive(Debug, Default, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct ItemsQuery {
    /// Page size, 1–500 (default 50).
    #[param(minimum = 1, maximum = 500)]
    pub limit: Option<usize>,
    /// `next_cursor` of the previous page.
    #[param(pattern = "^[0-9]{1,18}$")]
    pub cursor: Option<String>,
}

/// The run's trajectory slots in order: `{items, next_cursor}`, each item with
/// `prediction {p_success, strategies, metrics, made_at, …}` and `actual {success,
/// strategies, metrics, expectation_met, recorded_at, …}` (null until simulated).
#[utoipa::path(
    get,
    path = "/runs/{id}/trajectories",
    tag = "runs",
    params(("id" = String, Path, description = "Run id"), ItemsQuery),
    responses(
        (status = 200, body = crate::api::schemas::RunItemsPage),
        (status = 404, description = "No such run", body = crate::api::error::ErrorBody),
        (status = 422, description = "Invalid `limit` or `cursor`", body = crate::api::error::ErrorBody)
    )
)]
async fn list_run_trajectories(
    State(st): State<AppState>,
    Path(id): Path<String>,
    Query(q): Query<ItemsQuery>,
) -> Result<Json<Value>, ApiError> {
    load(&st, &id).await?;
    let limit = q.limit.unwrap_or(50);
    if !(1..=500).contains(&limit) {
        return Err(ApiError::invalid_field(
            "limit",
            "must be between 1 and 500",
        ));
    }
    let after = match &q.cursor {
        None => None,
        Some(c) => Some(
            Some(c)
                .filter(|c| !c.is_empty() && c.len() <= 18 && c.bytes().all(|b| b.is_ascii_digit()))
                .and_then(|c| c.parse::<i64>().ok())
                .ok_or_else(|| ApiError::invalid_field("cursor", "not a cursor of this listing"))?,
        ),
    };
    let (items, more) = st.store.page_run_items(&id, after, limit).await?;
    let next = if more {
        items.last().map(|i| i.idx.to_string())
    } else {
        None
    };
    let items: Vec<Value> = items.iter().map(runs::item_document).collect();
    Ok(Json(json!({"items": items, "next_cursor": next})))
}

/// The Table 2 metrics of a run, recomputed from its stored slots: correctness per
/// strategy category (with intervals and the confusion matrix), fidelity (1 −
/// Brier, reliability diagram, calibration/refinement), predicted-interval checks,
/// reliability (with/without expectations, the performance hit), coverage.
#[utoipa::path(
    get,
    path = "/runs/{id}/report",
    tag = "runs",
    params(("id" = String, Path, description = "Run id")),
    responses(
        (status = 200, body = crate::api::schemas::RunReport),
        (status = 404, description = "No such run", body = crate::api::error::ErrorBody)
    )
)]
async fn get_report(
    State(st): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<crate::api::schemas::RunReport>, ApiError> {
    let (run, report, notes) = runs::report(&st.store, &id).await?;
    let status = runs::effective_status(&st.services, &run).await?;
    Ok(Json(crate::api::schemas::RunReport {
        run_id: run.id,
        app: run.app,
        mode: run.mode,
        status,
        metrics: report,
        notes,
    }))
}

/// The same report as a self-contained HTML page (inline SVG charts, no scripts).
#[utoipa::path(
    get,
    path = "/runs/{id}/report.html",
    tag = "runs",
    params(("id" = String, Path, description = "Run id")),
    responses(
        (status = 200, description = "HTML page", content_type = "text/html", body = String),
        (status = 404, description = "No such run", body = crate::api::error::ErrorBody)
    )
)]
async fn get_report_html(
    State(st): State<AppState>,
    Path(id): Path<String>,
) -> Result<impl IntoResponse, ApiError> {
    let (run, report, notes) = runs::report(&st.store, &id).await?;
    let status = runs::effective_status(&st.services, &run).await?;
    let meta = vec![
        ("app".to_string(), run.app.clone()),
        ("mode".to_string(), run.mode.clone()),
        ("status".to_string(), status),
        ("created".to_string(), run.created_at.clone()),
    ];
    let page = crate::vv::report::html(&format!("V&V run {}", run.id), &meta, &report, &notes);
    Ok(([(header::CONTENT_TYPE, "text/html; charset=utf-8")], page))
}

/// Cancels a running run (what it stored stays; resume continues it).
#[utoipa::path(
    post,
    path = "/runs/{id}/cancel",
    tag = "runs",
    params(("id" = String, Path, description = "Run id")),
    responses(
        (status = 202, description = "Cancellation requested", body = crate::api::schemas::RunCancelled),
        (status = 404, description = "No such run", body = crate::api::error::ErrorBody),
        (status = 409, description = "The run is not running", body = crate::api::error::ErrorBody)
    ),
    security(("bearer" = []))
)]
async fn cancel_run(
    State(st): State<AppState>,
    Path(id): Path<String>,
) -> Result<(StatusCode, Json<crate::api::schemas::RunCancelled>), ApiError> {
    load(&st, &id).await?;
    runs::cancel(&st.services, &id).await?;
    Ok((
        StatusCode::ACCEPTED,
        Json(crate::api::schemas::RunCancelled {
            id,
            status: "cancelled".into(),
        }),
    ))
}

/// Resumes an interrupted, cancelled or failed run from what it stored: finished
/// slots are kept, a slot predicted but not simulated keeps its prediction.
#[utoipa::path(
    post,
    path = "/runs/{id}/resume",
    tag = "runs",
    params(("id" = String, Path, description = "Run id")),
    responses(
        (status = 202, description = "A new job continues the run: `id`, `job_id`, `topic`", body = crate::api::schemas::RunResumed),
        (status = 404, description = "No such run", body = crate::api::error::ErrorBody),
        (status = 409, description = "The run is running or finished", body = crate::api::error::ErrorBody)
    ),
    security(("bearer" = []))
)]
async fn resume_run(
    State(st): State<AppState>,
    Path(id): Path<String>,
) -> Result<(StatusCode, Json<crate::api::schemas::RunResumed>), ApiError> {
    load(&st, &id).await?;
    let job = runs::resume(&st.services, &id).await.map_err(|e| match e {
        ServiceError::InvalidField { path, reason } => ApiError::from(ServiceError::Conflict(
            format!("the stored request no longer plans ({path}: {reason})"),
        )),
        other => other.into(),
    })?;
    Ok((
        StatusCode::ACCEPTED,
        Json(crate::api::schemas::RunResumed {
            topic: format!("runs/{id}"),
            id,
            job_id: job,
        }),
    ))
}
