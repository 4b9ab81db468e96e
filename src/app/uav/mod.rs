//! The fixed-wing UAV application (report §4.1.2): a Techpod-like fixed wing
//! (2.59 m span, 2.65 kg) flying to one of two random goals within 60 s in variable
//! weather (3-D wind with gusts, temperature) with a variable payload and a battery
//! that, once empty, leaves it gliding.
//!
//! Start from [`UavApp`] (the [`Application`]). Pieces:
//! * [`aero`] — aerodynamic/propulsive forces and their coefficient sources;
//! * `weather` — air density, battery derating, the wind field;
//! * `scenario` — the parameters, their default range, conditions, validation;
//! * [`UavSimulator`] — rapier3d rigid body + aerodynamics, pause-simulate-pause;
//! * `eval` — outcomes from states alone (also used on predicted states);
//! * [`WorldModel`] and [`PlannerAgent`] — the report's agent: a recurrent world
//!   model of the state change in a UAV-centred, heading-aligned frame and a
//!   planner over a discretised 4-D action space;
//! * `pilot` — a hand-written proportional pilot used for exploration data;
//! * `train` — data collection, world-model training (tch), export, distillation.
//!
//! # State (18-D, `Spec::state`)
//! | # | name | unit | meaning |
//! |---|------|------|---------|
//! | 0–2 | `x`, `y`, `z` | m | position, world ENU (z = altitude above ground) |
//! | 3–5 | `roll`, `pitch`, `yaw` | rad | Euler angles (ZYX): roll right-wing-down +, pitch nose-up +, yaw counter-clockwise from +x |
//! | 6–8 | `vx`, `vy`, `vz` | m/s | velocity, world frame |
//! | 9–11 | `roll_rate`, `pitch_rate`, `yaw_rate` | rad/s | body angular rates (same sign conventions as the angles) |
//! | 12–14 | `wind_x`, `wind_y`, `wind_z` | m/s | local wind at the UAV, world frame |
//! | 15 | `battery` | 1 | remaining energy as a fraction of a full 20 °C battery |
//! | 16 | `temperature` | °C | ambient temperature |
//! | 17 | `payload` | kg | payload mass |
//!
//! # Action (4-D, bounded)
//! `aileron`, `elevator`, `rudder` ∈ [−1, 1] (×20° deflection; +1 = roll right,
//! nose up, nose right) and `thrust` ∈ [0, 1] (fraction of 14.7 N).
//!
//! # Task (6-D)
//! The two goals' positions `goal0_x … goal1_z` (m).

pub mod aero;
mod agent;
mod eval;
pub mod features;
mod pilot;
mod render;
mod scenario;
mod sim;
mod symmetry;
pub mod train;
mod weather;
pub mod world_model;

pub use agent::{PlannerAgent, PlannerConfig};
pub use pilot::PilotAgent;
pub use scenario::{GOAL_RADIUS, Mission, NEAR_GROUND_ALT};
pub use sim::{SUB_DT, SUBSTEPS, UavSimulator};
pub use world_model::WorldModel;

use std::sync::{Arc, OnceLock};

use crate::app::{
    Agent, AppError, Application, BatchPolicy, Element, Geom, NamedCondition, Observable,
    Observation, OutcomeMetric, Scene, Simulator, TrainOptions,
};
use crate::traj::{Dim, Outcome, Scenario, ScenarioRange, Spec, Trajectory};

/// Control period (s): `SUBSTEPS · SUB_DT`.
pub const DT: f32 = 0.2;
/// Control steps per episode (60 s).
pub const HORIZON: usize = 300;
/// State dimension.
pub const STATE_DIM: usize = 18;
/// Action dimension.
pub const ACTION_DIM: usize = 4;
/// Task dimension.
pub const TASK_DIM: usize = 6;

/// Indices of the state vector.
pub mod idx {
    /// Position x.
    pub const X: usize = 0;
    /// Position y.
    pub const Y: usize = 1;
    /// Altitude.
    pub const Z: usize = 2;
    /// Roll.
    pub const ROLL: usize = 3;
    /// Pitch.
    pub const PITCH: usize = 4;
    /// Yaw.
    pub const YAW: usize = 5;
    /// Velocity x.
    pub const VX: usize = 6;
    /// Velocity y.
    pub const VY: usize = 7;
    /// Velocity z.
    pub const VZ: usize = 8;
    /// Roll rate.
    pub const ROLL_RATE: usize = 9;
    /// Pitch rate.
    pub const PITCH_RATE: usize = 10;
    /// Yaw rate.
    pub const YAW_RATE: usize = 11;
    /// Wind x.
    pub const WIND_X: usize = 12;
    /// Wind y.
    pub const WIND_Y: usize = 13;
    /// Wind z.
    pub const WIND_Z: usize = 14;
    /// Battery.
    pub const BATTERY: usize = 15;
    /// Temperature.
    pub const TEMPERATURE: usize = 16;
    /// Payload.
    pub const PAYLOAD: usize = 17;
}

/// Default location of the trained world model, relative to the repository root.
pub const DEFAULT_MODEL_PATH: &str = "models/uav/world_model.json";
/// Default location of the distilled batch policy.
pub const DEFAULT_POLICY_PATH: &str = "models/uav/batch_policy.json";

/// The UAV application.
pub struct UavApp {
    spec: Spec,
    model: OnceLock<Result<Arc<WorldModel>, String>>,
    model_path: std::path::PathBuf,
}

impl Default for UavApp {
    fn default() -> Self {
        Self::new()
    }
}

fn model_root() -> std::path::PathBuf {
    // Run from the repository (the usual case) or fall back to the crate root.
    let p = std::path::PathBuf::from(DEFAULT_MODEL_PATH);
    if p.exists() {
        p
    } else {
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(DEFAULT_MODEL_PATH)
    }
}

impl UavApp {
    /// The application with the default world model path (`models/uav/`).
    pub fn new() -> Self {
        Self::with_model_path(model_root())
    }

    /// The trained world model (loaded once).
    pub fn world_model(&self) -> Result<Arc<WorldModel>, AppError> {
        self.model
            .get_or_init(|| {
                WorldModel::load(&self.model_path)
                    .map(Arc::new)
                    .map_err(|e| e.to_string())
            })
            .clone()
            .map_err(AppError::Model)
    }

    /// The application with a world model loaded (lazily) from `path`.
    pub fn with_model_path(path: impl Into<std::path::PathBuf>) -> Self {
        Self {
            spec: spec(),
            model: OnceLock::new(),
            model_path: path.into(),
        }
    }
}

/// The UAV's spec.
pub fn spec() -> Spec {
    let d = Dim::new;
    Spec {
        app: "uav".into(),
        state: vec![
            d("x", "m", -500.0, 500.0, "east position"),
            d("y", "m", -500.0, 500.0, "north position"),
            d("z", "m", 0.0, 150.0, "altitude above ground"),
            d(
                "roll",
                "rad",
                -1.0,
                1.0,
                "roll angle (right wing down positive)",
            ),
            d("pitch", "rad", -0.6, 0.6, "pitch angle (nose up positive)"),
            d(
                "yaw",
                "rad",
                -std::f32::consts::PI,
                std::f32::consts::PI,
                "heading (counter-clockwise from east)",
            ),
            d("vx", "m/s", -25.0, 25.0, "east velocity"),
            d("vy", "m/s", -25.0, 25.0, "north velocity"),
            d("vz", "m/s", -8.0, 8.0, "vertical velocity"),
            d("roll_rate", "rad/s", -2.0, 2.0, "body roll rate"),
            d(
                "pitch_rate",
                "rad/s",
                -2.0,
                2.0,
                "body pitch rate (nose up positive)",
            ),
            d(
                "yaw_rate",
                "rad/s",
                -2.0,
                2.0,
                "body yaw rate (counter-clockwise positive)",
            ),
            d("wind_x", "m/s", -10.0, 10.0, "local wind, east component"),
            d("wind_y", "m/s", -10.0, 10.0, "local wind, north component"),
            d("wind_z", "m/s", -2.0, 2.0, "local wind, vertical component"),
            d(
                "battery",
                "1",
                0.0,
                1.0,
                "remaining battery energy (fraction of a full warm battery)",
            ),
            d("temperature", "°C", -20.0, 40.0, "ambient temperature"),
            d("payload", "kg", 0.0, 1.5, "payload mass"),
        ],
        action: vec![
            d("aileron", "1", -1.0, 1.0, "aileron (+1 = roll right, 20°)"),
            d("elevator", "1", -1.0, 1.0, "elevator (+1 = nose up, 20°)"),
            d("rudder", "1", -1.0, 1.0, "rudder (+1 = nose right, 20°)"),
            d("thrust", "1", 0.0, 1.0, "throttle (fraction of 14.7 N)"),
        ],
        task: vec![
            d("goal0_x", "m", -500.0, 500.0, "goal 0 east"),
            d("goal0_y", "m", -500.0, 500.0, "goal 0 north"),
            d("goal0_z", "m", 0.0, 150.0, "goal 0 altitude"),
            d("goal1_x", "m", -500.0, 500.0, "goal 1 east"),
            d("goal1_y", "m", -500.0, 500.0, "goal 1 north"),
            d("goal1_z", "m", 0.0, 150.0, "goal 1 altitude"),
        ],
        dt: DT,
        horizon: HORIZON,
    }
}

/// A uniformly random policy (smoothed: the previous action is kept with
/// probability 0.8, so the airframe is not just shaken).
pub struct RandomAgent {
    rng: rand_chacha::ChaCha8Rng,
    last: Vec<f32>,
}

impl Agent for RandomAgent {
    fn reset(&mut self, scenario: &Scenario, _obs: &Observation) {
        use rand::SeedableRng;
        self.rng = rand_chacha::ChaCha8Rng::seed_from_u64(scenario.seed ^ 0x7a4d);
        self.last = vec![0.0, 0.0, 0.0, 0.6];
    }
    fn act(&mut self, _obs: &Observation, _e: &crate::app::Expectations) -> Vec<f32> {
        use rand::Rng;
        if self.rng.random::<f32>() > 0.8 {
            self.last = vec![
                self.rng.random_range(-1.0..1.0),
                self.rng.random_range(-1.0..1.0),
                self.rng.random_range(-1.0..1.0),
                self.rng.random_range(0.0..1.0),
            ];
        }
        self.last.clone()
    }
}

impl Application for UavApp {
    fn spec(&self) -> &Spec {
        &self.spec
    }

    fn default_range(&self) -> ScenarioRange {
        scenario::default_range()
    }

    fn conditions(&self) -> Vec<NamedCondition> {
        scenario::conditions()
    }

    fn sample_scenario(
        &self,
        rng: &mut dyn rand::RngCore,
        range: &ScenarioRange,
        stochastic: bool,
    ) -> Result<Scenario, AppError> {
        scenario::sample(rng, range, stochastic)
    }

    fn validate_scenario(&self, scenario: &Scenario) -> Result<(), AppError> {
        Mission::from_scenario(scenario).map(|_| ())
    }

    fn initial_observation(&self, scenario: &Scenario) -> Result<Observation, AppError> {
        // The reset state is cheap to compute exactly with the simulator itself
        // (no physics step is taken).
        let mut sim = UavSimulator::new();
        let mut obs = sim.reset(scenario)?;
        if scenario.stochastic {
            // Without sensor noise: the nominal start.
            obs.state = sim.true_state();
        }
        Ok(obs)
    }

    fn simulator(&self) -> Box<dyn Simulator> {
        Box::new(UavSimulator::new())
    }

    fn agent(&self, policy: &str) -> Result<Box<dyn Agent>, AppError> {
        match policy {
            "agent" | "planner" => Ok(Box::new(PlannerAgent::new(
                self.world_model()?,
                PlannerConfig::default(),
            ))),
            "pilot" => Ok(Box::new(PilotAgent::new(0.0))),
            "random" => Ok(Box::new(RandomAgent {
                rng: rand::SeedableRng::seed_from_u64(0),
                last: vec![0.0, 0.0, 0.0, 0.6],
            })),
            other => Err(AppError::field(
                "policy",
                format!("unknown policy `{other}` (agent, pilot, random)"),
            )),
        }
    }

    fn abstract_features(&self) -> Vec<crate::contract::AbstractFeature> {
        features::features()
    }

    fn symmetry_candidates(&self) -> Vec<crate::contract::SymmetryCandidate> {
        symmetry::candidates()
    }

    fn symmetry_relative_dims(&self) -> Vec<(usize, Vec<usize>)> {
        symmetry::relative_dims()
    }

    fn transform_trajectory(
        &self,
        t: &Trajectory,
        name: &str,
        u: f64,
    ) -> Result<Trajectory, AppError> {
        symmetry::transform(t, name, u)
    }

    fn feature_values(&self, t: &Trajectory) -> Result<Vec<Vec<f64>>, AppError> {
        if t.states.len() != t.actions.len() + 1 {
            return Err(AppError::field(
                "states",
                format!("expected {} rows (actions + 1)", t.actions.len() + 1),
            ));
        }
        if let Some(i) = t.states.iter().position(|s| s.len() != STATE_DIM) {
            return Err(AppError::field(
                format!("states[{i}]"),
                format!("expected {STATE_DIM} values"),
            ));
        }
        if let Some(i) = t.actions.iter().position(|a| a.len() != ACTION_DIM) {
            return Err(AppError::field(
                format!("actions[{i}]"),
                format!("expected {ACTION_DIM} values"),
            ));
        }
        Ok(features::values(t))
    }

    fn scene(&self, scenario: &Scenario) -> Scene {
        let Ok(m) = Mission::from_scenario(scenario) else {
            return Scene::default();
        };
        let p = |v: [f32; 3]| [v[0] as f64, v[1] as f64, v[2] as f64];
        let start = p(m.start);
        let dist = |g: &[f32; 3]| {
            ((g[0] - m.start[0]).powi(2)
                + (g[1] - m.start[1]).powi(2)
                + (g[2] - m.start[2]).powi(2))
            .sqrt()
        };
        let (d0, d1) = (dist(&m.goals[0]), dist(&m.goals[1]));
        let near = if d0 <= d1 { 0 } else { 1 };
        let dz0 = (m.goals[0][2] - m.start[2]).abs();
        let dz1 = (m.goals[1][2] - m.start[2]).abs();
        let flat = if dz0 <= dz1 { 0 } else { 1 };
        let mut elements = vec![
            Element {
                name: "uav position".into(),
                roles: vec!["uav".into(), "start".into()],
                geom: Geom::Point { p: start },
            },
            Element {
                name: "uav heading".into(),
                roles: vec!["uav".into(), "heading".into()],
                geom: Geom::Vector {
                    origin: start,
                    v: [
                        (m.start_yaw.cos() * m.start_speed) as f64,
                        (m.start_yaw.sin() * m.start_speed) as f64,
                        0.0,
                    ],
                },
            },
            Element {
                name: "ground".into(),
                roles: vec!["ground".into(), "obstacle".into()],
                geom: Geom::Plane {
                    point: [0.0, 0.0, 0.0],
                    normal: [0.0, 0.0, 1.0],
                },
            },
            Element {
                name: "wind".into(),
                roles: vec!["wind".into()],
                geom: Geom::Vector {
                    origin: start,
                    v: [
                        (-m.wind[0] * m.wind[1].cos()) as f64,
                        (-m.wind[0] * m.wind[1].sin()) as f64,
                        m.wind[2] as f64,
                    ],
                },
            },
        ];
        for (i, g) in m.goals.iter().enumerate() {
            let mut roles = vec!["goal".to_string()];
            roles.push(
                if i == near {
                    "closest goal"
                } else {
                    "farthest goal"
                }
                .into(),
            );
            if i == flat {
                roles.push("goal with the smallest altitude difference".into());
            }
            elements.push(Element {
                name: format!("goal {i}"),
                roles,
                geom: Geom::Point { p: p(*g) },
            });
        }
        for (i, b) in m.buildings.iter().enumerate() {
            elements.push(Element {
                name: format!("building {i}"),
                roles: vec!["building".into(), "obstacle".into()],
                geom: Geom::Box {
                    center: [
                        b.center[0] as f64,
                        b.center[1] as f64,
                        (b.height / 2.0) as f64,
                    ],
                    half: [b.half[0] as f64, b.half[1] as f64, (b.height / 2.0) as f64],
                    yaw: 0.0,
                },
            });
        }
        let battery = m.battery_init * weather::battery_capacity_factor(m.temperature);
        let mut observables = vec![
            Observable {
                name: "temperature".into(),
                unit: "°C".into(),
                value: m.temperature as f64,
            },
            Observable {
                name: "payload mass".into(),
                unit: "kg".into(),
                value: m.payload as f64,
            },
            Observable {
                name: "battery".into(),
                unit: "1".into(),
                value: battery as f64,
            },
            Observable {
                name: "wind speed".into(),
                unit: "m/s".into(),
                value: m.wind[0] as f64,
            },
            Observable {
                name: "gust amplitude".into(),
                unit: "m/s".into(),
                value: m.gust_amplitude as f64,
            },
            Observable {
                name: "air density".into(),
                unit: "kg/m³".into(),
                value: weather::air_density(m.temperature, m.start[2]) as f64,
            },
        ];
        observables.retain(|o| {
            let key = match o.name.as_str() {
                "temperature" => "temperature",
                "payload mass" => "payload",
                "battery" => "battery_init",
                "wind speed" => "wind_speed",
                "gust amplitude" => "gust_amplitude",
                "air density" => "temperature",
                _ => "",
            };
            !scenario.hidden.iter().any(|h| h == key)
        });
        Scene {
            elements,
            observables,
        }
    }

    fn outcome_metrics(&self) -> Vec<OutcomeMetric> {
        let m =
            |name: &str, unit: &str, description: &str, hib: bool, binary: bool| OutcomeMetric {
                name: name.into(),
                unit: unit.into(),
                description: description.into(),
                higher_is_better: hib,
                binary,
            };
        vec![
            m(
                "success",
                "",
                "reaching a goal within 60 s without crashing",
                true,
                true,
            ),
            m(
                "time_to_goal",
                "s",
                "time to reach the first goal",
                false,
                false,
            ),
            m(
                "distance_travelled",
                "m",
                "length of the flight path",
                false,
                false,
            ),
            m("battery_left", "1", "battery left at the end", true, false),
            m(
                "min_speed",
                "m/s",
                "lowest ground speed during the flight",
                true,
                false,
            ),
            m(
                "min_altitude",
                "m",
                "lowest altitude during the flight",
                true,
                false,
            ),
            m(
                "final_goal_distance",
                "m",
                "distance to the nearer goal at the end",
                false,
                false,
            ),
        ]
    }

    fn evaluate(&self, scenario: &Scenario, states: &[Vec<f32>], _tasks: &[Vec<f32>]) -> Outcome {
        match Mission::from_scenario(scenario) {
            Ok(m) => eval::outcome_from_states(&m, states),
            Err(e) => eval::empty_outcome(&format!("invalid scenario: {e}")),
        }
    }

    fn render_svg(&self, trajectory: &Trajectory) -> String {
        render::render(trajectory)
    }

    fn render_svg_at(&self, trajectory: &Trajectory, step: usize) -> String {
        render::render_upto(trajectory, Some(step))
    }
}

impl crate::contract::Learned for UavApp {
    fn batch_policy(&self) -> Option<Box<dyn BatchPolicy>> {
        let p = self.model_path.with_file_name("batch_policy.json");
        train::DistilledPolicy::load(&p)
            .ok()
            .map(|p| Box::new(p) as Box<dyn BatchPolicy>)
    }

    fn train_agent(&self, opts: &TrainOptions) -> Result<serde_json::Value, AppError> {
        if opts.batch_policy_only {
            return train::distil_batch_policy(opts, &self.model_path);
        }
        train::train(opts, &self.model_path)
    }
}

#[cfg(test)]
mod tests;
