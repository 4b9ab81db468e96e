//! Pusher policies: [`RandomAgent`] (uniform torques), [`ExpertAgent`] (the MPC
//! expert of [`super::expert`], slow, used for training and comparisons) and the
//! distilled MLP ([`MlpWeights`]; [`MlpAgent`] runs it in plain Rust per step,
//! [`TchPolicy`] runs it on batches of tensors for world-model forecasting).
//!
//! The MLP sees 30 normalised features computed from the 12-D state and the 2-D
//! task ([`features`]) and has two ReLU hidden layers. Its output is one score per
//! controller primitive of the expert ([`super::expert::CANDIDATES`]), trained to
//! predict minus that primitive's MPC rollout cost; the policy applies the arg-max
//! primitive's control law (inverse kinematics + speed-capped PD, bounded torques).
//! So the network distils the *planning* (the MPC's evaluation of each primitive
//! from here) while the primitives' feedback laws are shared with the expert.
//! The result is a deterministic feed-forward map from state and task to torques
//! that needs no simulator or rollouts. **Status:** it reaches about a third of the
//! expert's success (see the report note); regressing torques, joint set-points or
//! hand points, or classifying the expert's choice, were tried first and did worse
//! (held-out success 15–25%). Weights are JSON (`models/pusher/policy.json`), written by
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
pub const N_FEATURES: usize = 30;

/// Normalised policy features of one state and task: the raw state (angles as
/// sin/cos), relative positions, the ball→target direction, the hand's position in
/// that direction's frame, and the joint errors to the inverse-kinematics solutions
/// (both elbow signs) that put the hand behind the ball. All are deterministic
/// functions of the 12-D state and 2-D task.
pub fn features(s: &[f32], task: &[f32]) -> [f32; N_FEATURES] {
    use super::geometry::{HAND_RADIUS, inverse_kinematics, wrap_angle};
    use std::f32::consts::PI;
    let (tx, ty) = (
        task.first().copied().unwrap_or(0.0),
        task.get(1).copied().unwrap_or(0.0),
    );
    let (bx, by) = (s[S_BALL_X], s[S_BALL_Y]);
    let (hx, hy) = (s[S_HAND_X], s[S_HAND_Y]);
    let (dx, dy) = (tx - bx, ty - by);
    let n = dx.hypot(dy).max(1e-6);
    let (ux, uy) = (dx / n, dy / n);
    let (rx, ry) = (hx - bx, hy - by);
    let along = rx * ux + ry * uy;
    let side = -rx * uy + ry * ux;
    let behind = s[S_BALL_R] + HAND_RADIUS + 0.02;
    let pb = [bx - ux * behind, by - uy * behind];
    let (a1, a2) = inverse_kinematics(pb, 1.0);
    let (b1, b2) = inverse_kinematics(pb, -1.0);
    [
        s[S_Q1].sin(),
        s[S_Q1].cos(),
        s[S_Q2] / 2.8,
        s[S_DQ1] / 10.0,
        s[S_DQ2] / 10.0,
        bx / 0.5,
        by / 0.5,
        s[S_BALL_VX],
        s[S_BALL_VY],
        hx / 0.5,
        hy / 0.5,
        (bx - hx) / 0.5,
        (by - hy) / 0.5,
        dx / 0.5,
        dy / 0.5,
        s[S_BALL_R] / 0.04,
        s[S_BALL_M] / 0.3,
        tx / 0.5,
        ty / 0.5,
        ux,
        uy,
        (along / 0.1).clamp(-6.0, 6.0),
        (side / 0.1).clamp(-6.0, 6.0),
        bx.hypot(by) / 0.5,
        n / 0.5,
        wrap_angle(a1 - s[S_Q1]) / PI,
        (a2 - s[S_Q2]) / PI,
        wrap_angle(b1 - s[S_Q1]) / PI,
        (b2 - s[S_Q2]) / PI,
        (s[S_Q2] + s[S_Q1]).sin(),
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
    /// Dense layers; ReLU between them; the last gives one logit per controller primitive.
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
        let k = super::expert::CANDIDATES.len();
        if n != k {
            return Err(format!(
                "the last layer has {n} outputs, expected one per controller primitive ({k})"
            ));
        }
        Ok(())
    }

    /// Index of the controller primitive the network picks for one state and task.
    pub fn choose(&self, state: &[f32], task: &[f32], buf: &mut (Vec<f32>, Vec<f32>)) -> usize {
        self.choose_features(&features(state, task), buf)
    }

    /// Index of the primitive the network picks for precomputed [`features`].
    pub fn choose_features(&self, f: &[f32], buf: &mut (Vec<f32>, Vec<f32>)) -> usize {
        let (a, b) = buf;
        a.clear();
        a.extend_from_slice(f);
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
        argmax(a)
    }

    /// Torques for one state and task: the chosen primitive's control law
    /// (no allocation besides two reused buffers).
    pub fn act(&self, state: &[f32], task: &[f32], buf: &mut (Vec<f32>, Vec<f32>)) -> [f32; 2] {
        let k = self.choose(state, task, buf);
        let target = [
            task.first().copied().unwrap_or(0.0),
            task.get(1).copied().unwrap_or(0.0),
        ];
        super::expert::control(state, target, &super::expert::CANDIDATES[k])
    }
}

/// Index of the largest value (the first on ties; 0 when empty or all NaN).
pub fn argmax(v: &[f32]) -> usize {
    let mut best = 0;
    for (i, x) in v.iter().enumerate() {
        if *x > v[best] {
            best = i;
        }
    }
    best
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

/// Tensor features `[N, N_FEATURES]` from states `[N, 12]` and tasks `[N, 2]`,
/// computed row by row with [`features`] on the CPU (exact parity with the
/// per-step agent; the cost is negligible next to a world-model step), returned on
/// the inputs' device.
pub fn features_tensor(states: &tch::Tensor, tasks: &tch::Tensor) -> tch::Tensor {
    let dev = states.device();
    let n = states.size().first().copied().unwrap_or(0);
    let s = states
        .to_device(tch::Device::Cpu)
        .to_kind(tch::Kind::Float)
        .contiguous();
    let t = tasks
        .to_device(tch::Device::Cpu)
        .to_kind(tch::Kind::Float)
        .contiguous();
    let sv = Vec::<f32>::try_from(s.flatten(0, -1)).unwrap_or_default();
    let tv = Vec::<f32>::try_from(t.flatten(0, -1)).unwrap_or_default();
    let (sd, td) = (STATE_DIM, 2usize);
    let mut out = Vec::with_capacity(n as usize * N_FEATURES);
    for i in 0..n as usize {
        match (sv.get(i * sd..(i + 1) * sd), tv.get(i * td..(i + 1) * td)) {
            (Some(st), Some(tk)) => out.extend_from_slice(&features(st, tk)),
            _ => out.extend_from_slice(&[0.0; N_FEATURES]),
        }
    }
    tch::Tensor::from_slice(&out)
        .reshape([n, N_FEATURES as i64])
        .to_device(dev)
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
            // Output head on the CPU, exactly as the per-step agent: the arg-max
            // primitive's control law.
            let n = x.size().first().copied().unwrap_or(0);
            let k = x.size().get(1).copied().unwrap_or(0) as usize;
            let raw =
                Vec::<f32>::try_from(x.to_device(tch::Device::Cpu).contiguous().flatten(0, -1))
                    .unwrap_or_default();
            let sv = Vec::<f32>::try_from(
                states
                    .to_device(tch::Device::Cpu)
                    .to_kind(tch::Kind::Float)
                    .contiguous()
                    .flatten(0, -1),
            )
            .unwrap_or_default();
            let tv = Vec::<f32>::try_from(
                tasks
                    .to_device(tch::Device::Cpu)
                    .to_kind(tch::Kind::Float)
                    .contiguous()
                    .flatten(0, -1),
            )
            .unwrap_or_default();
            let mut out = Vec::with_capacity(2 * n as usize);
            for i in 0..n as usize {
                match (
                    sv.get(i * STATE_DIM..(i + 1) * STATE_DIM),
                    tv.get(2 * i..2 * i + 2),
                    raw.get(k * i..k * (i + 1)),
                ) {
                    (Some(st), Some(tk), Some(o)) => {
                        let c = &super::expert::CANDIDATES
                            [argmax(o).min(super::expert::CANDIDATES.len() - 1)];
                        out.extend_from_slice(&super::expert::control(st, [tk[0], tk[1]], c))
                    }
                    _ => out.extend_from_slice(&[0.0, 0.0]),
                }
            }
            tch::Tensor::from_slice(&out).reshape([n, 2]).to_device(dev)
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

/// One of the expert's controller primitives applied at every step, without
/// planning (`--policy primitive:<k>`): a baseline showing what the planning adds.
pub struct PrimitiveAgent(pub usize);

impl Agent for PrimitiveAgent {
    fn act(&mut self, obs: &Observation, _expect: &Expectations) -> Vec<f32> {
        let target = [
            obs.task.first().copied().unwrap_or(0.0),
            obs.task.get(1).copied().unwrap_or(0.0),
        ];
        let c = &super::expert::CANDIDATES[self.0.min(super::expert::CANDIDATES.len() - 1)];
        super::expert::control(&obs.state, target, c).to_vec()
    }
}
