//! Post-hoc calibration of outcome probabilities (issue 19, goal 3): an isotonic
//! map `p_raw → p_calibrated`, fitted on held-out real episodes (scenarios from a
//! seed stream of their own, rolled out in the real simulator with the real
//! agent), stored in the world model's metadata ([`super::ModelMeta::calibration`],
//! one map per model kind and simulator variant, each naming the model version it
//! was fitted for) and applied by the [`super::Forecaster`] to `p_success`; the
//! raw probability is always reported beside it (`p_success_raw`).
//!
//! The map is a monotone (non-decreasing) step function fitted by
//! pool-adjacent-violators on the scenario-level pairs (forecast `p`, observed
//! frequency `f`, weight = real rollouts), evaluated by linear interpolation
//! between the pooled blocks' centres (flat beyond the first and last). A
//! monotone map keeps the forecasts' ranking (AUC unchanged up to ties) and can
//! only correct their calibration part `(p − f)²`; the refinement part and the
//! irreducible `f(1 − f)` are the model's and the simulator's.
//!
//! Simplification: only `p_success` is calibrated (threshold and binary-metric
//! probabilities are reported raw).

use serde::{Deserialize, Serialize};

use super::PwmError;
use super::eval::{EvalConfig, ReliabilityBin, evaluate_calibration, score};
use super::forecast::{Forecaster, ModelKind};

/// A fitted isotonic map for one model kind and simulator variant.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CalibrationMap {
    /// Model family whose `p_success` it maps.
    pub kind: ModelKind,
    /// Simulator variant of the scenarios it applies to.
    pub stochastic: bool,
    /// `isotonic`.
    pub method: String,
    /// World-model version it was fitted for (a map is ignored for any other).
    pub model_version: String,
    /// Knot positions (raw probabilities, increasing).
    pub x: Vec<f64>,
    /// Calibrated probability at each knot (non-decreasing).
    pub y: Vec<f64>,
    /// Fit set: scenarios, real rollouts per scenario, seed.
    pub fit_scenarios: usize,
    /// Real rollouts per fit scenario.
    pub fit_rollouts: usize,
    /// Seed of the fit scenarios.
    pub fit_seed: u64,
    /// Held-out check set (a different seed): scenarios and seed.
    pub check_scenarios: usize,
    /// Seed of the held-out check scenarios.
    pub check_seed: u64,
    /// Brier score of the raw forecasts on the check set.
    pub check_brier_raw: f64,
    /// Brier score of the calibrated forecasts on the check set.
    pub check_brier_calibrated: f64,
    /// Reliability diagram of the raw forecasts on the check set (10 bins).
    pub reliability_raw: Vec<ReliabilityBin>,
    /// Reliability diagram of the calibrated forecasts on the check set.
    pub reliability_calibrated: Vec<ReliabilityBin>,
}

impl CalibrationMap {
    /// Calibrated probability of a raw one.
    pub fn apply(&self, p: f64) -> f64 {
        interpolate(&self.x, &self.y, p)
    }

    /// The map in words, as forecasts and V&V predictions report it
    /// (`isotonic (200 fit scenarios)`).
    pub fn describe(&self) -> String {
        format!("{} ({} fit scenarios)", self.method, self.fit_scenarios)
    }
}

/// Linear interpolation through `(x, y)` knots, flat outside; `p` when empty.
pub fn interpolate(x: &[f64], y: &[f64], p: f64) -> f64 {
    if x.is_empty() || x.len() != y.len() {
        return p;
    }
    if p <= x[0] {
        return y[0];
    }
    let last = x.len() - 1;
    if p >= x[last] {
        return y[last];
    }
    let j = x.partition_point(|&v| v <= p); // x[j-1] <= p < x[j]
    let (x0, x1, y0, y1) = (x[j - 1], x[j], y[j - 1], y[j]);
    if x1 <= x0 {
        return y1;
    }
    y0 + (y1 - y0) * (p - x0) / (x1 - x0)
}

/// Isotonic regression by pool-adjacent-violators on `(p, f, weight)` triples;
/// returns the knots (block-centre raw probability, block mean frequency).
pub fn fit_isotonic(points: &[(f64, f64, f64)]) -> (Vec<f64>, Vec<f64>) {
    let mut pts: Vec<(f64, f64, f64)> = points
        .iter()
        .copied()
        .filter(|(p, f, w)| p.is_finite() && f.is_finite() && *w > 0.0)
        .collect();
    pts.sort_by(|a, b| a.0.total_cmp(&b.0));
    // Blocks: (weighted sum of p, weighted sum of f, weight).
    let mut blocks: Vec<(f64, f64, f64)> = Vec::new();
    for (p, f, w) in pts {
        // Equal raw probabilities form one block from the start.
        match blocks.last_mut() {
            Some(b) if (b.0 / b.2 - p).abs() < 1e-12 => {
                b.0 += p * w;
                b.1 += f * w;
                b.2 += w;
            }
            _ => blocks.push((p * w, f * w, w)),
        }
        while blocks.len() >= 2 {
            let n = blocks.len();
            let (a, b) = (blocks[n - 2], blocks[n - 1]);
            if a.1 / a.2 <= b.1 / b.2 {
                break;
            }
            blocks.pop();
            blocks[n - 2] = (a.0 + b.0, a.1 + b.1, a.2 + b.2);
        }
    }
    blocks
        .iter()
        .map(|b| (b.0 / b.2, b.1 / b.2))
        .unzip::<f64, f64, Vec<f64>, Vec<f64>>()
}

/// Fits one isotonic map per model kind on the real outcomes of `fit`'s scenarios
/// and checks it on `check`'s (a different seed: held-out episodes). Both
/// configurations score `success` (their `event` is ignored).
pub fn fit_calibration(
    fc: &Forecaster,
    fit: &EvalConfig,
    check: &EvalConfig,
    progress: &mut dyn FnMut(&str, usize, usize),
) -> Result<Vec<CalibrationMap>, PwmError> {
    if fit.seed == check.seed {
        return Err(PwmError::Invalid(
            "check_seed".into(),
            "must differ from the fit seed (held-out episodes)".into(),
        ));
    }
    let fit = EvalConfig {
        event: None,
        ..fit.clone()
    };
    let check = EvalConfig {
        event: None,
        stochastic: fit.stochastic,
        ..check.clone()
    };
    let a = evaluate_calibration(fc, &fit, &mut |i, n| progress("fit", i, n))?;
    let b = evaluate_calibration(fc, &check, &mut |i, n| progress("check", i, n))?;
    let mut maps = Vec::new();
    for (k, m) in a.models.iter().enumerate() {
        let pts: Vec<(f64, f64, f64)> = a
            .per_scenario
            .iter()
            .map(|s| (s.forecast[k], s.observed, s.rollouts as f64))
            .collect();
        let (x, y) = fit_isotonic(&pts);
        let raw: Vec<f64> = b.per_scenario.iter().map(|s| s.forecast[k]).collect();
        let cal: Vec<f64> = raw.iter().map(|&p| interpolate(&x, &y, p)).collect();
        let sr = score(&raw, &b.per_scenario, 10);
        let sc = score(&cal, &b.per_scenario, 10);
        maps.push(CalibrationMap {
            kind: m.kind,
            stochastic: fit.stochastic,
            method: "isotonic".into(),
            model_version: fc.meta().version.clone(),
            x,
            y,
            fit_scenarios: a.scenarios,
            fit_rollouts: a.rollouts,
            fit_seed: fit.seed,
            check_scenarios: b.scenarios,
            check_seed: check.seed,
            check_brier_raw: sr.brier,
            check_brier_calibrated: sc.brier,
            reliability_raw: sr.reliability,
            reliability_calibrated: sc.reliability,
        });
    }
    Ok(maps)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn isotonic_pools_violators_and_is_monotone() {
        // f decreases between 0.2 and 0.4: those two are pooled.
        let pts = [
            (0.1, 0.0, 1.0),
            (0.2, 0.8, 1.0),
            (0.4, 0.4, 1.0),
            (0.9, 1.0, 2.0),
        ];
        let (x, y) = fit_isotonic(&pts);
        assert_eq!(x.len(), 3);
        assert!((x[1] - 0.3).abs() < 1e-12 && (y[1] - 0.6).abs() < 1e-12);
        assert!(y.windows(2).all(|w| w[0] <= w[1]));
        assert!((interpolate(&x, &y, 0.05) - 0.0).abs() < 1e-12);
        assert!((interpolate(&x, &y, 0.95) - 1.0).abs() < 1e-12);
        // halfway between the 0.3 and 0.9 knots
        assert!((interpolate(&x, &y, 0.6) - 0.8).abs() < 1e-12);
    }

    #[test]
    fn uninformative_forecasts_map_to_the_base_rate() {
        // Forecasts anti-correlated with the outcome pool into one block at the rate.
        let pts: Vec<(f64, f64, f64)> = (0..10)
            .map(|i| (i as f64 / 10.0, if i < 7 { 1.0 } else { 0.0 }, 1.0))
            .collect();
        let (_, y) = fit_isotonic(&pts);
        assert_eq!(y.len(), 1);
        assert!((y[0] - 0.7).abs() < 1e-12);
    }

    #[test]
    fn auc_and_brier_split_of_the_eval_scores() {
        use super::super::eval::{ScenarioScore, score, weighted_auc};
        // Perfect ranking → 1, reversed → 0, constant → 0.5.
        let pos = [0.0, 1.0, 1.0];
        let neg = [1.0, 0.0, 0.0];
        assert_eq!(weighted_auc(&[0.1, 0.5, 0.9], &pos, &neg), Some(1.0));
        assert_eq!(weighted_auc(&[0.9, 0.5, 0.1], &pos, &neg), Some(0.0));
        assert_eq!(weighted_auc(&[0.3, 0.3, 0.3], &pos, &neg), Some(0.5));
        assert_eq!(weighted_auc(&[0.3, 0.3], &[1.0, 1.0], &[0.0, 0.0]), None);
        // Brier against individual rollouts = (p − f)² + f(1 − f), per scenario.
        let per = vec![
            ScenarioScore {
                observed: 0.75,
                successes: 3,
                rollouts: 4,
                forecast: vec![0.5],
                calibrated: vec![None],
            },
            ScenarioScore {
                observed: 0.0,
                successes: 0,
                rollouts: 4,
                forecast: vec![0.2],
                calibrated: vec![None],
            },
        ];
        let s = score(&[0.5, 0.2], &per, 10);
        let direct = ((3.0 * 0.25 + 0.25) / 4.0 + 0.04) / 2.0;
        assert!((s.brier - direct).abs() < 1e-12, "{} vs {direct}", s.brier);
        assert!((s.calibration - (0.0625 + 0.04) / 2.0).abs() < 1e-12);
        assert!((s.mean_forecast - 0.35).abs() < 1e-12);
        // Positives: 3 at p = 0.5; negatives: 1 at 0.5 (a tie, ½ each) and 4 at 0.2:
        // (3·1·½ + 3·4) / (3·5) = 0.9.
        assert!(
            s.auc.is_some_and(|a| (a - 0.9).abs() < 1e-12),
            "{:?}",
            s.auc
        );
        assert_eq!(s.reliability.iter().map(|b| b.count).sum::<usize>(), 2);
    }
}
