//! `POST /api/v1/apps/{app}/conditions` (a background job: experience features of
//! the application's stored trajectories → decision tree → statements),
//! `GET /api/v1/apps/{app}/conditions/{id}` (the job and, once done, its result)
//! and `GET /api/v1/apps/{app}/conditions/{id}/image.svg` (the tree as SVG).

use axum::extract::{Path, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::{ApiError, AppState, Json};
use crate::conditions::dataset::{self, AnalysisOptions};
use crate::conditions::{ConditionsError, Criterion, FeatureConfig, Tree, TreeParams, tree_svg};
use crate::store::JobStatus;

const JOB_KIND: &str = "conditions";

/// Routes of this resource (nested under `/api/v1`).
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(start_conditions))
        .routes(routes!(get_conditions))
        .routes(routes!(get_conditions_svg))
}

impl From<ConditionsError> for ApiError {
    fn from(e: ConditionsError) -> Self {
        match e {
            ConditionsError::InvalidField { field, message } => {
                ApiError::invalid_field(field, message)
            }
            ConditionsError::Io(m) => ApiError::internal(m),
        }
    }
}

/// Body of `POST /apps/{app}/conditions`.
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ConditionsRequest {
    /// Label to predict: `success`, an outcome metric, or a dotted JSON field of a
    /// trajectory (`outcome.reason`).
    pub label: String,
    /// Performance measure per leaf (`success` or a metric; default `success`).
    #[serde(default)]
    pub performance: Option<String>,
    /// Maximum depth (default 3).
    #[serde(default)]
    pub max_depth: Option<usize>,
    /// Minimum training samples per leaf (default 20).
    #[serde(default)]
    pub min_leaf: Option<usize>,
    /// Maximum number of leaves.
    #[serde(default)]
    pub max_leaves: Option<usize>,
    /// `gini` (default) or `entropy` for class labels.
    #[serde(default)]
    pub criterion: Option<String>,
    /// Held-out fraction (default 0.25).
    #[serde(default)]
    pub test_fraction: Option<f64>,
    /// Split seed (default 0).
    #[serde(default)]
    pub seed: Option<u64>,
    /// Use at most this many stored trajectories, newest first (default 10000).
    #[serde(default)]
    pub limit: Option<usize>,
    /// Learn this many hidden experience features (report §4.5.2, 1–16) from the
    /// trajectories' states and actions and add them as `Hidden 1` … (default: none).
    #[serde(default)]
    pub hidden_features: Option<usize>,
    /// Scenario parameters to treat as hidden (e.g. `["payload", "temperature"]`):
    /// left out of the observable features and, as state dimensions of the same
    /// name, of the hidden-feature world model.
    #[serde(default)]
    pub hide: Option<Vec<String>>,
}

/// A started conditions job.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct ConditionsStarted {
    /// Job id (also the id of the result).
    pub id: String,
    /// Stream topic of its progress, `jobs/{id}`.
    pub topic: String,
    /// Where to poll it.
    pub url: String,
    /// Trajectories it analyses.
    pub trajectories: usize,
}

/// A conditions job and, when it succeeded, its analysis (tree, statements,
/// held-out score, feature counts).
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct ConditionsResult {
    /// Job id.
    pub id: String,
    /// Application.
    pub app: String,
    /// Job status.
    pub status: JobStatus,
    /// Progress in [0, 1].
    pub progress: f64,
    /// Parameters.
    #[schema(value_type = Object)]
    pub params: serde_json::Value,
    /// The analysis (succeeded jobs).
    #[schema(value_type = Option<Object>)]
    pub result: Option<serde_json::Value>,
    /// The error (failed jobs).
    pub error: Option<String>,
}

fn options(req: &ConditionsRequest) -> Result<AnalysisOptions, ApiError> {
    let criterion = match req.criterion.as_deref().unwrap_or("gini") {
        "gini" => Criterion::Gini,
        "entropy" => Criterion::Entropy,
        other => {
            return Err(ApiError::invalid_field(
                "criterion",
                format!("`{other}` is not gini or entropy"),
            ));
        }
    };
    let params = TreeParams {
        criterion,
        max_depth: req.max_depth.unwrap_or(3),
        max_leaves: req.max_leaves,
        min_samples_leaf: req.min_leaf.unwrap_or(20),
        ..TreeParams::default()
    };
    params.validate()?;
    if params.max_depth > 20 {
        return Err(ApiError::invalid_field(
            "max_depth",
            "must be at most 20 (statements must stay readable)",
        ));
    }
    let test_fraction = req.test_fraction.unwrap_or(0.25);
    if !(0.0..1.0).contains(&test_fraction) {
        return Err(ApiError::invalid_field(
            "test_fraction",
            "must be in [0, 1)",
        ));
    }
    if req.label.trim().is_empty() {
        return Err(ApiError::invalid_field("label", "must not be empty"));
    }
    let performance = match req.performance.as_deref() {
        None => Some("success".to_string()),
        Some("none") => None,
        Some(p) => Some(p.to_string()),
    };
    Ok(AnalysisOptions {
        label: req.label.clone(),
        classify: false,
        performance,
        params,
        features: FeatureConfig::default(),
        test_fraction,
        seed: req.seed.unwrap_or(0),
        hidden: None,
    })
}

/// Starts a conditions analysis over the application's stored trajectories: the
/// label, the performance measure and the tree limits are checked at once (422
/// naming the field), the trajectories loaded (422 when there are none), then the
/// features and the tree are computed in a background job.
#[utoipa::path(
    post,
    path = "/apps/{app}/conditions",
    tag = "conditions",
    params(("app" = String, Path, description = "Application id")),
    request_body = ConditionsRequest,
    responses(
        (status = 202, description = "Job started", body = ConditionsStarted),
        (status = 404, description = "Unknown application", body = crate::error::ErrorBody),
        (status = 422, description = "Invalid field", body = crate::error::ErrorBody),
    ),
    security(("bearer" = []))
)]
async fn start_conditions(
    State(state): State<AppState>,
    Path(app_id): Path<String>,
    Json(req): Json<ConditionsRequest>,
) -> Result<(StatusCode, Json<ConditionsStarted>), ApiError> {
    let app = crate::app::get(&app_id)?;
    let opts = options(&req)?;
    let limit = req.limit.unwrap_or(10_000);
    if limit == 0 || limit > 100_000 {
        return Err(ApiError::invalid_field(
            "limit",
            "must be between 1 and 100000",
        ));
    }
    let trajectories = state.store.list_trajectories(&app_id, limit).await?;
    if trajectories.is_empty() {
        return Err(ApiError::invalid_field(
            "episodes",
            format!("no stored trajectories of `{app_id}`: simulate some first"),
        ));
    }
    if trajectories.len() < opts.params.min_samples_leaf {
        return Err(ApiError::invalid_field(
            "min_leaf",
            format!(
                "{} stored trajectories are fewer than the leaf minimum {}",
                trajectories.len(),
                opts.params.min_samples_leaf
            ),
        ));
    }
    let mut opts = opts;
    let mut lines: Vec<serde_json::Value> = trajectories
        .iter()
        .map(serde_json::to_value)
        .collect::<Result<_, _>>()
        .map_err(ApiError::internal)?;
    let hide = req.hide.clone().unwrap_or_default();
    dataset::hide_params(&mut lines, &hide)?;
    if let Some(k) = req.hidden_features {
        let h = crate::conditions::HiddenConfig {
            components: k,
            unobserved: dataset::unobserved_dims(app.as_ref(), &hide),
            ..Default::default()
        };
        h.validate().map_err(|e| match e {
            ConditionsError::InvalidField { message, .. } => {
                ApiError::invalid_field("hidden_features", message)
            }
            e => ApiError::from(e),
        })?;
        let long = trajectories
            .iter()
            .filter(|t| t.actions.len() >= h.min_steps && t.states.len() > t.actions.len())
            .count();
        if long < 3 * k {
            return Err(ApiError::invalid_field(
                "hidden_features",
                format!(
                    "{long} stored trajectories have states and at least {} actions: too few to learn {k} hidden features",
                    h.min_steps
                ),
            ));
        }
        opts.hidden = Some(h);
    }
    // Labels are checked before the job starts so that a typo is a 422, not a failed job.
    dataset::resolve_label(&lines, &opts.label, opts.classify)?;
    if let Some(p) = &opts.performance {
        dataset::resolve_performance(&lines, p).map_err(ApiError::from)?;
    }
    let n = lines.len();
    let params = serde_json::json!({
        "label": opts.label, "performance": opts.performance, "max_depth": opts.params.max_depth,
        "min_leaf": opts.params.min_samples_leaf, "max_leaves": opts.params.max_leaves,
        "test_fraction": opts.test_fraction, "seed": opts.seed, "trajectories": n,
        "hidden_features": req.hidden_features, "hide": hide,
    });
    let id = state
        .jobs
        .spawn(JOB_KIND, Some(&app_id), params, move |ctx| {
            ctx.progress(0.05, "building scenes");
            let scenes = dataset::scenes(Some(app.as_ref()), &lines)?;
            ctx.check_cancelled()?;
            ctx.progress(0.2, "features and tree");
            let analysis = dataset::analyse(&scenes, &lines, &opts)?;
            Ok(serde_json::to_value(&analysis)?)
        })
        .await?;
    let url = format!("/api/v1/apps/{app_id}/conditions/{id}");
    Ok((
        StatusCode::ACCEPTED,
        Json(ConditionsStarted {
            topic: format!("jobs/{id}"),
            url,
            id,
            trajectories: n,
        }),
    ))
}

async fn load(state: &AppState, app: &str, id: &str) -> Result<crate::store::JobRecord, ApiError> {
    crate::app::get(app)?;
    let rec = state.jobs.get(id).await?;
    if rec.kind != JOB_KIND || rec.app.as_deref() != Some(app) {
        return Err(ApiError::not_found("conditions", id));
    }
    Ok(rec)
}

/// A conditions job: its status and, once succeeded, the analysis.
#[utoipa::path(
    get,
    path = "/apps/{app}/conditions/{id}",
    tag = "conditions",
    params(("app" = String, Path, description = "Application id"), ("id" = String, Path, description = "Job id")),
    responses((status = 200, body = ConditionsResult), (status = 404, body = crate::error::ErrorBody))
)]
async fn get_conditions(
    State(state): State<AppState>,
    Path((app, id)): Path<(String, String)>,
) -> Result<Json<ConditionsResult>, ApiError> {
    let rec = load(&state, &app, &id).await?;
    Ok(Json(ConditionsResult {
        id: rec.id,
        app,
        status: rec.status,
        progress: rec.progress,
        params: rec.params,
        result: rec.result,
        error: rec.error,
    }))
}

/// The tree of a succeeded conditions job as SVG (409 while it is not done).
#[utoipa::path(
    get,
    path = "/apps/{app}/conditions/{id}/image.svg",
    tag = "conditions",
    params(("app" = String, Path, description = "Application id"), ("id" = String, Path, description = "Job id")),
    responses(
        (status = 200, description = "SVG image", content_type = "image/svg+xml", body = String),
        (status = 404, body = crate::error::ErrorBody),
        (status = 409, description = "Job not finished or failed", body = crate::error::ErrorBody),
    )
)]
async fn get_conditions_svg(
    State(state): State<AppState>,
    Path((app, id)): Path<(String, String)>,
) -> Result<Response, ApiError> {
    let rec = load(&state, &app, &id).await?;
    let tree = rec
        .result
        .as_ref()
        .and_then(|r| r.get("tree"))
        .ok_or_else(|| {
            ApiError::conflict(format!(
                "conditions job {id} is {}: no tree yet",
                rec.status
            ))
        })?;
    let tree: Tree = serde_json::from_value(tree.clone()).map_err(ApiError::internal)?;
    Ok(([(header::CONTENT_TYPE, "image/svg+xml")], tree_svg(&tree)).into_response())
}
