//! What a run stores per trajectory: the [`Prediction`] (made and stored before the
//! episode is simulated; it holds nothing of the outcome) and the [`Actual`]
//! outcome, so anyone can recompute the metrics from the stored pair.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// A predicted metric: forecast mean and the central interval of the forecast samples.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct MetricPrediction {
    /// Mean over the forecast samples.
    pub mean: f64,
    /// Lower end of the central interval (5 % quantile).
    pub lo: f64,
    /// Upper end (95 % quantile).
    pub hi: f64,
}

/// The probability of one strategy with its interval.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct StrategyPrediction {
    /// Probability.
    pub p: f64,
    /// Interval (90 % Wilson).
    pub lo: f64,
    /// Upper end.
    pub hi: f64,
}

/// The specific assessment of one scenario, made before its episode runs.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Prediction {
    /// Predicted probability of success: the world model's calibrated one when it
    /// carries a calibration map for this model kind and simulator variant (as
    /// `POST …/assessments` answers), else the share of successful samples.
    pub p_success: f64,
    /// The share of successful Monte-Carlo samples, before any calibration map
    /// (null in items stored before it was recorded).
    #[serde(default)]
    pub p_success_raw: Option<f64>,
    /// The calibration map applied to `p_success` (method, fit size), null: raw.
    #[serde(default)]
    pub calibration: Option<String>,
    /// Category → strategy → probability (empty without a strategy model).
    pub strategies: BTreeMap<String, BTreeMap<String, f64>>,
    /// Category → strategy → probability with its interval.
    #[serde(default)]
    pub strategy_intervals: BTreeMap<String, BTreeMap<String, StrategyPrediction>>,
    /// Outcome metric → predicted mean and interval.
    pub metrics: BTreeMap<String, MetricPrediction>,
    /// The expectations the prediction was made under (the agent's too).
    #[serde(default)]
    pub expectations: serde_json::Value,
    /// Samples behind it.
    pub samples: usize,
    /// Where the samples came from (`pwm`, `simulator`).
    pub source: String,
    /// When it was stored (RFC 3339; filled from the store).
    #[serde(default)]
    pub made_at: String,
}

impl Prediction {
    /// The most likely strategy of a category, if predicted.
    pub fn top_strategy(&self, category: &str) -> Option<&str> {
        self.strategies.get(category).and_then(|m| {
            m.iter()
                .max_by(|a, b| a.1.total_cmp(b.1).then_with(|| b.0.cmp(a.0)))
                .map(|(k, _)| k.as_str())
        })
    }
}

/// Outcome of the same scenario without the expectations (reliability baseline).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Baseline {
    /// Success without the expectations.
    pub success: bool,
    /// Expectation → met without it being asked for.
    pub expectation_met: BTreeMap<String, bool>,
    /// The baseline trajectory's store id.
    #[serde(default)]
    pub trajectory_id: Option<String>,
}

/// What actually happened.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Actual {
    /// The episode succeeded.
    pub success: bool,
    /// Category → strategy the classifier labels the trajectory with.
    pub strategies: BTreeMap<String, String>,
    /// Outcome metrics.
    pub metrics: BTreeMap<String, f64>,
    /// Expectation (`min_speed`, `maintain_strategy`) → met.
    pub expectation_met: BTreeMap<String, bool>,
    /// The same scenario without expectations, when the run asked for a baseline.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub baseline: Option<Baseline>,
    /// End reason.
    #[serde(default)]
    pub reason: String,
}

/// One finished item as the metrics read it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ItemRecord {
    /// Position in the run.
    pub idx: i64,
    /// Named condition (condition mode), or None.
    pub condition: Option<String>,
    /// The prediction.
    pub prediction: Prediction,
    /// The outcome.
    pub actual: Actual,
}
