//! Calibration of outcome probabilities (the report's Table 1): fresh scenarios are
//! forecast with the recurrent VAE and with the Gaussian baseline, the real
//! (stochastic) simulator is rolled many times from each scenario with different
//! noise seeds, and both forecasts are scored with the Brier score.
//!
//! Brier score = mean over scenarios and real rollouts of `(p − o)²`, where `p` is
//! the forecast probability of success and `o ∈ {0, 1}` the rollout's success. It
//! splits into a calibration part `(p − f)²` (`f` = the scenario's empirical success
//! frequency) plus the irreducible `f(1 − f)`; both are reported.

use serde::{Deserialize, Serialize};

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
    /// Model kinds forecast and scored (default: `vae`, `baseline`, `ensemble`).
    pub kinds: Vec<ModelKind>,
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
            kinds: vec![ModelKind::Vae, ModelKind::Baseline, ModelKind::Ensemble],
        }
    }
}

/// One bin of a reliability table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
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

/// Scores of one set of forecast probabilities (raw or calibrated).
#[derive(Clone, Debug, Serialize)]
pub struct Scores {
    /// Brier score against individual rollouts (lower is better); equals
    /// `calibration` + the report's `irreducible`.
    pub brier: f64,
    /// Calibration part: mean over scenarios of `(p − f)²`.
    pub calibration: f64,
    /// Area under the ROC curve of `p` against the rollouts' outcomes (0.5 = no
    /// information; `None` when all outcomes are equal).
    pub auc: Option<f64>,
    /// Mean forecast probability (compare with the report's `actual_rate`).
    pub mean_forecast: f64,
    /// Reliability table.
    pub reliability: Vec<ReliabilityBin>,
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
    /// AUC of the raw forecasts.
    pub auc: Option<f64>,
    /// Mean raw forecast probability.
    pub mean_forecast: f64,
    /// Reliability table.
    pub reliability: Vec<ReliabilityBin>,
    /// The same scores after the model's stored calibration map
    /// ([`super::CalibrationMap`]), when it has one for this kind and variant.
    pub calibrated: Option<Scores>,
}

/// Per-scenario record.
#[derive(Clone, Debug, Serialize)]
pub struct ScenarioScore {
    /// Empirical success frequency over the real rollouts.
    pub observed: f64,
    /// Successful real rollouts.
    pub successes: usize,
    /// Real rollouts.
    pub rollouts: usize,
    /// Forecast probability of each model, in `ModelScore` order (raw).
    pub forecast: Vec<f64>,
    /// Calibrated forecast of each model (`None`: no map for that model).
    pub calibrated: Vec<Option<f64>>,
}

/// Result of [`evaluate_calibration`].
#[derive(Clone, Debug, Serialize)]
pub struct CalibrationReport {
    /// Application id.
    pub app: String,
    /// Simulator variant.
    pub stochastic: bool,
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
    /// Seed of the scenarios.
    pub seed: u64,
    /// Fraction of all real rollouts with the event (`r`).
    pub actual_rate: f64,
    /// Brier score of always forecasting the actual rate, `r(1 − r)` (climatology).
    pub base_rate_brier: f64,
    /// Irreducible (refinement) part of the Brier score: mean `f(1 − f)`.
    pub irreducible: f64,
    /// Scores per model (`vae`, `baseline`, `ensemble`).
    pub models: Vec<ModelScore>,
    /// Per-scenario details.
    pub per_scenario: Vec<ScenarioScore>,
}

/// Reliability table of `(forecast, observed)` pairs in `bins` equal bins.
pub fn reliability(pairs: &[(f64, f64)], bins: usize) -> Vec<ReliabilityBin> {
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

/// AUC of scores `p[i]` with `pos[i]` positive and `neg[i]` negative outcomes
/// each (ties count one half); `None` without both classes.
pub fn weighted_auc(p: &[f64], pos: &[f64], neg: &[f64]) -> Option<f64> {
    let (tp, tn) = (pos.iter().sum::<f64>(), neg.iter().sum::<f64>());
    if tp <= 0.0 || tn <= 0.0 {
        return None;
    }
    let mut acc = 0.0;
    for i in 0..p.len() {
        if pos[i] <= 0.0 {
            continue;
        }
        for j in 0..p.len() {
            if neg[j] <= 0.0 {
                continue;
            }
            let w = pos[i] * neg[j];
            if p[i] > p[j] {
                acc += w;
            } else if p[i] == p[j] {
                acc += 0.5 * w;
            }
        }
    }
    Some(acc / (tp * tn))
}

/// Scores of forecasts `ps` (one per scenario of `per`).
pub fn score(ps: &[f64], per: &[ScenarioScore], bins: usize) -> Scores {
    let n = per.len().max(1) as f64;
    let irreducible = per
        .iter()
        .map(|s| s.observed * (1.0 - s.observed))
        .sum::<f64>()
        / n;
    let calibration = ps
        .iter()
        .zip(per)
        .map(|(p, s)| (p - s.observed).powi(2))
        .sum::<f64>()
        / n;
    let pos: Vec<f64> = per.iter().map(|s| s.successes as f64).collect();
    let neg: Vec<f64> = per
        .iter()
        .map(|s| (s.rollouts - s.successes) as f64)
        .collect();
    let pairs: Vec<(f64, f64)> = ps.iter().zip(per).map(|(p, s)| (*p, s.observed)).collect();
    Scores {
        brier: calibration + irreducible,
        calibration,
        auc: weighted_auc(ps, &pos, &neg),
        mean_forecast: ps.iter().sum::<f64>() / n,
        reliability: reliability(&pairs, bins),
    }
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
    let kinds = cfg.kinds.clone();
    if kinds.is_empty() {
        return Err(PwmError::Invalid(
            "kinds".into(),
            "must not be empty".into(),
        ));
    }
    let mut per = Vec::with_capacity(cfg.scenarios);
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
        let mut cal = Vec::with_capacity(kinds.len());
        for kind in &kinds {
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
                None => fcst.p_success_raw,
            };
            ps.push(p);
            cal.push(
                match (&cfg.event, fc.calibration_for(*kind, cfg.stochastic)) {
                    (None, Some(m)) => Some(m.apply(p)),
                    _ => None,
                },
            );
        }
        per.push(ScenarioScore {
            observed: f,
            successes: n_ok as usize,
            rollouts: outs.len(),
            forecast: ps,
            calibrated: cal,
        });
        progress(i + 1, cfg.scenarios);
    }
    let n = cfg.scenarios.max(1) as f64;
    let irreducible = per
        .iter()
        .map(|s| s.observed * (1.0 - s.observed))
        .sum::<f64>()
        / n;
    let total: usize = per.iter().map(|s| s.rollouts).sum();
    let actual_rate = per.iter().map(|s| s.successes).sum::<usize>() as f64 / total.max(1) as f64;
    let models = kinds
        .iter()
        .enumerate()
        .map(|(k, kind)| {
            let ps: Vec<f64> = per.iter().map(|s| s.forecast[k]).collect();
            let raw = score(&ps, &per, cfg.bins);
            let cps: Option<Vec<f64>> = per.iter().map(|s| s.calibrated[k]).collect();
            ModelScore {
                kind: *kind,
                brier: raw.brier,
                calibration: raw.calibration,
                auc: raw.auc,
                mean_forecast: raw.mean_forecast,
                reliability: raw.reliability,
                calibrated: cps.map(|c| score(&c, &per, cfg.bins)),
            }
        })
        .collect();
    Ok(CalibrationReport {
        app: app.spec().app.clone(),
        stochastic: cfg.stochastic,
        event: cfg
            .event
            .as_ref()
            .map_or("success".to_string(), ToString::to_string),
        model_version: fc.meta().version.clone(),
        scenarios: cfg.scenarios,
        rollouts: cfg.rollouts,
        samples: cfg.samples,
        seed: cfg.seed,
        actual_rate,
        base_rate_brier: actual_rate * (1.0 - actual_rate),
        irreducible,
        models,
        per_scenario: per,
    })
}
