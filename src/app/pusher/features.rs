//! The Pusher's expert-proposed abstract features (report §4.4.1): contact
//! events per arm part and wall (from the recorded `contact` events), push vs
//! bounce by contact length, the ball's momentum change, arm rotation direction
//! (always and during contact), hand–ball and ball–target distance bands, ball
//! motion and heading.
//!
//! Row `t` describes control step `t`, from state `t` to state `t + 1`. A contact
//! that starts at step `s` (first touching state `s`) and ends at step `e` (first
//! free state `e`) covers rows `s − 1 … e − 2`.
//!
//! World-model forecasts (policy `forecast` or `forecast:…`) predict states
//! only, never events: for them (and only when they carry no contact event)
//! contacts are read from the geometry of the states instead —
//! [`touching_by_geometry`]: the ball within [`GEOMETRIC_CONTACT_TOL`] of an arm
//! part's capsule or a wall's inner face — so that their contact features, and
//! the strategies built on them, mean what they mean on simulated trajectories.
//! Simplification: the simulator records a contact at any of its substeps; the
//! geometry sees the states at the two ends of a step only, so a bounce that is
//! over within a step can be missed, and a near miss can count (agreement with
//! the recorded events is measured in a test).

use crate::contract::{AbstractFeature, Phase, Trajectory};

use super::geometry::{
    HAND_RADIUS, LINK_RADIUS, PEN_HALF, forward_kinematics, point_segment_distance,
};
use super::sim::{N_PARTS, PARTS};
use super::{
    PUSH_MIN_STEPS, S_BALL_M, S_BALL_R, S_BALL_VX, S_BALL_VY, S_BALL_X, S_BALL_Y, S_HAND_X,
    S_HAND_Y, S_Q1, S_Q2,
};

/// Mean angular speed (rad/s) above which a joint counts as rotating.
pub const ROTATION_MIN: f64 = 0.5;
/// Half-width (control steps) of the window over which rotation is measured:
/// the net angle change from state `t − W` to state `t + 1 + W`, so single-step
/// torque jitter does not read as a change of direction.
pub const ROTATION_HALF_WINDOW: usize = 2;

const CONTACT_READS: &[&str] = &[
    "state.q1",
    "state.q2",
    "state.ball_x",
    "state.ball_y",
    "state.ball_radius",
];

/// The feature declarations, in column order of [`values`].
pub fn features() -> Vec<AbstractFeature> {
    let rot = [
        ("cw", "the shoulder turning clockwise"),
        ("still", "the shoulder holding still"),
        ("ccw", "the shoulder turning counter-clockwise"),
    ];
    let elbow = [
        ("cw", "the elbow turning clockwise"),
        ("still", "the elbow holding still"),
        ("ccw", "the elbow turning counter-clockwise"),
    ];
    // Contact reads already include the shoulder angle.
    let rot_contact_reads = CONTACT_READS.to_vec();
    vec![
        AbstractFeature::binary(
            "touch_link1",
            "contact between the ball and the upper arm",
            CONTACT_READS,
        ),
        AbstractFeature::binary(
            "touch_link2",
            "contact between the ball and the forearm",
            CONTACT_READS,
        ),
        AbstractFeature::binary(
            "touch_hand",
            "contact between the ball and the hand",
            CONTACT_READS,
        ),
        AbstractFeature::categorical(
            "wall_contact",
            "the wall the ball touches",
            &[
                ("none", "the ball away from the walls"),
                ("east", "the ball touching the east wall"),
                ("west", "the ball touching the west wall"),
                ("north", "the ball touching the north wall"),
                ("south", "the ball touching the south wall"),
            ],
            &["state.ball_x", "state.ball_y", "state.ball_radius"],
        ),
        AbstractFeature::categorical(
            "contact_type",
            "the kind of arm contact",
            &[
                ("none", "no arm contact"),
                ("bounce", "a short arm contact (a bounce)"),
                ("push", "a long arm contact (a push)"),
            ],
            CONTACT_READS,
        ),
        AbstractFeature::continuous(
            "hand_ball_distance",
            "the hand–ball distance",
            "m",
            &[0.05, 0.15, 0.3],
            &["touching", "close", "mid", "far"],
            &[
                "state.hand_x",
                "state.hand_y",
                "state.ball_x",
                "state.ball_y",
            ],
        ),
        AbstractFeature::continuous(
            "ball_target_distance",
            "the ball–target distance",
            "m",
            &[0.05, 0.15, 0.3],
            &["inside", "close", "mid", "far"],
            &[
                "state.ball_x",
                "state.ball_y",
                "task.target_x",
                "task.target_y",
            ],
        ),
        AbstractFeature::categorical(
            "shoulder_rotation",
            "the shoulder's rotation direction",
            &rot,
            &["state.q1"],
        ),
        AbstractFeature::categorical(
            "elbow_rotation",
            "the elbow's rotation direction",
            &elbow,
            &["state.q2"],
        ),
        AbstractFeature::continuous(
            "ball_speed",
            "the ball speed",
            "m/s",
            &[0.05, 0.3],
            &["resting", "slow", "fast"],
            &["state.ball_vx", "state.ball_vy"],
        ),
        AbstractFeature::binary(
            "ball_to_target",
            "the ball moving towards the target",
            &[
                "state.ball_x",
                "state.ball_y",
                "state.ball_vx",
                "state.ball_vy",
                "task.target_x",
                "task.target_y",
            ],
        ),
        AbstractFeature::continuous(
            "momentum_change",
            "the ball's momentum change",
            "kg·m/s",
            &[0.002, 0.02],
            &["none", "small", "large"],
            &["state.ball_vx", "state.ball_vy", "state.ball_mass"],
        ),
        AbstractFeature::categorical(
            "rotation_at_contact",
            "the shoulder's rotation during arm contact",
            &[
                ("none", "no arm contact"),
                ("cw", "the shoulder turning clockwise during arm contact"),
                ("still", "the shoulder holding still during arm contact"),
                (
                    "ccw",
                    "the shoulder turning counter-clockwise during arm contact",
                ),
            ],
            &rot_contact_reads,
        ),
    ]
}

/// Mean angular velocity of joint `j` around row `r` (wrapped angle differences).
fn mean_rate(t: &Trajectory, j: usize, r: usize, dt: f64) -> f64 {
    let last = t.states.len() - 1;
    let a = r.saturating_sub(ROTATION_HALF_WINDOW);
    let b = (r + 1 + ROTATION_HALF_WINDOW).min(last);
    if b <= a {
        return 0.0;
    }
    let q = |i: usize| t.states[i].get(j).copied().unwrap_or(0.0) as f64;
    let mut d = q(b) - q(a);
    let tau = std::f64::consts::TAU;
    d = (d + std::f64::consts::PI).rem_euclid(tau) - std::f64::consts::PI;
    d / ((b - a) as f64 * dt)
}

fn rotation(w: f64) -> f64 {
    if w < -ROTATION_MIN {
        0.0
    } else if w > ROTATION_MIN {
        2.0
    } else {
        1.0
    }
}

/// Largest gap (m) between the ball and a part at which the geometry counts a
/// contact. Chosen on 30 agent episodes (seed 812): at rows the simulator
/// records as arm contact the smaller of the two states' gaps has median 6 mm
/// and 90th percentile 18 mm (the ball is knocked ahead between substeps); at
/// other rows 2% of gaps are below 17 mm.
pub const GEOMETRIC_CONTACT_TOL: f32 = 0.015;

/// Per part (in [`PARTS`] order), whether the ball of state `s` is within
/// [`GEOMETRIC_CONTACT_TOL`] of it: of the upper arm's or forearm's capsule, of
/// the hand's disc, or of a wall's inner face.
pub fn touching_by_geometry(s: &[f32]) -> [bool; N_PARTS] {
    let mut out = [false; N_PARTS];
    let g = |i: usize| s.get(i).copied().unwrap_or(0.0);
    let ball = [g(S_BALL_X), g(S_BALL_Y)];
    let r = g(S_BALL_R).max(0.0) + GEOMETRIC_CONTACT_TOL;
    let (elbow, hand) = forward_kinematics(g(S_Q1), g(S_Q2));
    out[0] = point_segment_distance(ball, [0.0, 0.0], elbow) <= r + LINK_RADIUS;
    out[1] = point_segment_distance(ball, elbow, hand) <= r + LINK_RADIUS;
    let dh = ((ball[0] - hand[0]).powi(2) + (ball[1] - hand[1]).powi(2)).sqrt();
    out[2] = dh <= r + HAND_RADIUS;
    out[3] = ball[0] >= PEN_HALF - r;
    out[4] = ball[0] <= -PEN_HALF + r;
    out[5] = ball[1] >= PEN_HALF - r;
    out[6] = ball[1] <= -PEN_HALF + r;
    out
}

/// Whether `t` is a world-model forecast whose contacts come from geometry.
fn geometric(t: &Trajectory) -> bool {
    (t.policy == "forecast" || t.policy.starts_with("forecast:"))
        && !t.events.iter().any(|e| e.kind == "contact")
}

/// Per-part contact rows: `touch[p][t]` is true when part `p` touches the ball
/// during row `t` (from the recorded events, or for a forecast from the
/// geometry of states `t` and `t + 1`).
fn contact_rows(t: &Trajectory) -> Vec<Vec<bool>> {
    let n = t.actions.len();
    let mut touch = vec![vec![false; n]; PARTS.len()];
    if geometric(t) {
        // row r: touching at either end of the step
        for r in 0..n {
            let at = |i: usize| t.states.get(i).map(|s| touching_by_geometry(s));
            let (a, b) = (at(r), at(r + 1));
            for (p, row) in touch.iter_mut().enumerate() {
                row[r] = a.is_some_and(|x| x[p]) || b.is_some_and(|x| x[p]);
            }
        }
        return touch;
    }
    let mut open: Vec<Option<usize>> = vec![None; PARTS.len()];
    let mark = |p: usize, s: usize, e: usize, touch: &mut Vec<Vec<bool>>| {
        // States s..e-1 touch; rows s-1..e-2.
        for row in touch[p]
            .iter_mut()
            .take(e.saturating_sub(1).min(n))
            .skip(s.saturating_sub(1))
        {
            *row = true;
        }
    };
    for e in t.events.iter().filter(|e| e.kind == "contact") {
        let Some(p) = PARTS.iter().position(|n| *n == e.object) else {
            continue;
        };
        match e.phase {
            Phase::Start => open[p] = Some(e.step),
            Phase::End => {
                if let Some(s) = open[p].take() {
                    mark(p, s, e.step, &mut touch);
                }
            }
            Phase::Instant => {}
        }
    }
    for (p, o) in open.iter().enumerate() {
        if let Some(s) = *o {
            mark(p, s, n + 1, &mut touch);
        }
    }
    touch
}

/// Raw feature values, one row per control step (see [`features`]).
pub fn values(t: &Trajectory, dt: f64) -> Vec<Vec<f64>> {
    let n = t.actions.len();
    let touch = contact_rows(t);
    let arm: Vec<bool> = (0..n)
        .map(|r| touch[0][r] || touch[1][r] || touch[2][r])
        .collect();
    // Push vs bounce: the length of each merged arm touch, given to all its rows.
    let mut kind = vec![0.0; n];
    let mut r = 0;
    while r < n {
        if arm[r] {
            let s = r;
            while r < n && arm[r] {
                r += 1;
            }
            let k = if (r - s) as f64 >= PUSH_MIN_STEPS {
                2.0
            } else {
                1.0
            };
            kind[s..r].iter_mut().for_each(|v| *v = k);
        } else {
            r += 1;
        }
    }
    let target = |row: usize| -> [f64; 2] {
        let tk = t.tasks.get(row).or(t.tasks.last());
        tk.map_or([0.0, 0.0], |v| {
            [
                v.first().copied().unwrap_or(0.0) as f64,
                v.get(1).copied().unwrap_or(0.0) as f64,
            ]
        })
    };
    (0..n)
        .map(|r| {
            let s0 = &t.states[r];
            let s = &t.states[(r + 1).min(t.states.len() - 1)];
            let g = |v: &Vec<f32>, i: usize| v.get(i).copied().unwrap_or(0.0) as f64;
            let wall = (3..7)
                .find(|&p| touch[p][r])
                .map_or(0.0, |p| (p - 2) as f64);
            let (bx, by) = (g(s, S_BALL_X), g(s, S_BALL_Y));
            let (vx, vy) = (g(s, S_BALL_VX), g(s, S_BALL_VY));
            let hand = ((g(s, S_HAND_X) - bx).powi(2) + (g(s, S_HAND_Y) - by).powi(2)).sqrt();
            let tg = target(r + 1);
            let (dx, dy) = (tg[0] - bx, tg[1] - by);
            let target_d = (dx * dx + dy * dy).sqrt();
            let speed = (vx * vx + vy * vy).sqrt();
            let to_target = speed > 0.05 && vx * dx + vy * dy > 0.0;
            let dv = ((vx - g(s0, S_BALL_VX)).powi(2) + (vy - g(s0, S_BALL_VY)).powi(2)).sqrt();
            let dp = dv * g(s, S_BALL_M);
            let shoulder = rotation(mean_rate(t, S_Q1, r, dt));
            vec![
                f64::from(u8::from(touch[0][r])),
                f64::from(u8::from(touch[1][r])),
                f64::from(u8::from(touch[2][r])),
                wall,
                kind[r],
                hand,
                target_d,
                shoulder,
                rotation(mean_rate(t, S_Q2, r, dt)),
                speed,
                f64::from(u8::from(to_target)),
                dp,
                if arm[r] { shoulder + 1.0 } else { 0.0 },
            ]
        })
        .collect()
}
