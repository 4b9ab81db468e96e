//! The UAV's candidate behaviour symmetries (report §4.4.2 names the first two):
//! a horizontal translation of the whole flight (100 m in a direction set by
//! `u`), a vertical one (25 m up or down), a rotation about the vertical axis
//! through the start (by up to a quarter turn either way) and the mirror image
//! in the start heading's vertical plane (y → −y: roll, yaw, their rates, the
//! wind's y component, aileron and rudder change sign). Goals move with the
//! flight; events are kept (they name goals and the ground, not directions);
//! the scenario is kept as it is.

use super::idx::*;
use super::pilot::wrap;
use super::{STATE_DIM, TASK_DIM};
use crate::contract::{AppError, SymmetryCandidate, Trajectory};

const NAMES: [(&str, &str); 4] = [
    (
        "translate_xy",
        "move the whole flight and its goals 100 m horizontally",
    ),
    (
        "translate_z",
        "move the whole flight and its goals 25 m up or down",
    ),
    (
        "rotate_z",
        "turn the whole flight and its goals, wind included, about the vertical through the start",
    ),
    (
        "mirror",
        "mirror the flight in the vertical east–up plane through the start (y → −y)",
    ),
];

/// What the discriminator reads relative to the start: the horizontal
/// position (state x, y and the goals' x, y). The world has no horizontal
/// structure — no terrain, uniform wind — so an absolute x or y only tells
/// where a flight started (every recorded flight starts at the origin); the
/// altitude stays absolute because the world does have structure in z: the
/// ground at z = 0 (take-off, landing, ground contact) and the air density and
/// temperature that change with height. A translation in z is therefore still
/// visible to the discriminator through the altitude the dynamics happen at;
/// one in x or y only through dynamics that depend on where they happen.
pub fn relative_dims() -> Vec<(usize, Vec<usize>)> {
    vec![(X, vec![0, 3]), (Y, vec![1, 4])]
}

/// The candidates, in a fixed order.
pub fn candidates() -> Vec<SymmetryCandidate> {
    NAMES
        .iter()
        .map(|(n, d)| SymmetryCandidate::new(n, d))
        .collect()
}

/// `t` under the candidate `name`; `u` in [0, 1) sets the amount.
pub fn transform(t: &Trajectory, name: &str, u: f64) -> Result<Trajectory, AppError> {
    let u = u as f32;
    let mut out = t.clone();
    let state = |f: &dyn Fn(&mut [f32])| -> Vec<Vec<f32>> {
        t.states
            .iter()
            .map(|s| {
                let mut o = s.clone();
                if o.len() == STATE_DIM {
                    f(&mut o);
                }
                o
            })
            .collect()
    };
    let task = |f: &dyn Fn(&mut [f32])| -> Vec<Vec<f32>> {
        t.tasks
            .iter()
            .map(|s| {
                let mut o = s.clone();
                if o.len() == TASK_DIM {
                    f(&mut o);
                }
                o
            })
            .collect()
    };
    match name {
        "translate_xy" => {
            let th = u * std::f32::consts::TAU;
            let (dx, dy) = (100.0 * th.cos(), 100.0 * th.sin());
            out.states = state(&|s| {
                s[X] += dx;
                s[Y] += dy;
            });
            out.tasks = task(&|g| {
                for k in [0, 3] {
                    g[k] += dx;
                    g[k + 1] += dy;
                }
            });
        }
        "translate_z" => {
            let dz = if u < 0.5 { -25.0 } else { 25.0 };
            out.states = state(&|s| s[Z] += dz);
            out.tasks = task(&|g| {
                g[2] += dz;
                g[5] += dz;
            });
        }
        "rotate_z" => {
            let th = (2.0 * u - 1.0) * std::f32::consts::FRAC_PI_2;
            let (c, sn) = (th.cos(), th.sin());
            let (x0, y0) = t
                .states
                .first()
                .filter(|s| s.len() == STATE_DIM)
                .map_or((0.0, 0.0), |s| (s[X], s[Y]));
            let rot = move |x: f32, y: f32| (c * x - sn * y, sn * x + c * y);
            out.states = state(&|s| {
                let (x, y) = rot(s[X] - x0, s[Y] - y0);
                (s[X], s[Y]) = (x + x0, y + y0);
                (s[VX], s[VY]) = rot(s[VX], s[VY]);
                (s[WIND_X], s[WIND_Y]) = rot(s[WIND_X], s[WIND_Y]);
                s[YAW] = wrap(s[YAW] + th);
            });
            out.tasks = task(&|g| {
                for k in [0, 3] {
                    let (x, y) = rot(g[k] - x0, g[k + 1] - y0);
                    (g[k], g[k + 1]) = (x + x0, y + y0);
                }
            });
        }
        "mirror" => {
            let y0 = t
                .states
                .first()
                .filter(|s| s.len() == STATE_DIM)
                .map_or(0.0, |s| s[Y]);
            out.states = state(&|s| {
                s[Y] = 2.0 * y0 - s[Y];
                for i in [VY, ROLL, YAW, ROLL_RATE, YAW_RATE, WIND_Y] {
                    s[i] = -s[i];
                }
            });
            out.tasks = task(&|g| {
                g[1] = 2.0 * y0 - g[1];
                g[4] = 2.0 * y0 - g[4];
            });
            out.actions = t
                .actions
                .iter()
                .map(|a| {
                    let mut o = a.clone();
                    // aileron and rudder
                    for i in [0, 2] {
                        if let Some(v) = o.get_mut(i) {
                            *v = -*v;
                        }
                    }
                    o
                })
                .collect();
        }
        _ => {
            return Err(AppError::field(
                "symmetry",
                format!(
                    "unknown UAV transformation `{name}`; known: {}",
                    NAMES.map(|n| n.0).join(", ")
                ),
            ));
        }
    }
    Ok(out)
}
