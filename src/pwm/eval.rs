//! Calibration of outcome probabilities (the report's Table 1): fresh scenarios are
//! forecast with the recurrent VAE and with the Gaussian baseline, the real
//! (stochastic) simulator is rolled many times from each scenario with different
//! noise seeds, and both forecasts are scored with the Brier score.
//!
//! Brier score = mean over scenarios and real rollouts of `(p − o)²`, where `p` is
//! the forecast probability of success and `o ∈ {0, 1}` the rollout's success. It
//! splits into a calibration part `(p − f)²` (`f` = the scenario's empirical success
//! frequency) plus the irreducible `f(1 − f)`; both are reported.

use serde::Serialize;

use super::PwmError;
use super::forecast::{ForecastOptions, Forecaster, ModelKind};
use crate::app::{EpisodeRequest, Expectations, run_episodes_parallel};

/// Settings of a calibration run.
#[derive(Clone, Debug)]
pub struct EvalConfig {
    /// Fresh scenarios drawn from the default range.
    pub scenarios: usize,
    /// Forecast samples per scenario and model.
    pub samples: usize,
    /// Real simulator rollouts per scenario.
    pub rollouts: usize,
    /// Use the stochastic simulator variant.
    pub stochastic: bool,
    /// Seed of scenario sampling and forecasts.
    pub seed: u64,
    /// Reliability-table bins.
    pub bins: usize,
    /// The event scored: success when `None`, else this threshold (e.g.
    /// `time_to_goal<=1.2`).
    pub event: Option<super::forecast::Threshold>,
    /// The agent, in the real rollouts and in the forecasts' loop (`agent` = the
    /// application's trained agent).
    pub policy: String,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            scenarios: 50,
            samples: 100,
            rollouts: 50,
            stochastic: true,
            seed: 2024,
            bins: 10,
            event: None,
            policy: "agent".into(),
        }
    }
}

/// One bin of a reliability table.
#[derive(Clone, Debug, Serialize)]
pub struct ReliabilityBin {
    /// Lower edge of the forecast-probability bin.
    pub lo: f64,
    /// Upper edge.
    pub hi: f64,
    /// Scenarios whose forecast fell in the bin.
    pub count: usize,
    /// Mean forecast probability in the bin.
    pub mean_forecast: Option<f64>,
    /// Mean empirical success frequency in the bin.
    pub mean_observed: Option<f64>,
}

/// Scores of one model.
#[derive(Clone, Debug, Serialize)]
pub struct ModelScore {
    /// Model kind.
    pub kind: ModelKind,
    /// Brier score against individual rollouts (lower is better).
    pub brier: f64,
    /// Calibration part: mean `(p − f)²`.
    pub calibration: f64,
    /// Reliability table.
    pub reliability: Vec<ReliabilityBin>,
}

/// Per-scenario record.
#[derive(Clone, Debug, Serialize)]
pub struct ScenarioScore {
    /// Empirical success frequency over the real rollouts.
    pub observed: f64,
    /// Forecast probability of each model, in `ModelScore` order.
    pub forecast: Vec<f64>,
}

/// Result of [`evaluate_calibration`].
#[derive(Clone, Debug, Serialize)]
pub struct CalibrationReport {
    /// Application id.
    pub app: String,
    /// The event scored (`success` or a threshold).
    pub event: String,
    /// World-model version.
    pub model_version: String,
    /// Scenarios evaluated.
    pub scenarios: usize,
    /// Real rollouts per scenario.
    pub rollouts: usize,
    /// Forecast samples per scenario.
    pub samples: usize,
    /// Irreducible part of the Brier score: mean `f(1 − f)`.
    pub irreducible: f64,
    /// Scores per model (`vae`, `baseline`, `ensemble`).
    pub models: Vec<ModelScore>,
    /// Per-scenario details.
    pub per_scenario: Vec<ScenarioScore>,
}

fn reliability(pairs: &[(f64, f64)], bins: usize) -> Vec<ReliabilityBin> {
    let bins = bins.max(1);
    (0..bins)
        .map(|b| {
            let lo = b as f64 / bins as f64;
            let hi = (b + 1) as f64 / bins as f64;
            let inb: Vec<&(f64, f64)> = pairs
                .iter()
                .filter(|(p, _)| *p >= lo && (*p < hi || (b + 1 == bins && *p <= hi)))
                .collect();
            let c = inb.len();
            let mean = |f: &dyn Fn(&(f64, f64)) -> f64| {
                (c > 0).then(|| inb.iter().map(|x| f(x)).sum::<f64>() / c as f64)
            };
            ReliabilityBin {
                lo,
                hi,
                count: c,
                mean_forecast: mean(&|x| x.0),
                mean_observed: mean(&|x| x.1),
            }
        })
        .collect()
}

/// Runs the calibration evaluation with `fc`'s application and models.
pub fn evaluate_calibration(
    fc: &Forecaster,
    cfg: &EvalConfig,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<CalibrationReport, PwmError> {
    use rand::SeedableRng;
    let app = fc.app().clone();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(cfg.seed);
    let range = app.default_range();
    let kinds = [ModelKind::Vae, ModelKind::Baseline, ModelKind::Ensemble];
    let mut per = Vec::with_capacity(cfg.scenarios);
    let mut brier = [0.0f64; 3];
    for i in 0..cfg.scenarios {
        let sc = app
            .sample_scenario(&mut rng, &range, cfg.stochastic)
            .map_err(PwmError::from)?;
        let reqs: Vec<EpisodeRequest> = (0..cfg.rollouts)
            .map(|j| {
                let mut s = sc.clone();
                s.seed = sc.seed.wrapping_add(1 + j as u64 * 7919);
                EpisodeRequest {
                    scenario: s,
                    policy: cfg.policy.clone(),
                    expectations: Expectations::default(),
                }
            })
            .collect();
        let outs: Vec<bool> = run_episodes_parallel(app.as_ref(), &reqs)
            .into_iter()
            .map(|r| {
                r.map(|t| match &cfg.event {
                    Some(th) => th.holds(&t.outcome),
                    None => t.outcome.success,
                })
            })
            .collect::<Result<_, _>>()
            .map_err(PwmError::from)?;
        let n_ok = outs.iter().filter(|&&o| o).count() as f64;
        let f = n_ok / outs.len().max(1) as f64;
        let mut ps = Vec::with_capacity(kinds.len());
        for (k, kind) in kinds.iter().enumerate() {
            let opts = ForecastOptions {
                samples: cfg.samples,
                horizon: None,
                seed: cfg.seed.wrapping_add(i as u64),
                kind: *kind,
                thresholds: Vec::new(),
                policy: (cfg.policy != "agent").then(|| cfg.policy.clone()),
                ..Default::default()
            };
            let fcst = fc.forecast_with(&sc, None, &opts)?;
            let p = match &cfg.event {
                Some(th) => {
                    fcst.outcomes.iter().filter(|o| th.holds(o)).count() as f64
                        / fcst.outcomes.len().max(1) as f64
                }
                None => fcst.p_success,
            };
            // mean over rollouts of (p − o)²
            let b = outs
                .iter()
                .map(|&o| (p - if o { 1.0 } else { 0.0 }).powi(2))
                .sum::<f64>()
                / outs.len().max(1) as f64;
            brier[k] += b;
            ps.push(p);
        }
        per.push(ScenarioScore {
            observed: f,
            forecast: ps,
        });
        progress(i + 1, cfg.scenarios);
    }
    let n = cfg.scenarios.max(1) as f64;
    let irreducible = per
        .iter()
        .map(|s| s.observed * (1.0 - s.observed))
        .sum::<f64>()
        / n;
    let models = kinds
        .iter()
        .enumerate()
        .map(|(k, kind)| {
            let pairs: Vec<(f64, f64)> = per.iter().map(|s| (s.forecast[k], s.observed)).collect();
            ModelScore {
                kind: *kind,
                brier: brier[k] / n,
                calibration: pairs.iter().map(|(p, f)| (p - f).powi(2)).sum::<f64>() / n,
                reliability: reliability(&pairs, cfg.bins),
            }
        })
        .collect();
    Ok(CalibrationReport {
        app: app.spec().app.clone(),
        event: cfg
            .event
            .as_ref()
            .map_or("success".to_string(), ToString::to_string),
        model_version: fc.meta().version.clone(),
        scenarios: cfg.scenarios,
        rollouts: cfg.rollouts,
        samples: cfg.samples,
        irreducible,
        models,
        per_scenario: per,
    })
}
