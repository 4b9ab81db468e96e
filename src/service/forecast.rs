//! Closed-loop world-model forecasts of a scenario (optionally from an observed
//! history), the use case behind `POST /apps/{app}/forecasts`: the request is
//! validated once into a [`ForecastPlan`] (samples within the forecaster's limits,
//! thresholds parsed, errors naming `samples` / `thresholds[i]`), then forecast with
//! the registry's shared world model. The forecaster itself checks the scenario and
//! the history against the spec (errors name `scenario.…` / `history.…`).

use std::sync::Arc;

use serde::Deserialize;

use super::{ModelRegistry, ServiceError};
use crate::app::Application;
use crate::pwm::{Forecast, ForecastLimits, ForecastOptions, ModelKind, Threshold};
use crate::traj::Scenario;

/// An observed history to re-forecast from.
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct HistoryBody {
    /// Observed states, the reset state first (one row more than actions).
    pub states: Vec<Vec<f32>>,
    /// Observed actions.
    #[serde(default)]
    pub actions: Vec<Vec<f32>>,
}

/// A forecast request.
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ForecastRequest {
    /// The scenario (its seed and hidden parameters are not used).
    pub scenario: Scenario,
    /// Optional observed history (online re-forecasting).
    #[serde(default)]
    pub history: Option<HistoryBody>,
    /// Samples (default 100).
    #[serde(default)]
    pub samples: Option<usize>,
    /// Steps (default: the rest of the application's horizon).
    #[serde(default)]
    pub horizon: Option<usize>,
    /// Seed of the forecast (default 0).
    #[serde(default)]
    pub seed: Option<u64>,
    /// `vae` (default), `ensemble` or `baseline`.
    #[serde(default)]
    pub kind: Option<ModelKind>,
    /// Outcome thresholds, e.g. `time_to_goal<=15`.
    #[serde(default)]
    pub thresholds: Vec<String>,
    /// Include the sampled trajectories in the answer.
    #[serde(default)]
    pub trajectories: bool,
    /// The agent in the loop (default: the application's trained agent), e.g. `random`.
    #[serde(default)]
    pub policy: Option<String>,
}

/// A validated forecast.
pub struct ForecastPlan {
    /// The application.
    pub app: Arc<dyn Application>,
    /// The scenario.
    pub scenario: Scenario,
    /// The observed history, if any.
    pub history: Option<HistoryBody>,
    /// Samples, horizon, seed, kind, thresholds, policy.
    pub opts: ForecastOptions,
    /// Include the sampled trajectories in the report.
    pub trajectories: bool,
}

impl ForecastRequest {
    /// Validates the request's own fields (samples, thresholds).
    pub fn plan(self, app: Arc<dyn Application>) -> Result<ForecastPlan, ServiceError> {
        let limits = ForecastLimits::default();
        let samples = self.samples.unwrap_or(100);
        if samples == 0 || samples > limits.max_samples {
            return Err(ServiceError::field(
                "samples",
                format!("must be in 1..={}", limits.max_samples),
            ));
        }
        let thresholds = self
            .thresholds
            .iter()
            .enumerate()
            .map(|(i, t)| {
                t.parse::<Threshold>()
                    .map_err(|e| ServiceError::field(format!("thresholds[{i}]"), e))
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(ForecastPlan {
            app,
            scenario: self.scenario,
            history: self.history,
            opts: ForecastOptions {
                samples,
                horizon: self.horizon,
                seed: self.seed.unwrap_or(0),
                kind: self.kind.unwrap_or_default(),
                thresholds,
                policy: self.policy,
                ..Default::default()
            },
            trajectories: self.trajectories,
        })
    }
}

/// Runs the forecast with the registry's world model of the scenario's variant.
/// Blocking (libtorch): call it off the executor.
#[tracing::instrument(skip_all, fields(app = %plan.app.spec().app, samples = plan.opts.samples))]
pub fn forecast(models: &ModelRegistry, plan: &ForecastPlan) -> Result<Forecast, ServiceError> {
    let fc = models.forecaster(plan.app.clone(), plan.scenario.stochastic)?;
    let fc = fc.lock();
    let history = plan
        .history
        .as_ref()
        .map(|h| (h.states.as_slice(), h.actions.as_slice()));
    Ok(fc.forecast_with(&plan.scenario, history, &plan.opts)?)
}
