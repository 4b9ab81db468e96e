//! The stored ET-GOA calibration of an application's world model (spread–skill
//! model error per lead time, `alpaca bench etgoa --calibration-out`) and the
//! default Surprise-Index σ floors of a spec. Read by the live sessions through the
//! model registry; written by the benchmark.

use std::path::PathBuf;

use anyhow::Context;

use crate::traj::Spec;

/// A stored spread–skill calibration of an application's world model for ET-GOA
/// (`alpaca bench etgoa --calibration-out`); the live sessions load
/// `models/<app>/etgoa-calibration.json` when it exists.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct Calibration {
    /// Application id.
    pub app: String,
    /// Version of the world model it was measured on.
    pub model_version: String,
    /// Held-out episodes used.
    pub episodes: usize,
    /// Forecast samples per calibration forecast.
    pub samples: usize,
    /// Forecasts from every `stride`-th step.
    pub stride: usize,
    /// Extra forecast error `[lead − 1][state dim]` (state units).
    pub model_error: Vec<Vec<f64>>,
}

impl Calibration {
    /// Reads a calibration file.
    pub fn read(path: &std::path::Path) -> anyhow::Result<Calibration> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        serde_json::from_str(&text)
            .with_context(|| format!("{}: not an ET-GOA calibration", path.display()))
    }

    /// The default calibration file of an application.
    pub fn default_path(models_dir: &std::path::Path, app: &str) -> PathBuf {
        models_dir.join(app).join("etgoa-calibration.json")
    }
}

/// Default σ floor of each state dimension, as a fraction of its nominal range.
pub const DEFAULT_FLOOR_FRAC: f64 = 0.01;

/// σ floors from a spec: `frac` × (high − low) per state dimension (at least 1e-6).
pub fn spec_floors(spec: &Spec, frac: f64) -> Vec<f64> {
    spec.state
        .iter()
        .map(|d| (frac * f64::from(d.high - d.low).abs()).max(1e-6))
        .collect()
}
