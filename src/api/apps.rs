//! `GET /api/v1/apps` and `GET /api/v1/apps/{app}`: the registered application
//! systems ([`crate::app::registry`]) with their specs, default scenario ranges,
//! named conditions and outcome metrics.

use axum::extract::{Path, State};
use serde::Serialize;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::{ApiError, AppState, Json};
use crate::app::{Application, NamedCondition, OutcomeMetric, ScenarioRange, Spec};

/// Routes of this resource (nested under `/api/v1`).
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(list_apps))
        .routes(routes!(get_app))
}

/// One application system as the API describes it.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct AppInfo {
    /// Application id (`pusher`, `uav`).
    pub id: String,
    /// Named state/action/task dimensions, control period, horizon.
    pub spec: Spec,
    /// Default scenario range (every parameter with its min/max).
    pub default_range: ScenarioRange,
    /// Named conditions (sub-ranges) for the V&V condition mode.
    pub conditions: Vec<NamedCondition>,
    /// Outcomes an assessment can be asked about.
    pub outcome_metrics: Vec<OutcomeMetric>,
}

impl AppInfo {
    /// Describes an application.
    pub fn of(app: &dyn Application) -> Self {
        AppInfo {
            id: app.spec().app.clone(),
            spec: app.spec().clone(),
            default_range: app.default_range(),
            conditions: app.conditions(),
            outcome_metrics: app.outcome_metrics(),
        }
    }
}

/// The registered applications, sorted by id.
#[utoipa::path(get, path = "/apps", tag = "apps", responses((status = 200, body = Vec<AppInfo>)))]
async fn list_apps(State(_state): State<AppState>) -> Json<Vec<AppInfo>> {
    Json(
        crate::app::registry()
            .iter()
            .map(|a| AppInfo::of(a.as_ref()))
            .collect(),
    )
}

/// One application.
#[utoipa::path(
    get,
    path = "/apps/{app}",
    tag = "apps",
    params(("app" = String, Path, description = "Application id, e.g. `pusher`")),
    responses((status = 200, body = AppInfo), (status = 404, description = "Unknown application", body = crate::api::error::ErrorBody))
)]
async fn get_app(Path(app): Path<String>) -> Result<Json<AppInfo>, ApiError> {
    let app = crate::app::get(&app)?;
    Ok(Json(AppInfo::of(app.as_ref())))
}
