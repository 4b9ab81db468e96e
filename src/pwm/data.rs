//! Training data: trajectories → padded, normalised tensors, and the
//! normalisation statistics ([`Normalizer`]) stored with a trained model.
//!
//! The model input at step `t` is `x_t = [s_t, a_t, task_t]` (actions clamped to the
//! spec's bounds, as the simulator does); the target is the state change
//! `Δ_t = s_{t+1} − s_t`. Inputs and targets are standardised with the training
//! set's per-dimension mean and standard deviation. An input dimension with a
//! standard deviation below 1e-6 (a constant) gets 1. A state dimension whose
//! change never varies in the training data (e.g. the UAV's payload and
//! temperature, constant during a flight) gets a Δ standard deviation of 0: its
//! normalised target is 0 and every model predicts exactly the training mean
//! change for it (0 for a constant), with no noise, so a forecast cannot drift
//! along a dimension the data never saw move. (Artefacts written before this
//! rule carry 1 there and keep their behaviour.)
//!
//! The change of a periodic dimension ([`crate::traj::Dim::is_periodic`], an angle
//! over the whole circle) is wrapped into `[−π, π)`: crossing ±π is a small step,
//! not a jump of 2π that the models would have to learn. Forecast states of such a
//! dimension are therefore continuous (unwrapped: they may leave `[−π, π]`);
//! compare them with observations circularly (the Surprise Index does).

use serde::{Deserialize, Serialize};
use tch::Tensor;

use crate::traj::{Spec, Trajectory};

/// Per-dimension standardisation of model inputs and outputs (training statistics).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Normalizer {
    /// Mean of `[state, action, task]`.
    pub in_mean: Vec<f32>,
    /// Standard deviation of `[state, action, task]`.
    pub in_std: Vec<f32>,
    /// Mean of the state change Δ.
    pub d_mean: Vec<f32>,
    /// Standard deviation of the state change Δ (0 for a dimension whose change
    /// never varied in the training data).
    pub d_std: Vec<f32>,
}

/// Mean and standard deviation of rows (population); a std below 1e-6 becomes `floor`.
fn mean_std(rows: impl Iterator<Item = Vec<f64>>, dim: usize, floor: f32) -> (Vec<f32>, Vec<f32>) {
    let mut n = 0f64;
    let mut s = vec![0f64; dim];
    let mut ss = vec![0f64; dim];
    for r in rows {
        n += 1.0;
        for (i, v) in r.iter().enumerate() {
            s[i] += v;
            ss[i] += v * v;
        }
    }
    let n = n.max(1.0);
    let mean: Vec<f64> = s.iter().map(|v| v / n).collect();
    let std: Vec<f32> = ss
        .iter()
        .zip(&mean)
        .map(|(q, m)| {
            let var = (q / n - m * m).max(0.0);
            let sd = var.sqrt();
            if sd < 1e-6 { floor } else { sd as f32 }
        })
        .collect();
    (mean.iter().map(|&v| v as f32).collect(), std)
}

/// Clamps an action to the spec's bounds.
pub(crate) fn clamp_action(spec: &Spec, a: &[f32]) -> Vec<f32> {
    a.iter()
        .zip(&spec.action)
        .map(|(v, d)| v.clamp(d.low.min(d.high), d.high.max(d.low)))
        .collect()
}

/// Model input row `[s, a, task]`.
fn input_row(spec: &Spec, t: &Trajectory, step: usize) -> Vec<f64> {
    let a = clamp_action(spec, &t.actions[step]);
    t.states[step]
        .iter()
        .chain(a.iter())
        .chain(t.tasks[step].iter())
        .map(|&v| v as f64)
        .collect()
}

/// Wraps an angle difference into `[−π, π)`.
pub(crate) fn wrap_pi(d: f64) -> f64 {
    let tau = std::f64::consts::TAU;
    (d + std::f64::consts::PI).rem_euclid(tau) - std::f64::consts::PI
}

fn delta_row(spec: &Spec, t: &Trajectory, step: usize) -> Vec<f64> {
    t.states[step + 1]
        .iter()
        .zip(&t.states[step])
        .zip(&spec.state)
        .map(|((b, a), dim)| {
            let d = (*b as f64) - (*a as f64);
            if dim.is_periodic() { wrap_pi(d) } else { d }
        })
        .collect()
}

/// Checks that a trajectory fits the spec (dimensions, finite values).
pub(crate) fn check_trajectory(spec: &Spec, t: &Trajectory) -> Result<(), String> {
    let (s, a, k) = (spec.state.len(), spec.action.len(), spec.task.len());
    if t.states.len() != t.actions.len() + 1 || t.tasks.len() != t.states.len() {
        return Err("states/tasks must have one more row than actions".into());
    }
    let ok = |rows: &[Vec<f32>], d: usize| {
        rows.iter()
            .all(|r| r.len() == d && r.iter().all(|v| v.is_finite()))
    };
    if !ok(&t.states, s) || !ok(&t.actions, a) || !ok(&t.tasks, k) {
        return Err("row of wrong dimension or non-finite value".into());
    }
    Ok(())
}

impl Normalizer {
    /// Statistics of a set of trajectories.
    pub fn fit(spec: &Spec, trajs: &[Trajectory]) -> Self {
        let i = spec.state.len() + spec.action.len() + spec.task.len();
        let (in_mean, in_std) = mean_std(
            trajs
                .iter()
                .flat_map(|t| (0..t.actions.len()).map(move |k| input_row(spec, t, k))),
            i,
            1.0,
        );
        let (d_mean, d_std) = mean_std(
            trajs
                .iter()
                .flat_map(|t| (0..t.actions.len()).map(move |k| delta_row(spec, t, k))),
            spec.state.len(),
            0.0,
        );
        Self {
            in_mean,
            in_std,
            d_mean,
            d_std,
        }
    }

    /// Input mean/std as `[1, 1, I]` tensors.
    pub(crate) fn in_tensors(&self) -> (Tensor, Tensor) {
        (
            Tensor::from_slice(&self.in_mean).view([1, 1, -1]),
            Tensor::from_slice(&self.in_std).view([1, 1, -1]),
        )
    }

    /// Delta mean/std as `[1, 1, S]` tensors.
    pub(crate) fn d_tensors(&self) -> (Tensor, Tensor) {
        (
            Tensor::from_slice(&self.d_mean).view([1, 1, -1]),
            Tensor::from_slice(&self.d_std).view([1, 1, -1]),
        )
    }
}

/// Padded, normalised training tensors.
#[derive(Debug)]
pub(crate) struct Dataset {
    /// Normalised inputs `[N, T, I]`.
    pub x: Tensor,
    /// Normalised deltas `[N, T, S]`.
    pub y: Tensor,
    /// Number of trajectories.
    pub n: i64,
}

impl Dataset {
    /// Builds the tensors (trajectories of length 0 are skipped).
    pub fn build(spec: &Spec, norm: &Normalizer, trajs: &[Trajectory]) -> Self {
        let trajs: Vec<&Trajectory> = trajs.iter().filter(|t| !t.actions.is_empty()).collect();
        let n = trajs.len();
        let tmax = trajs.iter().map(|t| t.actions.len()).max().unwrap_or(1);
        let i = norm.in_mean.len();
        let s = norm.d_mean.len();
        let mut x = vec![0f32; n * tmax * i];
        let mut y = vec![0f32; n * tmax * s];
        for (j, t) in trajs.iter().enumerate() {
            for k in 0..t.actions.len() {
                let base = (j * tmax + k) * i;
                for (d, v) in input_row(spec, t, k).iter().enumerate() {
                    x[base + d] = ((*v as f32) - norm.in_mean[d]) / norm.in_std[d];
                }
                let base = (j * tmax + k) * s;
                for (d, v) in delta_row(spec, t, k).iter().enumerate() {
                    y[base + d] = if norm.d_std[d] > 0.0 {
                        ((*v as f32) - norm.d_mean[d]) / norm.d_std[d]
                    } else {
                        0.0
                    };
                }
            }
        }
        let (n, tmax) = (n as i64, tmax as i64);
        Self {
            x: Tensor::from_slice(&x).view([n, tmax, i as i64]),
            y: Tensor::from_slice(&y).view([n, tmax, s as i64]),
            n,
        }
    }
}
