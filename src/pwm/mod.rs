//! Probabilistic world models (report §4.3, §4.3.1): a GRU deep ensemble
//! (epistemic uncertainty), a recurrent conditional VAE trained on the ensemble's
//! residuals (aleatoric uncertainty, disentangled as in the report's ref. [1]), a
//! Markovian Gaussian baseline (the report's Table 1 baseline), training,
//! closed-loop Monte-Carlo forecasting and calibration evaluation.
//!
//! Application-agnostic: everything works from an [`Application`]'s [`Spec`],
//! scenarios and trajectories.
//!
//! # Library API (for GOA / ET-GOA)
//!
//! ```no_run
//! # fn demo(app: std::sync::Arc<dyn alpaca::app::Application>, sc: &alpaca::traj::Scenario)
//! # -> Result<(), alpaca::pwm::PwmError> {
//! use alpaca::pwm::{Forecaster, ForecastOptions, ModelKind};
//! // models/<app>/pwm-stochastic.{safetensors,json} (falls back to models/<app>/pwm.*)
//! let fc = Forecaster::load_default(app, std::path::Path::new("models"), true)?;
//! // 100 samples from s_0, rest of the horizon, seed 7:
//! let f = fc.forecast(sc, None, 100, None, 7)?;
//! println!("P(success) = {}", f.p_success);
//! // f.samples [N][T+1][S], f.tasks, f.actions, f.outcomes (one Outcome per sample),
//! // f.summary.{mean,q05..q95,aleatoric_var,epistemic_var} [T+1][S].
//! // Re-forecast online from an observed history (states one longer than actions),
//! // with thresholds:
//! # let (states, actions): (Vec<Vec<f32>>, Vec<Vec<f32>>) = (vec![], vec![]);
//! let opts = ForecastOptions { samples: 200, thresholds: vec!["time_to_goal<=15".parse().unwrap()],
//!                              ..Default::default() };
//! let f = fc.forecast_with(sc, Some((&states, &actions)), &opts)?;
//! let p = f.probabilities["time_to_goal<=15"];
//! # let _ = (p, ModelKind::Vae); Ok(()) }
//! ```
//!
//! A [`Forecaster`] is `Send` but not `Sync` (it owns libtorch tensors): own it on a
//! worker thread (or behind a `Mutex`) and never call it on the async executor.
//! Forecasts are deterministic for a seed and never read the scenario's seed or its
//! hidden parameters (only the initial observation / observed history and the task).
//!
//! Start from [`Forecaster`], [`train()`], [`evaluate_calibration`] and the CLI in
//! [`cli`]. Training artefacts: [`WorldModel`] with [`ModelMeta`]
//! (`models/<app>/pwm[-stochastic].{safetensors,json}`).

pub(crate) mod bench;
mod calib;
pub mod cli;
mod data;
mod diag;
mod eval;
mod forecast;
mod fused;
mod model;
mod nn;
mod train;

pub use calib::{CalibrationMap, fit_calibration, fit_isotonic, interpolate};
pub use data::Normalizer;
pub use diag::{DiagConfig, DiagReport, LeadError, diagnose};
pub use eval::{
    CalibrationReport, EvalConfig, ModelScore, ReliabilityBin, Scores, evaluate_calibration,
    weighted_auc,
};
pub use forecast::{
    AgentPool, CmpOp, Forecast, ForecastLimits, ForecastOptions, Forecaster, HistoryRef,
    MetricSummary, ModelKind, Precision, StepSummary, Threshold, cpu_has_bf16,
};
pub use model::{
    FORMAT_VERSION, ModelConfig, ModelMeta, TrainSummary, WorldModel, artefact_name, artefact_paths,
};
pub use train::{
    DEFAULT_AGENT_FRACTION, DEFAULT_BATCH, DEFAULT_EPOCHS, DEFAULT_HIDDEN, DEFAULT_TRANSITIONS,
    TrainConfig, TrainProgress, checkpoint_dir, generate_data, generate_data_until,
    load_or_generate_data, train, train_with,
};

use crate::app::AppError;

/// Errors of the world-model layer.
#[derive(Debug, thiserror::Error)]
pub enum PwmError {
    /// A request field is invalid (field path, message).
    #[error("invalid {0}: {1}")]
    Invalid(String, String),
    /// A trained artefact is missing, unreadable or does not fit the application.
    #[error("model unavailable: {0}")]
    Model(String),
    /// The application failed (unknown app, simulator error …).
    #[error("application: {0}")]
    App(String),
    /// File I/O.
    #[error("i/o: {0}")]
    Io(String),
    /// A bug.
    #[error("internal: {0}")]
    Internal(String),
    /// Training was stopped on request (see [`train_with`]).
    #[error("cancelled")]
    Cancelled,
}

impl From<AppError> for PwmError {
    fn from(e: AppError) -> Self {
        match e {
            AppError::InvalidField { field, message } => {
                let field = if field.starts_with("params.") {
                    format!("scenario.{field}")
                } else {
                    field
                };
                PwmError::Invalid(field, message)
            }
            AppError::Model(m) => PwmError::Model(m),
            other => PwmError::App(other.to_string()),
        }
    }
}

#[cfg(test)]
mod tests;
