//! What a forecast is asked: [`ForecastOptions`] (samples, horizon, seed, model
//! [`ModelKind`], arithmetic [`Precision`], outcome [`Threshold`]s, the policy in
//! the loop) and the request caps [`ForecastLimits`].

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::traj::Outcome;

/// An observed history: `(states, actions)`, states one row longer than actions.
pub type HistoryRef<'a> = (&'a [Vec<f32>], &'a [Vec<f32>]);

/// Which model family generates the samples.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum ModelKind {
    /// GRU ensemble (epistemic) + recurrent conditional VAE residual (aleatoric).
    #[default]
    Vae,
    /// GRU ensemble alone (epistemic only, deterministic members).
    Ensemble,
    /// Markovian Gaussian baseline (the report's Table 1 baseline).
    Baseline,
}

impl FromStr for ModelKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "vae" => Ok(Self::Vae),
            "ensemble" => Ok(Self::Ensemble),
            "baseline" => Ok(Self::Baseline),
            _ => Err(format!(
                "unknown model kind `{s}` (vae, ensemble, baseline)"
            )),
        }
    }
}

/// Arithmetic of the ensemble's GRU in the rollout.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Precision {
    /// float32 everywhere.
    F32,
    /// bfloat16 matmuls and gates in the ensemble GRU (states, heads and the VAE stay
    /// float32): several times cheaper on CPUs with AMX/AVX512-BF16, slightly
    /// different numbers (still deterministic for a seed).
    Bf16,
    /// bf16 when the CPU has native bf16 (AMX or AVX512-BF16) and the batch has at
    /// least 256 samples, else f32.
    #[default]
    Auto,
}

/// Whether the CPU has native bfloat16 matrix instructions (Linux `/proc/cpuinfo`).
pub fn cpu_has_bf16() -> bool {
    static HAS: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *HAS.get_or_init(|| {
        std::fs::read_to_string("/proc/cpuinfo")
            .map(|c| c.contains(" amx_bf16") || c.contains(" avx512_bf16"))
            .unwrap_or(false)
    })
}

/// Caps on request sizes (the API and CLI reject larger values, naming the field).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ForecastLimits {
    /// Most samples per forecast.
    pub max_samples: usize,
    /// Most forecast steps, as a multiple of the application's horizon.
    pub max_horizon_factor: usize,
}

impl Default for ForecastLimits {
    fn default() -> Self {
        Self {
            max_samples: 5000,
            max_horizon_factor: 4,
        }
    }
}

/// Comparison of a threshold.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum CmpOp {
    /// `<=`
    Le,
    /// `<`
    Lt,
    /// `>=`
    Ge,
    /// `>`
    Gt,
}

/// An outcome threshold such as `time_to_goal<=15`: its probability is the
/// fraction of samples whose outcome has the metric and satisfies the comparison
/// (a sample without the metric — e.g. the goal was never reached — counts as not).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Threshold {
    /// Metric name (`success` or a key of `Outcome::metrics`).
    pub metric: String,
    /// Comparison.
    pub op: CmpOp,
    /// Threshold value.
    pub value: f64,
}

impl fmt::Display for Threshold {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let op = match self.op {
            CmpOp::Le => "<=",
            CmpOp::Lt => "<",
            CmpOp::Ge => ">=",
            CmpOp::Gt => ">",
        };
        write!(f, "{}{}{}", self.metric, op, self.value)
    }
}

impl FromStr for Threshold {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        for (tok, op) in [
            ("<=", CmpOp::Le),
            (">=", CmpOp::Ge),
            ("<", CmpOp::Lt),
            (">", CmpOp::Gt),
        ] {
            if let Some((m, v)) = s.split_once(tok) {
                let metric = m.trim();
                let value: f64 = v
                    .trim()
                    .parse()
                    .map_err(|_| format!("threshold `{s}`: `{}` is not a number", v.trim()))?;
                if metric.is_empty() || !value.is_finite() {
                    return Err(format!("threshold `{s}`: expected e.g. `time_to_goal<=15`"));
                }
                return Ok(Self {
                    metric: metric.to_string(),
                    op,
                    value,
                });
            }
        }
        Err(format!("threshold `{s}`: expected e.g. `time_to_goal<=15`"))
    }
}

impl Threshold {
    /// Whether an outcome satisfies it.
    pub fn holds(&self, o: &Outcome) -> bool {
        let v = if self.metric == "success" {
            Some(if o.success { 1.0 } else { 0.0 })
        } else {
            o.metrics.get(&self.metric).copied()
        };
        match v {
            Some(v) if v.is_finite() => match self.op {
                CmpOp::Le => v <= self.value,
                CmpOp::Lt => v < self.value,
                CmpOp::Ge => v >= self.value,
                CmpOp::Gt => v > self.value,
            },
            _ => false,
        }
    }
}

/// Options of one forecast.
#[derive(Clone, Debug)]
pub struct ForecastOptions {
    /// Number of sampled trajectories.
    pub samples: usize,
    /// Steps to forecast (default: what is left of the application's horizon).
    pub horizon: Option<usize>,
    /// Seed of the forecast's random stream.
    pub seed: u64,
    /// Model family.
    pub kind: ModelKind,
    /// Outcome thresholds whose probabilities to report.
    pub thresholds: Vec<Threshold>,
    /// Arithmetic of the ensemble GRU.
    pub precision: Precision,
    /// The agent in the loop: `None` for the application's trained agent (its
    /// `BatchPolicy` when it has one), or a named policy of the application
    /// (`random`, `pilot` …) run as one `Agent` per sample.
    pub policy: Option<String>,
    /// The operator's expectations the agent in the loop honours: when set (and not
    /// empty), the forecast runs one [`Agent`](crate::app::Agent) per sample with
    /// them (the batched policy does not take expectations), so an assessment of a
    /// mission flown with expectations forecasts that mission.
    pub expectations: Option<crate::app::Expectations>,
}

impl Default for ForecastOptions {
    fn default() -> Self {
        Self {
            samples: 100,
            horizon: None,
            seed: 0,
            kind: ModelKind::Vae,
            thresholds: Vec::new(),
            precision: Precision::Auto,
            policy: None,
            expectations: None,
        }
    }
}
