//! The Pusher Robot application (report §4.1.1), simulated with rapier2d.
//!
//! A torque-driven two-link arm fixed at the centre of a 1 m × 1 m walled pen
//! pushes a ball (radius 1–4 cm, density 200–1200 kg/m³) into a circular target
//! (radius 5 cm) within 200 control steps of 50 ms. Start from [`Pusher`] (the
//! [`Application`]); the simulator is [`PusherSim`], scenarios are in
//! [`scenario`], fixed sizes in [`geometry`].
//!
//! State (12): `q1`, `q2`, `dq1`, `dq2`, `ball_x`, `ball_y`, `ball_vx`, `ball_vy`,
//! `hand_x`, `hand_y`, `ball_radius`, `ball_mass`. Task (2): `target_x`, `target_y`.
//! Action (2): shoulder and elbow torques, bounded by [`geometry::TORQUE_MAX`].
//!
//! Ends: success when the ball centre is inside the target; `out_of_reach` when the
//! ball has rested (speed < 5 cm/s) outside the arm's reach for 5 steps; `timeout`
//! after 200 steps.

pub mod agent;
pub mod expert;
pub mod features;
pub mod geometry;
pub mod options;
mod render;
pub mod scenario;
mod scene;
mod sim;
pub mod status;
mod symmetry;
pub mod train;

use std::sync::Arc;

pub use agent::{MlpAgent, MlpWeights, RandomAgent, TchPolicy};
pub use sim::{N_PARTS, PARTS, PusherSim};

use crate::app::{
    Agent, AppError, Application, BatchPolicy, Observation, OutcomeMetric, Scene, Simulator,
};
use crate::traj::{Dim, NamedCondition, Outcome, Scenario, ScenarioRange, Spec, Trajectory};
use geometry::*;
use scenario::Params;
use status::{Status, StatusTracker};

/// Number of state dimensions.
pub const STATE_DIM: usize = 12;
/// State index: shoulder angle.
pub const S_Q1: usize = 0;
/// State index: elbow angle.
pub const S_Q2: usize = 1;
/// State index: shoulder angular velocity.
pub const S_DQ1: usize = 2;
/// State index: elbow angular velocity.
pub const S_DQ2: usize = 3;
/// State index: ball x.
pub const S_BALL_X: usize = 4;
/// State index: ball y.
pub const S_BALL_Y: usize = 5;
/// State index: ball x velocity.
pub const S_BALL_VX: usize = 6;
/// State index: ball y velocity.
pub const S_BALL_VY: usize = 7;
/// State index: hand x.
pub const S_HAND_X: usize = 8;
/// State index: hand y.
pub const S_HAND_Y: usize = 9;
/// State index: ball radius.
pub const S_BALL_R: usize = 10;
/// State index: ball mass.
pub const S_BALL_M: usize = 11;

/// Assembles the state vector (hand position from forward kinematics).
#[allow(clippy::too_many_arguments)]
pub fn state_vector(
    q1: f32,
    q2: f32,
    dq1: f32,
    dq2: f32,
    ball: [f32; 2],
    ball_v: [f32; 2],
    r: f32,
    m: f32,
) -> [f32; STATE_DIM] {
    let (_, hand) = forward_kinematics(q1, q2);
    [
        q1, q2, dq1, dq2, ball[0], ball[1], ball_v[0], ball_v[1], hand[0], hand[1], r, m,
    ]
}

/// Per-step reward: minus the ball–target distance (m), plus 1 on reaching the target.
pub fn reward(state: &[f32], target: [f32; 2], success: bool) -> f32 {
    let d = ((state[S_BALL_X] - target[0]).powi(2) + (state[S_BALL_Y] - target[1]).powi(2)).sqrt();
    -d + if success { 1.0 } else { 0.0 }
}

fn spec() -> Spec {
    use std::f32::consts::PI;
    let d = Dim::new;
    Spec {
        app: "pusher".into(),
        state: vec![
            d(
                "q1",
                "rad",
                -PI,
                PI,
                "shoulder angle from +x, wrapped to (-pi, pi]",
            ),
            d(
                "q2",
                "rad",
                -ELBOW_LIMIT,
                ELBOW_LIMIT,
                "elbow angle relative to the upper arm",
            ),
            d("dq1", "rad/s", -15.0, 15.0, "shoulder angular velocity"),
            d(
                "dq2",
                "rad/s",
                -20.0,
                20.0,
                "elbow angular velocity (relative)",
            ),
            d("ball_x", "m", -PEN_HALF, PEN_HALF, "ball centre x"),
            d("ball_y", "m", -PEN_HALF, PEN_HALF, "ball centre y"),
            d("ball_vx", "m/s", -3.0, 3.0, "ball velocity x"),
            d("ball_vy", "m/s", -3.0, 3.0, "ball velocity y"),
            d(
                "hand_x",
                "m",
                -REACH,
                REACH,
                "hand centre x (forward kinematics)",
            ),
            d(
                "hand_y",
                "m",
                -REACH,
                REACH,
                "hand centre y (forward kinematics)",
            ),
            d(
                "ball_radius",
                "m",
                0.01,
                0.04,
                "ball radius (constant in an episode)",
            ),
            d(
                "ball_mass",
                "kg",
                0.0,
                0.33,
                "ball mass (constant in an episode)",
            ),
        ],
        action: vec![
            d(
                "tau1",
                "N·m",
                -TORQUE_MAX[0],
                TORQUE_MAX[0],
                "shoulder torque",
            ),
            d("tau2", "N·m", -TORQUE_MAX[1], TORQUE_MAX[1], "elbow torque"),
        ],
        task: vec![
            d(
                "target_x",
                "m",
                -0.45,
                0.45,
                "target centre x (target radius 5 cm)",
            ),
            d(
                "target_y",
                "m",
                -0.45,
                0.45,
                "target centre y (target radius 5 cm)",
            ),
        ],
        dt: DT,
        horizon: HORIZON,
    }
}

/// The Pusher Robot application.
pub struct Pusher {
    spec: Spec,
    policy: std::sync::OnceLock<Result<Arc<agent::MlpWeights>, String>>,
}

impl Default for Pusher {
    fn default() -> Self {
        Self::new()
    }
}

impl Pusher {
    /// The application with its default agent weights (loaded lazily from
    /// `models/pusher/policy.json`).
    pub fn new() -> Self {
        Pusher {
            spec: spec(),
            policy: std::sync::OnceLock::new(),
        }
    }

    /// The trained MLP weights (loaded once).
    pub fn weights(&self) -> Result<Arc<agent::MlpWeights>, AppError> {
        self.policy
            .get_or_init(|| {
                agent::MlpWeights::load_default()
                    .map(Arc::new)
                    .map_err(|e| e.to_string())
            })
            .clone()
            .map_err(AppError::Model)
    }
}

impl Application for Pusher {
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

    fn validate_scenario(&self, s: &Scenario) -> Result<(), AppError> {
        Params::from_scenario(s)?;
        if s.stochastic {
            for h in scenario::HIDDEN_PARAMS {
                if s.params.contains_key(h) && !s.hidden.iter().any(|x| x == h) {
                    return Err(AppError::field(
                        "hidden",
                        format!("stochastic scenarios must list `{h}` as hidden"),
                    ));
                }
            }
        }
        Ok(())
    }

    fn initial_observation(&self, s: &Scenario) -> Result<Observation, AppError> {
        let p = Params::from_scenario(s)?;
        let state = state_vector(
            p.q1,
            p.q2,
            0.0,
            0.0,
            [p.ball_x, p.ball_y],
            [0.0, 0.0],
            p.ball_radius,
            p.ball_mass(),
        );
        Ok(Observation {
            t: 0,
            state: state.to_vec(),
            task: vec![p.target_x, p.target_y],
        })
    }

    fn simulator(&self) -> Box<dyn Simulator> {
        Box::new(PusherSim::new())
    }

    fn agent(&self, policy: &str) -> Result<Box<dyn Agent>, AppError> {
        match policy {
            "random" => Ok(Box::new(RandomAgent::default())),
            "agent" => Ok(Box::new(agent::MlpAgent::new(self.weights()?))),
            "expert" => Ok(Box::new(agent::ExpertAgent::default())),
            p if p.starts_with("primitive:") => {
                let k: usize = p["primitive:".len()..].parse().map_err(|_| {
                    AppError::field("policy", "primitive:<index> needs an integer index")
                })?;
                if k >= expert::CANDIDATES.len() {
                    return Err(AppError::field(
                        "policy",
                        format!("primitive index must be < {}", expert::CANDIDATES.len()),
                    ));
                }
                Ok(Box::new(agent::PrimitiveAgent(k)))
            }
            other => Err(AppError::field(
                "policy",
                format!("unknown policy `{other}` (agent, random, expert, primitive:<k>)"),
            )),
        }
    }

    fn scene(&self, s: &Scenario) -> Scene {
        match Params::from_scenario(s) {
            Ok(p) => scene::scene(&p),
            Err(_) => Scene::default(),
        }
    }

    fn outcome_metrics(&self) -> Vec<OutcomeMetric> {
        let m =
            |name: &str, unit: &str, description: &str, higher: bool, binary: bool| OutcomeMetric {
                name: name.into(),
                unit: unit.into(),
                description: description.into(),
                higher_is_better: higher,
                binary,
            };
        vec![
            m(
                "success",
                "",
                "the ball reaches the target within 10 s",
                true,
                true,
            ),
            m(
                "time_to_goal",
                "s",
                "time until the ball centre enters the target (10 s when it never does)",
                false,
                false,
            ),
            m(
                "final_distance",
                "m",
                "ball–target distance at the end of the episode",
                false,
                false,
            ),
            m(
                "min_distance",
                "m",
                "closest the ball came to the target centre",
                false,
                false,
            ),
            m(
                "ball_travel",
                "m",
                "distance the ball travelled",
                false,
                false,
            ),
            m(
                "hand_travel",
                "m",
                "distance the hand travelled",
                false,
                false,
            ),
        ]
    }

    /// The Pusher's analogue of a minimum speed: the ball's peak speed over the
    /// episode (m/s), i.e. how hard the agent's contacts sent it —
    /// [`agent::expectation_bias`] turns `min_speed` into a preference for strikes.
    fn expectation_speed(&self, t: &Trajectory) -> Option<f64> {
        t.states
            .iter()
            .filter(|s| s.len() > S_BALL_VY)
            .map(|s| f64::from(s[S_BALL_VX].hypot(s[S_BALL_VY])))
            .reduce(f64::max)
    }

    fn evaluate(&self, s: &Scenario, states: &[Vec<f32>], tasks: &[Vec<f32>]) -> Outcome {
        let fallback = Params::from_scenario(s)
            .map(|p| [p.target_x, p.target_y])
            .unwrap_or([0.0, 0.0]);
        let mut tr = StatusTracker::default();
        let mut last = 0;
        for (t, st) in states.iter().enumerate() {
            if st.len() < STATE_DIM {
                break;
            }
            let target = tasks
                .get(t)
                .filter(|v| v.len() >= 2)
                .map_or(fallback, |v| [v[0], v[1]]);
            last = t;
            let status = tr.update(st, target, t);
            if status != Status::Running {
                return tr.outcome(status, t);
            }
        }
        // The sequence ended before the task did: a full-length one timed out, a shorter
        // one (a truncated forecast) is still running.
        let status = if last >= HORIZON {
            Status::Timeout
        } else {
            Status::Running
        };
        tr.outcome(status, last)
    }

    fn render_svg(&self, t: &Trajectory) -> String {
        render::svg(t)
    }

    fn behaviour(&self, t: &Trajectory) -> Option<String> {
        Some(contact_pattern(t).to_string())
    }

    fn abstract_features(&self) -> Vec<crate::contract::AbstractFeature> {
        features::features()
    }

    fn feature_values(&self, t: &Trajectory) -> Result<Vec<Vec<f64>>, AppError> {
        check_rows(t, STATE_DIM)?;
        Ok(features::values(t, self.spec().dt as f64))
    }

    fn symmetry_candidates(&self) -> Vec<crate::contract::SymmetryCandidate> {
        symmetry::candidates()
    }

    fn transform_trajectory(
        &self,
        t: &Trajectory,
        name: &str,
        _u: f64,
    ) -> Result<Trajectory, AppError> {
        check_rows(t, STATE_DIM)?;
        symmetry::transform(t, name)
    }
}

/// Checks a trajectory's shape before its features are computed: states have
/// one row more than actions and `width` columns each.
fn check_rows(t: &Trajectory, width: usize) -> Result<(), AppError> {
    if t.states.len() != t.actions.len() + 1 {
        return Err(AppError::field(
            "states",
            format!(
                "expected {} rows (actions + 1), got {}",
                t.actions.len() + 1,
                t.states.len()
            ),
        ));
    }
    if let Some(i) = t.states.iter().position(|s| s.len() != width) {
        return Err(AppError::field(
            format!("states[{i}]"),
            format!("expected {width} values"),
        ));
    }
    Ok(())
}

/// Arm contacts at least this many control steps long count as a push (shorter: a tap).
pub const PUSH_MIN_STEPS: f64 = 3.0;

/// The coarse contact pattern of an episode: how the arm's *last* touch sent the
/// ball on its final run (for a success: how the goal was scored). Arm contacts of
/// the three parts are merged into touches (from the first part touching to the
/// last letting go). `no contact`: the arm never touched the ball; `wall bounce`:
/// after the last touch ended the ball hit a wall (a bank shot, or a ball lost off a
/// wall); `push`: the last touch lasted ≥ [`PUSH_MIN_STEPS`] control steps (150 ms)
/// and no wall followed; `tap`: a shorter last touch, no wall after it.
pub fn contact_pattern(t: &Trajectory) -> &'static str {
    let is_arm = |o: &str| matches!(o, "link1" | "link2" | "hand");
    let mut open = 0usize;
    let mut start = 0usize;
    let mut last: Option<(usize, usize)> = None;
    let mut walls = Vec::new();
    for e in t.events.iter().filter(|e| e.kind == "contact") {
        match (is_arm(&e.object), e.phase) {
            (true, crate::traj::Phase::Start) => {
                if open == 0 {
                    start = e.step;
                }
                open += 1;
            }
            (true, crate::traj::Phase::End) => {
                open = open.saturating_sub(1);
                if open == 0 {
                    last = Some((start, e.step));
                }
            }
            (false, crate::traj::Phase::Start) => walls.push(e.step),
            _ => {}
        }
    }
    if open > 0 {
        // An unterminated touch (a truncated event list) lasts to the last step.
        last = Some((start, t.actions.len().max(start)));
    }
    match last {
        None => "no contact",
        Some((_, end)) if walls.iter().any(|&w| w >= end) => "wall bounce",
        Some((s, e)) if (e - s) as f64 >= PUSH_MIN_STEPS => "push",
        _ => "tap",
    }
}

impl crate::contract::Learned for Pusher {
    fn batch_policy(&self) -> Option<Box<dyn BatchPolicy>> {
        self.weights()
            .ok()
            .map(|w| Box::new(agent::TchPolicy::new(&w)) as Box<dyn BatchPolicy>)
    }

    fn train_agent(&self, opts: &crate::app::TrainOptions) -> Result<serde_json::Value, AppError> {
        train::train(opts)
    }
}

#[cfg(test)]
mod tests;
