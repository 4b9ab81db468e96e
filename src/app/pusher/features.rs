//! The Pusher's expert-proposed abstract features (report §4.4.1): contact
//! events per arm part and wall (from the recorded `contact` events), push vs
//! bounce by contact length, the ball's momentum change, arm rotation direction
//! (always and during contact), hand–ball and ball–target distance bands, ball
//! motion and heading.
//!
//! Row `t` describes control step `t`, from state `t` to state `t + 1`. A contact
//! that starts at step `s` (first touching state `s`) and ends at step `e` (first
//! free state `e`) covers rows `s − 1 … e − 2`.

use crate::contract::{AbstractFeature, Phase, Trajectory};

use super::sim::PARTS;
use super::{
    PUSH_MIN_STEPS, S_BALL_M, S_BALL_VX, S_BALL_VY, S_BALL_X, S_BALL_Y, S_HAND_X, S_HAND_Y, S_Q1,
    S_Q2,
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

/// Per-part contact rows: `touch[p][t]` is true when part `p` touches the ball
/// during row `t`.
fn contact_rows(t: &Trajectory) -> Vec<Vec<bool>> {
    let n = t.actions.len();
    let mut touch = vec![vec![false; n]; PARTS.len()];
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
