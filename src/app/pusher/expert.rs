//! The MPC expert the agent is distilled from.
//!
//! **What it is.** A receding-horizon, sampling-based planner over a small library
//! of closed-loop pushing controllers, evaluated in *cloned simulator state* (the
//! exact rapier world, branched with [`PusherSim::copy_from`]). Every control step
//! it rolls each candidate out for [`Planner::horizon`] steps, scores the end
//! state, and applies the best candidate's first action.
//!
//! **How it differs from the report.** The report's expert is PDDM (MPPI-like
//! reward-weighted refinement of action sequences) in a learned GRU world model.
//! We plan in the simulator itself because it is exact and cheap here (tens of µs
//! per control step), and a learned model would need its own data and training
//! loop before it could plan; with an exact model a handful of structured
//! candidates (approach angle × push speed × elbow side) plan as well as hundreds of
//! random sequences, which keeps DAgger relabelling affordable on two cores.
//!
//! A candidate controller computes a desired hand point (behind the ball on the
//! line to the target, offset by the candidate's angle; around the ball when the
//! hand is on the wrong side; through the ball when lined up), converts it to
//! joint angles by inverse kinematics and tracks them with a PD law, clamped to the
//! torque bounds.

use super::geometry::*;
use super::status::out_of_reach;
use super::*;

/// Parameters of one candidate controller.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Candidate {
    /// Rotation of the push direction away from the ball→target line (rad).
    pub angle: f32,
    /// How far past the ball centre the hand aims while pushing (m): small = push, large = strike.
    pub reach_through: f32,
    /// Elbow configuration sign for inverse kinematics.
    pub elbow: f32,
}

/// The candidate library.
pub fn candidates() -> Vec<Candidate> {
    let mut v = Vec::new();
    for &angle in &[-0.35f32, 0.0, 0.35] {
        for &reach_through in &[0.04f32, 0.15] {
            for &elbow in &[1.0f32, -1.0] {
                v.push(Candidate {
                    angle,
                    reach_through,
                    elbow,
                });
            }
        }
    }
    v
}

/// The controller's torques for a state, task and candidate.
pub fn control(s: &[f32], target: [f32; 2], c: &Candidate) -> [f32; 2] {
    let ball = [s[S_BALL_X], s[S_BALL_Y]];
    let hand = [s[S_HAND_X], s[S_HAND_Y]];
    let r = s[S_BALL_R];
    let to_t = [target[0] - ball[0], target[1] - ball[1]];
    let n = (to_t[0] * to_t[0] + to_t[1] * to_t[1]).sqrt().max(1e-6);
    let (ca, sa) = (c.angle.cos(), c.angle.sin());
    let u = [
        (to_t[0] * ca - to_t[1] * sa) / n,
        (to_t[0] * sa + to_t[1] * ca) / n,
    ];
    let perp = [-u[1], u[0]];
    let rel = [hand[0] - ball[0], hand[1] - ball[1]];
    let along = rel[0] * u[0] + rel[1] * u[1];
    let side = rel[0] * perp[0] + rel[1] * perp[1];
    let contact = r + HAND_RADIUS;
    let behind = contact + 0.02;
    let desired = if along < -0.5 * contact && side.abs() < 0.6 * contact {
        // Lined up behind the ball: drive through it.
        [
            ball[0] + u[0] * c.reach_through,
            ball[1] + u[1] * c.reach_through,
        ]
    } else if along > -0.5 * contact && rel[0].hypot(rel[1]) < behind + 0.06 {
        // On the wrong side and close: step around the ball.
        let sgn = if side >= 0.0 { 1.0 } else { -1.0 };
        [
            ball[0] + perp[0] * sgn * (behind + 0.03) - u[0] * 0.5 * behind,
            ball[1] + perp[1] * sgn * (behind + 0.03) - u[1] * 0.5 * behind,
        ]
    } else {
        [ball[0] - u[0] * behind, ball[1] - u[1] * behind]
    };
    let (mut q1d, q2d) = inverse_kinematics(desired, c.elbow);
    // Track the shortest way round for the shoulder.
    q1d = s[S_Q1] + wrap_angle(q1d - s[S_Q1]);
    let e1 = q1d - s[S_Q1];
    let e2 = q2d - s[S_Q2];
    [
        (6.0 * e1 - 0.9 * s[S_DQ1]).clamp(-TORQUE_MAX[0], TORQUE_MAX[0]),
        (3.0 * e2 - 0.35 * s[S_DQ2]).clamp(-TORQUE_MAX[1], TORQUE_MAX[1]),
    ]
}

/// Cost of a rollout's end (lower is better).
fn cost(s: &[f32], target: [f32; 2], reached_at: Option<usize>, horizon: usize) -> f32 {
    if let Some(t) = reached_at {
        return -10.0 + t as f32 / horizon as f32;
    }
    let ball = [s[S_BALL_X], s[S_BALL_Y]];
    let d = ((ball[0] - target[0]).powi(2) + (ball[1] - target[1]).powi(2)).sqrt();
    let to_t = [target[0] - ball[0], target[1] - ball[1]];
    let n = to_t[0].hypot(to_t[1]).max(1e-6);
    let behind = s[S_BALL_R] + HAND_RADIUS + 0.02;
    let pb = [
        ball[0] - to_t[0] / n * behind,
        ball[1] - to_t[1] / n * behind,
    ];
    let dh = (s[S_HAND_X] - pb[0]).hypot(s[S_HAND_Y] - pb[1]);
    let lost = if out_of_reach(s) { 1.0 } else { 0.0 };
    d + 0.3 * dh + lost
}

/// The planner: a candidate library, a horizon and scratch simulators.
pub struct Planner {
    /// Rollout length in control steps.
    pub horizon: usize,
    /// The candidate controllers.
    pub candidates: Vec<Candidate>,
    scratch: PusherSim,
    last: usize,
}

impl Default for Planner {
    fn default() -> Self {
        Planner {
            horizon: 10,
            candidates: candidates(),
            scratch: PusherSim::new(),
            last: 0,
        }
    }
}

impl Planner {
    /// The best candidate's first action from the simulator's current state.
    pub fn plan(&mut self, sim: &PusherSim) -> [f32; 2] {
        let target = sim.target();
        let mut best = (f32::INFINITY, 0usize);
        let mut ev = Vec::new();
        // Try the previous choice first so ties keep the plan stable.
        let order: Vec<usize> = std::iter::once(self.last)
            .chain((0..self.candidates.len()).filter(|&i| i != self.last))
            .collect();
        for &k in &order {
            let c = self.candidates[k];
            self.scratch.copy_from(sim);
            let mut reached = None;
            for h in 0..self.horizon {
                if self.scratch.is_done() {
                    break;
                }
                let a = control(self.scratch.state(), target, &c);
                ev.clear();
                let (_, out) = self.scratch.step_into(&a, &mut ev);
                if let Some(o) = out {
                    if o.success {
                        reached = Some(h);
                    }
                    break;
                }
            }
            let j = cost(self.scratch.state(), target, reached, self.horizon);
            if j < best.0 - 1e-4 {
                best = (j, k);
            }
        }
        self.last = best.1;
        control(sim.state(), target, &self.candidates[best.1])
    }
}
