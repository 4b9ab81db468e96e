//! Event-Triggered GOA (ET-GOA, Conlon, Ahmed, Szafir): monitor an episode, compare
//! each observation with the current forecast at the same time through the
//! Surprise Index, and re-forecast + re-assess only when SI ≤ δ.
//!
//! Start from [`Forecaster`] (anything that turns an observed [`History`] into
//! Monte-Carlo [`Samples`] with per-sample outcomes — the world models plug in
//! through an adapter, tests use [`super::synthetic`]), then [`EtGoa::start`]
//! (pre-mission forecast and assessment) and [`EtGoa::observe`] once per step.
//! [`Trigger::Periodic`] turns the same engine into the periodic-GOA reference.

use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::CompetencyError;
use super::outcomes::{AssessConfig, Assessment, ResolvedOutcome, assess, metric_value};
use super::surprise::{Surprise, SurpriseConfig, surprise_index_at};
use crate::traj::{Outcome, Spec};

/// What has been observed of an episode so far: states and tasks for t = 0..=now,
/// and the actions taken between them (one fewer).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct History {
    /// Observed states, one per step (the reset state first).
    pub states: Vec<Vec<f32>>,
    /// Observed task vectors, one per step.
    pub tasks: Vec<Vec<f32>>,
    /// Actions taken, `states.len() − 1` of them (empty vectors when the application has no actions).
    pub actions: Vec<Vec<f32>>,
}

impl History {
    /// A history holding only the initial observation.
    pub fn new(state: Vec<f32>, task: Vec<f32>) -> Self {
        Self {
            states: vec![state],
            tasks: vec![task],
            actions: vec![],
        }
    }

    /// The current time index (number of steps taken).
    pub fn t(&self) -> usize {
        self.states.len().saturating_sub(1)
    }
}

/// Monte-Carlo forecast samples from a history.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Samples {
    /// Time index of `states[k][0]` (the last observed step of the history).
    pub start: usize,
    /// `[N][T′+1][S]` sample state trajectories from `start` on (rows may differ in length).
    pub states: Vec<Vec<Vec<f32>>>,
    /// Outcome of each sample's whole episode (the observed prefix included).
    pub outcomes: Vec<Outcome>,
    /// `[N][T′][A]` each sample's actions from `start` on (action `k` is taken in
    /// state `k`); empty when the forecaster does not give them.
    pub actions: Vec<Vec<Vec<f32>>>,
}

impl Samples {
    /// The sample states at absolute time `t` (samples that ended earlier are skipped).
    pub fn points_at(&self, t: usize) -> Vec<&[f32]> {
        let Some(i) = t.checked_sub(self.start) else {
            return vec![];
        };
        self.states
            .iter()
            .filter_map(|s| s.get(i).map(Vec::as_slice))
            .collect()
    }
}

/// A source of closed-loop Monte-Carlo forecasts.
pub trait Forecaster {
    /// `n` sample trajectories continuing `history`, with their episodes' outcomes.
    fn forecast(&mut self, history: &History, n: usize) -> Result<Samples, CompetencyError>;
}

impl<F: Forecaster + ?Sized> Forecaster for Box<F> {
    fn forecast(&mut self, history: &History, n: usize) -> Result<Samples, CompetencyError> {
        (**self).forecast(history, n)
    }
}

/// When to re-assess.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Trigger {
    /// ET-GOA: when the Surprise Index of an observation is ≤ `delta`.
    Surprise {
        /// Threshold δ in (0, 1) (the published default is 0.05).
        delta: f64,
    },
    /// Periodic GOA (the reference): every `every` steps.
    Periodic {
        /// Period in steps (≥ 1).
        every: usize,
    },
}

impl Default for Trigger {
    fn default() -> Self {
        Trigger::Surprise { delta: 0.05 }
    }
}

/// Settings of a monitored episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields, default)]
pub struct MonitorConfig {
    /// Re-assessment rule.
    pub trigger: Trigger,
    /// Monte-Carlo samples per forecast (default 100).
    pub samples: usize,
    /// Surprise Index settings.
    pub surprise: SurpriseConfig,
    /// Assessment settings.
    pub assess: AssessConfig,
}

impl Default for MonitorConfig {
    fn default() -> Self {
        Self {
            trigger: Trigger::default(),
            samples: 100,
            surprise: SurpriseConfig::default(),
            assess: AssessConfig::default(),
        }
    }
}

impl MonitorConfig {
    /// Checks the settings (δ in (0, 1), period ≥ 1, 2 ≤ samples ≤ 100000, …).
    pub fn validate(&self) -> Result<(), CompetencyError> {
        match self.trigger {
            Trigger::Surprise { delta } if !(delta > 0.0 && delta < 1.0) => {
                return Err(CompetencyError::field(
                    "trigger.delta",
                    "must be strictly between 0 and 1",
                ));
            }
            Trigger::Periodic { every: 0 } => {
                return Err(CompetencyError::field(
                    "trigger.every",
                    "must be at least 1",
                ));
            }
            _ => {}
        }
        if !(2..=100_000).contains(&self.samples) {
            return Err(CompetencyError::field(
                "samples",
                "must be between 2 and 100000",
            ));
        }
        self.surprise.validate()?;
        self.assess.validate()
    }
}

/// One observation of a monitored episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ObservedStep {
    /// Control step index; must be exactly one more than the previous observation's.
    pub t: usize,
    /// State vector (`Spec::state` order).
    pub state: Vec<f32>,
    /// Task vector (`Spec::task` order); defaults to the previous one when omitted.
    #[serde(default)]
    pub task: Option<Vec<f32>>,
    /// The action taken since the previous observation (`Spec::action` order);
    /// required when the application has actions.
    #[serde(default)]
    pub action: Option<Vec<f32>>,
}

/// What one observation did.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct StepReport {
    /// Step index of the observation.
    pub t: usize,
    /// Surprise Index of the observation against the current forecast (SI 0 when the
    /// forecast does not reach this step).
    pub surprise: Surprise,
    /// Name of the most surprising state dimension, when one decides.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dim_name: Option<String>,
    /// Whether a re-forecast and re-assessment happened.
    pub triggered: bool,
    /// Why it triggered ("SI 0.012 ≤ δ 0.05 (ball_x)", "periodic", …).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    /// The new assessment, when re-assessed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub assessment: Option<Assessment>,
    /// Seconds spent forecasting and assessing at this step.
    pub compute_seconds: f64,
}

/// The actual value of a requested outcome at the end of an episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ActualOutcome {
    /// Metric name.
    pub metric: String,
    /// Observed value (success as 0/1), when the outcome reports it.
    pub value: Option<f64>,
    /// Whether it met the user's threshold.
    pub acceptable: Option<bool>,
}

/// Event-triggered (or periodic) online competency assessment of one episode.
pub struct EtGoa<F: Forecaster> {
    forecaster: F,
    spec: Spec,
    requests: Vec<ResolvedOutcome>,
    cfg: MonitorConfig,
    history: History,
    forecast: Samples,
    assessment: Assessment,
    assessments: usize,
    last_assessed: usize,
    compute_seconds: f64,
}

impl<F: Forecaster> EtGoa<F> {
    /// Validates the settings and the initial observation, forecasts from it and
    /// makes the pre-mission assessment.
    pub fn start(
        mut forecaster: F,
        spec: Spec,
        requests: Vec<ResolvedOutcome>,
        cfg: MonitorConfig,
        initial_state: Vec<f32>,
        initial_task: Vec<f32>,
    ) -> Result<Self, CompetencyError> {
        cfg.validate()?;
        if let Some(l) = cfg
            .surprise
            .model_error
            .iter()
            .position(|r| r.len() != spec.state.len())
        {
            return Err(CompetencyError::field(
                format!("surprise.model_error[{l}]"),
                format!("needs one value per state dimension ({})", spec.state.len()),
            ));
        }
        check_vec("state", &initial_state, spec.state.len())?;
        check_vec("task", &initial_task, spec.task.len())?;
        let history = History::new(initial_state, initial_task);
        let t0 = Instant::now();
        let forecast = forecaster.forecast(&history, cfg.samples)?;
        let assessment = assess(&forecast.outcomes, &requests, &cfg.assess)?;
        Ok(Self {
            forecaster,
            spec,
            requests,
            cfg,
            history,
            forecast,
            assessment,
            assessments: 1,
            last_assessed: 0,
            compute_seconds: t0.elapsed().as_secs_f64(),
        })
    }

    /// The current (latest) assessment.
    pub fn assessment(&self) -> &Assessment {
        &self.assessment
    }

    /// The current forecast.
    pub fn forecast(&self) -> &Samples {
        &self.forecast
    }

    /// What has been observed.
    pub fn history(&self) -> &History {
        &self.history
    }

    /// Assessments made so far, the pre-mission one included.
    pub fn assessments(&self) -> usize {
        self.assessments
    }

    /// Seconds spent forecasting and assessing so far.
    pub fn compute_seconds(&self) -> f64 {
        self.compute_seconds
    }

    /// The application spec being monitored.
    pub fn spec(&self) -> &Spec {
        &self.spec
    }

    /// The settings.
    pub fn config(&self) -> &MonitorConfig {
        &self.cfg
    }

    /// Checks an observation without changing anything (see [`check_observation`]).
    pub fn check(&self, obs: &ObservedStep) -> Result<(), CompetencyError> {
        check_observation(&self.spec, self.history.t() + 1, obs)
    }

    /// Takes one observation: computes its Surprise Index against the current forecast
    /// and re-forecasts + re-assesses when the trigger fires. A rejected observation
    /// changes nothing (the session goes on).
    pub fn observe(&mut self, obs: ObservedStep) -> Result<StepReport, CompetencyError> {
        self.check(&obs)?;
        let ObservedStep {
            t,
            state,
            task,
            action,
        } = obs;
        let points = self.forecast.points_at(t);
        let surprise = if points.len() >= 2 {
            surprise_index_at(&points, &state, &self.cfg.surprise, t - self.forecast.start)?
        } else {
            Surprise {
                si: 0.0,
                dim: None,
                per_dim: vec![],
                n: points.len(),
            }
        };
        let dim_name = surprise
            .dim
            .and_then(|d| self.spec.state.get(d))
            .map(|d| d.name.clone());
        let reason = match self.cfg.trigger {
            Trigger::Surprise { delta } if surprise.si <= delta => Some(if surprise.n < 2 {
                "the observation is beyond the forecast horizon".to_string()
            } else {
                format!(
                    "SI {:.3} ≤ δ {delta}{}",
                    surprise.si,
                    dim_name
                        .as_ref()
                        .map(|d| format!(" ({d})"))
                        .unwrap_or_default()
                )
            }),
            Trigger::Periodic { every } if t - self.last_assessed >= every => {
                Some("periodic".to_string())
            }
            _ => None,
        };
        let task = task.unwrap_or_else(|| self.history.tasks.last().cloned().unwrap_or_default());
        self.history.states.push(state);
        self.history.tasks.push(task);
        self.history.actions.push(action.unwrap_or_default());
        let mut report = StepReport {
            t,
            surprise,
            dim_name,
            triggered: false,
            reason: None,
            assessment: None,
            compute_seconds: 0.0,
        };
        if let Some(reason) = reason {
            let t0 = Instant::now();
            let forecast = self.forecaster.forecast(&self.history, self.cfg.samples);
            let result = forecast.and_then(|f| {
                assess(&f.outcomes, &self.requests, &self.cfg.assess).map(|a| (f, a))
            });
            match result {
                Ok((f, a)) => {
                    self.forecast = f;
                    self.assessment = a.clone();
                    self.assessments += 1;
                    self.last_assessed = t;
                    report.triggered = true;
                    report.reason = Some(reason);
                    report.assessment = Some(a);
                }
                Err(e) => {
                    // Keep the observation (it happened) and the last assessment.
                    report.reason = Some(format!("{reason}; re-forecast failed: {e}"));
                }
            }
            report.compute_seconds = t0.elapsed().as_secs_f64();
            self.compute_seconds += report.compute_seconds;
        }
        Ok(report)
    }

    /// The actual values of the requested outcomes in an episode's final outcome.
    pub fn actual(&self, outcome: &Outcome) -> Vec<ActualOutcome> {
        self.requests
            .iter()
            .map(|r| {
                let value = metric_value(outcome, &r.metric);
                ActualOutcome {
                    metric: r.metric.name.clone(),
                    value,
                    acceptable: value.map(|v| r.acceptable(v)),
                }
            })
            .collect()
    }
}

/// Checks an observation against a spec and the step it must carry: `t` equal to
/// `expected_t` (time order), state/task/action of the right dimension and finite,
/// the action present when the application has actions. Errors name the field.
pub fn check_observation(
    spec: &Spec,
    expected_t: usize,
    obs: &ObservedStep,
) -> Result<(), CompetencyError> {
    if obs.t != expected_t {
        return Err(CompetencyError::field(
            "t",
            format!(
                "observations must arrive in time order: expected t={expected_t}, got t={}",
                obs.t
            ),
        ));
    }
    check_vec("state", &obs.state, spec.state.len())?;
    if let Some(task) = &obs.task {
        check_vec("task", task, spec.task.len())?;
    }
    match &obs.action {
        Some(a) => check_vec("action", a, spec.action.len())?,
        None if !spec.action.is_empty() => {
            return Err(CompetencyError::field(
                "action",
                format!(
                    "required: the {} action values taken since the previous observation",
                    spec.action.len()
                ),
            ));
        }
        None => {}
    }
    Ok(())
}

/// Checks a vector's dimension and finiteness, naming `field` (or `field[i]`).
pub fn check_vec(field: &str, v: &[f32], dim: usize) -> Result<(), CompetencyError> {
    if v.len() != dim {
        return Err(CompetencyError::field(
            field,
            format!("wrong dimension: expected {dim} values, got {}", v.len()),
        ));
    }
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(CompetencyError::field(
            format!("{field}[{i}]"),
            "must be finite",
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::super::outcomes::{OutcomeRequest, resolve_requests};
    use super::super::synthetic::{Drift, DriftForecaster};
    use super::*;

    fn requests(sys: &Drift) -> Vec<ResolvedOutcome> {
        resolve_requests(
            &[
                OutcomeRequest {
                    metric: "success".into(),
                    thresholds: vec![],
                    threshold: None,
                    form: Default::default(),
                },
                OutcomeRequest {
                    metric: "final_x".into(),
                    thresholds: vec![],
                    threshold: Some(sys.goal_x),
                    form: Default::default(),
                },
            ],
            &sys.metrics(),
        )
        .unwrap()
    }

    fn run(
        sys: &Drift,
        observed: &[Vec<f32>],
        trigger: Trigger,
        seed: u64,
    ) -> (Vec<StepReport>, EtGoa<DriftForecaster>) {
        let cfg = MonitorConfig {
            trigger,
            samples: 200,
            ..MonitorConfig::default()
        };
        let mut m = EtGoa::start(
            DriftForecaster::new(sys.clone(), seed),
            sys.spec(),
            requests(sys),
            cfg,
            observed[0].clone(),
            vec![],
        )
        .unwrap();
        let reports = observed[1..]
            .iter()
            .enumerate()
            .map(|(i, s)| {
                m.observe(ObservedStep {
                    t: i + 1,
                    state: s.clone(),
                    task: None,
                    action: Some(vec![]),
                })
                .unwrap()
            })
            .collect();
        (reports, m)
    }

    #[test]
    fn stays_quiet_on_an_undisturbed_nominal_replay() {
        let sys = Drift::default();
        let observed = sys.simulate(None, None);
        let (reports, m) = run(&sys, &observed, Trigger::Surprise { delta: 0.05 }, 1);
        assert_eq!(reports.iter().filter(|r| r.triggered).count(), 0);
        assert_eq!(m.assessments(), 1);
        assert!(
            reports.iter().all(|r| r.surprise.si > 0.5),
            "{:?}",
            reports.iter().map(|r| r.surprise.si).collect::<Vec<_>>()
        );
        // Pre-mission assessment: success is very likely.
        assert!(m.assessment().outcomes[0].goa.score > 0.9);
    }

    #[test]
    fn triggers_on_an_injected_disturbance_and_reassesses() {
        let sys = Drift::default();
        let observed = sys.simulate(Some((25, -8.0)), None);
        let (reports, m) = run(&sys, &observed, Trigger::Surprise { delta: 0.05 }, 2);
        let fired: Vec<usize> = reports
            .iter()
            .filter(|r| r.triggered)
            .map(|r| r.t)
            .collect();
        assert_eq!(fired.first(), Some(&25), "{fired:?}");
        assert!(fired.len() <= 2, "{fired:?}");
        let at25 = &reports[24];
        assert!(at25.surprise.si < 1e-6);
        assert_eq!(at25.dim_name.as_deref(), Some("x"));
        // After the push the goal is out of reach: the assessment turns very bad.
        let a = at25.assessment.as_ref().unwrap();
        assert!(
            a.outcomes[0].goa.score < -0.5,
            "{}",
            a.outcomes[0].goa.score
        );
        assert!(m.assessment().outcomes[0].goa.score < -0.5);
    }

    #[test]
    fn noisy_undisturbed_run_needs_far_fewer_assessments_than_periodic() {
        let sys = Drift::default();
        let observed = sys.simulate(None, Some(7));
        let (et, _) = run(&sys, &observed, Trigger::Surprise { delta: 0.05 }, 3);
        let (per, p) = run(&sys, &observed, Trigger::Periodic { every: 1 }, 3);
        let n_et = et.iter().filter(|r| r.triggered).count();
        let n_per = per.iter().filter(|r| r.triggered).count();
        assert_eq!(n_per, sys.horizon);
        assert_eq!(p.assessments(), sys.horizon + 1);
        assert!(n_et * 5 <= n_per, "{n_et} vs {n_per}");
    }

    #[test]
    fn periodic_every_k_reassesses_every_k_steps() {
        let sys = Drift::default();
        let observed = sys.simulate(None, None);
        let (reports, _) = run(&sys, &observed, Trigger::Periodic { every: 10 }, 4);
        let fired: Vec<usize> = reports
            .iter()
            .filter(|r| r.triggered)
            .map(|r| r.t)
            .collect();
        assert_eq!(fired, vec![10, 20, 30, 40, 50]);
    }

    #[test]
    fn bad_observations_are_rejected_and_the_session_survives() {
        let sys = Drift::default();
        let observed = sys.simulate(None, None);
        let mut m = EtGoa::start(
            DriftForecaster::new(sys.clone(), 5),
            sys.spec(),
            requests(&sys),
            MonitorConfig::default(),
            observed[0].clone(),
            vec![],
        )
        .unwrap();
        let wrong_dim = m.observe(ObservedStep {
            t: 1,
            state: vec![1.0],
            task: None,
            action: Some(vec![]),
        });
        assert!(
            wrong_dim
                .unwrap_err()
                .to_string()
                .contains("wrong dimension")
        );
        let out_of_order = m.observe(ObservedStep {
            t: 3,
            state: observed[1].clone(),
            task: None,
            action: Some(vec![]),
        });
        assert!(out_of_order.unwrap_err().to_string().contains("time order"));
        let nan = m.observe(ObservedStep {
            t: 1,
            state: vec![f32::NAN, 0.0],
            task: None,
            action: Some(vec![]),
        });
        assert!(nan.is_err());
        assert_eq!(m.history().t(), 0);
        let ok = m
            .observe(ObservedStep {
                t: 1,
                state: observed[1].clone(),
                task: None,
                action: None,
            })
            .unwrap();
        assert_eq!(ok.t, 1);
        assert_eq!(m.history().t(), 1);
    }

    #[test]
    fn bad_settings_are_rejected() {
        let sys = Drift::default();
        let bad = MonitorConfig {
            trigger: Trigger::Surprise { delta: 1.5 },
            ..MonitorConfig::default()
        };
        let r = EtGoa::start(
            DriftForecaster::new(sys.clone(), 0),
            sys.spec(),
            requests(&sys),
            bad,
            vec![0.0, 0.0],
            vec![],
        );
        assert!(r.is_err());
        let r = EtGoa::start(
            DriftForecaster::new(sys.clone(), 0),
            sys.spec(),
            requests(&sys),
            MonitorConfig::default(),
            vec![0.0],
            vec![],
        );
        assert!(r.is_err());
    }

    #[test]
    fn actual_outcome_is_checked_against_thresholds() {
        let sys = Drift::default();
        let observed = sys.simulate(None, None);
        let (_, m) = run(&sys, &observed, Trigger::Surprise { delta: 0.05 }, 6);
        let out = sys.outcome_of(&observed);
        let actual = m.actual(&out);
        assert_eq!(actual[0].metric, "success");
        assert_eq!(actual[0].acceptable, Some(true));
        assert_eq!(actual[1].acceptable, Some(true));
    }
}
