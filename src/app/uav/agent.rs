//! The report's UAV agent ([`PlannerAgent`]): the recurrent [`WorldModel`] plus a
//! planner that selects actions from a discretised version of the 4-D action
//! space.
//!
//! Every control step the planner scores each candidate of the discrete set
//! ([`PlannerConfig::candidates`]: aileron × elevator × throttle levels, with the
//! rudder coordinated to the aileron) by rolling the world model out for
//! `horizon` steps from the current GRU hidden state: the candidate is held for
//! `hold` steps, then the surfaces return to neutral (the bank it built persists
//! and turns the aircraft) with the same throttle. The first action of the best
//! rollout is applied (receding horizon).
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
//!   − weight × `speed_weight` × Σ max(0, v_min − ground speed)² when `min_speed`
//!   is set, and + weight × `strategy_weight` × Σ score(predicted state) when a
//!   `strategy_score` callback is given.

use std::sync::Arc;

use super::idx;
use super::pilot::airspeed;
use super::scenario::{Building, Mission};
use super::world_model::{IN_DIM, WorldModel, features};
use crate::app::{Agent, Expectations, Observation};
use crate::traj::Scenario;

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
            horizon: 10,
            hold: 3,
            lookahead: 3.0,
            battery_weight: 30.0,
            safe_alt: 15.0,
            ground_weight: 2.0,
            speed_weight: 3.0,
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
    model: Arc<WorldModel>,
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
            model,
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

    /// Scores one rollout of `cand` from `state` with hidden `h0`; returns the
    /// reward and the hidden state after the first step.
    fn rollout(
        &self,
        state: &[f32],
        task: &[f32],
        h0: &[f32],
        cand: &[f32; 4],
        expect: &Expectations,
    ) -> (f32, Vec<f32>) {
        let cfg = &self.cfg;
        let mut h = h0.to_vec();
        let mut s = state.to_vec();
        let mut first_h = Vec::new();
        let mut reward = 0.0f32;
        let w_exp = expect.weight.unwrap_or(1.0);
        let b0 = state[idx::BATTERY];
        let d0 = Self::goal_dist(task, [state[idx::X], state[idx::Y], state[idx::Z]]);
        for k in 0..cfg.horizon {
            let a = if k < cfg.hold {
                *cand
            } else {
                [0.0, cand[1], 0.0, cand[3]]
            };
            let x: [f32; IN_DIM] = features(&s, &a);
            self.model.step_hidden(&x, &mut h);
            let d = self.model.readout(&h);
            super::world_model::apply(&mut s, &d);
            if k == 0 {
                first_h = h.clone();
            }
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
                let short = (vmin - v).max(0.0);
                reward -= w_exp * cfg.speed_weight * short * short;
            }
            if let Some(f) = &expect.strategy_score {
                reward += w_exp * cfg.strategy_weight * f(&s);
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
        (reward, first_h)
    }

    /// The best candidate and its score for an observation (does not advance the
    /// agent's hidden state).
    pub fn plan(&self, obs: &Observation, expect: &Expectations) -> ([f32; 4], f32, Vec<f32>) {
        let mut best = (self.candidates[0], f32::NEG_INFINITY, self.hidden.clone());
        for c in &self.candidates {
            let (r, h1) = self.rollout(&obs.state, &obs.task, &self.hidden, c, expect);
            if r > best.1 {
                best = (*c, r, h1);
            }
        }
        best
    }
}

impl Agent for PlannerAgent {
    fn reset(&mut self, scenario: &Scenario, _obs: &Observation) {
        self.hidden = self.model.initial_hidden();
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
