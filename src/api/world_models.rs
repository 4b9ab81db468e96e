//! `POST /api/v1/apps/{app}/world-models`: trains an application's world models
//! (GRU ensemble, recurrent VAE, Gaussian baseline — [`crate::pwm::train_with`]) as
//! a background job, and `GET /api/v1/apps/{app}/world-models`: the metadata of the
//! models the server currently serves.
//!
//! The job simulates the training episodes (random actions mixed with agent
//! episodes), trains with progress on `jobs/{id}` (kind `progress` with the
//! fraction, and kind `train_progress` with phase/epoch/loss after every epoch),
//! writes the artefact under a version directory
//! `<models>/<app>/versions/<version>/pwm[-stochastic].*`, then installs it as the
//! default `<models>/<app>/pwm[-stochastic].*` (each file written to a temporary
//! name and renamed) and drops the forecast service's cached model, so the next
//! forecast loads the new version. Cancelling stops at the next mini-batch.
//!
//! Resumable: checkpoints go to `<data_dir>/pwm/<app>/<variant>/` after every
//! epoch; a job that was interrupted (server restart) or cancelled resumes from the
//! last checkpoint when the same request is posted again (same data settings and
//! hyper-parameters; `fresh: true` starts over). One training job per application
//! and variant at a time (409 otherwise).
//!
//! `<models>` is `$ALPACA_MODELS_DIR` (default `models/`), or a [`ModelsDir`] put in
//! the state's extensions (tests).

use std::collections::HashSet;
use std::path::{Path as FsPath, PathBuf};
use std::sync::Mutex;

use axum::extract::{Path, State};
use axum::http::StatusCode;
use serde::Deserialize;
use serde_json::{Value, json};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::forecasts::ForecastService;
use super::jobs::JobStarted;
use super::{ApiError, AppState, Json};
use crate::pwm::{
    ModelConfig, PwmError, TrainConfig, WorldModel, artefact_name, artefact_paths, checkpoint_dir,
    load_or_generate_data, resolve_app, train_with,
};

/// Largest accepted `episodes`.
pub const MAX_EPISODES: usize = 5000;
/// Largest accepted `epochs`.
pub const MAX_EPOCHS: usize = 200;

/// The directory of trained artefacts the server reads and writes.
#[derive(Clone, Debug)]
pub struct ModelsDir(pub PathBuf);

impl ModelsDir {
    /// `$ALPACA_MODELS_DIR`, default `models`.
    pub fn from_env() -> Self {
        Self(
            std::env::var_os("ALPACA_MODELS_DIR")
                .map(PathBuf::from)
                .unwrap_or_else(|| PathBuf::from("models")),
        )
    }
}

/// The models directory of a server (see [`ModelsDir`]).
pub fn models_dir(st: &AppState) -> PathBuf {
    st.ext.get_or_init(ModelsDir::from_env).0.clone()
}

/// (application, stochastic) pairs with a training job in progress.
#[derive(Default)]
struct Training(Mutex<HashSet<(String, bool)>>);

/// Routes of this resource (nested under `/api/v1`).
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(start_training, current_models))
}

/// A training request; every field is optional (the defaults are `alpaca pwm
/// train`'s, sized for a 2-core machine).
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct TrainRequest {
    /// Train on the stochastic simulator variant (default true).
    #[serde(default)]
    pub stochastic: Option<bool>,
    /// Training episodes to simulate (at most 5000; default: as many as it takes
    /// to collect `pwm::DEFAULT_TRANSITIONS` transitions, like `alpaca pwm train`).
    #[serde(default)]
    pub episodes: Option<usize>,
    /// Fraction of the episodes driven by `agent_policy` (default
    /// `pwm::DEFAULT_AGENT_FRACTION`, 0.5), the rest with random actions.
    #[serde(default)]
    pub agent_fraction: Option<f64>,
    /// Policy of the agent-driven episodes (default `agent`, the trained agent).
    #[serde(default)]
    pub agent_policy: Option<String>,
    /// Epochs per phase (default `pwm::DEFAULT_EPOCHS`, 30; at most 200).
    #[serde(default)]
    pub epochs: Option<usize>,
    /// Mini-batch size in training windows (default `pwm::DEFAULT_BATCH`, 32).
    #[serde(default)]
    pub batch: Option<usize>,
    /// Adam learning rate (default 0.002).
    #[serde(default)]
    pub lr: Option<f64>,
    /// Ensemble members (default 5).
    #[serde(default)]
    pub members: Option<i64>,
    /// GRU hidden size of each member (default `pwm::DEFAULT_HIDDEN`, 64).
    #[serde(default)]
    pub hidden: Option<i64>,
    /// Seed of data generation and training (default 1).
    #[serde(default)]
    pub seed: Option<u64>,
    /// Ignore a matching checkpoint and start over (default false).
    #[serde(default)]
    pub fresh: bool,
}

/// Validated settings of a training job.
#[derive(Debug, Clone)]
struct Plan {
    stochastic: bool,
    episodes: usize,
    agent_fraction: f64,
    agent_policy: String,
    cfg: TrainConfig,
    fresh: bool,
}

fn plan(req: TrainRequest, app: &dyn crate::app::Application) -> Result<Plan, ApiError> {
    let bad = |field: &str, msg: String| ApiError::invalid_field(field, msg);
    let episodes = match req.episodes {
        Some(e) if e == 0 || e > MAX_EPISODES => {
            return Err(bad("episodes", format!("must be in 1..={MAX_EPISODES}")));
        }
        Some(e) => e,
        // 0: a transition budget (see `load_or_generate_data`).
        None => 0,
    };
    let agent_fraction = req
        .agent_fraction
        .unwrap_or(crate::pwm::DEFAULT_AGENT_FRACTION);
    if !(0.0..=1.0).contains(&agent_fraction) {
        return Err(bad("agent_fraction", "must be in [0, 1]".into()));
    }
    let agent_policy = req.agent_policy.unwrap_or_else(|| "agent".into());
    if agent_fraction > 0.0 && app.agent(&agent_policy).is_err() {
        return Err(bad(
            "agent_policy",
            format!("`{agent_policy}` is not a policy of this application"),
        ));
    }
    let epochs = req.epochs.unwrap_or(crate::pwm::DEFAULT_EPOCHS);
    if epochs == 0 || epochs > MAX_EPOCHS {
        return Err(bad("epochs", format!("must be in 1..={MAX_EPOCHS}")));
    }
    let batch = req.batch.unwrap_or(crate::pwm::DEFAULT_BATCH);
    if batch == 0 || batch > 1024 {
        return Err(bad("batch", "must be in 1..=1024".into()));
    }
    let lr = req.lr.unwrap_or(2e-3);
    if !(lr.is_finite() && lr > 0.0 && lr <= 1.0) {
        return Err(bad("lr", "must be in (0, 1]".into()));
    }
    let members = req.members.unwrap_or(5);
    if !(1..=16).contains(&members) {
        return Err(bad("members", "must be in 1..=16".into()));
    }
    let hidden = req.hidden.unwrap_or(crate::pwm::DEFAULT_HIDDEN);
    if !(4..=512).contains(&hidden) {
        return Err(bad("hidden", "must be in 4..=512".into()));
    }
    let cfg = TrainConfig {
        model: ModelConfig {
            members,
            hidden,
            ..ModelConfig::default()
        },
        epochs,
        batch,
        lr,
        seed: req.seed.unwrap_or(1),
        ..TrainConfig::default()
    };
    Ok(Plan {
        stochastic: req.stochastic.unwrap_or(true),
        episodes,
        agent_fraction,
        agent_policy,
        cfg,
        fresh: req.fresh,
    })
}

/// Writes `model` as version `models/<app>/versions/<version>/<name>.*` and installs
/// it as the default `models/<app>/<name>.*` (temporary file + rename per file).
/// Returns the version directory.
fn install(
    models: &FsPath,
    app: &str,
    name: &str,
    model: &WorldModel,
) -> Result<PathBuf, PwmError> {
    let app_dir = models.join(app);
    let vdir = app_dir.join("versions").join(&model.meta.version);
    model.save(&vdir, name)?;
    let (vw, vj) = artefact_paths(&vdir, name);
    let (dw, dj) = artefact_paths(&app_dir, name);
    for (from, to) in [(&vw, &dw), (&vj, &dj)] {
        let tmp = to.with_extension("installing");
        std::fs::copy(from, &tmp).map_err(|e| PwmError::Io(format!("{}: {e}", tmp.display())))?;
        std::fs::rename(&tmp, to).map_err(|e| PwmError::Io(format!("{}: {e}", to.display())))?;
    }
    Ok(vdir)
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
        (status = 404, description = "Unknown application", body = crate::error::ErrorBody),
        (status = 409, description = "A training job for this application and variant is running", body = crate::error::ErrorBody),
        (status = 422, description = "Invalid field (named in `details.field`)", body = crate::error::ErrorBody)
    ),
    security(("bearer" = []))
)]
async fn start_training(
    State(st): State<AppState>,
    Path(app_id): Path<String>,
    Json(req): Json<TrainRequest>,
) -> Result<(StatusCode, Json<JobStarted>), ApiError> {
    let app = resolve_app(&app_id).map_err(|_| ApiError::not_found("application", &app_id))?;
    let plan = plan(req, app.as_ref())?;
    let key = (app_id.clone(), plan.stochastic);
    let training = st.ext.get_or_init(Training::default);
    {
        let mut running = training.0.lock().unwrap_or_else(|p| p.into_inner());
        if !running.insert(key.clone()) {
            return Err(ApiError::conflict(format!(
                "a training job for `{app_id}` ({}) is already running",
                if plan.stochastic {
                    "stochastic"
                } else {
                    "deterministic"
                }
            )));
        }
    }
    let params = json!({
        "stochastic": plan.stochastic, "episodes": plan.episodes,
        "agent_fraction": plan.agent_fraction, "agent_policy": plan.agent_policy,
        "epochs": plan.cfg.epochs, "batch": plan.cfg.batch, "lr": plan.cfg.lr,
        "members": plan.cfg.model.members, "hidden": plan.cfg.model.hidden,
        "seed": plan.cfg.seed, "fresh": plan.fresh,
    });
    let models = models_dir(&st);
    let ckpt = checkpoint_dir(&st.settings.data_dir, &app_id, plan.stochastic);
    let service = st.ext.get_or_init(ForecastService::default);
    let training_job = training.clone();
    let key_job = key.clone();
    let spawned = st
        .jobs
        .spawn("train_world_model", Some(&app_id), params, move |ctx| {
            // Release the per-app slot however the job ends.
            struct Release(std::sync::Arc<Training>, (String, bool));
            impl Drop for Release {
                fn drop(&mut self) {
                    self.0
                        .0
                        .lock()
                        .unwrap_or_else(|p| p.into_inner())
                        .remove(&self.1);
                }
            }
            let _release = Release(training_job, key_job);
            if plan.fresh {
                let _ = std::fs::remove_dir_all(&ckpt);
            }
            ctx.progress(
                0.0,
                if plan.episodes > 0 {
                    format!("simulating {} training episodes", plan.episodes)
                } else {
                    format!(
                        "simulating {} training transitions",
                        crate::pwm::DEFAULT_TRANSITIONS
                    )
                },
            );
            let (data, _) = load_or_generate_data(
                app.as_ref(),
                &ckpt,
                plan.episodes,
                crate::pwm::DEFAULT_TRANSITIONS,
                plan.agent_fraction,
                &plan.agent_policy,
                plan.stochastic,
                plan.cfg.seed,
            )?;
            ctx.check_cancelled()?;
            ctx.progress(0.1, format!("training on {} trajectories", data.len()));
            let topic = ctx.topic();
            let model = train_with(
                app.as_ref(),
                &data,
                &plan.cfg,
                plan.stochastic,
                Some(&ckpt),
                &mut |p| {
                    let f = 0.1 + 0.9 * p.done as f64 / p.total.max(1) as f64;
                    ctx.progress(
                        f,
                        format!(
                            "{} epoch {}/{} loss {:.4}",
                            p.phase, p.epoch, p.epochs, p.loss
                        ),
                    );
                    ctx.publish(&topic, "train_progress", json!(p));
                },
                &|| ctx.is_cancelled(),
            )?;
            let name = artefact_name(plan.stochastic);
            let vdir = install(&models, &app.spec().app, name, &model)?;
            service.invalidate(&app.spec().app, plan.stochastic);
            let t = &model.meta.training;
            Ok(json!({
                "app": model.meta.spec.app,
                "version": model.meta.version,
                "stochastic": plan.stochastic,
                "artefact": vdir.join(name).display().to_string(),
                "trajectories": t.trajectories,
                "agent_trajectories": t.agent_trajectories,
                "transitions": t.transitions,
                "wall_s": t.wall_s,
                "ensemble_loss": t.ensemble_loss,
                "vae_loss": t.vae_loss,
                "baseline_loss": t.baseline_loss,
            }))
        })
        .await;
    match spawned {
        Ok(id) => Ok((StatusCode::ACCEPTED, Json(JobStarted::new(id)))),
        Err(e) => {
            training
                .0
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .remove(&key);
            Err(e.into())
        }
    }
}

/// The world models the server serves for an application: the metadata
/// (version, spec, architecture, training record) of the default stochastic and
/// deterministic artefacts, `null` where none exists.
#[utoipa::path(
    get,
    path = "/apps/{app}/world-models",
    tag = "world-models",
    params(("app" = String, Path, description = "Application id")),
    responses(
        (status = 200, description = "`{\"stochastic\": meta|null, \"deterministic\": meta|null}`", body = Object),
        (status = 404, description = "Unknown application", body = crate::error::ErrorBody)
    ),
    security(("bearer" = []))
)]
async fn current_models(
    State(st): State<AppState>,
    Path(app_id): Path<String>,
) -> Result<Json<Value>, ApiError> {
    let app = resolve_app(&app_id).map_err(|_| ApiError::not_found("application", &app_id))?;
    let dir = models_dir(&st).join(&app.spec().app);
    let read = |stochastic: bool| -> Value {
        let (_, j) = artefact_paths(&dir, artefact_name(stochastic));
        std::fs::read_to_string(j)
            .ok()
            .and_then(|t| serde_json::from_str::<Value>(&t).ok())
            .unwrap_or(Value::Null)
    };
    Ok(Json(json!({
        "app": app.spec().app,
        "stochastic": read(true),
        "deterministic": read(false),
    })))
}
