//! The report's UAV agent ([`PlannerAgent`]): the recurrent [`WorldModel`] plus a
//! planner that selects actions from a discretised version of the 4-D action
//! space.
//!
//! The discrete action set is the grid aileron (5 levels) × elevator (5) ×
//! rudder (5) × throttle (3) = 375 actions. Scoring all of them every 0.2 s
//! would cost 5× the one-core budget, so the grid is searched in two stages
//! each control step:
//! 1. the 75 *coordinated* candidates ([`PlannerConfig::candidates`]: rudder =
//!    `rudder_coordination` × aileron, the coordinated-turn rudder);
//! 2. for the `rudder_refine` (5) best of them, every independent rudder level of
//!    [`PlannerConfig::rudder`] (−0.6 … 0.6) with the same aileron, elevator and
//!    throttle (up to 25 more rollouts).
//!
//! A candidate is scored by rolling the world model out for `horizon` steps from
//! the current GRU hidden state: the candidate is held for `hold` steps, then
//! the surfaces return to neutral (the bank it built persists and turns the
//! aircraft) with the same throttle. The first action of the best rollout is
//! applied (receding horizon). The world model runs in plain Rust through
//! [`FastGru`] (transposed weights, no allocation per step); the first rollout
//! step's gates are shared by all candidates (same state and hidden state, only
//! the action columns differ).
//!
//! Reward of a rollout (report: "rewards decreasing the distance between the UAV
//! and the goals, lightly penalizes battery usage, and strongly penalizes flying
//! too close to the ground"):
//! * progress: distance to the nearer goal now minus the distance of the
//!   rollout's end point extrapolated `lookahead` seconds along its velocity
//!   (the extrapolation rewards pointing the velocity at a goal);
//! * − `battery_weight` × battery used;
//! * − `ground_weight` × Σ max(0, `safe_alt` − z)² and a large penalty for a
//!   predicted crash (z < 2 m or inside a building);
//! * − a bank/stall guard (|roll| > 1 rad, airspeed < 9 m/s) that keeps the
//!   planner inside the region the world model was trained on;
//! * operator expectations ([`Expectations`], the reliability mechanism):
//!   − weight × `speed_weight` × Σ (u + u²), u = max(0, v_min + `speed_margin` −
//!   ground speed), over the predicted states when `min_speed` is set (a hinge on
//!   the predicted ground speed; the margin covers gusts and model error, the
//!   linear part keeps small shortfalls from being negligible), plus
//!   weight × `strategy_weight` × Σ score(predicted step) when a
//!   `strategy_score` callback is given. The outcome metric `min_speed` that
//!   judges the expectation is measured over the same kind of states (after the
//!   1-s launch transient, without the impact state; see `eval::flight_window`).

use std::sync::Arc;

use super::idx;
use super::pilot::airspeed;
use super::scenario::{Building, Mission};
use super::world_model::{FastGru, Gates, IN_DIM, MAX_HIDDEN, WorldModel, apply, features};
use super::{ACTION_DIM, STATE_DIM};
use crate::app::{Agent, Expectations, Observation};
use crate::traj::Scenario;

/// Index of the first action component in the world model's input.
const ACTION_OFFSET: usize = IN_DIM - ACTION_DIM;

/// Largest number of coordinated candidates refined with independent rudder.
pub const MAX_REFINE: usize = 16;

/// Planner settings.
#[derive(Clone, Debug)]
pub struct PlannerConfig {
    /// Aileron levels.
    pub aileron: Vec<f32>,
    /// Elevator levels.
    pub elevator: Vec<f32>,
    /// Throttle levels.
    pub throttle: Vec<f32>,
    /// Rudder = `rudder_coordination` × aileron.
    pub rudder_coordination: f32,
    /// Independent rudder levels tried for the best coordinated candidates.
    pub rudder: Vec<f32>,
    /// How many of the best coordinated candidates get the rudder levels
    /// (at most [`MAX_REFINE`]; 0 = coordinated rudder only).
    pub rudder_refine: usize,
    /// Rollout length (control steps).
    pub horizon: usize,
    /// Steps a candidate is held before the surfaces return to neutral.
    pub hold: usize,
    /// Extrapolation time (s) of the terminal distance.
    pub lookahead: f32,
    /// Penalty per unit of battery used (m-equivalent).
    pub battery_weight: f32,
    /// Altitude (m) below which the ground penalty grows.
    pub safe_alt: f32,
    /// Weight of the ground penalty.
    pub ground_weight: f32,
    /// Weight of the minimum-speed term.
    pub speed_weight: f32,
    /// Margin (m/s) added to the requested minimum speed in the planner's
    /// hinge (gusts and model error make the flown speed dip below the
    /// predicted one).
    pub speed_margin: f32,
    /// Weight of the strategy term.
    pub strategy_weight: f32,
}

impl Default for PlannerConfig {
    fn default() -> Self {
        Self {
            aileron: vec![-1.0, -0.4, 0.0, 0.4, 1.0],
            // The RotorS elevator is very effective (a full command shifts the trim
            // angle of attack by ~0.7 rad): the useful range is small.
            elevator: vec![-0.1, 0.0, 0.06, 0.12, 0.2],
            throttle: vec![0.0, 0.5, 1.0],
            rudder_coordination: 0.3,
            rudder: vec![-0.6, -0.3, 0.0, 0.3, 0.6],
            rudder_refine: 5,
            horizon: 10,
            hold: 3,
            lookahead: 3.0,
            battery_weight: 30.0,
            safe_alt: 15.0,
            ground_weight: 2.0,
            speed_weight: 30.0,
            speed_margin: 2.0,
            strategy_weight: 1.0,
        }
    }
}

impl PlannerConfig {
    /// The discrete candidate actions.
    pub fn candidates(&self) -> Vec<[f32; 4]> {
        let mut out = Vec::new();
        for &a in &self.aileron {
            for &e in &self.elevator {
                for &t in &self.throttle {
                    out.push([a, e, (self.rudder_coordination * a).clamp(-1.0, 1.0), t]);
                }
            }
        }
        out
    }
}

/// The world-model planning agent.
pub struct PlannerAgent {
    gru: FastGru,
    cfg: PlannerConfig,
    candidates: Vec<[f32; 4]>,
    hidden: Vec<f32>,
    buildings: Vec<Building>,
}

impl PlannerAgent {
    /// A planner over `model`.
    pub fn new(model: Arc<WorldModel>, cfg: PlannerConfig) -> Self {
        let candidates = cfg.candidates();
        let hidden = model.initial_hidden();
        Self {
            gru: FastGru::new(&model),
            cfg,
            candidates,
            hidden,
            buildings: Vec::new(),
        }
    }

    fn inside_building(&self, s: &[f32]) -> bool {
        self.buildings.iter().any(|b| {
            (s[idx::X] - b.center[0]).abs() < b.half[0] + 8.0
                && (s[idx::Y] - b.center[1]).abs() < b.half[1] + 8.0
                && s[idx::Z] < b.height + 8.0
        })
    }

    fn goal_dist(task: &[f32], p: [f32; 3]) -> f32 {
        let mut best = f32::INFINITY;
        for g in task.chunks_exact(3) {
            let d = ((p[0] - g[0]).powi(2) + (p[1] - g[1]).powi(2) + (p[2] - g[2]).powi(2)).sqrt();
            best = best.min(d);
        }
        best
    }

    /// Scores the rollout of candidate `cand` from `s0`. `gi0` and `gh0` are the
    /// gate pre-activations of the first step shared by all candidates (the
    /// state part of the input and the recurrent part from the current hidden
    /// state); the candidate's action is added to `gi0` here. Writes the hidden
    /// state after the first step to `first_h` and returns the reward.
    #[allow(clippy::too_many_arguments)]
    fn rollout(
        &self,
        s0: &[f32; STATE_DIM],
        task: &[f32],
        h0: &[f32],
        gi0: &Gates,
        gh0: &Gates,
        cand: &[f32; 4],
        expect: &Expectations,
        first_h: &mut [f32; MAX_HIDDEN],
    ) -> f32 {
        let cfg = &self.cfg;
        let gru = &self.gru;
        let hs = gru.hidden();
        let mut h = [0.0f32; MAX_HIDDEN];
        h[..hs].copy_from_slice(&h0[..hs]);
        let mut s = *s0;
        let mut reward = 0.0f32;
        let w_exp = expect.weight.unwrap_or(1.0);
        let b0 = s0[idx::BATTERY];
        let d0 = Self::goal_dist(task, [s0[idx::X], s0[idx::Y], s0[idx::Z]]);
        let mut gi = *gi0;
        for (m, &am) in cand.iter().enumerate() {
            gru.add_input(ACTION_OFFSET + m, am, &mut gi);
        }
        let mut gh = [0.0f32; 3 * MAX_HIDDEN];
        for k in 0..cfg.horizon {
            let a = if k == 0 || k < cfg.hold {
                *cand
            } else {
                [0.0, cand[1], 0.0, cand[3]]
            };
            if k == 0 {
                gru.update(&gi, gh0, &mut h[..hs]);
                first_h[..hs].copy_from_slice(&h[..hs]);
            } else {
                gru.input_gates(&features(&s, &a), &mut gi);
                gru.hidden_gates(&h[..hs], &mut gh);
                gru.update(&gi, &gh, &mut h[..hs]);
            }
            let prev = s;
            let d = gru.readout(&h[..hs]);
            apply(&mut s, &d);
            let z = s[idx::Z];
            if z < 2.0 || self.inside_building(&s) {
                reward -= 1000.0 * (cfg.horizon - k) as f32;
                break;
            }
            let low = (cfg.safe_alt - z).max(0.0);
            reward -= cfg.ground_weight * low * low;
            let roll = s[idx::ROLL].abs();
            if roll > 1.0 {
                reward -= 20.0 * (roll - 1.0);
            }
            let va = airspeed(&s);
            if va < 9.0 {
                reward -= 5.0 * (9.0 - va);
            }
            if let Some(vmin) = expect.min_speed {
                let v = (s[idx::VX].powi(2) + s[idx::VY].powi(2) + s[idx::VZ].powi(2)).sqrt();
                let short = (vmin + cfg.speed_margin - v).max(0.0);
                reward -= w_exp * cfg.speed_weight * (short + short * short);
            }
            if let Some(f) = &expect.strategy_score {
                reward += w_exp * cfg.strategy_weight * f(&prev, &a, &s);
            }
        }
        let t = cfg.lookahead;
        let p_end = [
            s[idx::X] + s[idx::VX] * t,
            s[idx::Y] + s[idx::VY] * t,
            s[idx::Z] + s[idx::VZ] * t,
        ];
        let d_end = Self::goal_dist(task, [s[idx::X], s[idx::Y], s[idx::Z]])
            .min(Self::goal_dist(task, p_end));
        reward += d0 - d_end;
        reward -= cfg.battery_weight * (b0 - s[idx::BATTERY]).max(0.0);
        reward
    }

    /// The best candidate and its score for an observation, and the hidden state
    /// after its first step (does not advance the agent's hidden state).
    pub fn plan(&self, obs: &Observation, expect: &Expectations) -> ([f32; 4], f32, Vec<f32>) {
        let hs = self.gru.hidden();
        let mut s0 = [0.0f32; STATE_DIM];
        for (d, v) in s0.iter_mut().zip(&obs.state) {
            *d = *v;
        }
        // First-step gates shared by every candidate.
        let mut gi0 = [0.0f32; 3 * MAX_HIDDEN];
        let mut gh0 = [0.0f32; 3 * MAX_HIDDEN];
        self.gru.input_gates(&features(&s0, &[0.0; 4]), &mut gi0);
        self.gru.hidden_gates(&self.hidden, &mut gh0);
        let mut first = [0.0f32; MAX_HIDDEN];
        let mut best = (self.candidates[0], f32::NEG_INFINITY, [0.0f32; MAX_HIDDEN]);
        // Stage 1: the coordinated grid; remember the `rudder_refine` best.
        let k_top = self.cfg.rudder_refine.min(MAX_REFINE);
        let mut top = [(f32::NEG_INFINITY, 0usize); MAX_REFINE];
        for (i, c) in self.candidates.iter().enumerate() {
            let r = self.rollout(
                &s0,
                &obs.task,
                &self.hidden,
                &gi0,
                &gh0,
                c,
                expect,
                &mut first,
            );
            if r > best.1 {
                best = (*c, r, first);
            }
            if k_top > 0 && r > top[k_top - 1].0 {
                let mut j = k_top - 1;
                while j > 0 && top[j - 1].0 < r {
                    top[j] = top[j - 1];
                    j -= 1;
                }
                top[j] = (r, i);
            }
        }
        // Stage 2: the independent rudder levels for the best coordinated ones.
        for &(score, i) in &top[..k_top] {
            if !score.is_finite() {
                continue;
            }
            let base = self.candidates[i];
            for &rud in &self.cfg.rudder {
                let c = [base[0], base[1], rud, base[3]];
                if c == base {
                    continue;
                }
                let r = self.rollout(
                    &s0,
                    &obs.task,
                    &self.hidden,
                    &gi0,
                    &gh0,
                    &c,
                    expect,
                    &mut first,
                );
                if r > best.1 {
                    best = (c, r, first);
                }
            }
        }
        (best.0, best.1, best.2[..hs].to_vec())
    }
}

impl Agent for PlannerAgent {
    fn reset(&mut self, scenario: &Scenario, _obs: &Observation) {
        self.hidden = vec![0.0; self.gru.hidden()];
        self.buildings = Mission::from_scenario(scenario)
            .map(|m| m.buildings)
            .unwrap_or_default();
    }

    fn act(&mut self, obs: &Observation, expect: &Expectations) -> Vec<f32> {
        if obs.state.len() <= idx::PAYLOAD || obs.task.len() < 6 {
            return vec![0.0, 0.0, 0.0, 0.5];
        }
        let (a, _, h1) = self.plan(obs, expect);
        self.hidden = h1;
        a.to_vec()
    }
}
