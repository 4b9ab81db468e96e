//! The UAV's expert-proposed abstract features (report §4.4.1): distance to the
//! nearest goal, which goal is being approached, climbing/descending, gliding vs
//! throttle on, roll and yaw change bands, bank, pitch attitude, altitude change
//! vs horizontal change, altitude relative to the nearest goal, ground speed,
//! heading relative to the nearest goal and flying near the ground.
//!
//! Row `t` describes control step `t`, from state `t` to state `t + 1` under
//! action `t`.

use crate::contract::{AbstractFeature, Trajectory};

use super::NEAR_GROUND_ALT;
use super::idx;

/// Throttle (fraction) below which the UAV counts as gliding.
pub const GLIDE_THROTTLE: f64 = 0.05;

const POS: [&str; 3] = ["state.x", "state.y", "state.z"];
const GOALS: [&str; 6] = [
    "task.goal0_x",
    "task.goal0_y",
    "task.goal0_z",
    "task.goal1_x",
    "task.goal1_y",
    "task.goal1_z",
];

fn reads<'a>(parts: &[&[&'a str]]) -> Vec<&'a str> {
    parts.iter().flat_map(|p| p.iter().copied()).collect()
}

/// The feature declarations, in column order of [`values`].
pub fn features() -> Vec<AbstractFeature> {
    let vel = ["state.vx", "state.vy", "state.vz"];
    let pos_goals = reads(&[&POS, &GOALS]);
    let approach = reads(&[&POS, &vel, &GOALS]);
    let bearing = reads(&[&POS, &vel[..2], &GOALS]);
    vec![
        AbstractFeature::continuous(
            "goal_distance",
            "the distance to the nearest goal",
            "m",
            &[25.0, 75.0, 150.0],
            &["at", "near", "mid", "far"],
            &pos_goals,
        ),
        AbstractFeature::categorical(
            "approached_goal",
            "the goal being approached",
            &[
                ("none", "approaching no goal"),
                ("goal0", "approaching goal 0"),
                ("goal1", "approaching goal 1"),
            ],
            &approach,
        ),
        AbstractFeature::categorical(
            "vertical_motion",
            "the vertical motion",
            &[
                ("descending", "descending"),
                ("level", "level flight"),
                ("climbing", "climbing"),
            ],
            &["state.vz"],
        ),
        AbstractFeature::binary(
            "gliding",
            "gliding (no thrust)",
            &["action.thrust", "state.battery"],
        ),
        AbstractFeature::continuous(
            "roll_change",
            "the roll change per step",
            "rad",
            &[0.02, 0.1],
            &["steady", "moderate", "sharp"],
            &["state.roll"],
        ),
        AbstractFeature::continuous(
            "yaw_change",
            "the yaw change per step",
            "rad",
            &[0.02, 0.1],
            &["steady", "moderate", "sharp"],
            &["state.yaw"],
        ),
        AbstractFeature::categorical(
            "bank",
            "the bank angle",
            &[
                ("left", "banking left"),
                ("level", "wings level"),
                ("right", "banking right"),
            ],
            &["state.roll"],
        ),
        AbstractFeature::continuous(
            "climb_ratio",
            "the ratio of vertical to horizontal speed",
            "",
            &[0.1, 0.3],
            &["horizontal", "mixed", "vertical"],
            &vel,
        ),
        AbstractFeature::categorical(
            "altitude_vs_goal",
            "the altitude relative to the nearest goal",
            &[
                ("below", "flying more than 10 m below the nearest goal"),
                ("level", "flying within 10 m of the nearest goal's altitude"),
                ("above", "flying more than 10 m above the nearest goal"),
            ],
            &pos_goals,
        ),
        AbstractFeature::continuous(
            "speed",
            "the ground speed",
            "m/s",
            &[10.0, 16.0, 20.0],
            &["slow", "cruise", "fast", "very_fast"],
            &vel,
        ),
        AbstractFeature::categorical(
            "goal_bearing",
            "the heading relative to the nearest goal",
            &[
                ("aligned", "heading within 30° of the nearest goal"),
                ("oblique", "heading 30–90° off the nearest goal"),
                ("away", "heading away from the nearest goal"),
            ],
            &bearing,
        ),
        AbstractFeature::binary("near_ground", "flying near the ground", &["state.z"]),
        AbstractFeature::categorical(
            "pitch_attitude",
            "the pitch attitude",
            &[
                ("down", "nose down"),
                ("level", "nose level"),
                ("up", "nose up"),
            ],
            &["state.pitch"],
        ),
        AbstractFeature::continuous(
            "throttle",
            "the throttle",
            "",
            &[0.3, 0.7],
            &["low", "medium", "high"],
            &["action.thrust"],
        ),
    ]
}

fn wrap(a: f64) -> f64 {
    let tau = std::f64::consts::TAU;
    let mut a = a % tau;
    if a > std::f64::consts::PI {
        a -= tau;
    } else if a < -std::f64::consts::PI {
        a += tau;
    }
    a
}

fn band3(x: f64, lo: f64, hi: f64) -> f64 {
    if x < lo {
        0.0
    } else if x > hi {
        2.0
    } else {
        1.0
    }
}

/// Raw feature values, one row per control step (see [`features`]).
pub fn values(t: &Trajectory) -> Vec<Vec<f64>> {
    let n = t.actions.len();
    let g = |v: &[f32], i: usize| v.get(i).copied().unwrap_or(0.0) as f64;
    (0..n)
        .map(|r| {
            let s0 = &t.states[r];
            let s = &t.states[(r + 1).min(t.states.len() - 1)];
            let task: &[f32] = t
                .tasks
                .get(r + 1)
                .or(t.tasks.last())
                .map_or(&[], |v| v.as_slice());
            let a = &t.actions[r];
            let p = [g(s, idx::X), g(s, idx::Y), g(s, idx::Z)];
            let v = [g(s, idx::VX), g(s, idx::VY), g(s, idx::VZ)];
            let goals = [
                [g(task, 0), g(task, 1), g(task, 2)],
                [g(task, 3), g(task, 4), g(task, 5)],
            ];
            let dist = |k: usize| {
                ((goals[k][0] - p[0]).powi(2)
                    + (goals[k][1] - p[1]).powi(2)
                    + (goals[k][2] - p[2]).powi(2))
                .sqrt()
            };
            let d = [dist(0), dist(1)];
            let near = usize::from(d[1] < d[0]);
            // Closing speed towards each goal: −d(distance)/dt = v · unit(goal − p).
            let closing = |k: usize| {
                if d[k] < 1e-6 {
                    return 0.0;
                }
                (0..3)
                    .map(|i| v[i] * (goals[k][i] - p[i]) / d[k])
                    .sum::<f64>()
            };
            let (c0, c1) = (closing(0), closing(1));
            let approached = if c0.max(c1) < 2.0 {
                0.0
            } else if c0 >= c1 {
                1.0
            } else {
                2.0
            };
            let thrust = g(a, 3);
            let gliding = thrust < GLIDE_THROTTLE || g(s, idx::BATTERY) <= 0.0;
            let droll = wrap(g(s, idx::ROLL) - g(s0, idx::ROLL)).abs();
            let dyaw = wrap(g(s, idx::YAW) - g(s0, idx::YAW)).abs();
            let hspeed = (v[0] * v[0] + v[1] * v[1]).sqrt();
            let ratio = v[2].abs() / hspeed.max(1e-3);
            let dz = p[2] - goals[near][2];
            let speed = (hspeed * hspeed + v[2] * v[2]).sqrt();
            let (gx, gy) = (goals[near][0] - p[0], goals[near][1] - p[1]);
            let gn = (gx * gx + gy * gy).sqrt();
            let bearing = if gn < 1e-6 || hspeed < 1e-6 {
                0.0
            } else {
                let cos = (v[0] * gx + v[1] * gy) / (gn * hspeed);
                if cos > 30f64.to_radians().cos() {
                    0.0
                } else if cos > 0.0 {
                    1.0
                } else {
                    2.0
                }
            };
            vec![
                d[0].min(d[1]),
                approached,
                band3(v[2], -1.0, 1.0),
                f64::from(u8::from(gliding)),
                droll,
                dyaw,
                band3(g(s, idx::ROLL), -0.15, 0.15),
                ratio,
                band3(dz, -10.0, 10.0),
                speed,
                bearing,
                f64::from(u8::from(p[2] < NEAR_GROUND_ALT as f64)),
                band3(g(s, idx::PITCH), -0.1, 0.1),
                thrust,
            ]
        })
        .collect()
}
