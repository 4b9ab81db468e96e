//! Pusher policies: [`RandomAgent`] (uniform torques), [`ExpertAgent`] (the MPC
//! expert of [`super::expert`], slow, used for training and comparisons) and the
//! distilled MLP ([`MlpWeights`]; [`MlpAgent`] runs it in plain Rust per step,
//! [`TchPolicy`] runs it on batches of tensors for world-model forecasting).
//!
//! The MLP sees 19 normalised features computed from the 12-D state and the 2-D
//! task ([`features`]), has two ReLU hidden layers and a tanh output scaled to the
//! torque bounds. Weights are JSON (`models/pusher/policy.json`), written by
//! `alpaca train-agent --app pusher`.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::geometry::TORQUE_MAX;
use super::*;
use crate::app::{Agent, BatchPolicy, Expectations, Observation};
use crate::traj::Scenario;

/// Number of MLP input features.
pub const N_FEATURES: usize = 19;

/// Normalised policy features of one state and task.
pub fn features(s: &[f32], task: &[f32]) -> [f32; N_FEATURES] {
    let (tx, ty) = (
        task.first().copied().unwrap_or(0.0),
        task.get(1).copied().unwrap_or(0.0),
    );
    [
        s[S_Q1].sin(),
        s[S_Q1].cos(),
        s[S_Q2] / 2.8,
        s[S_DQ1] / 10.0,
        s[S_DQ2] / 10.0,
        s[S_BALL_X] / 0.5,
        s[S_BALL_Y] / 0.5,
        s[S_BALL_VX],
        s[S_BALL_VY],
        s[S_HAND_X] / 0.5,
        s[S_HAND_Y] / 0.5,
        (s[S_BALL_X] - s[S_HAND_X]) / 0.5,
        (s[S_BALL_Y] - s[S_HAND_Y]) / 0.5,
        (tx - s[S_BALL_X]) / 0.5,
        (ty - s[S_BALL_Y]) / 0.5,
        s[S_BALL_R] / 0.04,
        s[S_BALL_M] / 0.3,
        tx / 0.5,
        ty / 0.5,
    ]
}

/// Uniformly random torques inside the bounds, seeded by the scenario's seed.
pub struct RandomAgent {
    rng: ChaCha8Rng,
}

impl Default for RandomAgent {
    fn default() -> Self {
        RandomAgent {
            rng: ChaCha8Rng::seed_from_u64(0),
        }
    }
}

impl Agent for RandomAgent {
    fn reset(&mut self, scenario: &Scenario, _obs: &Observation) {
        self.rng = ChaCha8Rng::seed_from_u64(scenario.seed ^ 0x7261_6e64_6f6d);
    }

    fn act(&mut self, _obs: &Observation, _expect: &Expectations) -> Vec<f32> {
        vec![
            self.rng.random_range(-TORQUE_MAX[0]..=TORQUE_MAX[0]),
            self.rng.random_range(-TORQUE_MAX[1]..=TORQUE_MAX[1]),
        ]
    }
}

/// One dense layer: `out = w · in + b`, `w` row-major `[out][in]`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Layer {
    /// Weights, one row per output.
    pub w: Vec<Vec<f32>>,
    /// Biases.
    pub b: Vec<f32>,
}

/// The distilled MLP's weights and how they were made.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct MlpWeights {
    /// Number of input features ([`N_FEATURES`]).
    pub inputs: usize,
    /// Dense layers; ReLU between them, tanh × torque bound after the last.
    pub layers: Vec<Layer>,
    /// Free-form training record (iterations, data size, losses, command).
    #[serde(default)]
    pub meta: serde_json::Value,
}

/// Default location of the shipped weights, relative to the repository root.
pub const DEFAULT_POLICY_PATH: &str = "models/pusher/policy.json";

impl MlpWeights {
    /// Where the default weights are looked up: `$ALPACA_PUSHER_POLICY`, else
    /// `models/pusher/policy.json` under the current directory, else under the crate root.
    pub fn default_path() -> PathBuf {
        if let Ok(p) = std::env::var("ALPACA_PUSHER_POLICY") {
            return PathBuf::from(p);
        }
        let local = PathBuf::from(DEFAULT_POLICY_PATH);
        if local.exists() {
            return local;
        }
        Path::new(env!("CARGO_MANIFEST_DIR")).join(DEFAULT_POLICY_PATH)
    }

    /// Loads the default weights.
    pub fn load_default() -> Result<Self, AppError> {
        Self::load(&Self::default_path())
    }

    /// Loads and checks weights from a JSON file.
    pub fn load(path: &Path) -> Result<Self, AppError> {
        let text = std::fs::read_to_string(path).map_err(|e| {
            AppError::Model(format!(
                "cannot read {}: {e} (run `alpaca train-agent --app pusher`)",
                path.display()
            ))
        })?;
        let w: MlpWeights = serde_json::from_str(&text)
            .map_err(|e| AppError::Model(format!("{}: {e}", path.display())))?;
        w.check()
            .map_err(|m| AppError::Model(format!("{}: {m}", path.display())))?;
        Ok(w)
    }

    fn check(&self) -> Result<(), String> {
        if self.inputs != N_FEATURES {
            return Err(format!(
                "expects {} inputs, the policy computes {N_FEATURES}",
                self.inputs
            ));
        }
        let mut n = self.inputs;
        for (i, l) in self.layers.iter().enumerate() {
            if l.w.len() != l.b.len() || l.w.iter().any(|r| r.len() != n) {
                return Err(format!("layer {i} has inconsistent shapes"));
            }
            if l.w.iter().flatten().chain(&l.b).any(|x| !x.is_finite()) {
                return Err(format!("layer {i} has non-finite weights"));
            }
            n = l.b.len();
        }
        if n != 2 {
            return Err(format!("the last layer has {n} outputs, expected 2"));
        }
        Ok(())
    }

    /// Torques for one state and task (no allocation besides two small buffers).
    pub fn act(&self, state: &[f32], task: &[f32], buf: &mut (Vec<f32>, Vec<f32>)) -> [f32; 2] {
        let (a, b) = buf;
        a.clear();
        a.extend_from_slice(&features(state, task));
        let last = self.layers.len().saturating_sub(1);
        for (i, l) in self.layers.iter().enumerate() {
            b.clear();
            for (row, bias) in l.w.iter().zip(&l.b) {
                let mut z = *bias;
                for (w, x) in row.iter().zip(a.iter()) {
                    z += w * x;
                }
                b.push(if i < last { z.max(0.0) } else { z });
            }
            std::mem::swap(a, b);
        }
        [a[0].tanh() * TORQUE_MAX[0], a[1].tanh() * TORQUE_MAX[1]]
    }
}

/// The trained MLP as a per-step [`Agent`] (deterministic, pure Rust).
pub struct MlpAgent {
    w: Arc<MlpWeights>,
    buf: (Vec<f32>, Vec<f32>),
}

impl MlpAgent {
    /// An agent over shared weights.
    pub fn new(w: Arc<MlpWeights>) -> Self {
        MlpAgent {
            w,
            buf: (Vec::with_capacity(256), Vec::with_capacity(256)),
        }
    }
}

impl Agent for MlpAgent {
    fn act(&mut self, obs: &Observation, _expect: &Expectations) -> Vec<f32> {
        // The Pusher has no speed or strategy expectation channel in its policy input;
        // expectations are ignored (documented in the report note).
        self.w.act(&obs.state, &obs.task, &mut self.buf).to_vec()
    }
}

/// Tensor features `[N, 19]` from states `[N, 12]` and tasks `[N, 2]`.
pub fn features_tensor(states: &tch::Tensor, tasks: &tch::Tensor) -> tch::Tensor {
    let c = |i: i64| states.narrow(1, i, 1);
    let tx = tasks.narrow(1, 0, 1);
    let ty = tasks.narrow(1, 1, 1);
    let bx = c(S_BALL_X as i64);
    let by = c(S_BALL_Y as i64);
    let hx = c(S_HAND_X as i64);
    let hy = c(S_HAND_Y as i64);
    tch::Tensor::cat(
        &[
            c(S_Q1 as i64).sin(),
            c(S_Q1 as i64).cos(),
            c(S_Q2 as i64) / 2.8,
            c(S_DQ1 as i64) / 10.0,
            c(S_DQ2 as i64) / 10.0,
            &bx / 0.5,
            &by / 0.5,
            c(S_BALL_VX as i64),
            c(S_BALL_VY as i64),
            &hx / 0.5,
            &hy / 0.5,
            (&bx - &hx) / 0.5,
            (&by - &hy) / 0.5,
            (&tx - &bx) / 0.5,
            (&ty - &by) / 0.5,
            c(S_BALL_R as i64) / 0.04,
            c(S_BALL_M as i64) / 0.3,
            &tx / 0.5,
            &ty / 0.5,
        ],
        1,
    )
}

/// The MLP on tensors: `act_batch([N,12], [N,2]) -> [N,2]` on the inputs' device.
pub struct TchPolicy {
    layers: Vec<(tch::Tensor, tch::Tensor)>,
}

impl TchPolicy {
    /// Builds the tensors from the weights (on the CPU; moved to the inputs' device on use).
    pub fn new(w: &MlpWeights) -> Self {
        let layers = w
            .layers
            .iter()
            .map(|l| {
                let rows = l.w.len() as i64;
                let cols = l.w.first().map_or(0, Vec::len) as i64;
                let flat: Vec<f32> = l.w.iter().flatten().copied().collect();
                (
                    tch::Tensor::from_slice(&flat).reshape([rows, cols]),
                    tch::Tensor::from_slice(&l.b),
                )
            })
            .collect();
        TchPolicy { layers }
    }
}

impl BatchPolicy for TchPolicy {
    fn act_batch(&self, states: &tch::Tensor, tasks: &tch::Tensor) -> tch::Tensor {
        tch::no_grad(|| {
            let dev = states.device();
            let mut x = features_tensor(
                &states.to_kind(tch::Kind::Float),
                &tasks.to_kind(tch::Kind::Float),
            );
            let last = self.layers.len().saturating_sub(1);
            for (i, (w, b)) in self.layers.iter().enumerate() {
                x = x.matmul(&w.to_device(dev).transpose(0, 1)) + b.to_device(dev);
                if i < last {
                    x = x.relu();
                }
            }
            let bound = tch::Tensor::from_slice(&TORQUE_MAX).to_device(dev);
            x.tanh() * bound
        })
    }
}

/// The MPC expert as an [`Agent`] (plans in a cloned copy of the real simulator
/// that it keeps in sync by replaying the episode's actions; see [`super::expert`]).
#[derive(Default)]
pub struct ExpertAgent {
    shadow: Option<PusherSim>,
    planner: super::expert::Planner,
}

impl Agent for ExpertAgent {
    fn reset(&mut self, scenario: &Scenario, _obs: &Observation) {
        let mut sim = PusherSim::new();
        self.shadow = crate::app::Simulator::reset(&mut sim, scenario)
            .ok()
            .map(|_| sim);
    }

    fn act(&mut self, obs: &Observation, _expect: &Expectations) -> Vec<f32> {
        let Some(shadow) = self.shadow.as_mut() else {
            return vec![0.0, 0.0];
        };
        let a = self.planner.plan(shadow);
        let mut ev = Vec::new();
        shadow.step_into(&a, &mut ev);
        let _ = obs;
        a.to_vec()
    }
}
