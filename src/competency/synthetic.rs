//! A synthetic system with a known forecast distribution, for tests and for
//! exercising ET-GOA without trained world models: a point drifting in the plane,
//! x_{t+1} = x_t + v + σ·ε, that succeeds when its final x reaches `goal_x`.
//!
//! [`Drift::simulate`] plays the "real" episode (optionally noise-free and with an
//! injected push); [`DriftForecaster`] is an exact Monte-Carlo forecaster of the
//! undisturbed system from any observed history.

use std::collections::BTreeMap;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use super::CompetencyError;
use super::etgoa::{Forecaster, History, Samples};
use crate::app::OutcomeMetric;
use crate::traj::{Dim, Outcome, Spec};

/// The drifting-point system.
#[derive(Clone, Debug, PartialEq)]
pub struct Drift {
    /// Steps per episode.
    pub horizon: usize,
    /// Drift per step (x, y).
    pub drift: [f32; 2],
    /// Process noise σ per step and dimension.
    pub noise: f32,
    /// Success when the final x ≥ this.
    pub goal_x: f64,
}

impl Default for Drift {
    fn default() -> Self {
        Self {
            horizon: 50,
            drift: [1.0, 0.5],
            noise: 0.2,
            goal_x: 45.0,
        }
    }
}

impl Drift {
    /// Its spec: state (x, y), no actions, no task.
    pub fn spec(&self) -> Spec {
        Spec {
            app: "synthetic_drift".into(),
            state: vec![
                Dim::new("x", "m", 0.0, 60.0, "position along the track"),
                Dim::new("y", "m", -10.0, 40.0, "lateral position"),
            ],
            action: vec![],
            task: vec![],
            dt: 1.0,
            horizon: self.horizon,
        }
    }

    /// Its outcome metrics: `success` and `final_x`.
    pub fn metrics(&self) -> Vec<OutcomeMetric> {
        vec![
            OutcomeMetric {
                name: "success".into(),
                unit: String::new(),
                description: "reaching the goal line".into(),
                higher_is_better: true,
                binary: true,
            },
            OutcomeMetric {
                name: "final_x".into(),
                unit: "m".into(),
                description: "final position".into(),
                higher_is_better: true,
                binary: false,
            },
        ]
    }

    /// Plays an episode from the origin: with `noise_seed` None the path is noise-free
    /// (the nominal run); `push = Some((t, dx))` moves x by dx at step t.
    pub fn simulate(&self, push: Option<(usize, f32)>, noise_seed: Option<u64>) -> Vec<Vec<f32>> {
        let mut rng = noise_seed.map(ChaCha8Rng::seed_from_u64);
        let mut s = vec![0.0f32, 0.0];
        let mut out = vec![s.clone()];
        for t in 1..=self.horizon {
            for (v, drift) in s.iter_mut().zip(self.drift) {
                *v += drift
                    + rng
                        .as_mut()
                        .map_or(0.0, |r| self.noise * r.sample::<f32, _>(StandardNormal));
            }
            if let Some((pt, dx)) = push
                && pt == t
            {
                s[0] += dx;
            }
            out.push(s.clone());
        }
        out
    }

    /// The outcome of a state sequence.
    pub fn outcome_of(&self, states: &[Vec<f32>]) -> Outcome {
        let x = states.last().map_or(0.0, |s| f64::from(s[0]));
        let success = x >= self.goal_x;
        Outcome {
            success,
            steps: states.len().saturating_sub(1),
            terminated: false,
            truncated: true,
            reason: if success { "success" } else { "timeout" }.into(),
            metrics: BTreeMap::from([("final_x".to_string(), x)]),
        }
    }
}

/// An exact Monte-Carlo forecaster of the undisturbed [`Drift`] system.
pub struct DriftForecaster {
    sys: Drift,
    rng: ChaCha8Rng,
}

impl DriftForecaster {
    /// A forecaster with its own seeded random stream.
    pub fn new(sys: Drift, seed: u64) -> Self {
        Self {
            sys,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }
}

impl Forecaster for DriftForecaster {
    fn forecast(&mut self, history: &History, n: usize) -> Result<Samples, CompetencyError> {
        let start = history.t();
        let last = history
            .states
            .last()
            .ok_or_else(|| CompetencyError::field("history", "empty history"))?;
        let mut states = Vec::with_capacity(n);
        let mut outcomes = Vec::with_capacity(n);
        for _ in 0..n {
            let mut s = last.clone();
            let mut traj = vec![s.clone()];
            for _ in start..self.sys.horizon {
                for (v, drift) in s.iter_mut().zip(self.sys.drift) {
                    *v += drift + self.sys.noise * self.rng.sample::<f32, _>(StandardNormal);
                }
                traj.push(s.clone());
            }
            let mut whole = history.states.clone();
            whole.extend(traj.iter().skip(1).cloned());
            outcomes.push(self.sys.outcome_of(&whole));
            states.push(traj);
        }
        Ok(Samples {
            start,
            states,
            outcomes,
            actions: Vec::new(),
        })
    }
}
