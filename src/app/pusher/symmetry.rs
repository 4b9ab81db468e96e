//! The Pusher's candidate behaviour symmetries: the seven non-identity elements
//! of the square pen's dihedral group about the shoulder (the pen, the arm's
//! base and the scenario ranges share that centre), applied to a whole
//! trajectory — positions and velocities rotated/reflected, the joint angles
//! turned (a reflection negates both joint angles, their rates and the
//! torques), the target moved with the pen, wall-contact events renamed to the
//! wall that lands where the original wall was. The scenario is kept as it is
//! (nothing downstream of the transformation reads it).

use super::geometry::wrap_angle;
use super::{
    S_BALL_VX, S_BALL_VY, S_BALL_X, S_BALL_Y, S_DQ1, S_DQ2, S_HAND_X, S_HAND_Y, S_Q1, S_Q2,
};
use crate::contract::{AppError, SymmetryCandidate, Trajectory};

/// `(name, quarter turns counter-clockwise, then reflect y → −y, description)`.
const ELEMENTS: [(&str, u8, bool, &str); 7] = [
    (
        "rotate_90",
        1,
        false,
        "rotate the pen a quarter turn counter-clockwise about the shoulder",
    ),
    (
        "rotate_180",
        2,
        false,
        "rotate the pen half a turn about the shoulder",
    ),
    (
        "rotate_270",
        3,
        false,
        "rotate the pen a quarter turn clockwise about the shoulder",
    ),
    (
        "mirror_x",
        0,
        true,
        "mirror the pen in the east–west line through the shoulder (y → −y)",
    ),
    (
        "mirror_y",
        2,
        true,
        "mirror the pen in the north–south line through the shoulder (x → −x)",
    ),
    (
        "mirror_diagonal",
        3,
        true,
        "mirror the pen in its south-west–north-east diagonal (x ↔ y)",
    ),
    (
        "mirror_antidiagonal",
        1,
        true,
        "mirror the pen in its north-west–south-east diagonal",
    ),
];

/// Wall names with their outward directions.
const WALLS: [(&str, [f32; 2]); 4] = [
    ("wall_east", [1.0, 0.0]),
    ("wall_north", [0.0, 1.0]),
    ("wall_west", [-1.0, 0.0]),
    ("wall_south", [0.0, -1.0]),
];

/// The candidates, in a fixed order.
pub fn candidates() -> Vec<SymmetryCandidate> {
    ELEMENTS
        .iter()
        .map(|(n, _, _, d)| SymmetryCandidate::new(n, d))
        .collect()
}

#[derive(Clone, Copy)]
struct Element {
    k: u8,
    reflect: bool,
}

impl Element {
    fn point(self, [x, y]: [f32; 2]) -> [f32; 2] {
        let (mut a, mut b) = (x, y);
        for _ in 0..self.k {
            (a, b) = (-b, a);
        }
        if self.reflect { [a, -b] } else { [a, b] }
    }
    fn sign(self) -> f32 {
        if self.reflect { -1.0 } else { 1.0 }
    }
    fn state(self, s: &[f32]) -> Vec<f32> {
        let mut o = s.to_vec();
        if o.len() <= S_HAND_Y {
            return o;
        }
        let m = self.sign();
        o[S_Q1] = wrap_angle(m * (s[S_Q1] + f32::from(self.k) * std::f32::consts::FRAC_PI_2));
        o[S_Q2] = m * s[S_Q2];
        o[S_DQ1] = m * s[S_DQ1];
        o[S_DQ2] = m * s[S_DQ2];
        for (ix, iy) in [
            (S_BALL_X, S_BALL_Y),
            (S_BALL_VX, S_BALL_VY),
            (S_HAND_X, S_HAND_Y),
        ] {
            [o[ix], o[iy]] = self.point([s[ix], s[iy]]);
        }
        o
    }
    fn wall(self, name: &str) -> Option<&'static str> {
        let dir = WALLS.iter().find(|(n, _)| *n == name)?.1;
        let d = self.point(dir);
        WALLS
            .iter()
            .find(|(_, w)| (w[0] - d[0]).abs() + (w[1] - d[1]).abs() < 1e-3)
            .map(|(n, _)| *n)
    }
}

/// `t` under the candidate `name` (see the module docs).
pub fn transform(t: &Trajectory, name: &str) -> Result<Trajectory, AppError> {
    let Some(&(_, k, reflect, _)) = ELEMENTS.iter().find(|e| e.0 == name) else {
        return Err(AppError::field(
            "symmetry",
            format!(
                "unknown Pusher transformation `{name}`; known: {}",
                ELEMENTS.map(|e| e.0).join(", ")
            ),
        ));
    };
    let g = Element { k, reflect };
    let mut out = t.clone();
    out.states = t.states.iter().map(|s| g.state(s)).collect();
    out.tasks = t
        .tasks
        .iter()
        .map(|task| {
            let mut o = task.clone();
            if o.len() >= 2 {
                [o[0], o[1]] = g.point([task[0], task[1]]);
            }
            o
        })
        .collect();
    out.actions = t
        .actions
        .iter()
        .map(|a| a.iter().map(|v| g.sign() * v).collect())
        .collect();
    for e in &mut out.events {
        if let Some(w) = g.wall(&e.object) {
            e.object = w.to_string();
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn walls_follow_the_pen_and_the_group_closes() {
        let r90 = Element {
            k: 1,
            reflect: false,
        };
        assert_eq!(r90.wall("wall_east"), Some("wall_north"));
        assert_eq!(r90.wall("wall_south"), Some("wall_east"));
        let mx = Element {
            k: 0,
            reflect: true,
        };
        assert_eq!(mx.wall("wall_north"), Some("wall_south"));
        assert_eq!(mx.wall("wall_east"), Some("wall_east"));
        // the diagonal mirror swaps x and y
        let diag = Element {
            k: 3,
            reflect: true,
        };
        assert_eq!(diag.point([0.3, -0.1]), [-0.1, 0.3]);
        // the hand stays the forward kinematics of the transformed joint angles
        let s = super::super::state_vector(0.7, -0.9, 1.0, 2.0, [0.2, 0.1], [0.5, -0.2], 0.02, 0.1);
        for (n, k, reflect, _) in ELEMENTS {
            let o = Element { k, reflect }.state(&s);
            let (_, hand) = super::super::geometry::forward_kinematics(o[S_Q1], o[S_Q2]);
            assert!(
                (hand[0] - o[S_HAND_X]).abs() < 1e-5 && (hand[1] - o[S_HAND_Y]).abs() < 1e-5,
                "{n}: hand {hand:?} vs {:?}",
                [o[S_HAND_X], o[S_HAND_Y]]
            );
        }
    }
}
