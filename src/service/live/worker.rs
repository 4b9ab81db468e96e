//! The thread of one live session: loads the world model from the registry, makes
//! the pre-mission assessment, then plays (simulated) or receives (external) the
//! episode step by step through the ET-GOA monitor, storing every event (with the
//! session's status document, one transaction per step) and then publishing it to
//! the session's [`EventSink`], and storing the trajectory and the final summary.

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::sync::mpsc::{self, RecvTimeoutError};
use std::time::{Duration, Instant};

use parking_lot::Mutex;
use serde_json::{Value, json};

use super::{Command, EventSink, IDLE_SECS, LiveMode, LiveStatus, Plan, Session, Sessions};
use crate::app::{Expectations, Trajectory};
use crate::competency::forecasters::PwmForecaster;
use crate::competency::{Assessment, CompetencyError, EtGoa, ObservedStep, StepReport};
use crate::service::{ModelRegistry, ServiceError};
use crate::store::{LiveEventRow, NewRecord, RecordKind, Store, now_micros};
use crate::traj::Outcome;

/// What a simulated episode recorded so far.
struct Recorded {
    states: Vec<Vec<f32>>,
    tasks: Vec<Vec<f32>>,
    actions: Vec<Vec<f32>>,
    rewards: Vec<f32>,
    events: Vec<crate::traj::Event>,
}

/// The session's thread: owns the forecaster and the ET-GOA monitor.
pub(super) struct Worker {
    pub(super) session: Arc<Session>,
    pub(super) sessions: Arc<Mutex<Sessions>>,
    pub(super) sink: Arc<dyn EventSink>,
    pub(super) store: Store,
    pub(super) models: Arc<ModelRegistry>,
    pub(super) rt: tokio::runtime::Handle,
}

/// Strategy outcomes of the monitor's current forecast (report §4.7.1): every
/// sample is the observed history up to the forecast's start followed by the
/// sample's states and actions, labelled by the plan's strategy model. Null without
/// a strategy model; `{"error": …}` when labelling fails (the assessment stands).
fn strategy_outcomes(plan: &Plan, monitor: &EtGoa<PwmForecaster>) -> Value {
    let Some(model) = &plan.strategy else {
        return Value::Null;
    };
    let (h, f) = (monitor.history(), monitor.forecast());
    let keep = f.start.min(h.states.len());
    let task = h.tasks.last().cloned().unwrap_or_default();
    let samples: Vec<Trajectory> = f
        .states
        .iter()
        .zip(&f.outcomes)
        .enumerate()
        .map(|(i, (s, o))| {
            let mut states = h.states[..keep].to_vec();
            states.extend(s.iter().cloned());
            let steps = states.len().saturating_sub(1);
            let mut actions = h.actions[..keep.min(h.actions.len())].to_vec();
            if let Some(a) = f.actions.get(i) {
                actions.extend(a.iter().cloned());
            }
            let width = plan.app.spec().action.len();
            actions.resize(steps, vec![0.0; width]);
            Trajectory {
                id: None,
                app: plan.scenario.app.clone(),
                scenario: plan.scenario.clone(),
                policy: format!("forecast:{}", plan.policy),
                tasks: vec![task.clone(); states.len()],
                states,
                actions,
                rewards: vec![0.0; steps],
                events: Vec::new(),
                outcome: o.clone(),
            }
        })
        .collect();
    match crate::service::assess::labelled_strategy_outcomes(
        model,
        plan.app.as_ref(),
        &samples,
        plan.cfg.assess.confidence,
        plan.cfg.assess.interval,
    ) {
        Ok(v) => v,
        Err(e) => json!({"error": e.to_string()}),
    }
}

/// [`strategy_outcomes`] of a step that re-assessed (null otherwise).
fn reassessment_strategies(plan: &Plan, monitor: &EtGoa<PwmForecaster>, r: &StepReport) -> Value {
    if r.triggered && r.assessment.is_some() {
        strategy_outcomes(plan, monitor)
    } else {
        Value::Null
    }
}

fn assessment_event(t: usize, reason: &str, a: &Assessment, strategies: Value) -> Value {
    let outcomes: Vec<Value> = a
        .outcomes
        .iter()
        .map(|o| {
            json!({
                "metric": o.metric, "goa": o.goa.score, "goa_ci": o.goa_ci, "label": o.label,
                "p_acceptable": o.p_acceptable, "p_acceptable_ci": o.p_acceptable_ci,
                "statements": o.statements,
            })
        })
        .collect();
    json!({
        "t": t, "reason": reason, "n_samples": a.n_samples, "outcomes": outcomes,
        "statements": a.statements, "assessment": a, "strategy_outcomes": strategies,
    })
}

impl Worker {
    fn publish(&self, kind: &str, data: Value) {
        self.emit(vec![(kind, data)], None);
    }

    /// Stores events (each given the next `seq`, also put into its data) with the
    /// session's current status document in one transaction, then publishes them.
    /// A failed write is logged and the events are published anyway.
    fn emit(&self, events: Vec<(&str, Value)>, trajectory_id: Option<&str>) {
        let now = now_micros();
        let t_now = self.session.state.lock().t as i64;
        let rows: Vec<LiveEventRow> = events
            .into_iter()
            .map(|(kind, mut data)| {
                let seq = self.session.seq.fetch_add(1, Ordering::SeqCst) + 1;
                if let Some(o) = data.as_object_mut() {
                    o.insert("seq".into(), json!(seq));
                }
                LiveEventRow {
                    seq,
                    t: data.get("t").and_then(Value::as_i64).unwrap_or(t_now),
                    kind: kind.to_string(),
                    data,
                    created_at: now,
                }
            })
            .collect();
        let status = self.session.status();
        let doc = self.session.status_json();
        if let Err(e) = self.rt.block_on(self.store.record_live_progress(
            &self.session.id,
            &rows,
            status.as_str(),
            &doc,
            trajectory_id,
        )) {
            tracing::warn!(session = %self.session.id, error = %e, "storing live events failed");
        }
        let topic = self.session.topic();
        for r in rows {
            self.sink.publish(&topic, &r.kind, r.data);
        }
    }

    /// The thread's body: a panic in the forecaster fails the session instead of
    /// leaving it hanging.
    pub(super) fn run(
        self,
        plan: Plan,
        rx: mpsc::Receiver<Command>,
        ready: tokio::sync::oneshot::Sender<Result<Assessment, ServiceError>>,
    ) {
        // One libtorch thread per session (OpenMP settings are per calling thread):
        // sessions share 2 cores with everything else.
        tch::set_num_threads(1);
        let me = &self;
        let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(move || {
            me.run_inner(plan, rx, ready)
        }));
        if let Err(p) = result {
            let msg = p
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_else(|| "unknown panic".into());
            tracing::error!(session = %self.session.id, panic = %msg, "live session panicked");
            self.fail(&format!("internal error in the session: {msg}"));
        }
    }

    fn run_inner(
        &self,
        plan: Plan,
        rx: mpsc::Receiver<Command>,
        ready: tokio::sync::oneshot::Sender<Result<Assessment, ServiceError>>,
    ) {
        let model = match self
            .models
            .forecaster(plan.app.clone(), plan.scenario.stochastic)
        {
            Ok(m) => m,
            Err(e) => {
                self.fail(&e.to_string());
                let _ = ready.send(Err(e));
                return;
            }
        };
        let mut cfg = plan.cfg.clone();
        let version = model.lock().meta().version.clone();
        if let Some(cal) = &plan.calibration {
            let applied = cal.model_version == version;
            if applied {
                cfg.surprise.model_error = cal.model_error.clone();
            }
            self.session.state.lock().calibration = Some(json!({
                "model_version": cal.model_version, "applied": applied,
                "episodes": cal.episodes, "leads": cal.model_error.len(),
            }));
        }
        let forecaster = PwmForecaster::new(model, plan.scenario.clone(), plan.kind, plan.seed);
        let monitor = EtGoa::start(
            forecaster,
            plan.app.spec().clone(),
            plan.requests.clone(),
            cfg,
            plan.initial.state.clone(),
            plan.initial.task.clone(),
        );
        let mut monitor = match monitor {
            Ok(m) => m,
            Err(e) => {
                self.fail(&e.to_string());
                let _ = ready.send(Err(e.into()));
                return;
            }
        };
        let pre = monitor.assessment().clone();
        let pre_strategies = strategy_outcomes(&plan, &monitor);
        {
            let mut st = self.session.state.lock();
            st.assessment = Some(pre.clone());
            st.assessments = 1;
            st.compute_seconds = monitor.compute_seconds();
        }
        if ready.send(Ok(pre.clone())).is_err() {
            self.fail("the request that started the session went away");
            return;
        }
        match plan.mode {
            LiveMode::Simulated => {
                self.wait_for_subscriber(plan.wait);
                self.session.state.lock().status = LiveStatus::Running;
                self.publish(
                    "assessment",
                    assessment_event(0, "pre-mission", &pre, pre_strategies),
                );
                self.run_simulated(&plan, &mut monitor, &rx);
            }
            LiveMode::External => {
                self.session.state.lock().status = LiveStatus::Running;
                self.publish(
                    "assessment",
                    assessment_event(0, "pre-mission", &pre, pre_strategies),
                );
                self.run_external(&plan, &mut monitor, &rx);
            }
        }
    }

    fn fail(&self, message: &str) {
        {
            let mut st = self.session.state.lock();
            st.status = LiveStatus::Failed;
            st.error = Some(message.to_string());
        }
        self.publish("error", json!({"message": message, "fatal": true}));
        self.sessions.lock().mark_ended(&self.session.id);
    }

    fn wait_for_subscriber(&self, wait: Duration) {
        let topic = self.session.topic();
        let deadline = Instant::now() + wait;
        while Instant::now() < deadline && !self.session.stop.load(Ordering::SeqCst) {
            if self.sink.has_subscriber(&topic) {
                return;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Updates the status with a step, then stores and publishes its events.
    /// `strategies`: the re-assessment's strategy outcomes (null when it did not trigger).
    fn report(&self, obs: &ObservedStep, r: &StepReport, strategies: Value) {
        {
            let mut st = self.session.state.lock();
            st.t = r.t;
            st.observations += 1;
            st.last_si = Some(r.surprise.si);
            st.compute_seconds += r.compute_seconds;
            if r.triggered {
                st.triggers += 1;
                st.assessments += 1;
                st.assessment = r.assessment.clone();
            }
        }
        let mut events = vec![
            (
                "observation",
                json!({"t": obs.t, "state": obs.state, "task": obs.task, "action": obs.action}),
            ),
            (
                "si",
                json!({
                    "t": r.t, "si": r.surprise.si, "dim": r.surprise.dim, "dim_name": r.dim_name,
                    "samples_at_t": r.surprise.n, "triggered": r.triggered,
                }),
            ),
        ];
        if r.triggered {
            events.push((
                "trigger",
                json!({"t": r.t, "si": r.surprise.si, "dim_name": r.dim_name, "reason": r.reason}),
            ));
            if let Some(a) = &r.assessment {
                events.push((
                    "assessment",
                    assessment_event(
                        r.t,
                        r.reason.as_deref().unwrap_or("re-assessed"),
                        a,
                        strategies,
                    ),
                ));
            }
        } else if let Some(reason) = &r.reason {
            // A trigger whose re-forecast failed: the last assessment stands.
            events.push((
                "error",
                json!({"t": r.t, "message": reason, "fatal": false}),
            ));
        }
        self.emit(events, None);
    }

    fn run_simulated(
        &self,
        plan: &Plan,
        monitor: &mut EtGoa<PwmForecaster>,
        rx: &mpsc::Receiver<Command>,
    ) {
        let app = plan.app.as_ref();
        let spec = app.spec().clone();
        let mut sim = app.simulator();
        let mut agent = match app.agent(&plan.policy) {
            Ok(a) => a,
            Err(e) => return self.fail(&e.to_string()),
        };
        let mut obs = match sim.reset(&plan.scenario) {
            Ok(o) => o,
            Err(e) => return self.fail(&e.to_string()),
        };
        agent.reset(&plan.scenario, &obs);
        let expect = Expectations::default();
        let mut traj = Recorded {
            states: vec![obs.state.clone()],
            tasks: vec![obs.task.clone()],
            actions: vec![],
            rewards: vec![],
            events: vec![],
        };
        let started = Instant::now();
        let limit = plan
            .max_steps
            .unwrap_or(usize::MAX)
            .min(spec.horizon.max(1));
        let mut end_reason = "horizon";
        let mut outcome = None;
        for t in 1..=limit {
            if self.stop_requested(rx) {
                end_reason = "stopped";
                break;
            }
            let action = agent.act(&obs, &expect);
            let step = sim.step(&action);
            obs = step.obs;
            traj.states.push(obs.state.clone());
            traj.tasks.push(obs.task.clone());
            traj.actions.push(action.clone());
            traj.rewards.push(step.reward);
            traj.events.extend(step.events);
            let observed = ObservedStep {
                t,
                state: obs.state.clone(),
                task: Some(obs.task.clone()),
                action: Some(action),
            };
            match monitor.observe(observed.clone()) {
                Ok(r) => {
                    let so = reassessment_strategies(plan, monitor, &r);
                    self.report(&observed, &r, so)
                }
                Err(e) => self.publish(
                    "error",
                    json!({"t": t, "message": e.to_string(), "fatal": false}),
                ),
            }
            if let Some(o) = step.done {
                outcome = Some(o);
                end_reason = "episode ended";
                break;
            }
            if t == limit && plan.max_steps.is_some() {
                end_reason = "max_steps";
            }
            if plan.speed > 0.0 {
                let due =
                    started + Duration::from_secs_f64(t as f64 * f64::from(spec.dt) / plan.speed);
                if let Some(wait) = due.checked_duration_since(Instant::now())
                    && self.stop_within(rx, wait)
                {
                    end_reason = "stopped";
                    break;
                }
            }
        }
        let complete = outcome.is_some();
        let outcome =
            outcome.unwrap_or_else(|| app.evaluate(&plan.scenario, &traj.states, &traj.tasks));
        let traj = Trajectory {
            id: None,
            app: spec.app.clone(),
            scenario: plan.scenario.clone(),
            policy: plan.policy.clone(),
            states: traj.states,
            tasks: traj.tasks,
            actions: traj.actions,
            rewards: traj.rewards,
            events: traj.events,
            outcome: outcome.clone(),
        };
        let trajectory_id = self
            .rt
            .block_on(self.store.insert_trajectory(&traj, None))
            .map_err(|e| tracing::warn!(error = %e, "storing the live trajectory failed"))
            .ok();
        self.finish(plan, monitor, end_reason, complete, &outcome, trajectory_id);
    }

    /// True when a stop was requested (flag or command); drains nothing else.
    fn stop_requested(&self, rx: &mpsc::Receiver<Command>) -> bool {
        if self.session.stop.load(Ordering::SeqCst) {
            return true;
        }
        matches!(rx.try_recv(), Ok(Command::Stop))
    }

    /// Sleeps up to `wait`, returning early (true) on a stop.
    fn stop_within(&self, rx: &mpsc::Receiver<Command>, wait: Duration) -> bool {
        let deadline = Instant::now() + wait;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return self.session.stop.load(Ordering::SeqCst);
            }
            match rx.recv_timeout(left.min(Duration::from_millis(50))) {
                Ok(Command::Stop) => return true,
                Ok(Command::Observe(_, reply)) => {
                    if let Some(r) = reply {
                        let _ = r.send(Err(CompetencyError::field(
                            "mode",
                            "this session runs our simulator",
                        )));
                    }
                }
                Err(RecvTimeoutError::Timeout) => {
                    if self.session.stop.load(Ordering::SeqCst) {
                        return true;
                    }
                }
                Err(RecvTimeoutError::Disconnected) => return true,
            }
        }
    }

    fn run_external(
        &self,
        plan: &Plan,
        monitor: &mut EtGoa<PwmForecaster>,
        rx: &mpsc::Receiver<Command>,
    ) {
        let spec = plan.app.spec().clone();
        let idle = Duration::from_secs(IDLE_SECS);
        let mut last_seen = Instant::now();
        let end_reason = loop {
            if self.session.stop.load(Ordering::SeqCst) {
                break "stopped";
            }
            match rx.recv_timeout(idle.min(Duration::from_millis(200))) {
                Ok(Command::Observe(obs, reply)) => {
                    last_seen = Instant::now();
                    let result = monitor.observe(obs.clone());
                    match &result {
                        Ok(r) => {
                            let so = reassessment_strategies(plan, monitor, r);
                            self.report(&obs, r, so)
                        }
                        Err(e) => self.publish(
                            "error",
                            json!({"t": obs.t, "message": e.to_string(), "fatal": false}),
                        ),
                    }
                    if let Some(reply) = reply {
                        let _ = reply.send(result);
                    }
                    if monitor.history().t() >= spec.horizon {
                        break "horizon";
                    }
                }
                Ok(Command::Stop) => break "stopped",
                Err(RecvTimeoutError::Timeout) => {
                    if last_seen.elapsed() > idle {
                        break "idle";
                    }
                }
                Err(RecvTimeoutError::Disconnected) => break "stopped",
            }
        };
        let h = monitor.history();
        let outcome = plan.app.evaluate(&plan.scenario, &h.states, &h.tasks);
        // The observed trajectory, stored like an upload of the client's agent
        // (`external:<agent>`); the client sends no rewards (0) and no events.
        let traj = Trajectory {
            id: None,
            app: spec.app.clone(),
            scenario: plan.scenario.clone(),
            policy: plan.policy.clone(),
            states: h.states.clone(),
            tasks: h.tasks.clone(),
            actions: h.actions.clone(),
            rewards: vec![0.0; h.actions.len()],
            events: vec![],
            outcome: outcome.clone(),
        };
        let trajectory_id = self
            .rt
            .block_on(self.store.insert_trajectory(&traj, None))
            .map_err(|e| tracing::warn!(error = %e, "storing the live trajectory failed"))
            .ok();
        self.finish(plan, monitor, end_reason, false, &outcome, trajectory_id);
    }

    fn finish(
        &self,
        plan: &Plan,
        monitor: &EtGoa<PwmForecaster>,
        reason: &str,
        complete: bool,
        outcome: &Outcome,
        trajectory_id: Option<String>,
    ) {
        let reason = if reason == "stopped" && self.session.shutdown.load(Ordering::SeqCst) {
            "shutdown"
        } else {
            reason
        };
        let actual = monitor.actual(outcome);
        let st = self.session.state.lock().clone();
        let end = json!({
            "t": monitor.history().t(), "reason": reason, "complete": complete,
            "outcome": outcome, "actual": actual,
            "assessments": monitor.assessments(), "triggers": st.triggers,
            "compute_seconds": monitor.compute_seconds(),
            "final_assessment": monitor.assessment(),
            "trajectory_id": trajectory_id,
        });
        let doc = json!({
            "kind": "live", "session": self.session.id, "mode": self.session.mode,
            "scenario": plan.scenario, "monitor": plan.cfg, "end": end,
        });
        let mut rec = NewRecord::new(&self.session.app, &doc).status("ended");
        if let Some(t) = &trajectory_id {
            rec = rec.trajectory(t);
        }
        if let Err(e) = self
            .rt
            .block_on(self.store.insert_record(RecordKind::Assessment, rec))
        {
            tracing::warn!(error = %e, "storing the live session summary failed");
        }
        {
            let mut s = self.session.state.lock();
            s.status = if reason == "shutdown" {
                LiveStatus::Interrupted
            } else {
                LiveStatus::Ended
            };
            s.end = Some(end.clone());
            s.compute_seconds = monitor.compute_seconds();
        }
        self.emit(vec![("end", end)], trajectory_id.as_deref());
        self.sessions.lock().mark_ended(&self.session.id);
    }
}
