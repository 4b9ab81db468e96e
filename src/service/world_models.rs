//! Training an application's world models (GRU ensemble, recurrent VAE, Gaussian
//! baseline — [`crate::pwm::train_with`]) and installing the result through the
//! [`ModelRegistry`] (a new version directory, then the served files replaced by
//! rename, then the cached model dropped). One plan for `POST …/world-models` and
//! the same defaults as `alpaca pwm train`.
//!
//! Resumable: checkpoints go to `<data_dir>/pwm/<app>/<variant>/` after every
//! epoch; an interrupted or cancelled run resumes from the last checkpoint when the
//! same plan runs again (`fresh` starts over). One training per application and
//! variant at a time ([`super::models::TrainingSlots::claim`]).

use std::path::Path as FsPath;

use serde::Deserialize;
use serde_json::{Value, json};

use super::{ModelRegistry, ServiceError};
use crate::app::Application;
use crate::pwm::{
    ModelConfig, TrainConfig, TrainProgress, checkpoint_dir, load_or_generate_data, train_with,
};

/// Largest accepted `episodes`.
pub const MAX_EPISODES: usize = 5000;
/// Largest accepted `epochs`.
pub const MAX_EPOCHS: usize = 200;

/// The job kind of a training (`GET /jobs/{id}` → `kind`; the task kind workers claim).
pub const JOB_KIND: &str = "train_world_model";

/// A training request; every field is optional (the defaults are `alpaca pwm
/// train`'s, sized for a 2-core machine).
#[derive(Debug, Deserialize, serde::Serialize, utoipa::ToSchema)]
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

/// Validated settings of a training run.
#[derive(Debug, Clone)]
pub struct TrainPlan {
    /// Train on the stochastic simulator variant.
    pub stochastic: bool,
    /// Training episodes (0: a transition budget, `pwm::DEFAULT_TRANSITIONS`).
    pub episodes: usize,
    /// Fraction of the episodes driven by `agent_policy`.
    pub agent_fraction: f64,
    /// Policy of the agent-driven episodes.
    pub agent_policy: String,
    /// Model and optimiser settings.
    pub cfg: TrainConfig,
    /// Ignore a matching checkpoint.
    pub fresh: bool,
}

/// Validates a training request against `app`.
pub fn plan(
    req: TrainRequest,
    app: &dyn crate::app::Application,
) -> Result<TrainPlan, ServiceError> {
    let bad = |field: &str, msg: String| ServiceError::field(field, msg);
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
    Ok(TrainPlan {
        stochastic: req.stochastic.unwrap_or(true),
        episodes,
        agent_fraction,
        agent_policy,
        cfg,
        fresh: req.fresh,
    })
}

impl TrainPlan {
    /// The plan as the parameters a job records.
    pub fn params(&self) -> Value {
        json!({
            "stochastic": self.stochastic, "episodes": self.episodes,
            "agent_fraction": self.agent_fraction, "agent_policy": self.agent_policy,
            "epochs": self.cfg.epochs, "batch": self.cfg.batch, "lr": self.cfg.lr,
            "members": self.cfg.model.members, "hidden": self.cfg.model.hidden,
            "seed": self.cfg.seed, "fresh": self.fresh,
        })
    }
}

/// The training job's body, the same in-process and on a worker node: progress
/// (phases, epochs) and each epoch's record (`train_progress`) on the job's
/// topic, cancellation between mini-batches, the new version installed through
/// `models` (with a shared store: recorded as the served version of every node).
pub fn run_training_job(
    ctx: &crate::jobs::JobCtx,
    app: &dyn Application,
    plan: &TrainPlan,
    models: &ModelRegistry,
    data_dir: &FsPath,
) -> anyhow::Result<Value> {
    let topic = ctx.topic();
    Ok(train_world_model(
        app,
        plan,
        models,
        data_dir,
        &mut |f, m| ctx.progress(f, m),
        &mut |p| ctx.publish(&topic, "train_progress", json!(p)),
        &|| ctx.is_cancelled(),
    )?)
}

/// Simulates the training data (or reuses the checkpoint's), trains, installs the
/// new version through `models` and answers its summary (`version`, `artefact`,
/// losses). Blocking. `progress(fraction, message)` is told the phases and every
/// epoch, `each_epoch` gets the raw epoch record, `stop()` is polled between
/// mini-batches.
#[tracing::instrument(skip_all, fields(app = %app.spec().app, stochastic = plan.stochastic))]
pub fn train_world_model(
    app: &dyn Application,
    plan: &TrainPlan,
    models: &ModelRegistry,
    data_dir: &FsPath,
    progress: &mut dyn FnMut(f64, String),
    each_epoch: &mut dyn FnMut(&TrainProgress),
    stop: &dyn Fn() -> bool,
) -> Result<Value, ServiceError> {
    let id = app.spec().app.clone();
    let ckpt = checkpoint_dir(data_dir, &id, plan.stochastic);
    if plan.fresh {
        let _ = std::fs::remove_dir_all(&ckpt);
    }
    progress(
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
        app,
        &ckpt,
        plan.episodes,
        crate::pwm::DEFAULT_TRANSITIONS,
        plan.agent_fraction,
        &plan.agent_policy,
        plan.stochastic,
        plan.cfg.seed,
    )?;
    if stop() {
        return Err(crate::pwm::PwmError::Cancelled.into());
    }
    progress(0.1, format!("training on {} trajectories", data.len()));
    let model = train_with(
        app,
        &data,
        &plan.cfg,
        plan.stochastic,
        Some(&ckpt),
        &mut |p| {
            let f = 0.1 + 0.9 * p.done as f64 / p.total.max(1) as f64;
            progress(
                f,
                format!(
                    "{} epoch {}/{} loss {:.4}",
                    p.phase, p.epoch, p.epochs, p.loss
                ),
            );
            each_epoch(p);
        },
        stop,
    )?;
    let vdir = models.install(&id, plan.stochastic, &model)?;
    let name = crate::pwm::artefact_name(plan.stochastic);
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
}
