//! UAV scenarios: the parameter list with its default [`ScenarioRange`], the named
//! V&V conditions, sampling, validation and the parsed [`Mission`] the simulator,
//! scene and agent work from.
//!
//! Goals are placed in polar coordinates around the start (distance, bearing from
//! world +x, altitude), so that a "headwind" is simply wind coming from around +x
//! (`wind_from` ≈ 0): every goal lies within ±75° of +x.

use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::app::AppError;
use crate::traj::{Interval, NamedCondition, Scenario, ScenarioRange};

/// Radius (m) within which a goal counts as reached (3-D distance).
pub const GOAL_RADIUS: f32 = 20.0;
/// Altitude (m) below which the UAV is "near the ground".
pub const NEAR_GROUND_ALT: f32 = 10.0;
/// Parameters hidden from the agent and world models in the stochastic variant.
pub const STOCHASTIC_HIDDEN: &[&str] = &["turbulence"];

/// (name, min, max, unit, description) of every scenario parameter.
pub const PARAMS: &[(&str, f64, f64, &str, &str)] = &[
    ("start_alt", 40.0, 80.0, "m", "start altitude above ground"),
    (
        "start_yaw",
        -1.0,
        1.0,
        "rad",
        "start heading (math angle from +x)",
    ),
    (
        "start_speed",
        12.0,
        16.0,
        "m/s",
        "start airspeed along the heading",
    ),
    (
        "goal0_distance",
        150.0,
        420.0,
        "m",
        "horizontal distance of goal 0 from the start",
    ),
    (
        "goal0_bearing",
        -1.3,
        1.3,
        "rad",
        "bearing of goal 0 from the start (math angle)",
    ),
    ("goal0_alt", 20.0, 110.0, "m", "altitude of goal 0"),
    (
        "goal1_distance",
        150.0,
        420.0,
        "m",
        "horizontal distance of goal 1 from the start",
    ),
    (
        "goal1_bearing",
        -1.3,
        1.3,
        "rad",
        "bearing of goal 1 from the start (math angle)",
    ),
    ("goal1_alt", 20.0, 110.0, "m", "altitude of goal 1"),
    (
        "wind_speed",
        0.0,
        8.0,
        "m/s",
        "steady horizontal wind speed at 50 m",
    ),
    (
        "wind_from",
        -std::f64::consts::PI,
        std::f64::consts::PI,
        "rad",
        "direction the wind comes from (0 = from +x, a headwind)",
    ),
    ("wind_vertical", -0.5, 0.5, "m/s", "steady vertical wind"),
    (
        "gust_amplitude",
        0.0,
        2.5,
        "m/s",
        "amplitude of the deterministic gusts",
    ),
    ("temperature", -20.0, 40.0, "°C", "ambient temperature"),
    ("payload", 0.0, 1.5, "kg", "payload mass"),
    (
        "battery_init",
        0.3,
        1.0,
        "1",
        "initial battery charge (before temperature derating)",
    ),
    (
        "n_buildings",
        0.0,
        2.0,
        "1",
        "number of box buildings (integer)",
    ),
    (
        "turbulence",
        0.0,
        1.5,
        "m/s",
        "turbulence intensity (stochastic variant only; hidden)",
    ),
];

/// The default range of every parameter.
pub fn default_range() -> ScenarioRange {
    ScenarioRange {
        params: PARAMS
            .iter()
            .map(|(n, lo, hi, ..)| (n.to_string(), Interval { min: *lo, max: *hi }))
            .collect(),
    }
}

fn cond(name: &str, description: &str, ivs: &[(&str, f64, f64)]) -> NamedCondition {
    NamedCondition {
        name: name.into(),
        description: description.into(),
        range: ScenarioRange {
            params: ivs
                .iter()
                .map(|(n, lo, hi)| (n.to_string(), Interval { min: *lo, max: *hi }))
                .collect(),
        },
    }
}

/// The eight named conditions of the V&V condition mode.
pub fn conditions() -> Vec<NamedCondition> {
    vec![
        cond(
            "calm",
            "little wind and no gusts",
            &[("wind_speed", 0.0, 1.5), ("gust_amplitude", 0.0, 0.5)],
        ),
        cond(
            "strong_headwind",
            "a strong wind from the direction of the goals",
            &[("wind_speed", 6.0, 8.0), ("wind_from", -0.6, 0.6)],
        ),
        cond(
            "tailwind",
            "a strong wind from behind",
            &[
                ("wind_speed", 6.0, 8.0),
                ("wind_from", 2.6, std::f64::consts::PI),
            ],
        ),
        cond(
            "heavy_payload",
            "a payload of more than 1.1 kg",
            &[("payload", 1.1, 1.5)],
        ),
        cond(
            "light_payload",
            "a payload of less than 0.3 kg",
            &[("payload", 0.0, 0.3)],
        ),
        cond(
            "cold_battery",
            "a cold day (below −5 °C) that derates the battery",
            &[("temperature", -20.0, -5.0)],
        ),
        cond(
            "low_battery",
            "the battery starts less than half charged",
            &[("battery_init", 0.3, 0.45)],
        ),
        cond(
            "high_goals",
            "both goals above 80 m",
            &[("goal0_alt", 80.0, 110.0), ("goal1_alt", 80.0, 110.0)],
        ),
    ]
}

/// A box building (centre on the ground, half extents).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Building {
    /// Centre x, y (m).
    pub center: [f32; 2],
    /// Half extents x, y (m).
    pub half: [f32; 2],
    /// Height (m).
    pub height: f32,
}

/// A scenario parsed into the quantities the simulator needs.
#[derive(Clone, Debug, PartialEq)]
pub struct Mission {
    /// Start position (m, world ENU).
    pub start: [f32; 3],
    /// Start heading (rad).
    pub start_yaw: f32,
    /// Start airspeed (m/s).
    pub start_speed: f32,
    /// Goal positions (m).
    pub goals: [[f32; 3]; 2],
    /// Steady wind speed, direction it comes from, vertical component.
    pub wind: [f32; 3],
    /// Gust amplitude (m/s).
    pub gust_amplitude: f32,
    /// Temperature (°C).
    pub temperature: f32,
    /// Payload (kg).
    pub payload: f32,
    /// Initial charge before derating.
    pub battery_init: f32,
    /// Turbulence intensity (m/s), 0 unless stochastic.
    pub turbulence: f32,
    /// Buildings.
    pub buildings: Vec<Building>,
    /// Seed.
    pub seed: u64,
    /// Stochastic variant.
    pub stochastic: bool,
}

impl Mission {
    /// Parses and validates a scenario (every field finite and inside the default
    /// range, buildings integer, no building over the start or a goal).
    pub fn from_scenario(s: &Scenario) -> Result<Self, AppError> {
        if s.app != "uav" {
            return Err(AppError::field(
                "app",
                format!("expected `uav`, got `{}`", s.app),
            ));
        }
        for k in s.params.keys() {
            if !PARAMS.iter().any(|(n, ..)| n == k) {
                return Err(AppError::field(format!("params.{k}"), "unknown parameter"));
            }
        }
        for h in &s.hidden {
            if !PARAMS.iter().any(|(n, ..)| n == h) {
                return Err(AppError::field(
                    "hidden",
                    format!("unknown parameter `{h}`"),
                ));
            }
        }
        let mut v = std::collections::BTreeMap::new();
        for (name, lo, hi, ..) in PARAMS {
            let x = s.param(name)?;
            if !x.is_finite() {
                return Err(AppError::field(format!("params.{name}"), "must be finite"));
            }
            if x < *lo - 1e-9 || x > *hi + 1e-9 {
                return Err(AppError::field(
                    format!("params.{name}"),
                    format!("{x} is outside [{lo}, {hi}]"),
                ));
            }
            v.insert(*name, x);
        }
        let nb = v["n_buildings"];
        if nb.fract() != 0.0 {
            return Err(AppError::field("params.n_buildings", "must be an integer"));
        }
        let start = [0.0, 0.0, v["start_alt"] as f32];
        let goal = |i: usize| {
            let d = v[format!("goal{i}_distance").as_str()] as f32;
            let b = v[format!("goal{i}_bearing").as_str()] as f32;
            let z = v[format!("goal{i}_alt").as_str()] as f32;
            [d * b.cos(), d * b.sin(), z]
        };
        let goals = [goal(0), goal(1)];
        let buildings = place_buildings(nb as usize, s.seed, &goals);
        Ok(Mission {
            start,
            start_yaw: v["start_yaw"] as f32,
            start_speed: v["start_speed"] as f32,
            goals,
            wind: [
                v["wind_speed"] as f32,
                v["wind_from"] as f32,
                v["wind_vertical"] as f32,
            ],
            gust_amplitude: v["gust_amplitude"] as f32,
            temperature: v["temperature"] as f32,
            payload: v["payload"] as f32,
            battery_init: v["battery_init"] as f32,
            turbulence: if s.stochastic {
                v["turbulence"] as f32
            } else {
                0.0
            },
            buildings,
            seed: s.seed,
            stochastic: s.stochastic,
        })
    }

    /// Task vector: both goals' x, y, z.
    pub fn task(&self) -> Vec<f32> {
        self.goals.iter().flatten().copied().collect()
    }
}

/// Places `n` buildings from the seed: each stands somewhere between the start and
/// a goal (alternating), off the straight line by up to 40 m, at least 45 m from
/// the start and from both goals (horizontally).
pub fn place_buildings(n: usize, seed: u64, goals: &[[f32; 3]; 2]) -> Vec<Building> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xb111_d140);
    let mut out = Vec::with_capacity(n);
    let mut tries = 0;
    while out.len() < n && tries < 200 {
        tries += 1;
        let g = goals[out.len() % 2];
        let f: f32 = rng.random_range(0.3..0.7);
        let off: f32 = rng.random_range(-40.0..40.0);
        let len = (g[0] * g[0] + g[1] * g[1]).sqrt().max(1.0);
        let (nx, ny) = (-g[1] / len, g[0] / len);
        let c = [g[0] * f + nx * off, g[1] * f + ny * off];
        let half = [rng.random_range(8.0..15.0), rng.random_range(8.0..15.0)];
        let height = rng.random_range(30.0..90.0);
        let clear = |p: [f32; 2]| {
            let dx = (p[0] - c[0]).abs() - half[0];
            let dy = (p[1] - c[1]).abs() - half[1];
            dx.max(0.0).hypot(dy.max(0.0)) > 45.0
        };
        if clear([0.0, 0.0]) && goals.iter().all(|g| clear([g[0], g[1]])) {
            out.push(Building {
                center: c,
                half,
                height,
            });
        }
    }
    out
}

/// Draws a scenario uniformly inside `range` overlaid on the default range.
pub fn sample(
    rng: &mut dyn RngCore,
    range: &ScenarioRange,
    stochastic: bool,
) -> Result<Scenario, AppError> {
    let full = default_range().overlay(range);
    for k in range.params.keys() {
        if !PARAMS.iter().any(|(n, ..)| n == k) {
            return Err(AppError::field(format!("range.{k}"), "unknown parameter"));
        }
    }
    let mut params = std::collections::BTreeMap::new();
    for (name, lo, hi, ..) in PARAMS {
        let iv = full.params[*name];
        if !(iv.min.is_finite() && iv.max.is_finite()) || iv.min > iv.max {
            return Err(AppError::field(
                format!("range.{name}"),
                "min and max must be finite with min <= max",
            ));
        }
        if iv.min < *lo - 1e-9 || iv.max > *hi + 1e-9 {
            return Err(AppError::field(
                format!("range.{name}"),
                format!("[{}, {}] exceeds the allowed [{lo}, {hi}]", iv.min, iv.max),
            ));
        }
        let mut x = if iv.max > iv.min {
            iv.min + (iv.max - iv.min) * rng.random::<f64>()
        } else {
            iv.min
        };
        if *name == "n_buildings" {
            x = x.round().clamp(iv.min.ceil(), iv.max.floor());
        }
        if *name == "turbulence" && !stochastic {
            x = iv.min.max(0.0);
        }
        params.insert(name.to_string(), x);
    }
    let seed = rng.next_u64();
    Ok(Scenario {
        app: "uav".into(),
        seed,
        stochastic,
        params,
        hidden: if stochastic {
            STOCHASTIC_HIDDEN.iter().map(|s| s.to_string()).collect()
        } else {
            Vec::new()
        },
    })
}
