//! Application-agnostic episode data: [`Spec`] (named dimensions), [`Scenario`]
//! (initial conditions as named parameters), [`Trajectory`] (states, actions,
//! events, outcome) and the pieces they are built from.
//!
//! Everything here is plain data that round-trips through JSON (the API and the
//! CLI's JSONL files) and, for the bulky matrices, through the protobuf payload in
//! `proto/alpaca.proto` (see [`Trajectory::payload_bytes`]).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// One named dimension of a state, action or task vector.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Dim {
    /// Short machine name, e.g. `ball_x`.
    pub name: String,
    /// Physical unit, e.g. `m`, `rad/s`, `N·m` (empty when unitless).
    pub unit: String,
    /// Nominal lower bound (actions: hard bound; states: typical range).
    pub low: f32,
    /// Nominal upper bound.
    pub high: f32,
    /// Human-readable description, used in English renderings.
    pub description: String,
}

impl Dim {
    /// True for an angle whose nominal range is the whole circle, `[−π, π]` in
    /// `rad` (Pusher `q1`, UAV `yaw`): such a dimension wraps around, so a change
    /// across ±π is a small step, not a jump of 2π. World models learn wrapped
    /// changes and the Surprise Index compares it circularly.
    pub fn is_periodic(&self) -> bool {
        let pi = std::f32::consts::PI;
        self.unit == "rad" && (self.low + pi).abs() < 1e-3 && (self.high - pi).abs() < 1e-3
    }

    /// Builds a dimension.
    pub fn new(name: &str, unit: &str, low: f32, high: f32, description: &str) -> Self {
        Self {
            name: name.into(),
            unit: unit.into(),
            low,
            high,
            description: description.into(),
        }
    }
}

/// Named dimensions, control period and horizon of one application.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Spec {
    /// Application id (`pusher`, `uav`).
    pub app: String,
    /// State vector dimensions (what the agent and the world models see).
    pub state: Vec<Dim>,
    /// Action vector dimensions (bounded).
    pub action: Vec<Dim>,
    /// Task vector dimensions (target position, goals …).
    pub task: Vec<Dim>,
    /// Control period in seconds.
    pub dt: f32,
    /// Maximum number of control steps of an episode.
    pub horizon: usize,
}

/// One scenario parameter's allowed interval.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Interval {
    /// Inclusive lower bound.
    pub min: f64,
    /// Inclusive upper bound.
    pub max: f64,
}

/// Min/max per scenario parameter; sampling draws uniformly inside it.
/// A parameter missing from the map uses the application's default range.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ScenarioRange {
    /// Parameter name → interval.
    pub params: BTreeMap<String, Interval>,
}

impl ScenarioRange {
    /// Overlays `other` on `self` (other's intervals win).
    pub fn overlay(&self, other: &ScenarioRange) -> ScenarioRange {
        let mut params = self.params.clone();
        params.extend(other.params.iter().map(|(k, v)| (k.clone(), *v)));
        ScenarioRange { params }
    }
}

/// A named sub-range of the scenario space ("heavy payload", "small ball"), used
/// by the V&V harness's condition mode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct NamedCondition {
    /// Machine name, e.g. `small_ball`.
    pub name: String,
    /// What it means, in English.
    pub description: String,
    /// The parameter intervals that define it (overlaid on the default range).
    pub range: ScenarioRange,
}

/// The initial conditions of one episode, as named parameters.
///
/// Applications interpret `params` (e.g. `ball_radius`, `target_x`, `wind_x`);
/// the core only sees names and numbers. Parameters listed in `hidden` are not
/// observable at mission start (hidden friction, gust seed …): world models and
/// assessments must not use them as inputs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Application id.
    pub app: String,
    /// Seed of the episode's random streams (stochastic noise, tie breaks).
    pub seed: u64,
    /// Whether the stochastic variant of the simulator is used.
    #[serde(default)]
    pub stochastic: bool,
    /// Named scenario parameters.
    pub params: BTreeMap<String, f64>,
    /// Names of parameters that are hidden from the agent and the world models.
    #[serde(default)]
    pub hidden: Vec<String>,
}

impl Scenario {
    /// A parameter's value, or an error naming it.
    pub fn param(&self, name: &str) -> Result<f64, super::AppError> {
        self.params
            .get(name)
            .copied()
            .ok_or_else(|| super::AppError::field(format!("params.{name}"), "missing"))
    }

    /// The parameters observable at mission start (hidden ones removed).
    pub fn observable_params(&self) -> BTreeMap<String, f64> {
        self.params
            .iter()
            .filter(|(k, _)| !self.hidden.contains(k))
            .map(|(k, v)| (k.clone(), *v))
            .collect()
    }
}

/// Phase of an event.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// Something began (a contact).
    Start,
    /// Something ended (a contact); `value` holds its duration in steps.
    End,
    /// A one-off event (goal reached, crash).
    Instant,
}

/// One recorded event.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Event {
    /// Control step at which it happened (0-based; the state index after the step).
    pub step: usize,
    /// Kind, e.g. `contact`, `goal_reached`, `battery_empty`, `crash`.
    pub kind: String,
    /// The thing the event is about, e.g. `ball`, `uav`.
    pub subject: String,
    /// The other party, e.g. `link2`, `wall_east`, `goal_0`, `ground`.
    pub object: String,
    /// Start, end or instant.
    pub phase: Phase,
    /// Optional value (contact duration in steps at `end`, …).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub value: Option<f64>,
}

/// How an episode ended.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Outcome {
    /// The task succeeded.
    pub success: bool,
    /// Control steps taken.
    pub steps: usize,
    /// Ended by the task itself (success, crash, ball out of reach) — Gymnasium's `terminated`.
    pub terminated: bool,
    /// Ended by the time limit — Gymnasium's `truncated`.
    pub truncated: bool,
    /// Short reason: `success`, `timeout`, `out_of_reach`, `crash`, …
    pub reason: String,
    /// Named outcome metrics (see `Application::outcome_metrics`).
    #[serde(default)]
    pub metrics: BTreeMap<String, f64>,
}

/// One episode as stored: everything needed to replay and analyse it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Trajectory {
    /// Store id, when stored.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub id: Option<String>,
    /// Application id.
    pub app: String,
    /// The scenario it was run from.
    pub scenario: Scenario,
    /// Policy that produced it (`agent`, `random`, `external` …).
    pub policy: String,
    /// States, T+1 rows (the reset state first).
    pub states: Vec<Vec<f32>>,
    /// Task vectors, T+1 rows.
    pub tasks: Vec<Vec<f32>>,
    /// Actions, T rows.
    pub actions: Vec<Vec<f32>>,
    /// Rewards, T values.
    pub rewards: Vec<f32>,
    /// Events in step order.
    pub events: Vec<Event>,
    /// How it ended.
    pub outcome: Outcome,
}

/// Protobuf types generated from `proto/alpaca.proto`.
pub mod pb {
    #![allow(missing_docs, clippy::all)]
    include!(concat!(env!("OUT_DIR"), "/alpaca.v1.rs"));
}

fn to_matrix(rows: &[Vec<f32>]) -> pb::Matrix {
    let cols = rows.first().map_or(0, Vec::len);
    pb::Matrix {
        rows: rows.len() as u32,
        cols: cols as u32,
        values: rows.iter().flatten().copied().collect(),
    }
}

fn from_matrix(m: Option<pb::Matrix>) -> Vec<Vec<f32>> {
    let Some(m) = m else { return Vec::new() };
    if m.cols == 0 {
        return vec![Vec::new(); m.rows as usize];
    }
    m.values
        .chunks(m.cols as usize)
        .map(<[f32]>::to_vec)
        .collect()
}

impl Trajectory {
    /// The trajectory as it stood at control step `step` (states and tasks
    /// `0..=step`, actions and rewards `0..step`, events up to `step`), for replays.
    /// A cut before the end has an outcome that says so (`reason: "replay: step k of
    /// N"`, not terminated, no metrics); at or past the end it is the whole trajectory.
    pub fn upto(&self, step: usize) -> Trajectory {
        let n = self.actions.len();
        if step >= n || self.states.len() != n + 1 {
            return self.clone();
        }
        Trajectory {
            id: self.id.clone(),
            app: self.app.clone(),
            scenario: self.scenario.clone(),
            policy: self.policy.clone(),
            states: self.states[..=step].to_vec(),
            tasks: self.tasks[..(step + 1).min(self.tasks.len())].to_vec(),
            actions: self.actions[..step].to_vec(),
            rewards: self.rewards[..step.min(self.rewards.len())].to_vec(),
            events: self
                .events
                .iter()
                .filter(|e| e.step <= step)
                .cloned()
                .collect(),
            outcome: Outcome {
                success: false,
                steps: step,
                terminated: false,
                truncated: false,
                reason: format!("replay: step {step} of {n}"),
                metrics: Default::default(),
            },
        }
    }
}

impl Trajectory {
    /// Number of control steps.
    pub fn len(&self) -> usize {
        self.actions.len()
    }

    /// True when no step was taken.
    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }

    /// Encodes states, tasks, actions, rewards and events as the compact protobuf payload.
    pub fn payload_bytes(&self) -> Vec<u8> {
        use prost::Message;
        let p = pb::TrajectoryPayload {
            states: Some(to_matrix(&self.states)),
            actions: Some(to_matrix(&self.actions)),
            rewards: self.rewards.clone(),
            events: self
                .events
                .iter()
                .map(|e| pb::Event {
                    step: e.step as u32,
                    kind: e.kind.clone(),
                    subject: e.subject.clone(),
                    object: e.object.clone(),
                    phase: match e.phase {
                        Phase::Start => "start",
                        Phase::End => "end",
                        Phase::Instant => "instant",
                    }
                    .into(),
                    value: e.value,
                })
                .collect(),
            tasks: Some(to_matrix(&self.tasks)),
        };
        p.encode_to_vec()
    }

    /// Rebuilds a trajectory from its stored parts.
    pub fn from_payload(
        id: Option<String>,
        app: String,
        scenario: Scenario,
        policy: String,
        outcome: Outcome,
        payload: &[u8],
    ) -> Result<Self, prost::DecodeError> {
        use prost::Message;
        let p = pb::TrajectoryPayload::decode(payload)?;
        Ok(Trajectory {
            id,
            app,
            scenario,
            policy,
            states: from_matrix(p.states),
            tasks: from_matrix(p.tasks),
            actions: from_matrix(p.actions),
            rewards: p.rewards,
            events: p
                .events
                .into_iter()
                .map(|e| Event {
                    step: e.step as usize,
                    kind: e.kind,
                    subject: e.subject,
                    object: e.object,
                    phase: match e.phase.as_str() {
                        "start" => Phase::Start,
                        "end" => Phase::End,
                        _ => Phase::Instant,
                    },
                    value: e.value,
                })
                .collect(),
            outcome,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn payload_round_trip_keeps_everything() {
        let t = Trajectory {
            id: None,
            app: "toy".into(),
            scenario: Scenario {
                app: "toy".into(),
                seed: 7,
                stochastic: false,
                params: [("a".to_string(), 1.5)].into_iter().collect(),
                hidden: vec![],
            },
            policy: "random".into(),
            states: vec![vec![0.0, 1.0], vec![0.5, 1.5]],
            tasks: vec![vec![3.0], vec![3.0]],
            actions: vec![vec![0.25]],
            rewards: vec![-1.0],
            events: vec![Event {
                step: 1,
                kind: "contact".into(),
                subject: "ball".into(),
                object: "link2".into(),
                phase: Phase::End,
                value: Some(3.0),
            }],
            outcome: Outcome {
                success: false,
                steps: 1,
                terminated: false,
                truncated: true,
                reason: "timeout".into(),
                metrics: BTreeMap::new(),
            },
        };
        let bytes = t.payload_bytes();
        let back = Trajectory::from_payload(
            None,
            t.app.clone(),
            t.scenario.clone(),
            t.policy.clone(),
            t.outcome.clone(),
            &bytes,
        )
        .unwrap();
        assert_eq!(back, t);
    }
}
