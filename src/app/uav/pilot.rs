//! A hand-written proportional pilot ([`PilotAgent`]): bank toward the nearer goal,
//! pitch for a climb angle proportional to the altitude error, throttle for a
//! target airspeed. It is not the report's agent; it generates the exploration
//! data the world model is trained on (with Ornstein–Uhlenbeck noise on its
//! actions, `noise` > 0) and serves as a baseline.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use super::idx;
use crate::app::{Agent, Expectations, Observation};
use crate::traj::Scenario;

/// Wraps an angle to (−π, π].
pub fn wrap(a: f32) -> f32 {
    let t = std::f32::consts::TAU;
    let mut x = (a + std::f32::consts::PI) % t;
    if x < 0.0 {
        x += t;
    }
    x - std::f32::consts::PI
}

/// Airspeed (m/s) from a state (velocity minus local wind).
pub fn airspeed(s: &[f32]) -> f32 {
    let ax = s[idx::VX] - s[idx::WIND_X];
    let ay = s[idx::VY] - s[idx::WIND_Y];
    let az = s[idx::VZ] - s[idx::WIND_Z];
    (ax * ax + ay * ay + az * az).sqrt()
}

/// The proportional pilot.
pub struct PilotAgent {
    noise: f32,
    rng: ChaCha8Rng,
    ou: [f32; 4],
    /// Target airspeed (m/s), randomised per episode when noisy.
    target_speed: f32,
    /// Goal the pilot flies to (0/1), chosen at reset.
    goal: usize,
}

impl PilotAgent {
    /// A pilot; `noise` is the σ of the OU action noise (0 = deterministic).
    pub fn new(noise: f32) -> Self {
        Self {
            noise,
            rng: ChaCha8Rng::seed_from_u64(0),
            ou: [0.0; 4],
            target_speed: 14.0,
            goal: 0,
        }
    }

    /// The noise-free command for a state and task.
    pub fn command(&self, s: &[f32], task: &[f32]) -> [f32; 4] {
        let g = if task.len() >= 6 {
            [
                task[3 * self.goal],
                task[3 * self.goal + 1],
                task[3 * self.goal + 2],
            ]
        } else {
            [s[idx::X], s[idx::Y], s[idx::Z]]
        };
        let dx = g[0] - s[idx::X];
        let dy = g[1] - s[idx::Y];
        let heading_err = wrap(dy.atan2(dx) - s[idx::YAW]);
        let bank_d = (-1.2 * heading_err).clamp(-0.6, 0.6);
        let aileron = (2.5 * (bank_d - s[idx::ROLL]) - 0.4 * s[idx::ROLL_RATE]).clamp(-1.0, 1.0);
        let mut gamma_d = (0.04 * (g[2] - s[idx::Z])).clamp(-0.2, 0.2);
        if s[idx::Z] < 20.0 {
            gamma_d = gamma_d.max(0.1);
        }
        let pitch_d = gamma_d + 0.08;
        // The RotorS elevator is very effective (a full command moves the trim α
        // by ~0.7 rad), so the pitch loop uses small gains around the trim.
        let elevator =
            (0.06 + 0.35 * (pitch_d - s[idx::PITCH]) - 0.03 * s[idx::PITCH_RATE]).clamp(-0.3, 0.35);
        let v = airspeed(s);
        let throttle = (0.35 + 0.12 * (self.target_speed - v) + 1.5 * gamma_d).clamp(0.0, 1.0);
        let rudder = (0.3 * aileron).clamp(-1.0, 1.0);
        [aileron, elevator, rudder, throttle]
    }
}

impl Agent for PilotAgent {
    fn reset(&mut self, scenario: &Scenario, obs: &Observation) {
        self.rng = ChaCha8Rng::seed_from_u64(scenario.seed ^ 0x9110);
        self.ou = [0.0; 4];
        let s = &obs.state;
        let d = |i: usize| {
            if obs.task.len() < 6 {
                return 0.0;
            }
            let g = &obs.task[3 * i..3 * i + 3];
            ((g[0] - s[0]).powi(2) + (g[1] - s[1]).powi(2) + (g[2] - s[2]).powi(2)).sqrt()
        };
        self.goal = if d(0) <= d(1) { 0 } else { 1 };
        self.target_speed = 14.0;
        if self.noise > 0.0 {
            use rand::Rng;
            self.target_speed = self.rng.random_range(11.0..18.0);
            if self.rng.random::<f32>() < 0.3 {
                self.goal = 1 - self.goal;
            }
        }
    }

    fn act(&mut self, obs: &Observation, _e: &Expectations) -> Vec<f32> {
        let mut a = self.command(&obs.state, &obs.task);
        if self.noise > 0.0 {
            for (k, o) in self.ou.iter_mut().enumerate() {
                let n: f32 = StandardNormal.sample(&mut self.rng);
                *o = 0.85 * *o + self.noise * 0.53 * n;
                // The elevator is ~7× more effective than its range suggests.
                a[k] += *o * [1.0, 0.15, 0.5, 0.5][k];
            }
            a[0] = a[0].clamp(-1.0, 1.0);
            a[1] = a[1].clamp(-1.0, 1.0);
            a[2] = a[2].clamp(-1.0, 1.0);
            a[3] = a[3].clamp(0.0, 1.0);
        }
        a.to_vec()
    }
}
