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
//! candidates (11: 3 approach angles × 2 push depths and two sweeps in joint space,
//! and three Cartesian pushes of different speed; the elbow keeps its side, since a
//! feed-forward policy cannot commit to an elbow flip the way a replanning expert
//! can) plan as well as hundreds of random sequences, which keeps DAgger
//! relabelling affordable on two cores.
//!
//! **Horizon.** Each candidate is rolled out for 20 control steps (1 s). With 10
//! steps (what this planner used first) it reached only 77.5% (200 episodes of
//! seed 2026): half a second rarely shows whether a swing ends behind the ball or
//! a strike ends in the target, so the plan was myopic. With 20 steps:
//! 96% (seed 2026) and 95.5% (seed 7) on 200 episodes each (`alpaca simulate --app
//! pusher --policy expert --episodes 200 --seed S --summary`). The longer horizon
//! also makes the choice forgiving, which is what lets a network imitate it: an
//! expert that picks at random among the candidates within 0.05 (0.15) of the best
//! cost still succeeded in 100% (97.5%) of the same 200 episodes. Those figures are
//! for the 8 joint-space candidates; with the three Cartesian pushes added the
//! expert reached 98.5% on the same 200 episodes.
//!
//! A candidate controller computes a desired hand point (behind the ball on the
//! line to the target, offset by the candidate's angle; around the ball when the
//! hand is on the wrong side; through the ball when lined up; or a sweep of the
//! stretched arm through a ball too close to the shoulder), converts it to joint
//! angles by inverse kinematics (keeping the elbow side) and tracks them with a PD
//! law clamped to the torque bounds ([`head`]). The Cartesian pushes
//! ([`cartesian`]) instead command the *hand's* velocity through the arm's
//! Jacobian (damped least squares): straight to the point behind the ball, round it
//! on a circle when on the wrong side, then a contact-keeping push whose speed is
//! proportional to the remaining distance and whose sideways correction keeps the
//! contact normal on the target line; they keep off a ball that is already rolling
//! to rest nearer the target. Alone, one reaches 41–44% (joint-space pushes and
//! strikes 24–35%, sweeps 3%; 300 episodes of seed 2026: `--policy primitive:<k>`);
//! they were added so that a final push depends less on the exact step a strike
//! starts (the distilled agent went from 67.2% to 70.1%). The distilled policy
//! reuses these primitives: its network picks the candidate the planner would pick.

use super::geometry::*;
use super::status::out_of_reach;
use super::*;
use crate::traj::Event;

/// Parameters of one candidate controller.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Candidate {
    /// 0: push with the hand; +1/−1: sweep the straightened arm counter-clockwise /
    /// clockwise through the ball (reaches balls too close to the shoulder for the hand).
    pub sweep: f32,
    /// Rotation of the push direction away from the ball→target line (rad).
    pub angle: f32,
    /// How far past the ball centre the hand aims while pushing (m): small = push, large = strike.
    pub reach_through: f32,
    /// Elbow side for inverse kinematics: +1 / −1, or 0 to keep the current side.
    pub elbow: f32,
    /// Cartesian push controller ([`cartesian`]) when > 0: the push speed gain (1/s,
    /// hand speed = gain × ball–target distance); 0 = the joint-space primitive.
    pub speed: f32,
}

/// The candidate library, built once (its order indexes the policy's logits).
pub static CANDIDATES: std::sync::LazyLock<Vec<Candidate>> = std::sync::LazyLock::new(candidates);

/// The candidate library.
pub fn candidates() -> Vec<Candidate> {
    let mut v = Vec::new();
    for &angle in &[-0.5f32, 0.0, 0.5] {
        for &reach_through in &[0.04f32, 0.15] {
            v.push(Candidate {
                sweep: 0.0,
                angle,
                reach_through,
                elbow: 0.0,
                speed: 0.0,
            });
        }
    }
    for &sweep in &[1.0f32, -1.0] {
        v.push(Candidate {
            sweep,
            angle: 0.0,
            reach_through: 0.0,
            elbow: 0.0,
            speed: 0.0,
        });
    }
    for &speed in &[1.5f32, 2.5, 4.0] {
        v.push(Candidate {
            sweep: 0.0,
            angle: 0.0,
            reach_through: 0.0,
            elbow: 0.0,
            speed,
        });
    }
    v
}

/// Hand velocity (m/s) of the arm in state `s` (`J(q) q̇`).
pub fn hand_velocity(s: &[f32]) -> [f32; 2] {
    let (q1, q12) = (s[S_Q1], s[S_Q1] + s[S_Q2]);
    let (w1, w2) = (s[S_DQ1], s[S_DQ2]);
    let j11 = -L1 * q1.sin() - L2 * q12.sin();
    let j12 = -L2 * q12.sin();
    let j21 = L1 * q1.cos() + L2 * q12.cos();
    let j22 = L2 * q12.cos();
    [j11 * w1 + j12 * w2, j21 * w1 + j22 * w2]
}

/// Joint speeds that move the hand at `v` (damped least squares through `J(q)`).
pub fn joint_speeds_for(s: &[f32], v: [f32; 2]) -> [f32; 2] {
    let (q1, q12) = (s[S_Q1], s[S_Q1] + s[S_Q2]);
    let a = -L1 * q1.sin() - L2 * q12.sin();
    let b = -L2 * q12.sin();
    let c = L1 * q1.cos() + L2 * q12.cos();
    let d = L2 * q12.cos();
    // J^T (J J^T + λ² I)^-1 v
    let l2 = 0.08f32 * 0.08;
    let (m11, m12, m22) = (a * a + b * b + l2, a * c + b * d, c * c + d * d + l2);
    let det = (m11 * m22 - m12 * m12).max(1e-9);
    let y = [
        (m22 * v[0] - m12 * v[1]) / det,
        (m11 * v[1] - m12 * v[0]) / det,
    ];
    [a * y[0] + c * y[1], b * y[0] + d * y[1]]
}

/// Cartesian push controller (candidates with `speed > 0`): drives the *hand*
/// along straight lines (through the arm's Jacobian), to the point behind the ball
/// (around it when on the wrong side), then pushes it towards the target keeping
/// contact, at `speed` × the remaining distance (0.1–0.8 m/s), steering the contact
/// normal onto the target line. Torques: [`track_hand_velocity`].
pub fn cartesian(s: &[f32], target: [f32; 2], c: &Candidate) -> [f32; 2] {
    let v = cartesian_velocity(s, target, c);
    track_hand_velocity(s, v)
}

/// The hand velocity (m/s) [`cartesian`] commands.
pub fn cartesian_velocity(s: &[f32], target: [f32; 2], c: &Candidate) -> [f32; 2] {
    let bv = [s[S_BALL_VX], s[S_BALL_VY]];
    // Aim at where the ball will be shortly.
    let ball = [s[S_BALL_X] + 0.1 * bv[0], s[S_BALL_Y] + 0.1 * bv[1]];
    let hand = [s[S_HAND_X], s[S_HAND_Y]];
    let r = s[S_BALL_R];
    let contact = r + HAND_RADIUS;
    let to_t = [target[0] - ball[0], target[1] - ball[1]];
    let dist = to_t[0].hypot(to_t[1]).max(1e-6);
    let (ca, sa) = (c.angle.cos(), c.angle.sin());
    let u = [
        (to_t[0] * ca - to_t[1] * sa) / dist,
        (to_t[0] * sa + to_t[1] * ca) / dist,
    ];
    let perp = [-u[1], u[0]];
    let rel = [hand[0] - ball[0], hand[1] - ball[1]];
    let rd = rel[0].hypot(rel[1]).max(1e-6);
    let along = rel[0] * u[0] + rel[1] * u[1];
    let side = rel[0] * perp[0] + rel[1] * perp[1];
    // Bearing of the hand seen from the ball, and how far it is from "behind".
    let th_h = rel[1].atan2(rel[0]);
    let th_b = (-u[1]).atan2(-u[0]);
    let delta = wrap_angle(th_b - th_h);
    let orbit = contact + 0.03;
    let speed_b = bv[0].hypot(bv[1]);
    // Where the ball would roll to on its own (nominal rolling damping).
    let stop = [
        s[S_BALL_X] + bv[0] / NOMINAL_BALL_DAMPING,
        s[S_BALL_Y] + bv[1] / NOMINAL_BALL_DAMPING,
    ];
    let d_stop = (stop[0] - target[0]).hypot(stop[1] - target[1]);
    // The ball is already on its way (it will stop clearly nearer the target): keep off it.
    let coasting = speed_b > 0.05 && d_stop < dist - 0.02;
    let mut v = if !coasting && delta.abs() < 0.3 && rd < contact + 0.025 {
        // Pushing: forward at the commanded speed, steering sideways so the hand
        // sits right behind the ball on the target line.
        let speed = (c.speed * dist).clamp(0.1, 0.8);
        let close = (-along - contact).max(-0.02) * 4.0;
        let lat = -side * 6.0;
        [
            u[0] * (speed + close) + perp[0] * lat,
            u[1] * (speed + close) + perp[1] * lat,
        ]
    } else {
        let behind = contact + if coasting { 0.05 } else { 0.015 };
        let pb = [ball[0] - u[0] * behind, ball[1] - u[1] * behind];
        let seg = point_segment_distance(ball, hand, pb);
        let wp = if delta.abs() < 0.3 || (rd > orbit + 0.02 && seg > orbit) {
            pb
        } else if rd > orbit + 0.05 {
            // Far and the straight way is blocked: head for the tangent point on
            // the side of the ball the hand is on.
            let sgn = if delta >= 0.0 { 1.0 } else { -1.0 };
            let th = th_h + sgn * 0.9;
            [ball[0] + orbit * th.cos(), ball[1] + orbit * th.sin()]
        } else {
            // Orbit the ball towards the point behind it.
            let th = th_h + delta.clamp(-0.9, 0.9);
            [ball[0] + orbit * th.cos(), ball[1] + orbit * th.sin()]
        };
        let e = [wp[0] - hand[0], wp[1] - hand[1]];
        let mut w = [e[0] * 5.0, e[1] * 5.0];
        // Slow down near the ball so the hand arrives gently.
        let cap = (0.15 + 4.0 * (rd - contact)).clamp(0.15, 1.0);
        let n = w[0].hypot(w[1]);
        if n > cap {
            w = [w[0] * cap / n, w[1] * cap / n];
        }
        [w[0] + bv[0], w[1] + bv[1]]
    };
    let n = v[0].hypot(v[1]);
    if n > 1.2 {
        v = [v[0] * 1.2 / n, v[1] * 1.2 / n];
    }
    if !v[0].is_finite() || !v[1].is_finite() {
        v = [0.0, 0.0];
    }
    v
}

/// The joint speeds candidate `c` steers towards in state `s` (what its torques
/// track): the PD law's capped speeds for the joint-space primitives, the scaled
/// Jacobian speeds for [`cartesian`].
pub fn commanded_joint_speeds(s: &[f32], target: [f32; 2], c: &Candidate) -> [f32; 2] {
    if c.speed > 0.0 {
        cartesian_joint_speeds(s, cartesian_velocity(s, target, c))
    } else {
        target_speeds(s, setpoint(s, target, c))
    }
}

/// Joint speeds for hand velocity `v`: damped least squares through the Jacobian,
/// scaled (direction kept) into the speed caps, elbow held off its limit.
pub fn cartesian_joint_speeds(s: &[f32], v: [f32; 2]) -> [f32; 2] {
    let mut w = joint_speeds_for(s, v);
    let scale = (w[0].abs() / W_MAX[0]).max(w[1].abs() / W_MAX[1]).max(1.0);
    w = [w[0] / scale, w[1] / scale];
    let lim = ELBOW_LIMIT - 0.1;
    if (s[S_Q2] > lim && w[1] > 0.0) || (s[S_Q2] < -lim && w[1] < 0.0) {
        w[1] = 0.0;
    }
    w
}

/// Torques that make the hand move at `v` (m/s): joint speeds by damped least
/// squares through the Jacobian, scaled into the speed caps, tracked with gain.
pub fn track_hand_velocity(s: &[f32], v: [f32; 2]) -> [f32; 2] {
    track_joint_speeds(s, cartesian_joint_speeds(s, v))
}

/// Torques that steer the joints towards speeds `w`: gain [`KD`], clamped to the
/// torque bounds (the inner loop of every controller).
pub fn track_joint_speeds(s: &[f32], w: [f32; 2]) -> [f32; 2] {
    let dq = [s[S_DQ1], s[S_DQ2]];
    let mut tau = [0.0; 2];
    for i in 0..2 {
        tau[i] = (KD[i] * (w[i] - dq[i])).clamp(-TORQUE_MAX[i], TORQUE_MAX[i]);
    }
    tau
}

/// The controller's torques for a state, task and candidate.
pub fn control(s: &[f32], target: [f32; 2], c: &Candidate) -> [f32; 2] {
    if c.speed > 0.0 {
        return cartesian(s, target, c);
    }
    pd(s, setpoint(s, target, c))
}

/// The controller's joint set-point `[q1* − q1, q2*]` (what [`pd`] tracks).
pub fn setpoint(s: &[f32], target: [f32; 2], c: &Candidate) -> [f32; 2] {
    setpoint_towards(s, desired_point(s, target, c), c)
}

/// The set-point for candidate `c` given its desired hand point `p` (from
/// [`desired_point`]; lets callers that need both compute the point once).
pub fn setpoint_towards(s: &[f32], p: [f32; 2], c: &Candidate) -> [f32; 2] {
    if c.sweep != 0.0 {
        // Sweeps go through the ball on purpose.
        let (q1d, q2d) = inverse_kinematics(p, 1.0);
        return [wrap_angle(q1d - s[S_Q1]), q2d];
    }
    head_setpoint(s, p, c.elbow)
}

/// The joint speeds `[ω1*, ω2*]` [`pd`] steers towards for a set-point.
pub fn target_speeds(s: &[f32], sp: [f32; 2]) -> [f32; 2] {
    let e = [sp[0], sp[1] - s[S_Q2]];
    [
        (KP[0] / KD[0] * e[0]).clamp(-W_MAX[0], W_MAX[0]),
        (KP[1] / KD[1] * e[1]).clamp(-W_MAX[1], W_MAX[1]),
    ]
}

/// The controller's desired hand point (m). Sweeps aim at the fully stretched arm
/// 0.8 rad past the ball's bearing.
pub fn desired_point(s: &[f32], target: [f32; 2], c: &Candidate) -> [f32; 2] {
    let ball = [s[S_BALL_X], s[S_BALL_Y]];
    if c.sweep != 0.0 {
        let a = ball[1].atan2(ball[0]) + c.sweep * 0.8;
        return [(L1 + L2) * a.cos(), (L1 + L2) * a.sin()];
    }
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
    let pb = [ball[0] - u[0] * behind, ball[1] - u[1] * behind];
    if along < -0.5 * contact && side.abs() < 0.6 * contact {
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
        pb
    }
}

/// Turns a desired hand point into torques: inverse kinematics on the given elbow
/// side (0: keep the current one), shortest way round for the shoulder, then [`pd`].
pub fn head(s: &[f32], desired: [f32; 2], elbow: f32) -> [f32; 2] {
    pd(s, head_setpoint(s, desired, elbow))
}

/// The set-point [`head`] tracks.
pub fn head_setpoint(s: &[f32], desired: [f32; 2], elbow: f32) -> [f32; 2] {
    let elbow = if elbow != 0.0 {
        elbow.signum()
    } else if s[S_Q2] >= 0.0 {
        1.0
    } else {
        -1.0
    };
    let (q1d, q2d) = inverse_kinematics(desired, elbow);
    [way_round(s, wrap_angle(q1d - s[S_Q1])), q2d]
}

/// The shoulder offset to track: the short way round, unless that would drag the
/// arm through a ball lying within its reach, in which case the long way.
pub fn way_round(s: &[f32], d: f32) -> f32 {
    let (bx, by, r) = (s[S_BALL_X], s[S_BALL_Y], s[S_BALL_R]);
    let rho = bx.hypot(by).max(1e-3);
    if rho - r > REACH || d == 0.0 {
        return d;
    }
    // The ball's bearing relative to the arm, and its angular half-width (with margin).
    let db = wrap_angle(by.atan2(bx) - s[S_Q1]);
    let hw = ((r + LINK_RADIUS + 0.01) / rho).min(1.0).asin();
    let dir = d.signum();
    let along = db * dir;
    if along > hw && along < d.abs() - hw {
        d - dir * std::f32::consts::TAU
    } else {
        d
    }
}

/// Joint speed caps of the controllers (rad/s): shoulder, elbow.
pub const W_MAX: [f32; 2] = [5.0, 8.0];

/// PD gains (shoulder, elbow): proportional.
pub const KP: [f32; 2] = [6.0, 3.0];
/// PD gains (shoulder, elbow): derivative.
pub const KD: [f32; 2] = [0.9, 0.35];

/// PD tracking of a set-point `[q1* − q1, q2*]`, clamped to the torque bounds.
pub fn pd(s: &[f32], sp: [f32; 2]) -> [f32; 2] {
    // PD with a velocity cap: track ω* = clamp(KP/KD · e, ±W_MAX) with gain KD, so
    // large errors give a controlled swing rather than a 10 rad/s whip.
    track_joint_speeds(s, target_speeds(s, sp))
}

/// Cost improvement needed to switch candidates.
const SWITCH_MARGIN: f32 = 0.01;

/// Radius around the shoulder where the folded arm can hardly get behind the ball.
const DEAD_ZONE: f32 = 0.17;

/// Cost of a rollout's end (lower is better).
fn cost(s: &[f32], target: [f32; 2], reached_at: Option<usize>, horizon: usize) -> f32 {
    if let Some(t) = reached_at {
        // Below every non-reaching cost (those are ≥ 0); sooner is better.
        return -1.0 + 0.5 * t as f32 / horizon as f32;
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
    // Balls close to the shoulder are hard to reach with the hand: get them out.
    let r0 = ball[0].hypot(ball[1]);
    let dead = 3.0 * (DEAD_ZONE - r0).max(0.0);
    d + 0.3 * dh + lost + dead
}

/// The planner's cost of a rollout from `sim`'s state, in `scratch` (overwritten),
/// for up to `horizon` steps with the actions `act(step, state)`: reaching the
/// target (and how soon) or where the ball and hand end up (see `cost`).
pub fn rollout_cost(
    scratch: &mut PusherSim,
    sim: &PusherSim,
    horizon: usize,
    ev: &mut Vec<Event>,
    mut act: impl FnMut(usize, &[f32; STATE_DIM]) -> [f32; 2],
) -> f32 {
    scratch.copy_from(sim);
    let mut reached = None;
    for h in 0..horizon {
        if scratch.is_done() {
            break;
        }
        let a = act(h, scratch.state());
        ev.clear();
        if let (_, Some(o)) = scratch.step_into(&a, ev) {
            if o.success {
                reached = Some(h);
            }
            break;
        }
    }
    cost(scratch.state(), sim.target(), reached, horizon)
}

/// The planner: a candidate library, a horizon and scratch simulators.
pub struct Planner {
    /// Rollout length in control steps.
    pub horizon: usize,
    /// The candidate controllers.
    pub candidates: Vec<Candidate>,
    scratch: PusherSim,
    last: usize,
    costs: Vec<f32>,
}

impl Default for Planner {
    fn default() -> Self {
        Planner {
            horizon: 20,
            candidates: candidates(),
            scratch: PusherSim::new(),
            last: 0,
            costs: Vec::new(),
        }
    }
}

impl Planner {
    /// The best candidate's first action from the simulator's current state.
    pub fn plan(&mut self, sim: &PusherSim) -> [f32; 2] {
        let k = self.plan_index(sim);
        control(sim.state(), sim.target(), &self.candidates[k])
    }

    /// Index (into [`candidates`]) of the best candidate from the current state.
    pub fn plan_index(&mut self, sim: &PusherSim) -> usize {
        let mut costs = std::mem::take(&mut self.costs);
        let k = self.plan_costs(sim, &mut costs);
        self.costs = costs;
        k
    }

    /// Like [`Planner::plan_index`], also writing every candidate's rollout cost into
    /// `costs` (indexed like [`candidates`]); the distilled policy learns these.
    pub fn plan_costs(&mut self, sim: &PusherSim, costs: &mut Vec<f32>) -> usize {
        costs.clear();
        costs.resize(self.candidates.len(), 0.0);
        let target = sim.target();
        let mut best = (f32::INFINITY, 0usize);
        let mut ev = Vec::new();
        // Try the previous choice first so ties keep the plan stable.
        let order: Vec<usize> = std::iter::once(self.last)
            .chain((0..self.candidates.len()).filter(|&i| i != self.last))
            .collect();
        for &k in &order {
            let c = self.candidates[k];
            let j = rollout_cost(&mut self.scratch, sim, self.horizon, &mut ev, |_, s| {
                control(s, target, &c)
            });
            costs[k] = j;
            // Switching away from the previous choice needs a clear gain (hysteresis
            // keeps the expert's action a smoother function of the state).
            let margin = if k == self.last { 0.0 } else { SWITCH_MARGIN };
            if j < best.0 - margin {
                best = (j, k);
            }
        }
        self.last = best.1;
        best.1
    }
}
