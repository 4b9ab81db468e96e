//! Pusher scenarios: the named parameters, their default range, named conditions,
//! validation (finite, inside the pen, no overlap) and rejection sampling of valid,
//! non-overlapping initial configurations.
//!
//! Parameters (all in SI units, frame of [`super::geometry`]):
//! `ball_x`, `ball_y` (m), `ball_radius` (m, 1–4 cm by default), `ball_density`
//! (kg/m³ of a solid sphere, 200–1200 by default), `target_x`, `target_y` (m, target
//! radius fixed at 5 cm), `q1` (shoulder angle, rad), `q2` (elbow angle, rad; the arm
//! starts at rest). Stochastic scenarios add the hidden `friction`, `restitution`
//! and `ball_damping` (listed in `Scenario::hidden`); deterministic ones use the
//! nominal values of [`super::geometry`].

use std::collections::BTreeMap;

use rand::Rng;

use super::geometry::*;
use crate::app::AppError;
use crate::traj::{Interval, NamedCondition, Scenario, ScenarioRange};

/// Names of the observable scenario parameters, in a fixed order.
pub const OBSERVABLE_PARAMS: [&str; 8] = [
    "ball_x",
    "ball_y",
    "ball_radius",
    "ball_density",
    "target_x",
    "target_y",
    "q1",
    "q2",
];
/// Names of the hidden parameters of stochastic scenarios.
pub const HIDDEN_PARAMS: [&str; 3] = ["friction", "restitution", "ball_damping"];

/// Minimum distance between the ball centre and the target centre at the start (m).
pub const MIN_BALL_TARGET_DIST: f32 = 0.15;
/// Clearance between the ball and the arm at the start (m).
pub const ARM_CLEARANCE: f32 = 0.01;

/// Decoded, validated scenario parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Params {
    /// Ball centre x (m).
    pub ball_x: f32,
    /// Ball centre y (m).
    pub ball_y: f32,
    /// Ball radius (m).
    pub ball_radius: f32,
    /// Ball density (kg/m³, solid sphere).
    pub ball_density: f32,
    /// Target centre x (m).
    pub target_x: f32,
    /// Target centre y (m).
    pub target_y: f32,
    /// Initial shoulder angle (rad).
    pub q1: f32,
    /// Initial elbow angle (rad).
    pub q2: f32,
    /// Ball friction coefficient (hidden in stochastic scenarios).
    pub friction: f32,
    /// Ball restitution (hidden in stochastic scenarios).
    pub restitution: f32,
    /// Ball rolling damping, 1/s (hidden in stochastic scenarios).
    pub ball_damping: f32,
}

impl Params {
    /// Ball mass (kg).
    pub fn ball_mass(&self) -> f32 {
        ball_mass(self.ball_radius, self.ball_density)
    }

    /// Decodes and validates a scenario; the error names the offending field.
    pub fn from_scenario(s: &Scenario) -> Result<Self, AppError> {
        if s.app != "pusher" {
            return Err(AppError::field(
                "app",
                format!("expected `pusher`, got `{}`", s.app),
            ));
        }
        for k in s.params.keys() {
            let known =
                OBSERVABLE_PARAMS.contains(&k.as_str()) || HIDDEN_PARAMS.contains(&k.as_str());
            if !known {
                return Err(AppError::field(format!("params.{k}"), "unknown parameter"));
            }
        }
        for h in &s.hidden {
            if !HIDDEN_PARAMS.contains(&h.as_str()) {
                return Err(AppError::field("hidden", format!("`{h}` cannot be hidden")));
            }
        }
        let get = |name: &str| -> Result<f32, AppError> {
            let v = s.param(name)?;
            if !v.is_finite() {
                return Err(AppError::field(
                    format!("params.{name}"),
                    "must be a finite number",
                ));
            }
            Ok(v as f32)
        };
        let opt = |name: &str, nominal: f32| -> Result<f32, AppError> {
            if s.params.contains_key(name) {
                get(name)
            } else {
                Ok(nominal)
            }
        };
        let p = Params {
            ball_x: get("ball_x")?,
            ball_y: get("ball_y")?,
            ball_radius: get("ball_radius")?,
            ball_density: get("ball_density")?,
            target_x: get("target_x")?,
            target_y: get("target_y")?,
            q1: get("q1")?,
            q2: get("q2")?,
            friction: opt("friction", NOMINAL_FRICTION)?,
            restitution: opt("restitution", NOMINAL_RESTITUTION)?,
            ball_damping: opt("ball_damping", NOMINAL_BALL_DAMPING)?,
        };
        p.check()?;
        Ok(p)
    }

    /// Physical validity: sizes in bounds, everything inside the pen, nothing overlapping.
    pub fn check(&self) -> Result<(), AppError> {
        let bad = |f: &str, m: String| Err(AppError::field(format!("params.{f}"), m));
        if !(0.005..=0.08).contains(&self.ball_radius) {
            return bad(
                "ball_radius",
                format!("{} m is outside [0.005, 0.08] m", self.ball_radius),
            );
        }
        if !(50.0..=20000.0).contains(&self.ball_density) {
            return bad(
                "ball_density",
                format!("{} kg/m³ is outside [50, 20000]", self.ball_density),
            );
        }
        let lim = PEN_HALF - self.ball_radius;
        if self.ball_x.abs() > lim {
            return bad(
                "ball_x",
                format!(
                    "the ball (x = {}, radius {}) is inside a wall: |x| must be ≤ {lim}",
                    self.ball_x, self.ball_radius
                ),
            );
        }
        if self.ball_y.abs() > lim {
            return bad(
                "ball_y",
                format!(
                    "the ball (y = {}, radius {}) is inside a wall: |y| must be ≤ {lim}",
                    self.ball_y, self.ball_radius
                ),
            );
        }
        let tl = PEN_HALF - TARGET_RADIUS;
        if self.target_x.abs() > tl {
            return bad(
                "target_x",
                format!("the target must lie inside the pen: |x| ≤ {tl}"),
            );
        }
        if self.target_y.abs() > tl {
            return bad(
                "target_y",
                format!("the target must lie inside the pen: |y| ≤ {tl}"),
            );
        }
        if self.q2.abs() > ELBOW_LIMIT {
            return bad(
                "q2",
                format!("elbow angle must be within ±{ELBOW_LIMIT} rad"),
            );
        }
        if !(0.0..=2.0).contains(&self.friction) {
            return bad("friction", "must be in [0, 2]".into());
        }
        if !(0.0..=1.0).contains(&self.restitution) {
            return bad("restitution", "must be in [0, 1]".into());
        }
        if !(0.0..=10.0).contains(&self.ball_damping) {
            return bad("ball_damping", "must be in [0, 10] 1/s".into());
        }
        let ball = [self.ball_x, self.ball_y];
        let (elbow, hand) = forward_kinematics(self.q1, self.q2);
        let d_arm = point_segment_distance(ball, [0.0, 0.0], elbow)
            .min(point_segment_distance(ball, elbow, hand))
            - LINK_RADIUS;
        let d_hand = dist(ball, hand) - HAND_RADIUS;
        if d_arm.min(d_hand) < self.ball_radius + ARM_CLEARANCE {
            return bad(
                "ball_x",
                "the ball overlaps the arm (clearance below 1 cm)".into(),
            );
        }
        if dist(ball, [0.0, 0.0]) - self.ball_radius > REACH - 0.02 {
            return bad("ball_x", "the ball starts outside the arm's reach".into());
        }
        Ok(())
    }

    /// The parameters as a scenario (hidden ones only when `stochastic`).
    pub fn to_scenario(&self, seed: u64, stochastic: bool) -> Scenario {
        let mut params = BTreeMap::new();
        let v = [
            self.ball_x,
            self.ball_y,
            self.ball_radius,
            self.ball_density,
            self.target_x,
            self.target_y,
            self.q1,
            self.q2,
        ];
        for (k, x) in OBSERVABLE_PARAMS.iter().zip(v) {
            params.insert((*k).to_string(), round6(x));
        }
        let mut hidden = Vec::new();
        if stochastic {
            for (k, x) in
                HIDDEN_PARAMS
                    .iter()
                    .zip([self.friction, self.restitution, self.ball_damping])
            {
                params.insert((*k).to_string(), round6(x));
                hidden.push((*k).to_string());
            }
        }
        Scenario {
            app: "pusher".into(),
            seed,
            stochastic,
            params,
            hidden,
        }
    }
}

/// Rounds to 6 decimals so scenarios print compactly; the rounded value is what
/// the simulator uses (it reads the scenario back), so replay stays exact.
fn round6(x: f32) -> f64 {
    (x as f64 * 1e6).round() / 1e6
}

/// Euclidean distance.
pub fn dist(a: [f32; 2], b: [f32; 2]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// The default range of every parameter. Positions are sampled in polar form around
/// the shoulder: `ball_dist`/`ball_angle` and `target_dist`/`target_angle` are
/// sampling-only parameters (they can be narrowed in a range too); the Cartesian
/// `ball_x` … limits then filter the draw.
pub fn default_range() -> ScenarioRange {
    let pi = std::f64::consts::PI;
    let mut p = BTreeMap::new();
    let mut put = |k: &str, min: f64, max: f64| {
        p.insert(k.to_string(), Interval { min, max });
    };
    put("ball_radius", 0.01, 0.04);
    put("ball_density", 200.0, 1200.0);
    put("ball_dist", 0.15, 0.48);
    put("ball_angle", -pi, pi);
    put("ball_x", -0.5, 0.5);
    put("ball_y", -0.5, 0.5);
    put("target_dist", 0.10, 0.45);
    put("target_angle", -pi, pi);
    put("target_x", -0.45, 0.45);
    put("target_y", -0.45, 0.45);
    put("q1", -pi, pi);
    put("q2", -2.5, 2.5);
    put("friction", 0.2, 0.6);
    put("restitution", 0.3, 0.7);
    put("ball_damping", 1.0, 2.0);
    ScenarioRange { params: p }
}

/// Named conditions (sub-ranges) for the V&V condition mode.
pub fn conditions() -> Vec<NamedCondition> {
    let c = |name: &str, desc: &str, items: &[(&str, f64, f64)]| NamedCondition {
        name: name.into(),
        description: desc.into(),
        range: ScenarioRange {
            params: items
                .iter()
                .map(|(k, a, b)| (k.to_string(), Interval { min: *a, max: *b }))
                .collect(),
        },
    };
    vec![
        c(
            "small_ball",
            "ball radius below 2 cm",
            &[("ball_radius", 0.01, 0.02)],
        ),
        c(
            "large_ball",
            "ball radius above 3 cm",
            &[("ball_radius", 0.03, 0.04)],
        ),
        c(
            "heavy_ball",
            "dense ball (density above 900 kg/m³)",
            &[("ball_density", 900.0, 1200.0)],
        ),
        c(
            "light_ball",
            "light ball (density below 400 kg/m³)",
            &[("ball_density", 200.0, 400.0)],
        ),
        c(
            "near_target",
            "target close to the shoulder (under 20 cm)",
            &[("target_dist", 0.10, 0.20)],
        ),
        c(
            "far_target",
            "target far from the shoulder (over 35 cm)",
            &[("target_dist", 0.35, 0.45)],
        ),
        c(
            "far_ball",
            "ball far from the shoulder (over 38 cm)",
            &[("ball_dist", 0.38, 0.48)],
        ),
        c(
            "target_east",
            "target in the eastern quadrant",
            &[("target_angle", -0.785, 0.785)],
        ),
    ]
}

/// Checks that a range only names known parameters and has min ≤ max, finite.
pub fn check_range(range: &ScenarioRange) -> Result<(), AppError> {
    let def = default_range();
    for (k, iv) in &range.params {
        if !def.params.contains_key(k) {
            return Err(AppError::field(
                format!("range.params.{k}"),
                "unknown parameter",
            ));
        }
        if !iv.min.is_finite() || !iv.max.is_finite() {
            return Err(AppError::field(
                format!("range.params.{k}"),
                "bounds must be finite",
            ));
        }
        if iv.min > iv.max {
            return Err(AppError::field(
                format!("range.params.{k}"),
                "min must not exceed max",
            ));
        }
    }
    Ok(())
}

/// Draws a valid scenario inside `range` (overlaid on the default range) by rejection.
pub fn sample(
    rng: &mut dyn rand::RngCore,
    range: &ScenarioRange,
    stochastic: bool,
) -> Result<Scenario, AppError> {
    check_range(range)?;
    let r = default_range().overlay(range);
    let iv = |k: &str| r.params[k];
    let u = |rng: &mut dyn rand::RngCore, k: &str| -> f32 {
        let i = iv(k);
        if i.max > i.min {
            rng.random_range(i.min..=i.max) as f32
        } else {
            i.min as f32
        }
    };
    let inside = |k: &str, x: f32| {
        let i = iv(k);
        (x as f64) >= i.min - 1e-9 && (x as f64) <= i.max + 1e-9
    };
    let seed: u64 = rng.random();
    for _ in 0..10_000 {
        let ball_radius = u(rng, "ball_radius");
        let ball_density = u(rng, "ball_density");
        let bd = u(rng, "ball_dist");
        let ba = u(rng, "ball_angle");
        let td = u(rng, "target_dist");
        let ta = u(rng, "target_angle");
        let p = Params {
            ball_x: bd * ba.cos(),
            ball_y: bd * ba.sin(),
            ball_radius,
            ball_density,
            target_x: td * ta.cos(),
            target_y: td * ta.sin(),
            q1: u(rng, "q1"),
            q2: u(rng, "q2"),
            friction: if stochastic {
                u(rng, "friction")
            } else {
                NOMINAL_FRICTION
            },
            restitution: if stochastic {
                u(rng, "restitution")
            } else {
                NOMINAL_RESTITUTION
            },
            ball_damping: if stochastic {
                u(rng, "ball_damping")
            } else {
                NOMINAL_BALL_DAMPING
            },
        };
        let ok = inside("ball_x", p.ball_x)
            && inside("ball_y", p.ball_y)
            && inside("target_x", p.target_x)
            && inside("target_y", p.target_y)
            && dist([p.ball_x, p.ball_y], [p.target_x, p.target_y]) >= MIN_BALL_TARGET_DIST;
        if !ok {
            continue;
        }
        let s = p.to_scenario(seed, stochastic);
        // Validate the rounded values the simulator will actually use.
        if Params::from_scenario(&s).is_ok() {
            return Ok(s);
        }
    }
    Err(AppError::field(
        "range",
        "no valid scenario found in 10000 draws (range too narrow or contradictory)",
    ))
}
