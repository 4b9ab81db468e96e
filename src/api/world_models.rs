//! `POST /api/v1/apps/{app}/world-models`: trains an application's world models
//! (GRU ensemble, recurrent VAE, Gaussian baseline) as a background job, and
//! `GET /api/v1/apps/{app}/world-models`: the metadata of the models the server
//! currently serves.
//!
//! The job ([`crate::service::world_models::train_world_model`]) simulates the
//! training episodes (random actions mixed with agent episodes), trains with
//! progress on `jobs/{id}` (kind `progress` with the fraction, and kind
//! `train_progress` with phase/epoch/loss after every epoch), writes the artefact
//! under a version directory `<models>/<app>/versions/<version>/pwm[-stochastic].*`,
//! then installs it as the default `<models>/<app>/pwm[-stochastic].*` (each file
//! written to a temporary name and renamed) and drops the registry's cached model,
//! so the next forecast loads the new version. Cancelling stops at the next
//! mini-batch.
//!
//! Resumable: checkpoints go to `<data_dir>/pwm/<app>/<variant>/` after every
//! epoch; a job that was interrupted (server restart) or cancelled resumes from the
//! last checkpoint when the same request is posted again (same data settings and
//! hyper-parameters; `fresh: true` starts over). One training job per application
//! and variant at a time (409 otherwise).
//!
//! On an API node of a cluster (`cluster.role = "api"`) the job is queued for a
//! worker node (task kind `train_world_model`; the 409 rule then reads the
//! database: a queued or running training of the same application and variant);
//! the worker trains with its own `data_dir` for checkpoints, installs the version
//! into the shared models directory and records it as the served version, which
//! every node then serves (`service::models`).
//!
//! `<models>` is `models.dir` of the settings (default `models/`).

use axum::extract::{Path, State};
use axum::http::StatusCode;
use serde_json::{Value, json};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::jobs::JobStarted;
use super::{ApiError, AppState, Json};
use crate::service::world_models::{JOB_KIND, plan, run_training_job};
pub use crate::service::world_models::{MAX_EPISODES, MAX_EPOCHS, TrainRequest};

/// Routes of this resource (nested under `/api/v1`).
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(start_training, current_models))
}

/// Trains the world models of an application as a background job (202 with the
/// job id; progress on `jobs/{id}`); the result names the new model version, which
/// the forecasts endpoint serves from then on.
#[utoipa::path(
    post,
    path = "/apps/{app}/world-models",
    tag = "world-models",
    params(("app" = String, Path, description = "Application id, e.g. `pusher` (or the toy `lingauss`)")),
    request_body = TrainRequest,
    responses(
        (status = 202, description = "Training job started", body = JobStarted),
        (status = 404, description = "Unknown application", body = crate::api::error::ErrorBody),
        (status = 409, description = "A training job for this application and variant is running", body = crate::api::error::ErrorBody),
        (status = 422, description = "Invalid field (named in `details.field`)", body = crate::api::error::ErrorBody)
    ),
    security(("bearer" = []))
)]
async fn start_training(
    State(st): State<AppState>,
    Path(app_id): Path<String>,
    Json(req): Json<TrainRequest>,
) -> Result<(StatusCode, Json<JobStarted>), ApiError> {
    let app = crate::service::resolve_app(&app_id)?;
    let request = serde_json::to_value(&req).map_err(|e| ApiError::internal(e.to_string()))?;
    let plan = plan(req, app.as_ref())?;
    if crate::service::run_queue::queues_jobs(&st.services) {
        let id = crate::service::run_queue::dispatch_training(
            &st.services,
            &app_id,
            plan.stochastic,
            plan.params(),
            &request,
        )
        .await?;
        return Ok((StatusCode::ACCEPTED, Json(JobStarted::new(id))));
    }
    let claim = st.models.training.claim(&app_id, plan.stochastic)?;
    let models = st.models.clone();
    let data_dir = st.settings.data_dir.clone();
    let id = st
        .jobs
        .spawn(JOB_KIND, Some(&app_id), plan.params(), move |ctx| {
            let _claim = claim;
            run_training_job(&ctx, app.as_ref(), &plan, &models, &data_dir)
        })
        .await?;
    Ok((StatusCode::ACCEPTED, Json(JobStarted::new(id))))
}

/// The world models the server serves for an application: the metadata
/// (version, spec, architecture, training record) of the default stochastic and
/// deterministic artefacts, `null` where none exists. A model's `calibration`
/// (when `alpaca pwm calibrate` fitted one) lists its post-hoc isotonic maps of
/// `p_success`, one per model kind and simulator variant, each with the 10-bin
/// reliability diagram (count, mean forecast, mean observed) of the raw and of
/// the calibrated forecasts on held-out real episodes.
#[utoipa::path(
    get,
    path = "/apps/{app}/world-models",
    tag = "world-models",
    params(("app" = String, Path, description = "Application id")),
    responses(
        (status = 200, description = "`{\"stochastic\": meta|null, \"deterministic\": meta|null, \"served\": {…}}`; `meta.calibration`: the calibration maps with their held-out reliability diagrams; `served`: the version the database records as served per variant (the last install on any node), which cluster nodes pin", body = crate::api::schemas::WorldModels),
        (status = 404, description = "Unknown application", body = crate::api::error::ErrorBody)
    )
)]
async fn current_models(
    State(st): State<AppState>,
    Path(app_id): Path<String>,
) -> Result<Json<Value>, ApiError> {
    let app = crate::service::resolve_app(&app_id)?;
    let id = &app.spec().app;
    let read = |stochastic| st.models.served_meta(id, stochastic).unwrap_or(Value::Null);
    let recorded = st.store.served_models().await?;
    let served = |stochastic: bool| {
        let name = crate::pwm::artefact_name(stochastic);
        recorded
            .iter()
            .find(|r| r.app == *id && r.artefact == name)
            .map_or(Value::Null, |r| {
                json!({"version": r.version, "node": r.node,
                       "installed_at": crate::store::rfc3339(r.installed_at),
                       "pinned": st.models.pinned_version(id, stochastic).is_some()})
            })
    };
    Ok(Json(json!({
        "app": id,
        "stochastic": read(true),
        "deterministic": read(false),
        "served": {"stochastic": served(true), "deterministic": served(false)},
    })))
}
