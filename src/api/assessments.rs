//! `POST /api/v1/apps/{app}/assessments` (pre-mission specific competency
//! assessment, report §4.7.1) and `GET /api/v1/apps/{app}/assessments/{id}`.
//!
//! A request names a scenario, the outcomes of interest with the user's competency
//! thresholds ([`OutcomeRequest`]) and a Monte-Carlo sample count. The samples are
//! closed-loop world-model forecasts (`forecaster: "pwm"`, the default; the model is
//! the one the forecasts resource loaded and shares) or episodes of the
//! application's own stochastic simulator (`"simulator"`, the ground-truth reference).
//! The answer is the [`crate::competency::Assessment`] (GOA per outcome, label,
//! probability of meeting the threshold with its finite-sample interval, expected
//! value with a bootstrap interval, plain-language statements that quote the sample
//! count), the link of a fan chart of the forecast (drawn by the forecasts resource,
//! kept in memory for its last 64 forecasts), and the stored record's `id`.
//! Forecasting runs on the blocking pool, never on the async executor. Parse → call
//! → render: the request, its validation and the assessment are
//! [`crate::service::assess`]'s, shared with `alpaca assess`.

use axum::extract::{Path, State};
use axum::http::StatusCode;
use serde_json::Value;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::{ApiError, AppState, Json};
pub use crate::service::assess::{
    AssessmentRequest, MAX_PWM_SAMPLES, MAX_SIMULATOR_SAMPLES, SampleSource,
};
use crate::service::assess::{assess, document, record};
use crate::store::RecordKind;

/// Routes of this resource (nested under `/api/v1`).
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(create_assessment))
        .routes(routes!(get_assessment))
}

/// Pre-mission competency assessment of a scenario: GOA per outcome, labels,
/// statements with confidence intervals and the sample count, a fan-chart link.
#[utoipa::path(
    post,
    path = "/apps/{app}/assessments",
    tag = "assessments",
    params(("app" = String, Path, description = "Application id, e.g. `pusher`")),
    request_body = AssessmentRequest,
    responses(
        (status = 201, description = "The stored assessment: `id`, `assessment` (GOA, labels, statements, intervals), `fan_chart`", body = crate::api::schemas::AssessmentDocument),
        (status = 404, description = "Unknown application", body = crate::api::error::ErrorBody),
        (status = 422, description = "Invalid field (named in `details.field`): unknown metric, thresholds out of order, wrong scenario, sample cap", body = crate::api::error::ErrorBody),
        (status = 503, description = "No trained world model", body = crate::api::error::ErrorBody)
    ),
    security(("bearer" = []))
)]
async fn create_assessment(
    State(st): State<AppState>,
    Path(app_id): Path<String>,
    Json(req): Json<AssessmentRequest>,
) -> Result<(StatusCode, Json<Value>), ApiError> {
    let app = crate::service::resolve_app(&app_id)?;
    let models = st.models.clone();
    let (plan, out) = crate::telemetry::spawn_blocking_with_span(move || {
        let plan = req.plan(app)?;
        let out = assess(&models, &plan)?;
        Ok::<_, crate::service::ServiceError>((plan, out))
    })
    .await
    .map_err(ApiError::internal)??;
    let fan_id = out
        .forecast
        .as_ref()
        .map(|f| st.recent_forecasts.remember(plan.app.spec(), f));
    let fan_chart = fan_id
        .as_ref()
        .map(|id| format!("/api/v1/apps/{app_id}/forecasts/{id}/image.svg"));
    let mut doc = document(&plan, &out, fan_id.as_deref(), fan_chart.as_deref());
    let id = record(&st, &app_id, &doc).await?;
    if let Some(o) = doc.as_object_mut() {
        o.insert("id".into(), Value::String(id));
    }
    Ok((StatusCode::CREATED, Json(doc)))
}

/// A stored pre-mission assessment (the document the POST answered, with `created_at`).
#[utoipa::path(
    get,
    path = "/apps/{app}/assessments/{id}",
    tag = "assessments",
    params(
        ("app" = String, Path, description = "Application id"),
        ("id" = String, Path, description = "Assessment id from the POST")
    ),
    responses(
        (status = 200, description = "The assessment (with `created_at`)", body = crate::api::schemas::AssessmentDocument),
        (status = 404, description = "Unknown application or assessment", body = crate::api::error::ErrorBody)
    )
)]
async fn get_assessment(
    State(st): State<AppState>,
    Path((app_id, id)): Path<(String, String)>,
) -> Result<Json<Value>, ApiError> {
    crate::service::resolve_app(&app_id)?;
    let rec = st.store.get_record(RecordKind::Assessment, &id).await?;
    if rec.app != app_id {
        return Err(ApiError::not_found("assessment", &id));
    }
    let mut doc = rec.data;
    if let Some(o) = doc.as_object_mut() {
        o.insert("id".into(), Value::String(rec.id));
        o.insert("created_at".into(), Value::String(rec.created_at));
    }
    Ok(Json(doc))
}
