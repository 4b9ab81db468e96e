//! Fixed geometry and physical constants of the Pusher pen and arm, and the small
//! kinematic helpers (forward/inverse kinematics) shared by the simulator, the scene,
//! the renderer and the expert planner.
//!
//! Frame: metres, origin at the arm's shoulder in the centre of the pen, x east,
//! y north, angles counter-clockwise from +x. The table is horizontal (top-down
//! view), so there is no gravity in the plane; rolling resistance of the ball is
//! modelled as linear damping.

/// Half side of the square pen's interior (the pen is 1 m × 1 m).
pub const PEN_HALF: f32 = 0.5;
/// Half thickness of each wall (walls are 5 cm thick, outside the interior).
pub const WALL_HALF_THICK: f32 = 0.025;
/// Upper-arm (shoulder → elbow) length.
pub const L1: f32 = 0.30;
/// Forearm (elbow → hand centre) length.
pub const L2: f32 = 0.25;
/// Radius of the capsules that model the two links (3 cm thick links).
pub const LINK_RADIUS: f32 = 0.015;
/// Radius of the hand (a disc at the end of the forearm).
pub const HAND_RADIUS: f32 = 0.025;
/// Mass of the upper arm (kg).
pub const LINK1_MASS: f32 = 1.0;
/// Mass of the forearm including the hand (kg).
pub const LINK2_MASS: f32 = 0.6;
/// Elbow joint limit (|q2| ≤ this, radians).
pub const ELBOW_LIMIT: f32 = 2.8;
/// Torque bounds of the shoulder and elbow motors (N·m).
pub const TORQUE_MAX: [f32; 2] = [1.5, 0.75];
/// Angular damping of the links (joint friction), 1/s.
pub const LINK_DAMPING: f32 = 1.0;
/// Radius of the circular target (m). Success: the ball centre enters it.
pub const TARGET_RADIUS: f32 = 0.05;
/// Control period (s).
pub const DT: f32 = 0.05;
/// Physics sub-steps per control step (12.5 ms each).
pub const SUBSTEPS: usize = 4;
/// Episode horizon in control steps (10 s).
pub const HORIZON: usize = 200;
/// Furthest the arm can touch, measured from the shoulder: L1 + L2 + hand radius.
pub const REACH: f32 = L1 + L2 + HAND_RADIUS;
/// Ball speed (m/s) below which a ball outside the reach counts as lost.
pub const LOST_SPEED: f32 = 0.05;
/// Consecutive control steps a ball must stay out of reach and slow to be lost for good.
pub const LOST_STEPS: usize = 5;
/// Nominal (deterministic-variant) ball–surface friction coefficient.
pub const NOMINAL_FRICTION: f32 = 0.4;
/// Nominal (deterministic-variant) restitution.
pub const NOMINAL_RESTITUTION: f32 = 0.5;
/// Nominal (deterministic-variant) rolling damping of the ball (1/s).
pub const NOMINAL_BALL_DAMPING: f32 = 1.5;
/// Stochastic variant: standard deviation of the per-step action noise, as a
/// fraction of the torque bound.
pub const ACTION_NOISE: f32 = 0.05;
/// Stochastic variant: standard deviation of the per-step process noise on the
/// ball velocity (m/s).
pub const BALL_VEL_NOISE: f32 = 0.01;

/// Wraps an angle to (−π, π].
pub fn wrap_angle(a: f32) -> f32 {
    let two_pi = std::f32::consts::TAU;
    let mut x = a % two_pi;
    if x > std::f32::consts::PI {
        x -= two_pi;
    } else if x <= -std::f32::consts::PI {
        x += two_pi;
    }
    x
}

/// Elbow and hand positions for joint angles `q1` (shoulder, absolute) and `q2` (elbow, relative).
pub fn forward_kinematics(q1: f32, q2: f32) -> ([f32; 2], [f32; 2]) {
    let elbow = [L1 * q1.cos(), L1 * q1.sin()];
    let a = q1 + q2;
    let hand = [elbow[0] + L2 * a.cos(), elbow[1] + L2 * a.sin()];
    (elbow, hand)
}

/// Joint angles that put the hand centre at `p` (clamped to the workspace), for the
/// elbow sign `elbow_sign` (+1 or −1).
pub fn inverse_kinematics(p: [f32; 2], elbow_sign: f32) -> (f32, f32) {
    let r2 = p[0] * p[0] + p[1] * p[1];
    let r = r2.sqrt().clamp(0.06, L1 + L2 - 1e-3);
    let c2 = ((r * r - L1 * L1 - L2 * L2) / (2.0 * L1 * L2)).clamp(-1.0, 1.0);
    let q2 = (elbow_sign * c2.acos()).clamp(-ELBOW_LIMIT, ELBOW_LIMIT);
    let phi = p[1].atan2(p[0]);
    let q1 = phi - (L2 * q2.sin()).atan2(L1 + L2 * q2.cos());
    (wrap_angle(q1), q2)
}

/// Distance from point `p` to the segment `a`–`b`.
pub fn point_segment_distance(p: [f32; 2], a: [f32; 2], b: [f32; 2]) -> f32 {
    let ab = [b[0] - a[0], b[1] - a[1]];
    let ap = [p[0] - a[0], p[1] - a[1]];
    let len2 = ab[0] * ab[0] + ab[1] * ab[1];
    let t = if len2 > 0.0 {
        ((ap[0] * ab[0] + ap[1] * ab[1]) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let d = [ap[0] - t * ab[0], ap[1] - t * ab[1]];
    (d[0] * d[0] + d[1] * d[1]).sqrt()
}

/// Mass (kg) of a ball of radius `r` (m) and density `rho` (kg/m³): a solid sphere.
pub fn ball_mass(r: f32, rho: f32) -> f32 {
    rho * 4.0 / 3.0 * std::f32::consts::PI * r * r * r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inverse_kinematics_inverts_forward_kinematics() {
        for &(q1, q2) in &[(0.3f32, 1.0f32), (-2.0, -0.7), (2.9, 2.0), (-0.1, -2.5)] {
            let (_, hand) = forward_kinematics(q1, q2);
            let (a, b) = inverse_kinematics(hand, q2.signum());
            let (_, back) = forward_kinematics(a, b);
            assert!((back[0] - hand[0]).abs() < 1e-4 && (back[1] - hand[1]).abs() < 1e-4);
        }
    }

    #[test]
    fn wrap_angle_stays_in_range() {
        for a in [-10.0f32, -3.2, 0.0, 3.2, 7.0] {
            let w = wrap_angle(a);
            assert!(w > -std::f32::consts::PI - 1e-6 && w <= std::f32::consts::PI + 1e-6);
            assert!(
                ((a - w) / std::f32::consts::TAU).fract().abs() < 1e-4
                    || ((a - w) / std::f32::consts::TAU).fract().abs() > 1.0 - 1e-4
            );
        }
    }
}
