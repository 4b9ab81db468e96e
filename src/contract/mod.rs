//! The application contract: what every application system provides and what the
//! ALPACA core may ask of it — the [`Application`], [`Simulator`], [`Agent`] and
//! [`BatchPolicy`] traits, the operator's [`Expectations`], the episode data of
//! [`traj`] and the geometric [`Scene`] — plus the one error type of that layer,
//! [`AppError`].
//!
//! This is the bottom layer: it imports nothing else of the crate. Above it sit the
//! applications (`app`: the registry of built-ins, Pusher, UAV, the toy), then the
//! core (`pwm`, `logic`, `strategy`, `conditions`, `competency`, `vv`), then the
//! services (`service`), then the front ends (`api`, the CLI). See
//! `docs/ARCHITECTURE.md` for the import rule.

pub mod abstraction;
mod scene;
pub mod symmetry;
pub mod traj;

use std::fmt;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

pub use abstraction::{AbstractFeature, FeatureKind, Level, abstract_values};
pub use scene::{Element, Geom, Observable, Scene};
pub use symmetry::SymmetryCandidate;
pub use traj::{
    Dim, Event, Interval, NamedCondition, Outcome, Phase, Scenario, ScenarioRange, Spec, Trajectory,
};

/// Errors of the application layer; `field` names the offending input.
#[derive(Debug, thiserror::Error)]
pub enum AppError {
    /// A request or scenario field is invalid.
    #[error("invalid {field}: {message}")]
    InvalidField {
        /// Dotted path of the field, e.g. `params.ball_radius`.
        field: String,
        /// What is wrong with it.
        message: String,
    },
    /// No application with this id.
    #[error("unknown application `{0}`")]
    UnknownApp(String),
    /// A trained artefact is missing or unreadable.
    #[error("model unavailable: {0}")]
    Model(String),
    /// Anything else (a bug or an I/O problem).
    #[error("{0}")]
    Internal(String),
}

impl AppError {
    /// Shorthand for [`AppError::InvalidField`].
    pub fn field(field: impl Into<String>, message: impl Into<String>) -> Self {
        AppError::InvalidField {
            field: field.into(),
            message: message.into(),
        }
    }
}

/// What the agent observes at one control step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Observation {
    /// Control step index (0 at reset).
    pub t: usize,
    /// State vector (see `Spec::state`).
    pub state: Vec<f32>,
    /// Task vector (see `Spec::task`).
    pub task: Vec<f32>,
}

/// Result of one control step.
#[derive(Clone, Debug)]
pub struct StepResult {
    /// Observation after the step.
    pub obs: Observation,
    /// Reward of the step.
    pub reward: f32,
    /// Events that happened during the step.
    pub events: Vec<Event>,
    /// `Some(outcome)` when the episode ended with this step.
    pub done: Option<Outcome>,
}

/// A scoring callback over a predicted state: higher is better. Used for the
/// operator's "follow this strategy" expectation (the reliability mechanism).
pub type StrategyScore = Arc<dyn Fn(&[f32]) -> f32 + Send + Sync>;

/// Operator expectations passed to the agent (the report's reliability mechanism).
#[derive(Clone, Default, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Expectations {
    /// Minimum speed the agent should keep (m/s), when the application has a speed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_speed: Option<f32>,
    /// Name of a strategy the agent should follow (resolved by the server).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub strategy: Option<String>,
    /// Weight of the expectation terms in the planner's reward (default 1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub weight: Option<f32>,
    /// Scoring callback for `strategy` (not serialised).
    #[serde(skip)]
    #[schema(ignore)]
    pub strategy_score: Option<StrategyScore>,
}

impl fmt::Debug for Expectations {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Expectations")
            .field("min_speed", &self.min_speed)
            .field("strategy", &self.strategy)
            .field("weight", &self.weight)
            .field(
                "strategy_score",
                &self.strategy_score.as_ref().map(|_| "<fn>"),
            )
            .finish()
    }
}

impl Expectations {
    /// True when nothing is expected.
    pub fn is_empty(&self) -> bool {
        self.min_speed.is_none() && self.strategy.is_none() && self.strategy_score.is_none()
    }

    /// Checks the values (the one check the CLI and every route share): `min_speed`
    /// finite and ≥ 0, `weight` finite and ≥ 0. Errors name `expectations.<field>`.
    pub fn validate(&self) -> Result<(), AppError> {
        if let Some(v) = self.min_speed
            && (!v.is_finite() || v < 0.0)
        {
            return Err(AppError::field(
                "expectations.min_speed",
                "must be a finite number ≥ 0",
            ));
        }
        if let Some(w) = self.weight
            && (!w.is_finite() || w < 0.0)
        {
            return Err(AppError::field(
                "expectations.weight",
                "must be a finite number ≥ 0",
            ));
        }
        Ok(())
    }
}

/// A named outcome the application can be assessed on (GOA, V&V metrics).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct OutcomeMetric {
    /// Key in `Outcome::metrics` (and `success`).
    pub name: String,
    /// Unit (`s`, `m`, `%`, empty).
    pub unit: String,
    /// English description, e.g. "time to reach the goal".
    pub description: String,
    /// Larger values are better (distance travelled: false; battery left: true).
    pub higher_is_better: bool,
    /// A 0/1 outcome (success) rather than a continuous one.
    pub binary: bool,
}

/// A simulator of one application: reset from a scenario, then step with actions.
pub trait Simulator: Send {
    /// Resets to the scenario's initial state (its `stochastic` flag and seed included).
    fn reset(&mut self, scenario: &Scenario) -> Result<Observation, AppError>;
    /// Applies one action (clamped to the action bounds) for one control period.
    fn step(&mut self, action: &[f32]) -> StepResult;
    /// Injects an external disturbance into the running episode, felt from the next
    /// [`Simulator::step`] on (ET-GOA's detection tests: a push of the Pusher's ball,
    /// a gust that changes the UAV's velocity). Default: not supported.
    fn disturb(&mut self, _d: &Disturbance) -> Result<(), AppError> {
        Err(AppError::InvalidField {
            field: "disturbance".into(),
            message: "this simulator does not take disturbances".into(),
        })
    }
}

/// An external disturbance: a sudden velocity change of the application's
/// disturbable body (the Pusher's ball; the UAV's airframe, as a gust would give it).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Disturbance {
    /// Velocity change in world axes (m/s): `[dvx, dvy]` for the Pusher's ball,
    /// `[dvx, dvy, dvz]` for the UAV.
    pub delta_v: Vec<f32>,
}

impl Disturbance {
    /// The velocity change as `n` finite components, or a field error.
    pub fn components(&self, n: usize) -> Result<&[f32], AppError> {
        if self.delta_v.len() != n || self.delta_v.iter().any(|v| !v.is_finite()) {
            return Err(AppError::InvalidField {
                field: "disturbance.delta_v".into(),
                message: format!("needs {n} finite components, got {:?}", self.delta_v),
            });
        }
        Ok(&self.delta_v)
    }
}

/// A policy acting on observations.
pub trait Agent: Send {
    /// Called once per episode before the first `act`.
    fn reset(&mut self, _scenario: &Scenario, _obs: &Observation) {}
    /// The action for this observation, honouring the operator's expectations where it can.
    fn act(&mut self, obs: &Observation, expect: &Expectations) -> Vec<f32>;
}

/// A policy evaluated on a batch of (predicted) observations at once, for closed-loop
/// world-model forecasting: `states` is `[N, |state|]`, `tasks` is `[N, |task|]`, the
/// result `[N, |action|]` (all float32, on the tensors' device).
pub trait BatchPolicy: Send {
    /// Called once before each rollout of `n` samples: `history` holds the observed
    /// states before the rollout's first state (possibly none), `task` the task. A
    /// stateful policy clears its per-sample state here (and may rebuild it from the
    /// history); row `i` of every following [`BatchPolicy::act_batch`] is sample `i`.
    /// Default: nothing (a memoryless policy).
    fn begin(&self, _n: usize, _history: &[Vec<f32>], _task: &[f32]) {}
    /// Actions for the whole batch.
    fn act_batch(&self, states: &tch::Tensor, tasks: &tch::Tensor) -> tch::Tensor;
}

/// One application system, as the ALPACA core sees it: a black box with a spec,
/// scenarios, a simulator, an agent, a scene and outcome metrics.
pub trait Application: Send + Sync {
    /// Its spec (id, named dimensions, dt, horizon).
    fn spec(&self) -> &Spec;
    /// The default scenario range (every parameter with its min/max).
    fn default_range(&self) -> ScenarioRange;
    /// Named conditions (sub-ranges) for the V&V condition mode.
    fn conditions(&self) -> Vec<NamedCondition>;
    /// Draws a valid scenario inside `range` (overlaid on the default range).
    fn sample_scenario(
        &self,
        rng: &mut dyn rand::RngCore,
        range: &ScenarioRange,
        stochastic: bool,
    ) -> Result<Scenario, AppError>;
    /// Checks a user-supplied scenario (finite values, inside bounds, no overlap …).
    fn validate_scenario(&self, scenario: &Scenario) -> Result<(), AppError>;
    /// The observation at mission start, computed without running the simulator.
    fn initial_observation(&self, scenario: &Scenario) -> Result<Observation, AppError>;
    /// A fresh simulator.
    fn simulator(&self) -> Box<dyn Simulator>;
    /// A fresh agent: `agent` (the trained default) or `random`.
    fn agent(&self, policy: &str) -> Result<Box<dyn Agent>, AppError>;
    /// Geometric elements and observables at mission start (experience features).
    fn scene(&self, scenario: &Scenario) -> Scene;
    /// The outcomes an assessment can be asked about.
    fn outcome_metrics(&self) -> Vec<OutcomeMetric>;
    /// The speed (m/s) a finished trajectory is judged on for the `min_speed`
    /// expectation (the V&V harness's `expectation_met.min_speed`): by default its
    /// outcome metric `min_speed`, if it has one.
    fn expectation_speed(&self, t: &Trajectory) -> Option<f64> {
        t.outcome.metrics.get("min_speed").copied()
    }
    /// Outcome of a (possibly predicted) state sequence, from states and tasks alone.
    fn evaluate(&self, scenario: &Scenario, states: &[Vec<f32>], tasks: &[Vec<f32>]) -> Outcome;
    /// An SVG picture of a trajectory.
    fn render_svg(&self, trajectory: &Trajectory) -> String;
    /// The picture of a trajectory replayed up to control step `step` (the agent
    /// where it was at `step`, the path so far). Default: [`Application::render_svg`]
    /// of the trajectory cut at `step` ([`crate::traj::Trajectory::upto`]); an
    /// application whose picture scales to the path overrides it to keep the whole
    /// episode's frame.
    fn render_svg_at(&self, trajectory: &Trajectory, step: usize) -> String {
        self.render_svg(&trajectory.upto(step))
    }
    /// A coarse behaviour label of a trajectory (e.g. the Pusher's contact pattern:
    /// `push`, `tap`, `wall bounce`), used by `simulate --summary`. Default: none.
    fn behaviour(&self, _trajectory: &Trajectory) -> Option<String> {
        None
    }
    /// Expert-proposed abstract features of a trajectory step (report §4.4.1),
    /// scored and grouped into strategy categories by `strategy`. Default: none.
    fn abstract_features(&self) -> Vec<AbstractFeature> {
        Vec::new()
    }
    /// Raw values of [`Application::abstract_features`] for every control step of
    /// `trajectory` (one row per action, one value per feature; see
    /// [`abstract_values`] for the levels). Default: no features, empty rows.
    fn feature_values(&self, trajectory: &Trajectory) -> Result<Vec<Vec<f64>>, AppError> {
        Ok(vec![Vec::new(); trajectory.actions.len()])
    }
    /// Transformations of this application's trajectories that might be behaviour
    /// symmetries (report §4.4.2), tested by `strategy::symmetry`. Default: none.
    fn symmetry_candidates(&self) -> Vec<SymmetryCandidate> {
        Vec::new()
    }
    /// Dimensions the symmetry discriminator reads relative to the trajectory's
    /// start (`strategy::symmetry`): `(state dimension, task dimensions along the
    /// same axis)` for each axis along which the application's world has no
    /// structure of its own, so that an absolute position there only says where
    /// the episode started (a scenario distribution), not how it behaved.
    /// Default: none (every value absolute).
    fn symmetry_relative_dims(&self) -> Vec<(usize, Vec<usize>)> {
        Vec::new()
    }
    /// `trajectory` under the candidate `name` (states, tasks, actions and the
    /// events that name oriented objects, all transformed consistently); `u` in
    /// [0, 1) picks the amount of a continuous transformation (a translation's
    /// direction). Default: no candidates, so every name is unknown.
    fn transform_trajectory(
        &self,
        _trajectory: &Trajectory,
        name: &str,
        _u: f64,
    ) -> Result<Trajectory, AppError> {
        Err(AppError::field(
            "symmetry",
            format!("`{}` offers no transformation `{name}`", self.spec().app),
        ))
    }
}

/// The parts of an application that run on libtorch: its agent as a batched tensor
/// policy (closed-loop world-model forecasting) and the training of that agent.
/// They are kept off [`Application`] on purpose: code that only simulates, renders
/// or checks formulas then never reaches libtorch, so the `alpaca` front binary
/// runs those commands without loading it (`src/main.rs`; libtorch's start-up costs
/// about a third of a second). Resolved by id with `crate::app::learned`.
pub trait Learned: Application {
    /// The agent as a batched policy for world-model forecasting, when it has one.
    fn batch_policy(&self) -> Option<Box<dyn BatchPolicy>> {
        None
    }
    /// Retrains the application's default agent (`alpaca train-agent --app …`) and
    /// returns a short report. Default: the application has no trainable agent.
    fn train_agent(&self, _opts: &TrainOptions) -> Result<serde_json::Value, AppError> {
        Err(AppError::field(
            "app",
            format!("`{}` has no trainable agent", self.spec().app),
        ))
    }
}

/// Options of `alpaca train-agent`, passed to [`Learned::train_agent`].
/// Applications interpret the numbers as budgets and document their defaults.
#[derive(Clone, Debug, Default)]
pub struct TrainOptions {
    /// Where to write the weights (default: the application's `models/<app>/…` file).
    pub out: Option<std::path::PathBuf>,
    /// Seed of all random streams.
    pub seed: u64,
    /// Outer iterations (DAgger rounds, …); 0 = the application's default.
    pub iterations: usize,
    /// Episodes per iteration; 0 = the application's default.
    pub episodes: usize,
    /// Gradient epochs per iteration; 0 = the application's default.
    pub epochs: usize,
    /// Worker threads (rayon and libtorch); 0 = all cores.
    pub threads: usize,
    /// Only re-derive the agent's batch policy (the forecasting copy of the agent)
    /// from the current agent, leaving the agent itself unchanged; applications
    /// whose batch policy is the agent's own network ignore it.
    pub batch_policy_only: bool,
}
