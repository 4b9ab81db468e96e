//! Outcomes computed from state sequences alone ([`outcome_from_states`]), so that
//! world models can be evaluated on predicted states exactly as the simulator
//! evaluates real ones.
//!
//! From states, a crash is the airframe box (same size as the simulator's
//! collider) touching the ground, computed from altitude and attitude
//! ([`lowest_point`]), or a position within 1.3 m (half span) of a building. The simulator itself detects crashes from rapier contacts and ends
//! the episode there, so on simulated trajectories both agree.

use std::collections::BTreeMap;

use super::scenario::{GOAL_RADIUS, Mission};
use super::{DT, HORIZON, idx};
use crate::traj::Outcome;

/// Half extents (m) of the airframe's collision box (body x, y, z), as in the simulator.
pub const AIRFRAME_HALF: [f32; 3] = [0.5, 1.3, 0.08];
/// Contact margin (m) of the state-based ground check.
const GROUND_MARGIN: f32 = 0.05;

/// Height (m) of the airframe box's lowest corner above the ground, from the
/// state's altitude and attitude.
pub fn lowest_point(s: &[f32]) -> f32 {
    let (sr, cr) = s[idx::ROLL].sin_cos();
    let (sp, cp) = s[idx::PITCH].sin_cos();
    // World-z components of the body axes for R = Rz(yaw)·Ry(−pitch)·Rx(roll):
    // x_b → sin(pitch), y_b → cos(pitch)·sin(roll), z_b → cos(pitch)·cos(roll).
    let reach = AIRFRAME_HALF[0] * sp.abs()
        + AIRFRAME_HALF[1] * (cp * sr).abs()
        + AIRFRAME_HALF[2] * (cp * cr).abs();
    s[idx::Z] - reach
}

/// 3-D distance from a state's position to a point.
pub fn distance3(s: &[f32], p: &[f32; 3]) -> f32 {
    let dx = s[idx::X] - p[0];
    let dy = s[idx::Y] - p[1];
    let dz = s[idx::Z] - p[2];
    (dx * dx + dy * dy + dz * dz).sqrt()
}

/// Distance to the nearest goal.
pub fn goal_distance(m: &Mission, s: &[f32]) -> f32 {
    m.goals
        .iter()
        .map(|g| distance3(s, g))
        .fold(f32::INFINITY, f32::min)
}

/// The goal reached in this state, if any (the nearer one when both).
pub fn reached_goal(m: &Mission, s: &[f32]) -> Option<usize> {
    let d0 = distance3(s, &m.goals[0]);
    let d1 = distance3(s, &m.goals[1]);
    if d0.min(d1) > GOAL_RADIUS {
        None
    } else if d0 <= d1 {
        Some(0)
    } else {
        Some(1)
    }
}

/// Ground speed (m/s), 3-D.
pub fn ground_speed(s: &[f32]) -> f32 {
    (s[idx::VX].powi(2) + s[idx::VY].powi(2) + s[idx::VZ].powi(2)).sqrt()
}

/// True when the state is on/under the ground or inside a building.
pub fn crashed(m: &Mission, s: &[f32]) -> bool {
    let (x, y, z) = (s[idx::X], s[idx::Y], s[idx::Z]);
    if !(x.is_finite() && y.is_finite() && z.is_finite()) || lowest_point(s) < GROUND_MARGIN {
        return true;
    }
    m.buildings.iter().any(|b| {
        (x - b.center[0]).abs() < b.half[0] + AIRFRAME_HALF[1]
            && (y - b.center[1]).abs() < b.half[1] + AIRFRAME_HALF[1]
            && z < b.height + AIRFRAME_HALF[1]
    })
}

/// Control steps (1 s) after the reset during which the speed is not judged.
pub const LAUNCH_STEPS: usize = 5;

/// The states over which `min_speed` is measured: from [`LAUNCH_STEPS`] after the
/// reset to the last state of the flight, without the final state when the
/// episode ended in a crash.
///
/// Why: the reset state's ground speed is set by the scenario (start airspeed
/// 12–16 m/s against up to 8 m/s of wind plus gusts, so 2–3 % of scenarios start
/// below 7 m/s) and no action can change it; the agent needs well under 1 s to
/// accelerate. The state in which a crash is detected is already the collision's
/// (rapier has resolved the contact), so its speed is the impact's, not the
/// flight's. The planner's minimum-speed term scores predicted states, which are
/// all after the current one and never include a crash state (a predicted crash
/// ends the rollout with its own penalty), so agent and metric measure the same
/// thing. Episodes shorter than the launch window use their last flight state.
pub fn flight_window<'a>(run: &'a [&'a Vec<f32>], crashed: bool) -> &'a [&'a Vec<f32>] {
    if run.is_empty() {
        return run;
    }
    let last = run.len() - 1;
    let hi = if crashed {
        last.saturating_sub(1)
    } else {
        last
    };
    &run[LAUNCH_STEPS.min(hi)..=hi]
}

/// An outcome with no states.
pub fn empty_outcome(reason: &str) -> Outcome {
    Outcome {
        success: false,
        steps: 0,
        terminated: false,
        truncated: false,
        reason: reason.to_string(),
        metrics: BTreeMap::new(),
    }
}

/// Outcome and metrics of a (possibly predicted) state sequence: it ends at the
/// first goal reached (success), the first crash, or the horizon (timeout).
///
/// Metrics: `time_to_goal` (s; the horizon time, 60 s, when no goal was reached),
/// `distance_travelled` (m, path length), `battery_left` (fraction of a full
/// battery), `min_speed` (m/s, minimum ground speed over the flight, see
/// [`flight_window`]),
/// `min_altitude` (m), `final_goal_distance` (m, to the nearer goal at the end),
/// `goal_index` (0 or 1, −1 when none was reached).
pub fn outcome_from_states(m: &Mission, states: &[Vec<f32>]) -> Outcome {
    let usable: Vec<&Vec<f32>> = states
        .iter()
        .take(HORIZON + 1)
        .filter(|s| s.len() > idx::PAYLOAD)
        .collect();
    if usable.is_empty() {
        return empty_outcome("no_states");
    }
    let mut end = usable.len() - 1;
    let mut reason = "timeout";
    let mut goal = -1.0;
    for (i, s) in usable.iter().enumerate().skip(1) {
        if crashed(m, s) {
            end = i;
            reason = "crash";
            break;
        }
        if let Some(g) = reached_goal(m, s) {
            end = i;
            reason = "success";
            goal = g as f64;
            break;
        }
    }
    if reason == "timeout" && end < HORIZON {
        reason = "incomplete";
    }
    let run = &usable[..=end];
    let mut path = 0.0f64;
    for w in run.windows(2) {
        let d = (0..3)
            .map(|k| (w[1][k] - w[0][k]) as f64)
            .map(|d| d * d)
            .sum::<f64>()
            .sqrt();
        path += d;
    }
    let min_speed = flight_window(run, reason == "crash")
        .iter()
        .map(|s| ground_speed(s) as f64)
        .fold(f64::INFINITY, f64::min);
    let min_alt = run
        .iter()
        .map(|s| s[idx::Z] as f64)
        .fold(f64::INFINITY, f64::min);
    let last = run[end];
    let success = reason == "success";
    let mut metrics = BTreeMap::new();
    metrics.insert(
        "time_to_goal".to_string(),
        if success {
            end as f64 * DT as f64
        } else {
            HORIZON as f64 * DT as f64
        },
    );
    metrics.insert("distance_travelled".to_string(), path);
    metrics.insert("battery_left".to_string(), last[idx::BATTERY] as f64);
    metrics.insert("min_speed".to_string(), min_speed);
    metrics.insert("min_altitude".to_string(), min_alt);
    metrics.insert(
        "final_goal_distance".to_string(),
        goal_distance(m, last) as f64,
    );
    metrics.insert("goal_index".to_string(), goal);
    Outcome {
        success,
        steps: end,
        terminated: success || reason == "crash",
        truncated: reason == "timeout",
        reason: reason.to_string(),
        metrics,
    }
}
