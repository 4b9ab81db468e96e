//! Pusher policies: [`RandomAgent`] (uniform torques), [`ExpertAgent`] (the MPC
//! expert of [`super::expert`], slow, used for training and comparisons) and the
//! distilled MLP ([`MlpWeights`]; [`MlpAgent`] runs it in plain Rust per step,
//! [`TchPolicy`] runs the same weights on batches of tensors for world-model
//! forecasting; a test checks that both give the same logits).
//!
//! The MLP sees [`N_FEATURES`] normalised features computed from the 12-D state and
//! the 2-D task ([`features`]: the state and task, and what each controller
//! primitive would do now and over a 0.5 s kinematic [`preview`]) and has two ReLU
//! hidden layers. Its output is one logit per controller primitive of the expert
//! ([`super::expert::CANDIDATES`], 11: three push directions × push/strike depth
//! and two sweeps in joint space, three Cartesian pushes), trained (see `train.rs`) on the MPC's rollout cost of every
//! primitive: cost-sensitive (expected regret under the softmax) plus cross-entropy
//! to soft targets `softmax(−(cost − min cost)/τ)`. The network works in a
//! canonical frame: the pen, arm and controllers are symmetric under the square's
//! 8 rotations/reflections about the shoulder ([`Symmetry`]), so every state is
//! mapped to the eighth with the ball at a bearing in [0°, 45°] and the pick is
//! mapped back (a reflection swaps mirrored primitives); the network only has to
//! learn one eighth of the state space (a test checks the equivariance). The policy
//! applies the arg-max primitive's control law (inverse kinematics + speed-capped
//! PD, bounded torques), so the network distils the *planning* (the MPC's
//! evaluation of each primitive from here) while the feedback laws are shared with
//! the expert. The result is a deterministic feed-forward map from state and task
//! to torques that needs no simulator or rollouts; the per-step forward is plain
//! Rust over flat row-major weights on stack buffers (no heap allocation).
//!
//! **Commitment.** The agent keeps one piece of state, an [`OptionState`]
//! ([`super::options`]): the network is only consulted at *decision points* —
//! when the primitive it picked last has ended by the [`Commitment`] rule stored
//! with the weights (held for at most `hold` steps; ended early when the hand
//! touches or lets go of the ball, or the ball's velocity jumps) — and the held
//! primitive's control law runs in between ([`MlpWeights::act_committed`]). The
//! training (`train.rs`) labels exactly those decision states. [`MlpAgent`] (one
//! episode) and [`TchPolicy`] (a batch of forecast samples, one [`OptionState`]
//! per row, rebuilt from the observed history by [`BatchPolicy::begin`]) run the
//! same step, so they give identical actions on the same states (tested).
//! The shipped weights' rule is "decide every step" (the memoryless policy they
//! were trained as); a committed rule did not beat it yet (`train.rs`).
//!
//! **Status (measured, release build, shared 2-core machine):** `alpaca simulate
//! --app pusher --policy agent --episodes 1000 --seed 2026 --summary --no-output`
//! gives **70.1%** success (timeout 25.6%, out of reach 4.3%; contact patterns push
//! 56.7%, tap 27.3%, wall bounce 13.9%, no contact 2.1%); seed 7: 69.3%. That is up
//! from 45.7% with the 10-step expert and 8 primitives (67.2% with the 20-step
//! expert and 8), but still below the expert (98.5% on 200 episodes of seed 2026)
//! and the 80–95% target: on states it has not trained on, about one pick in six
//! has a regret above 0.15 (see `train.rs`), mostly the timing of strikes the
//! expert gets from exact rollouts. `scripts/bench_pusher.sh 100`: 8.8 ms
//! per 200-step agent episode on one core (random actions 3.5 ms,
//! 4.35× the PyBullet baseline in the same run). Weights are JSON
//! (`models/pusher/policy.json`, 256 × 256 hidden units; an optional
//! `commitment` rule, absent = decide every step), written by
//! `alpaca train-agent --app pusher`.
//! [`expectation_bias`] is the hook for [`Expectations`] (`min_speed`): logit
//! offsets added at each decision point ([`MlpWeights::choose_with_bias`], the one
//! place where an option is chosen). [`strategy_bias`] adds the maintain-strategy
//! expectation there: each primitive's end state after a [`preview_state`] is
//! scored with `Expectations::strategy_score` and `weight ×` [`STRATEGY_LOGIT`]
//! `× score` joins its logit (per-step [`MlpAgent`] only; the batched
//! [`TchPolicy`] of world-model forecasts applies `min_speed` only).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::geometry::TORQUE_MAX;
use super::options::{Commitment, OptionState};
use super::*;
use crate::app::{Agent, BatchPolicy, Expectations, Observation};
use crate::traj::Scenario;

/// Number of state/task features (the first block of [`features`]).
pub const N_BASE_FEATURES: usize = 30;
/// Features per controller primitive (its torques now, its desired hand point, and
/// a kinematic preview of where it takes the hand: see [`preview`]).
pub const PER_PRIMITIVE: usize = 4 + N_PREVIEW;
/// Features of a primitive's kinematic preview ([`preview`]).
pub const N_PREVIEW: usize = 6;
/// Steps of a [`preview`] (each [`PREVIEW_DT`] long: 0.5 s in all).
pub const PREVIEW_STEPS: usize = 5;
/// Length of one [`preview`] step (s): two control steps.
pub const PREVIEW_DT: f32 = 0.1;
/// Number of controller primitives (network outputs).
pub const N_PRIMITIVES: usize = 11;
/// Number of MLP input features.
pub const N_FEATURES: usize = N_BASE_FEATURES + PER_PRIMITIVE * N_PRIMITIVES;
/// Widest layer the per-step forward supports (checked on load).
pub const MAX_WIDTH: usize = 512;

/// Normalised policy features of one state and task. First block (30): the raw
/// state (angles as sin/cos), relative positions, the ball→target direction, the
/// hand's position in that direction's frame, and the joint errors to the
/// inverse-kinematics solutions (both elbow signs) that put the hand behind the
/// ball. Second block ([`PER_PRIMITIVE`] per controller primitive of
/// [`super::expert::CANDIDATES`]): the torques that primitive would apply now (over
/// the bounds), its desired hand point relative to the hand (over 10 cm, clamped to
/// ±6) and its [`preview`], so the network sees what each of its choices would do.
/// Everything is computed in the canonical frame of [`Symmetry`] (the primitive
/// blocks indexed in that frame), so symmetric states get identical features. All
/// are deterministic functions of the 12-D state and 2-D task.
pub fn features(s: &[f32], task: &[f32]) -> [f32; N_FEATURES] {
    let sym = Symmetry::canonical_for(s);
    let (cs, ct) = (sym.state(s), sym.task(task));
    canonical_features(&cs, ct)
}

/// [`features`] of a state and task already in the canonical frame of [`Symmetry`].
fn canonical_features(s: &[f32; STATE_DIM], task: [f32; 2]) -> [f32; N_FEATURES] {
    use super::geometry::{HAND_RADIUS, inverse_kinematics, wrap_angle};
    use std::f32::consts::PI;
    let (tx, ty) = (task[0], task[1]);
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
    let base = [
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
    ];
    let mut f = [0.0f32; N_FEATURES];
    f[..N_BASE_FEATURES].copy_from_slice(&base);
    let target = [tx, ty];
    for (k, c) in super::expert::CANDIDATES
        .iter()
        .take(N_PRIMITIVES)
        .enumerate()
    {
        let (p, tau, w0) = if c.speed > 0.0 {
            // Cartesian push: where its commanded hand velocity leads in 0.1 s.
            let v = super::expert::cartesian_velocity(s, target, c);
            let w = super::expert::cartesian_joint_speeds(s, v);
            let tau = super::expert::track_joint_speeds(s, w);
            ([hx + 0.1 * v[0], hy + 0.1 * v[1]], tau, w)
        } else {
            let p = super::expert::desired_point(s, target, c);
            let sp = super::expert::setpoint_towards(s, p, c);
            (
                p,
                super::expert::pd(s, sp),
                super::expert::target_speeds(s, sp),
            )
        };
        let o = N_BASE_FEATURES + PER_PRIMITIVE * k;
        f[o] = tau[0] / TORQUE_MAX[0];
        f[o + 1] = tau[1] / TORQUE_MAX[1];
        f[o + 2] = ((p[0] - hx) / 0.1).clamp(-6.0, 6.0);
        f[o + 3] = ((p[1] - hy) / 0.1).clamp(-6.0, 6.0);
        f[o + 4..o + 4 + N_PREVIEW].copy_from_slice(&preview(s, target, c, w0));
    }
    f
}

/// A cheap kinematic preview of one controller primitive, [`PREVIEW_STEPS`] steps
/// of [`PREVIEW_DT`] (0.5 s, the expert's planning horizon) ahead: the joints are
/// assumed to move at the speeds the PD law steers to
/// ([`super::expert::target_speeds`]; no inertia, no torque limit) and the ball to
/// stay put. Features: the hand's end point relative to the ball (over 10 cm,
/// clamped to ±6), the closest hand–ball gap (over 5 cm, clamped to [−2, 6]), and at
/// the first step the hand reaches the ball: a flag, how well the hand→ball
/// direction points at the target (cosine), and when (fraction of the preview).
/// It gives the network a notion of each primitive's near future that the present
/// torques cannot; the simulator is not consulted. `first` is the candidate's
/// commanded joint speeds in `s0` ([`super::expert::commanded_joint_speeds`]),
/// which the caller has computed.
pub fn preview(
    s0: &[f32],
    target: [f32; 2],
    c: &super::expert::Candidate,
    first: [f32; 2],
) -> [f32; N_PREVIEW] {
    use super::geometry::{ELBOW_LIMIT, HAND_RADIUS, forward_kinematics, wrap_angle};
    let mut s = [0.0f32; STATE_DIM];
    let n = s0.len().min(STATE_DIM);
    s[..n].copy_from_slice(&s0[..n]);
    let (bx, by) = (s[S_BALL_X], s[S_BALL_Y]);
    let contact = s[S_BALL_R] + HAND_RADIUS;
    let (dx, dy) = (target[0] - bx, target[1] - by);
    let dn = dx.hypot(dy).max(1e-6);
    let (ux, uy) = (dx / dn, dy / dn);
    let mut min_gap = f32::INFINITY;
    let mut hit: Option<(f32, usize)> = None;
    for step in 0..PREVIEW_STEPS {
        let w = if step == 0 {
            first
        } else {
            super::expert::commanded_joint_speeds(&s, target, c)
        };
        s[S_Q1] = wrap_angle(s[S_Q1] + w[0] * PREVIEW_DT);
        s[S_Q2] = (s[S_Q2] + w[1] * PREVIEW_DT).clamp(-ELBOW_LIMIT, ELBOW_LIMIT);
        s[S_DQ1] = w[0];
        s[S_DQ2] = w[1];
        let (_, h) = forward_kinematics(s[S_Q1], s[S_Q2]);
        s[S_HAND_X] = h[0];
        s[S_HAND_Y] = h[1];
        let (rx, ry) = (bx - h[0], by - h[1]);
        let d = rx.hypot(ry);
        min_gap = min_gap.min(d - contact);
        if hit.is_none() && d < contact {
            let dd = d.max(1e-6);
            hit = Some(((rx * ux + ry * uy) / dd, step));
        }
    }
    let (hx, hy) = (s[S_HAND_X], s[S_HAND_Y]);
    let (flag, align, when) = match hit {
        Some((a, t)) => (1.0, a, t as f32 / PREVIEW_STEPS as f32),
        None => (0.0, 0.0, 1.0),
    };
    [
        ((hx - bx) / 0.1).clamp(-6.0, 6.0),
        ((hy - by) / 0.1).clamp(-6.0, 6.0),
        (min_gap / 0.05).clamp(-2.0, 6.0),
        flag,
        align,
        when,
    ]
}

/// The state at the end of a primitive's 0.5 s kinematic preview (the joint
/// motion of [`preview`]), with a crude contact model the preview lacks: at the
/// first step the hand reaches the ball, the ball takes the hand's velocity
/// component along the hand→ball direction and then rolls freely (no friction,
/// no walls) for the rest of the preview. What [`strategy_bias`] scores: the
/// hand–ball distance, ball motion and momentum change the Pusher's strategy
/// categories read. A simplification: no dynamics, no second contact.
pub fn preview_state(
    s0: &[f32],
    target: [f32; 2],
    c: &super::expert::Candidate,
) -> [f32; STATE_DIM] {
    use super::geometry::{ELBOW_LIMIT, HAND_RADIUS, forward_kinematics, wrap_angle};
    let mut s = [0.0f32; STATE_DIM];
    let n = s0.len().min(STATE_DIM);
    s[..n].copy_from_slice(&s0[..n]);
    let contact = s[S_BALL_R] + HAND_RADIUS;
    let mut hit = false;
    for _ in 0..PREVIEW_STEPS {
        let w = super::expert::commanded_joint_speeds(&s, target, c);
        let (h0x, h0y) = (s[S_HAND_X], s[S_HAND_Y]);
        s[S_Q1] = wrap_angle(s[S_Q1] + w[0] * PREVIEW_DT);
        s[S_Q2] = (s[S_Q2] + w[1] * PREVIEW_DT).clamp(-ELBOW_LIMIT, ELBOW_LIMIT);
        s[S_DQ1] = w[0];
        s[S_DQ2] = w[1];
        let (_, h) = forward_kinematics(s[S_Q1], s[S_Q2]);
        s[S_HAND_X] = h[0];
        s[S_HAND_Y] = h[1];
        s[S_BALL_X] += s[S_BALL_VX] * PREVIEW_DT;
        s[S_BALL_Y] += s[S_BALL_VY] * PREVIEW_DT;
        let (rx, ry) = (s[S_BALL_X] - h[0], s[S_BALL_Y] - h[1]);
        let d = rx.hypot(ry);
        if !hit && d < contact {
            hit = true;
            let (nx, ny) = (rx / d.max(1e-6), ry / d.max(1e-6));
            let (vx, vy) = ((h[0] - h0x) / PREVIEW_DT, (h[1] - h0y) / PREVIEW_DT);
            let along = (vx * nx + vy * ny).max(0.0);
            s[S_BALL_VX] = along * nx;
            s[S_BALL_VY] = along * ny;
        }
    }
    s
}

/// Logits per unit of `weight` × strategy score (scores are in [−1, 1]).
pub const STRATEGY_LOGIT: f32 = 2.0;

/// Logit offsets expressing the maintain-strategy expectation: with
/// `expect.strategy_score` set, primitive `k` gains `weight` (default 1) ×
/// [`STRATEGY_LOGIT`] × the score of its [`preview_state`]; without it, zeros.
pub fn strategy_bias(state: &[f32], task: &[f32], expect: &Expectations) -> [f32; N_PRIMITIVES] {
    let mut bias = [0.0f32; N_PRIMITIVES];
    let Some(f) = &expect.strategy_score else {
        return bias;
    };
    let w = expect.weight.filter(|w| w.is_finite()).unwrap_or(1.0);
    let target = [
        task.first().copied().unwrap_or(0.0),
        task.get(1).copied().unwrap_or(0.0),
    ];
    for (b, c) in bias.iter_mut().zip(super::expert::CANDIDATES.iter()) {
        let v = f(&preview_state(state, target, c));
        if v.is_finite() {
            *b = w * STRATEGY_LOGIT * v;
        }
    }
    bias
}

/// A symmetry of the square pen about the shoulder (the dihedral group of the
/// square: a rotation by `k`·90°, then optionally the reflection `y → −y`). The
/// whole problem (walls, arm, controllers) is invariant under it, so the policy
/// maps every state into one canonical eighth of the pen (ball bearing in
/// [0°, 45°]) before its network sees it, and maps the chosen primitive back
/// (a reflection swaps the primitives with opposite angle or sweep direction):
/// the network only has to learn an eighth of the state space.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Symmetry {
    /// Quarter turns (0–3) the frame is rotated by (clockwise, to bring the ball near +x).
    pub k: u8,
    /// Whether `y` is negated after the rotation.
    pub reflect: bool,
}

impl Symmetry {
    /// The symmetry that puts the ball of state `s` at a bearing in [0, π/4].
    pub fn canonical_for(s: &[f32]) -> Self {
        use std::f32::consts::FRAC_PI_2;
        let (x, y) = (s[S_BALL_X], s[S_BALL_Y]);
        let th = y.atan2(x);
        let k = ((th / FRAC_PI_2).round() as i32).rem_euclid(4) as u8;
        let p = rotate([x, y], k);
        Symmetry {
            k,
            reflect: p[1] < 0.0,
        }
    }

    /// A point (or vector) in the canonical frame.
    pub fn point(&self, p: [f32; 2]) -> [f32; 2] {
        let q = rotate(p, self.k);
        if self.reflect { [q[0], -q[1]] } else { q }
    }

    /// The 12-D state in the canonical frame.
    pub fn state(&self, s: &[f32]) -> [f32; STATE_DIM] {
        use super::geometry::wrap_angle;
        let mut o = [0.0f32; STATE_DIM];
        let n = s.len().min(STATE_DIM);
        o[..n].copy_from_slice(&s[..n]);
        let q1 = wrap_angle(o[S_Q1] - f32::from(self.k) * std::f32::consts::FRAC_PI_2);
        let b = self.point([o[S_BALL_X], o[S_BALL_Y]]);
        let v = self.point([o[S_BALL_VX], o[S_BALL_VY]]);
        let h = self.point([o[S_HAND_X], o[S_HAND_Y]]);
        let m = if self.reflect { -1.0 } else { 1.0 };
        o[S_Q1] = m * q1;
        o[S_Q2] *= m;
        o[S_DQ1] *= m;
        o[S_DQ2] *= m;
        [o[S_BALL_X], o[S_BALL_Y]] = b;
        [o[S_BALL_VX], o[S_BALL_VY]] = v;
        [o[S_HAND_X], o[S_HAND_Y]] = h;
        o
    }

    /// The task (target position) in the canonical frame.
    pub fn task(&self, task: &[f32]) -> [f32; 2] {
        self.point([
            task.first().copied().unwrap_or(0.0),
            task.get(1).copied().unwrap_or(0.0),
        ])
    }

    /// The original-frame index of the primitive that is primitive `j` in the
    /// canonical frame (a reflection swaps opposite angles and sweep directions).
    pub fn primitive(&self, j: usize) -> usize {
        if self.reflect {
            MIRROR.get(j).copied().unwrap_or(j)
        } else {
            j
        }
    }

    /// Canonical-frame logits (as the network gives them) indexed like
    /// [`super::expert::CANDIDATES`] in the original frame.
    pub fn original_logits(&self, z: &[f32; N_PRIMITIVES]) -> [f32; N_PRIMITIVES] {
        let mut o = *z;
        for (j, v) in z.iter().enumerate() {
            if let Some(x) = o.get_mut(self.primitive(j)) {
                *x = *v;
            }
        }
        o
    }
}

/// `p` rotated clockwise by `k` quarter turns (exact: swaps and sign flips only).
fn rotate(p: [f32; 2], k: u8) -> [f32; 2] {
    match k % 4 {
        0 => p,
        1 => [p[1], -p[0]],
        2 => [-p[0], -p[1]],
        _ => [-p[1], p[0]],
    }
}

/// For every primitive, the index of its mirror image (opposite angle, opposite
/// sweep direction, opposite elbow side); itself when none is in the library.
static MIRROR: std::sync::LazyLock<Vec<usize>> = std::sync::LazyLock::new(|| {
    let c = &*super::expert::CANDIDATES;
    (0..c.len())
        .map(|i| {
            c.iter()
                .position(|d| {
                    d.sweep == -c[i].sweep
                        && d.angle == -c[i].angle
                        && d.reach_through == c[i].reach_through
                        && d.elbow == -c[i].elbow
                        && d.speed == c[i].speed
                })
                .unwrap_or(i)
        })
        .collect()
});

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
    /// When a chosen primitive is given up ([`Commitment`]; absent in old files:
    /// decide every step).
    #[serde(default)]
    pub commitment: Commitment,
    /// Free-form training record (iterations, data size, losses, command).
    #[serde(default)]
    pub meta: serde_json::Value,
    /// The layers as flat row-major arrays for the per-step forward (built on first use).
    #[serde(skip)]
    flat: std::sync::OnceLock<Vec<FlatLayer>>,
}

/// A dense layer as one contiguous row-major `[out × in]` array (cache-friendly,
/// auto-vectorised dot products).
#[derive(Clone, Debug)]
struct FlatLayer {
    w: Vec<f32>,
    b: Vec<f32>,
    n_in: usize,
}

/// Dot product with 8 independent accumulators (a fixed summation order, so it is
/// deterministic, and one the compiler turns into SIMD multiply-adds).
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for i in 0..8 {
            acc[i] += x[i] * y[i];
        }
    }
    let mut z = ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]));
    for (x, y) in ra.iter().zip(rb) {
        z += x * y;
    }
    z
}

impl FlatLayer {
    /// `out[..b.len()] = relu?(w · x + b)`.
    fn forward(&self, x: &[f32], out: &mut [f32], relu: bool) {
        for ((o, row), bias) in out
            .iter_mut()
            .zip(self.w.chunks_exact(self.n_in))
            .zip(&self.b)
        {
            let z = *bias + dot(row, x);
            *o = if relu { z.max(0.0) } else { z };
        }
    }
}

/// Default location of the shipped weights, relative to the repository root.
pub const DEFAULT_POLICY_PATH: &str = "models/pusher/policy.json";

impl MlpWeights {
    /// Where the default weights are looked up: `models/pusher/policy.json` under
    /// the current directory, else under the crate root.
    pub fn default_path() -> PathBuf {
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
        self.commitment.check()?;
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
            if n > MAX_WIDTH {
                return Err(format!("layer {i} is wider than {MAX_WIDTH}"));
            }
        }
        let k = super::expert::CANDIDATES.len();
        if n != k || k != N_PRIMITIVES {
            return Err(format!(
                "the last layer has {n} outputs, expected one per controller primitive ({k})"
            ));
        }
        Ok(())
    }

    /// Weights built from layers (as the trainer exports them).
    pub fn new(inputs: usize, layers: Vec<Layer>, meta: serde_json::Value) -> Self {
        MlpWeights {
            inputs,
            layers,
            commitment: Commitment::default(),
            meta,
            flat: std::sync::OnceLock::new(),
        }
    }

    fn flat(&self) -> &[FlatLayer] {
        self.flat.get_or_init(|| {
            let mut n_in = self.inputs;
            self.layers
                .iter()
                .map(|l| {
                    let f = FlatLayer {
                        w: l.w.iter().flatten().copied().collect(),
                        b: l.b.clone(),
                        n_in,
                    };
                    n_in = l.b.len();
                    f
                })
                .collect()
        })
    }

    /// The network's output (one logit per controller primitive) for precomputed
    /// [`features`], in plain Rust on two stack buffers (no allocation).
    pub fn logits(&self, f: &[f32]) -> [f32; N_PRIMITIVES] {
        let mut a = [0.0f32; MAX_WIDTH];
        let mut b = [0.0f32; MAX_WIDTH];
        let n0 = f.len().min(MAX_WIDTH);
        a[..n0].copy_from_slice(&f[..n0]);
        let mut width = n0;
        let layers = self.flat();
        let last = layers.len().saturating_sub(1);
        for (i, l) in layers.iter().enumerate() {
            let out = l.b.len().min(MAX_WIDTH);
            l.forward(&a[..width], &mut b[..out], i < last);
            std::mem::swap(&mut a, &mut b);
            width = out;
        }
        let mut o = [0.0f32; N_PRIMITIVES];
        let k = width.min(N_PRIMITIVES);
        o[..k].copy_from_slice(&a[..k]);
        o
    }

    /// One logit per controller primitive, indexed like
    /// [`super::expert::CANDIDATES`] (the network runs in the canonical frame of
    /// [`Symmetry`]; this maps its output back).
    pub fn primitive_logits(&self, state: &[f32], task: &[f32]) -> [f32; N_PRIMITIVES] {
        Symmetry::canonical_for(state).original_logits(&self.logits(&features(state, task)))
    }

    /// Index of the controller primitive the network picks for one state and task.
    pub fn choose(&self, state: &[f32], task: &[f32]) -> usize {
        argmax(&self.primitive_logits(state, task))
    }

    /// Index, in the canonical frame, of the primitive the network picks for
    /// precomputed [`features`].
    pub fn choose_features(&self, f: &[f32]) -> usize {
        argmax(&self.logits(f))
    }

    /// The decision point: the primitive the network picks for one state and task
    /// with `bias` added to its logits (the hook for [`Expectations`], see
    /// [`expectation_bias`]; a strategy preference would add its offsets here too).
    pub fn choose_with_bias(
        &self,
        state: &[f32],
        task: &[f32],
        bias: &[f32; N_PRIMITIVES],
    ) -> usize {
        let mut z = self.primitive_logits(state, task);
        for (z, b) in z.iter_mut().zip(bias) {
            *z += b;
        }
        argmax(&z).min(super::expert::CANDIDATES.len() - 1)
    }

    /// One step of the committed agent: updates the option memory `st` with `state`,
    /// chooses a primitive (with `bias`) only at a decision point of
    /// [`MlpWeights::commitment`], and applies the held primitive's control law
    /// (no heap allocation). What [`MlpAgent`] and [`TchPolicy`] both run.
    pub fn act_committed(
        &self,
        st: &mut OptionState,
        state: &[f32],
        task: &[f32],
        bias: &[f32; N_PRIMITIVES],
    ) -> [f32; 2] {
        self.act_committed_with(st, state, task, || *bias)
    }

    /// [`MlpWeights::act_committed`] with the bias computed only at a decision
    /// point (`bias` is not called between them).
    pub fn act_committed_with(
        &self,
        st: &mut OptionState,
        state: &[f32],
        task: &[f32],
        bias: impl FnOnce() -> [f32; N_PRIMITIVES],
    ) -> [f32; 2] {
        let k = st.step(&self.commitment, state, || {
            self.choose_with_bias(state, task, &bias())
        });
        let target = [
            task.first().copied().unwrap_or(0.0),
            task.get(1).copied().unwrap_or(0.0),
        ];
        let c = &super::expert::CANDIDATES[k.min(super::expert::CANDIDATES.len() - 1)];
        super::expert::control(state, target, c)
    }

    /// Torques for one state and task of the *memoryless* policy (a decision at
    /// this step, whatever the commitment): the chosen primitive's control law
    /// (no heap allocation).
    pub fn act(&self, state: &[f32], task: &[f32]) -> [f32; 2] {
        self.act_with_bias(state, task, &[0.0; N_PRIMITIVES])
    }

    /// Like [`MlpWeights::act`] with `bias` added to the logits before the arg-max
    /// (the hook for [`Expectations`], see [`expectation_bias`]).
    pub fn act_with_bias(
        &self,
        state: &[f32],
        task: &[f32],
        bias: &[f32; N_PRIMITIVES],
    ) -> [f32; 2] {
        let mut z = self.primitive_logits(state, task);
        for (z, b) in z.iter_mut().zip(bias) {
            *z += b;
        }
        let k = argmax(&z);
        let target = [
            task.first().copied().unwrap_or(0.0),
            task.get(1).copied().unwrap_or(0.0),
        ];
        super::expert::control(state, target, &super::expert::CANDIDATES[k])
    }
}

/// Logit offsets expressing [`Expectations`] for the Pusher: with `min_speed` set, the
/// strike primitives (which aim [`STRIKE_REACH`] or more past the ball and so send it
/// faster) gain `weight` (default 1) × ln(1 + 10·min_speed) in log-probability, the
/// gentle pushes lose as much. The maintain-strategy expectation is
/// [`strategy_bias`] (it needs the state). No expectation → all zeros (the trained
/// policy unchanged).
pub fn expectation_bias(expect: &Expectations) -> [f32; N_PRIMITIVES] {
    let mut bias = [0.0f32; N_PRIMITIVES];
    if let Some(v) = expect.min_speed.filter(|v| v.is_finite() && *v > 0.0) {
        let w = expect.weight.filter(|w| w.is_finite()).unwrap_or(1.0);
        let shift = w * (1.0 + 10.0 * v).ln();
        for (b, c) in bias.iter_mut().zip(super::expert::CANDIDATES.iter()) {
            if c.sweep == 0.0 {
                *b = if c.reach_through >= STRIKE_REACH {
                    shift
                } else {
                    -shift
                };
            }
        }
    }
    bias
}

/// Push primitives reaching this far past the ball centre (m) count as strikes.
pub const STRIKE_REACH: f32 = 0.1;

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

/// The trained MLP as a per-step [`Agent`] that commits to its picks
/// ([`MlpWeights::act_committed`]; state: one [`OptionState`], cleared on
/// `reset` and at step 0). Deterministic, pure Rust, no heap allocation inside the
/// step but the returned `Vec`.
pub struct MlpAgent {
    w: Arc<MlpWeights>,
    state: OptionState,
}

impl MlpAgent {
    /// An agent over shared weights.
    pub fn new(w: Arc<MlpWeights>) -> Self {
        MlpAgent {
            w,
            state: OptionState::default(),
        }
    }

    /// The option memory (which primitive is held, for how long).
    pub fn option_state(&self) -> &OptionState {
        &self.state
    }
}

impl Agent for MlpAgent {
    fn reset(&mut self, _scenario: &Scenario, _obs: &Observation) {
        self.state = OptionState::default();
    }

    fn act(&mut self, obs: &Observation, expect: &Expectations) -> Vec<f32> {
        if obs.t == 0 {
            self.state = OptionState::default();
        }
        let (state, task) = (&obs.state, &obs.task);
        self.w
            .act_committed_with(&mut self.state, state, task, || {
                let mut bias = expectation_bias(expect);
                if expect.strategy_score.is_some() {
                    for (b, s) in bias.iter_mut().zip(strategy_bias(state, task, expect)) {
                        *b += s;
                    }
                }
                bias
            })
            .to_vec()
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

/// The agent on batches, for world-model forecasting: `act_batch([N,12], [N,2]) ->
/// [N,2]` on the inputs' device, with one [`OptionState`] per sample (row `i` of
/// every call is sample `i`; [`BatchPolicy::begin`] clears them and replays the
/// observed history). Each row runs exactly the per-step agent's
/// [`MlpWeights::act_committed`], so a sample fed the states of an episode gives
/// that episode's actions. [`TchPolicy::logits`] runs the same network with
/// libtorch matmuls on tensors (for batched analyses).
pub struct TchPolicy {
    layers: Vec<(tch::Tensor, tch::Tensor)>,
    w: Arc<MlpWeights>,
    samples: std::sync::Mutex<Vec<OptionState>>,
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
        TchPolicy {
            layers,
            w: Arc::new(w.clone()),
            samples: std::sync::Mutex::new(Vec::new()),
        }
    }
}

impl TchPolicy {
    /// The network's logits `[N, N_PRIMITIVES]` for features `[N, N_FEATURES]`
    /// (libtorch matmuls, on the features' device).
    pub fn logits(&self, features: &tch::Tensor) -> tch::Tensor {
        tch::no_grad(|| {
            let dev = features.device();
            let mut x = features.to_kind(tch::Kind::Float);
            let last = self.layers.len().saturating_sub(1);
            for (i, (w, b)) in self.layers.iter().enumerate() {
                x = x.matmul(&w.to_device(dev).transpose(0, 1)) + b.to_device(dev);
                if i < last {
                    x = x.relu();
                }
            }
            x
        })
    }
}

impl BatchPolicy for TchPolicy {
    fn begin(&self, n: usize, history: &[Vec<f32>], task: &[f32]) {
        // Every sample starts from the same observed history: rebuild the option
        // memory the agent would have after it, once, and copy it to all samples.
        let mut st = OptionState::default();
        for s in history.iter().filter(|s| s.len() >= STATE_DIM) {
            self.w.act_committed(&mut st, s, task, &[0.0; N_PRIMITIVES]);
        }
        let mut g = match self.samples.lock() {
            Ok(g) => g,
            Err(p) => p.into_inner(),
        };
        g.clear();
        g.resize(n, st);
    }

    fn act_batch(&self, states: &tch::Tensor, tasks: &tch::Tensor) -> tch::Tensor {
        tch::no_grad(|| {
            let dev = states.device();
            let n = states.size().first().copied().unwrap_or(0).max(0) as usize;
            let cpu = |t: &tch::Tensor| {
                Vec::<f32>::try_from(
                    t.to_device(tch::Device::Cpu)
                        .to_kind(tch::Kind::Float)
                        .contiguous()
                        .flatten(0, -1),
                )
                .unwrap_or_default()
            };
            let (sv, tv) = (cpu(states), cpu(tasks));
            let mut g = match self.samples.lock() {
                Ok(g) => g,
                Err(p) => p.into_inner(),
            };
            if g.len() != n {
                // A batch of another size without `begin`: fresh samples.
                g.clear();
                g.resize(n, OptionState::default());
            }
            // Samples are independent: the per-sample steps run on the rayon pool
            // (each sample's result does not depend on the thread count).
            use rayon::prelude::*;
            let mut out = vec![0.0f32; 2 * n];
            let w = &self.w;
            g.par_iter_mut()
                .zip(out.par_chunks_mut(2))
                .enumerate()
                .with_min_len(16)
                .for_each(|(i, (st, o))| {
                    if let (Some(s), Some(k)) = (
                        sv.get(i * STATE_DIM..(i + 1) * STATE_DIM),
                        tv.get(2 * i..2 * i + 2),
                    ) {
                        // The same committed step as the per-step agent (pure-Rust
                        // forward at decision points only: identical actions).
                        o.copy_from_slice(&w.act_committed(st, s, k, &[0.0; N_PRIMITIVES]));
                    }
                });
            tch::Tensor::from_slice(&out)
                .reshape([n as i64, 2])
                .to_device(dev)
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
