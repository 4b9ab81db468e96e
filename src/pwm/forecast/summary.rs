//! The result of a forecast ([`Forecast`]) and its statistics: per-step
//! summaries with the aleatoric/epistemic variance split ([`StepSummary`]), the
//! distribution of each outcome metric ([`MetricSummary`]), probabilities of
//! success, binary metrics and thresholds, and the JSON report.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

use super::options::{ModelKind, Threshold};
use crate::app::Application;
use crate::traj::Outcome;

/// Per-step statistics over samples; every field is `[T+1][S]`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct StepSummary {
    /// Mean.
    pub mean: Vec<Vec<f32>>,
    /// Standard deviation (population).
    pub std: Vec<Vec<f32>>,
    /// 5% quantile.
    pub q05: Vec<Vec<f32>>,
    /// 25% quantile.
    pub q25: Vec<Vec<f32>>,
    /// Median.
    pub q50: Vec<Vec<f32>>,
    /// 75% quantile.
    pub q75: Vec<Vec<f32>>,
    /// 95% quantile.
    pub q95: Vec<Vec<f32>>,
    /// Aleatoric variance: mean over members of the within-member variance.
    pub aleatoric_var: Vec<Vec<f32>>,
    /// Epistemic variance: variance of the member means (sums with aleatoric to std²).
    pub epistemic_var: Vec<Vec<f32>>,
}

/// Distribution of one outcome metric over the samples that have it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct MetricSummary {
    /// Fraction of samples whose outcome has the metric.
    pub present: f64,
    /// Mean over those samples.
    pub mean: Option<f64>,
    /// 5% quantile.
    pub q05: Option<f64>,
    /// Median.
    pub q50: Option<f64>,
    /// 95% quantile.
    pub q95: Option<f64>,
}

/// Result of a forecast.
///
/// `samples[i]` is sample `i`'s predicted states from the forecast's start state
/// (the last observed state: `s_0` without history) — `[N][T+1][S]`; `tasks` and
/// `actions` likewise (`[N][T+1][K]`, `[N][T][A]`). `outcomes[i]` is
/// `Application::evaluate` on the whole mission: the observed history (if any)
/// followed by the sample.
#[derive(Clone, Debug, Serialize)]
pub struct Forecast {
    /// Application id.
    pub app: String,
    /// Version of the world model that produced it.
    pub model_version: String,
    /// Model family.
    pub kind: ModelKind,
    /// Control step of the forecast's first state (history length; 0 without history).
    pub start_step: usize,
    /// Steps forecast.
    pub horizon: usize,
    /// Predicted states `[N][T+1][S]`.
    pub samples: Vec<Vec<Vec<f32>>>,
    /// Task vectors `[N][T+1][K]` (held constant at the observed task).
    pub tasks: Vec<Vec<Vec<f32>>>,
    /// The agent's actions on the predicted states `[N][T][A]`.
    pub actions: Vec<Vec<Vec<f32>>>,
    /// Ensemble member of each sample.
    pub members: Vec<usize>,
    /// Outcome of each sample (history + sample).
    pub outcomes: Vec<Outcome>,
    /// Per-step statistics and the aleatoric/epistemic split.
    pub summary: StepSummary,
    /// Probability of success: the calibrated one when the model carries a
    /// calibration map for this kind and simulator variant
    /// ([`crate::pwm::CalibrationMap`]), else the raw sample frequency.
    pub p_success: f64,
    /// The raw probability of success (fraction of samples that succeed).
    pub p_success_raw: f64,
    /// The calibration map applied to `p_success` (`None`: raw).
    pub calibration: Option<String>,
    /// Probabilities of binary metrics and of the requested thresholds (by label).
    pub probabilities: BTreeMap<String, f64>,
    /// Distribution of each outcome metric.
    pub metrics: BTreeMap<String, MetricSummary>,
}

/// A `[R, C]` tensor as rows.
fn to_rows(t: &Tensor) -> Vec<Vec<f32>> {
    Vec::<Vec<f32>>::try_from(&t.contiguous()).unwrap_or_default()
}

/// The `q` quantile of sorted values (nearest rank).
fn quantile(sorted: &[f64], q: f64) -> f64 {
    let idx = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[idx.min(sorted.len() - 1)]
}

/// Statistics of a forecast's outcomes (one per sample): the probability of
/// success, the probabilities of the application's binary metrics and of the
/// requested thresholds (by label), and the distribution of each outcome metric.
pub(super) fn outcome_statistics(
    app: &dyn Application,
    outcomes: &[Outcome],
    thresholds: &[Threshold],
) -> (f64, BTreeMap<String, f64>, BTreeMap<String, MetricSummary>) {
    let nf = outcomes.len() as f64;
    let p_success = outcomes.iter().filter(|o| o.success).count() as f64 / nf;
    let mut probabilities = BTreeMap::new();
    let mut metrics = BTreeMap::new();
    for om in app.outcome_metrics() {
        let mut vals: Vec<f64> = outcomes
            .iter()
            .filter_map(|o| o.metrics.get(&om.name).copied())
            .filter(|v| v.is_finite())
            .collect();
        if om.binary && om.name != "success" {
            let p = vals.iter().filter(|&&v| v >= 0.5).count() as f64 / nf;
            probabilities.insert(om.name.clone(), p);
        }
        vals.sort_by(f64::total_cmp);
        let present = vals.len() as f64 / nf;
        let summary = if vals.is_empty() {
            MetricSummary {
                present,
                mean: None,
                q05: None,
                q50: None,
                q95: None,
            }
        } else {
            MetricSummary {
                present,
                mean: Some(vals.iter().sum::<f64>() / vals.len() as f64),
                q05: Some(quantile(&vals, 0.05)),
                q50: Some(quantile(&vals, 0.5)),
                q95: Some(quantile(&vals, 0.95)),
            }
        };
        metrics.insert(om.name.clone(), summary);
    }
    for th in thresholds {
        let p = outcomes.iter().filter(|o| th.holds(o)).count() as f64 / nf;
        probabilities.insert(th.to_string(), p);
    }
    (p_success, probabilities, metrics)
}

/// Per-step statistics of `[T+1, N, S]` states (sample order), with the variance
/// split by member (law of total variance, population form).
pub(super) fn summarize(st: &Tensor, members: &[usize], m: usize, kind: ModelKind) -> StepSummary {
    let n = st.size()[1];
    let mean = st.mean_dim(1, false, Kind::Float);
    let var = st.var_dim(1, false, false);
    let (sorted, _) = st.sort(1, false);
    let q = |p: f64| {
        let i = ((n - 1) as f64 * p).round() as i64;
        to_rows(&sorted.select(1, i.clamp(0, n - 1)))
    };
    let (alea, epi) = if kind == ModelKind::Baseline || m <= 1 {
        (var.shallow_clone(), var.zeros_like())
    } else {
        let mut alea = var.zeros_like();
        let mut epi = var.zeros_like();
        for k in 0..m {
            let ids: Vec<i64> = members
                .iter()
                .enumerate()
                .filter(|(_, mm)| **mm == k)
                .map(|(i, _)| i as i64)
                .collect();
            if ids.is_empty() {
                continue;
            }
            let w = ids.len() as f64 / n as f64;
            let sub = st.index_select(1, &Tensor::from_slice(&ids));
            alea += sub.var_dim(1, false, false) * w;
            epi += (sub.mean_dim(1, false, Kind::Float) - &mean).square() * w;
        }
        (alea, epi)
    };
    StepSummary {
        mean: to_rows(&mean),
        std: to_rows(&var.sqrt()),
        q05: q(0.05),
        q25: q(0.25),
        q50: q(0.5),
        q75: q(0.75),
        q95: q(0.95),
        aleatoric_var: to_rows(&alea),
        epistemic_var: to_rows(&epi),
    }
}

impl Forecast {
    /// The JSON view printed by `alpaca forecast` and returned by the API: the
    /// probabilities, metric distributions and per-step summary, plus the samples
    /// (states, actions, members, outcomes) when `trajectories` is set.
    pub fn report(&self, trajectories: bool) -> serde_json::Value {
        let mut v = serde_json::json!({
            "app": self.app,
            "model_version": self.model_version,
            "kind": self.kind,
            "samples": self.samples.len(),
            "start_step": self.start_step,
            "horizon": self.horizon,
            "p_success": self.p_success,
            "p_success_raw": self.p_success_raw,
            "calibration": self.calibration,
            "probabilities": self.probabilities,
            "metrics": self.metrics,
            "summary": self.summary,
        });
        if trajectories && let Some(o) = v.as_object_mut() {
            o.insert(
                "trajectories".into(),
                serde_json::json!({
                    "states": self.samples,
                    "actions": self.actions,
                    "members": self.members,
                    "outcomes": self.outcomes,
                }),
            );
        }
        v
    }
}
