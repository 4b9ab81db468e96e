//! Forecaster adapters over an [`Application`].
//!
//! - [`PwmForecaster`]: the probabilistic world models (`crate::pwm::Forecaster`),
//!   closed loop with the agent, re-forecasting from any observed history. This is
//!   what ET-GOA and the assessments use by default.
//! - [`SimulatorForecaster`]: Monte-Carlo with the application's own stochastic
//!   simulator and agent (one episode per sample, seeds derived from the scenario's).
//!   This is the ground-truth reference for a pre-mission assessment, not the world
//!   model: it cannot condition on an observed history, so it only forecasts from
//!   mission start (t = 0) and ET-GOA needs the world-model forecaster instead.

use std::sync::Arc;

use parking_lot::Mutex;

use super::CompetencyError;
use super::etgoa::{Forecaster, History, Samples};
use crate::app::{Application, EpisodeRequest, Expectations, run_episodes_parallel};
use crate::pwm::{ForecastOptions, ModelKind};
use crate::traj::Scenario;

/// Monte-Carlo forecasts from the world models, from mission start or from an
/// observed history. The model sits behind a mutex so several sessions can share one
/// loaded artefact (libtorch tensors are `!Sync`); call it from a worker thread.
pub struct PwmForecaster {
    model: Arc<Mutex<crate::pwm::Forecaster>>,
    scenario: Scenario,
    kind: ModelKind,
    seed: u64,
    calls: u64,
}

impl PwmForecaster {
    /// A forecaster of one scenario; forecast `c` uses a seed mixed from `seed` and `c`.
    pub fn new(
        model: Arc<Mutex<crate::pwm::Forecaster>>,
        scenario: Scenario,
        kind: ModelKind,
        seed: u64,
    ) -> Self {
        Self {
            model,
            scenario,
            kind,
            seed,
            calls: 0,
        }
    }

    /// Loads the default world model of an application from `models_dir/<app>/`.
    pub fn load_default(
        app: Arc<dyn Application>,
        models_dir: &std::path::Path,
        stochastic: bool,
    ) -> Result<Arc<Mutex<crate::pwm::Forecaster>>, CompetencyError> {
        crate::pwm::Forecaster::load_default(app, models_dir, stochastic)
            .map(|f| Arc::new(Mutex::new(f)))
            .map_err(|e| CompetencyError::ModelUnavailable(e.to_string()))
    }
}

impl Forecaster for PwmForecaster {
    fn forecast(&mut self, history: &History, n: usize) -> Result<Samples, CompetencyError> {
        self.calls += 1;
        let opts = ForecastOptions {
            samples: n,
            horizon: None,
            seed: sample_seed(self.seed, self.calls, 0),
            kind: self.kind,
            thresholds: vec![],
            ..ForecastOptions::default()
        };
        let hist =
            (history.t() > 0).then_some((history.states.as_slice(), history.actions.as_slice()));
        let f = self
            .model
            .lock()
            .forecast_with(&self.scenario, hist, &opts)
            .map_err(|e| CompetencyError::Forecast(e.to_string()))?;
        Ok(Samples {
            start: f.start_step,
            states: f.samples,
            outcomes: f.outcomes,
            actions: f.actions,
        })
    }
}

/// Monte-Carlo forecasts from the application's stochastic simulator (t = 0 only).
pub struct SimulatorForecaster {
    app: Arc<dyn Application>,
    scenario: Scenario,
    policy: String,
    calls: u64,
}

impl SimulatorForecaster {
    /// A forecaster for one scenario, running `policy` (`agent` or `random`).
    pub fn new(app: Arc<dyn Application>, scenario: Scenario, policy: &str) -> Self {
        Self {
            app,
            scenario,
            policy: policy.into(),
            calls: 0,
        }
    }
}

/// Seed of Monte-Carlo sample `k` of forecast call `call` from a scenario seed
/// (SplitMix64 mixing, so neighbouring seeds give unrelated streams).
pub fn sample_seed(base: u64, call: u64, k: u64) -> u64 {
    let mut z =
        base ^ call.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ k.wrapping_mul(0xD1B5_4A32_D192_ED69);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl Forecaster for SimulatorForecaster {
    fn forecast(&mut self, history: &History, n: usize) -> Result<Samples, CompetencyError> {
        if history.t() > 0 {
            return Err(CompetencyError::Forecast(
                "the simulator forecaster only forecasts from mission start; use the world models online".into(),
            ));
        }
        self.calls += 1;
        let reqs: Vec<EpisodeRequest> = (0..n as u64)
            .map(|k| {
                let mut s = self.scenario.clone();
                s.stochastic = true;
                s.seed = sample_seed(self.scenario.seed, self.calls, k);
                EpisodeRequest {
                    scenario: s,
                    policy: self.policy.clone(),
                    expectations: Expectations::default(),
                }
            })
            .collect();
        let mut states = Vec::with_capacity(n);
        let mut outcomes = Vec::with_capacity(n);
        let mut actions = Vec::with_capacity(n);
        for r in run_episodes_parallel(self.app.as_ref(), &reqs) {
            let t = r?;
            states.push(t.states);
            outcomes.push(t.outcome);
            actions.push(t.actions);
        }
        Ok(Samples {
            start: 0,
            states,
            outcomes,
            actions,
        })
    }
}
