//! Live monitoring with ET-GOA (report §4.7.2), transport-neutral: a session plays
//! an episode with our simulator and agent (`simulated`) or is fed a client's
//! observations (`external`), re-assessing with ET-GOA when the Surprise Index
//! says the world-model forecast no longer matches; its events go to an
//! [`EventSink`] (the stream hub) on the topic `live/{id}`.
//!
//! [`LiveSessions`] owns the sessions: [`LiveSessions::start`], [`LiveSessions::get`],
//! [`Session::submit`] (an external observation), [`Session::request_stop`] and
//! [`LiveSessions::shutdown`] (stops every running session, waits for their `end`
//! events and stored summaries). Each session owns a dedicated OS thread
//! ([`worker`]) that holds the ET-GOA monitor (`tch` tensors are `!Sync`;
//! forecasting never runs on the async executor); the world model and the ET-GOA
//! calibration come from the [`ModelRegistry`]. At most [`MAX_ACTIVE`] sessions run
//! at once; the last [`KEEP_ENDED`] ended ones stay in memory. Every session is
//! also durable ([`history`]): its row and every event are written to the store
//! *before* the event is published (so subscribe-then-read-history misses nothing;
//! each event's data carries its `seq`), `GET …/live/{id}` answers from the store
//! once the session left memory (after a restart a session that was running reads
//! `interrupted`), and `…/live/{id}/events` pages the history. A simulated
//! episode's trajectory, an external session's observed trajectory (policy
//! `external:<agent>`, rewards 0: the client sends none) and each session's final
//! summary are stored.
//!
//! Events on `live/{id}` (`kind`, `data`): `assessment` (t, reason, GOA per outcome
//! with label and statements, and `strategy_outcomes` — the forecast samples labelled
//! by the application's strategy model, per category each strategy's probability with
//! its interval and sentence, null without a model; the pre-mission one has `t: 0`), `observation` (t,
//! state, task, action), `si` (t, Surprise Index, most surprising dimension),
//! `trigger` (t, reason: SI ≤ δ), `error` (a message the session refused or a
//! failed re-forecast), `end` (reason — `horizon`, `episode ended`, `max_steps`,
//! `stopped`, `idle` or `shutdown` — the actual outcome and whether each requested
//! outcome met its threshold, counts, the stored trajectory id for simulated runs).

pub mod history;
mod worker;

use std::collections::{HashMap, VecDeque};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, SyncSender, TrySendError};
use std::time::Duration;

use parking_lot::Mutex;
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use super::{ModelRegistry, ServiceError};
use crate::app::{Application, Observation};
use crate::competency::{
    Assessment, CompetencyError, MonitorConfig, ObservedStep, OutcomeRequest, StepReport,
    check_observation, check_vec, resolve_requests,
};
use crate::hub::StreamHub;
use crate::pwm::ModelKind;
use crate::store::{Store, now_micros, rfc3339};
use crate::traj::{Scenario, Spec};

/// Where a session's events go: the stream hub in the server, anything else in a
/// test or an embedding.
pub trait EventSink: Send + Sync {
    /// Publishes one event on `topic` (never blocks).
    fn publish(&self, topic: &str, kind: &str, data: Value);
    /// True when somebody listens on `topic` (a simulated session waits for one).
    fn has_subscriber(&self, topic: &str) -> bool;
}

impl EventSink for StreamHub {
    fn publish(&self, topic: &str, kind: &str, data: Value) {
        StreamHub::publish(self, topic, kind, data);
    }

    fn has_subscriber(&self, topic: &str) -> bool {
        self.topics().iter().any(|(t, n)| t == topic && *n > 0)
    }
}

/// Live sessions running at once.
pub const MAX_ACTIVE: usize = 8;
/// Ended sessions kept for `GET`.
pub const KEEP_ENDED: usize = 64;
/// An external session without an observation for this long ends (`reason: idle`).
pub const IDLE_SECS: u64 = 600;
/// Observations queued per session before the sender is told to slow down.
pub const QUEUE: usize = 64;
/// Most Monte-Carlo samples per forecast in a live session.
pub const MAX_SAMPLES: usize = 1000;

/// Who plays the episode.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum LiveMode {
    /// Our simulator and agent.
    #[default]
    Simulated,
    /// The client: it posts (or publishes) the observations.
    External,
}

/// Body of `POST /apps/{app}/live`.
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct LiveRequest {
    /// The scenario (`scenario.app` must be the path's application).
    pub scenario: Scenario,
    /// `simulated` (default) or `external`.
    #[serde(default)]
    pub mode: LiveMode,
    /// Outcomes to assess (default `[{"metric":"success"}]`).
    #[serde(default)]
    pub outcomes: Option<Vec<OutcomeRequest>>,
    /// ET-GOA settings: `trigger` (`{"kind":"surprise","delta":0.05}` default, or
    /// `{"kind":"periodic","every":k}`), `samples` (default 100), `surprise`, `assess`.
    /// Empty `surprise.sigma_floor` → 1% of each state dimension's nominal range;
    /// empty `surprise.model_error` → the application's stored calibration
    /// `models/<app>/etgoa-calibration.json` when it exists and was measured on the
    /// loaded world model (see `calibration` in the status).
    #[serde(default)]
    pub monitor: Option<MonitorConfig>,
    /// World-model family (`vae` default, `ensemble`, `baseline`).
    #[serde(default)]
    pub kind: Option<ModelKind>,
    /// Seed of the forecasts (default: the scenario's seed).
    #[serde(default)]
    pub seed: Option<u64>,
    /// Simulated: the agent (default `agent`).
    #[serde(default)]
    pub policy: Option<String>,
    /// External: the name of the client's agent (1–64 of `A-Z a-z 0-9 _ - .`,
    /// default `live`); the trajectory stored at the end has the policy
    /// `external:<agent>`.
    #[serde(default)]
    pub agent: Option<String>,
    /// Simulated: pace as a multiple of real time (default 1; 0 = unpaced, as fast as possible).
    #[serde(default)]
    pub speed: Option<f64>,
    /// Simulated: seconds to wait for a subscriber on `live/{id}` before the first step (default 2, at most 60).
    #[serde(default)]
    pub wait_for_subscriber_secs: Option<f64>,
    /// Simulated: stop after this many steps (default: until the episode ends).
    #[serde(default)]
    pub max_steps: Option<usize>,
    /// External: the initial state (default: the scenario's initial observation).
    #[serde(default)]
    pub initial_state: Option<Vec<f32>>,
    /// External: the initial task vector (default: the scenario's).
    #[serde(default)]
    pub initial_task: Option<Vec<f32>>,
}

/// Where a session is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum LiveStatus {
    /// Loading the model, making the pre-mission assessment, waiting for a subscriber.
    Starting,
    /// Observing.
    Running,
    /// Ended (see `end`).
    Ended,
    /// Failed (see `error`).
    Failed,
    /// The server stopped while it was running: a graceful shutdown (its `end` has
    /// reason `shutdown`) or a process that is gone (marked at the next start-up).
    Interrupted,
}

impl LiveStatus {
    /// The text form stored and shown (`running`, `interrupted` …).
    pub fn as_str(self) -> &'static str {
        match self {
            LiveStatus::Starting => "starting",
            LiveStatus::Running => "running",
            LiveStatus::Ended => "ended",
            LiveStatus::Failed => "failed",
            LiveStatus::Interrupted => "interrupted",
        }
    }

    /// Parses [`LiveStatus::as_str`]'s form.
    pub fn parse(text: &str) -> Option<LiveStatus> {
        [
            LiveStatus::Starting,
            LiveStatus::Running,
            LiveStatus::Ended,
            LiveStatus::Failed,
            LiveStatus::Interrupted,
        ]
        .into_iter()
        .find(|s| s.as_str() == text)
    }
}

#[derive(Clone, Debug)]
pub(crate) struct SessionState {
    status: LiveStatus,
    /// The `t` the next external observation must carry.
    next_t: usize,
    t: usize,
    observations: usize,
    triggers: usize,
    assessments: usize,
    last_si: Option<f64>,
    assessment: Option<Assessment>,
    compute_seconds: f64,
    end: Option<Value>,
    error: Option<String>,
    /// The stored world-model calibration found for the session, and whether it applied.
    calibration: Option<Value>,
}

/// Where the step report of a submitted observation goes.
pub type Reply = tokio::sync::oneshot::Sender<Result<StepReport, CompetencyError>>;

pub(crate) enum Command {
    Observe(ObservedStep, Option<Reply>),
    Stop,
}

/// One live session, shared by its thread and the front ends.
pub struct Session {
    /// Session id.
    pub id: String,
    /// Application id.
    pub app: String,
    /// Who plays the episode.
    pub mode: LiveMode,
    created_at: String,
    spec: Spec,
    pub(crate) state: Mutex<SessionState>,
    tx: SyncSender<Command>,
    stop: AtomicBool,
    /// The stop came from [`LiveSessions::shutdown`] (the end reason is `shutdown`).
    shutdown: AtomicBool,
    /// The resolved ET-GOA settings (trigger with its δ, samples …), as the status shows them.
    monitor: Value,
    /// The last event `seq` given out (events count from 1).
    pub(crate) seq: std::sync::atomic::AtomicI64,
}

impl Session {
    /// The stream topic of its events, `live/{id}`.
    pub fn topic(&self) -> String {
        format!("live/{}", self.id)
    }

    /// Its status: counts, the current assessment, the end summary.
    pub fn status_json(&self) -> Value {
        let s = self.state.lock().clone();
        json!({
            "id": self.id, "app": self.app, "mode": self.mode, "status": s.status,
            "topic": self.topic(), "created_at": self.created_at,
            "t": s.t, "observations": s.observations, "triggers": s.triggers,
            "assessments": s.assessments, "last_si": s.last_si,
            "compute_seconds": s.compute_seconds, "assessment": s.assessment,
            "end": s.end, "error": s.error, "calibration": s.calibration,
            "monitor": self.monitor,
        })
    }

    /// Asks the session to end: a simulated one at its next step; an external one
    /// after the observations queued before the stop (at once when the queue is full).
    pub fn request_stop(&self) {
        if self.mode == LiveMode::Simulated || self.tx.try_send(Command::Stop).is_err() {
            self.stop.store(true, Ordering::SeqCst);
        }
        if self.mode == LiveMode::Simulated {
            let _ = self.tx.try_send(Command::Stop);
        }
    }

    /// Its current status.
    pub fn status(&self) -> LiveStatus {
        self.state.lock().status
    }

    /// True once it ended or failed.
    pub fn is_over(&self) -> bool {
        matches!(
            self.status(),
            LiveStatus::Ended | LiveStatus::Failed | LiveStatus::Interrupted
        )
    }

    /// Validates an external observation against the time order and the spec and
    /// queues it for the session's thread (nothing changes when it is refused).
    pub fn submit(&self, obs: ObservedStep, reply: Option<Reply>) -> Result<usize, ServiceError> {
        if self.mode != LiveMode::External {
            return Err(ServiceError::Conflict(
                "this session runs our simulator; observations are accepted by external sessions only"
                    .into(),
            ));
        }
        let mut st = self.state.lock();
        match st.status {
            LiveStatus::Ended | LiveStatus::Failed | LiveStatus::Interrupted => {
                return Err(ServiceError::Conflict(format!(
                    "live session `{}` has ended",
                    self.id
                )));
            }
            LiveStatus::Starting | LiveStatus::Running => {}
        }
        check_observation(&self.spec, st.next_t, &obs)?;
        let t = obs.t;
        match self.tx.try_send(Command::Observe(obs, reply)) {
            Ok(()) => {
                st.next_t += 1;
                Ok(t)
            }
            Err(TrySendError::Full(_)) => Err(ServiceError::Busy(format!(
                "{QUEUE} observations are waiting for this session: slow down"
            ))),
            Err(TrySendError::Disconnected(_)) => Err(ServiceError::Conflict(format!(
                "live session `{}` has ended",
                self.id
            ))),
        }
    }
}

/// The sessions map and the ended-sessions ring.
#[derive(Default)]
pub(crate) struct Sessions {
    map: HashMap<String, Arc<Session>>,
    ended: VecDeque<String>,
}

impl Sessions {
    fn active(&self) -> usize {
        self.map.values().filter(|s| !s.is_over()).count()
    }

    pub(crate) fn mark_ended(&mut self, id: &str) {
        self.ended.push_back(id.to_string());
        while self.ended.len() > KEEP_ENDED {
            if let Some(old) = self.ended.pop_front() {
                self.map.remove(&old);
            }
        }
    }
}

/// The live sessions of a server.
pub struct LiveSessions {
    inner: Arc<Mutex<Sessions>>,
    sink: Arc<dyn EventSink>,
    store: Store,
    models: Arc<ModelRegistry>,
    shutting_down: AtomicBool,
}

/// A websocket `publish` refused: (code, message).
type Refusal = (String, String);

fn refusal(e: ServiceError) -> Refusal {
    let code = match &e {
        ServiceError::InvalidField { .. } => "bad_observation",
        ServiceError::Conflict(_) => "conflict",
        ServiceError::Busy(_) => "busy",
        ServiceError::NotFound { .. } => "not_found",
        _ => "refused",
    };
    (code.to_string(), e.to_string())
}

impl LiveSessions {
    /// Sessions publishing to `sink`, storing into `store`, loading models from `models`.
    pub fn new(sink: Arc<dyn EventSink>, store: Store, models: Arc<ModelRegistry>) -> Arc<Self> {
        Arc::new(Self {
            inner: Arc::default(),
            sink,
            store,
            models,
            shutting_down: AtomicBool::new(false),
        })
    }

    /// Lets websocket clients feed external sessions: `publish` on `live/{id}` with an
    /// observation `{t, state, task?, action?}` (or `{"stop": true}`).
    pub fn accept_published(self: &Arc<Self>, hub: &StreamHub) {
        let weak = Arc::downgrade(self);
        hub.on_publish(
            "live/",
            Arc::new(move |topic: &str, data: Value| {
                let id = topic.trim_start_matches("live/");
                let session = weak
                    .upgrade()
                    .and_then(|s| s.inner.lock().map.get(id).cloned())
                    .ok_or_else(|| ("not_found".to_string(), format!("no live session `{id}`")))?;
                if data.get("stop").and_then(Value::as_bool) == Some(true) {
                    session.request_stop();
                    return Ok(json!({"stopping": true}));
                }
                let obs: ObservedStep = serde_json::from_value(data).map_err(|e| {
                    (
                        "bad_observation".to_string(),
                        format!("not an observation ({{t, state, task?, action?}}): {e}"),
                    )
                })?;
                session
                    .submit(obs, None)
                    .map(|t| json!({"t": t}))
                    .map_err(refusal)
            }),
        );
    }

    /// The session `id` of application `app`.
    pub fn get(&self, app: &str, id: &str) -> Result<Arc<Session>, ServiceError> {
        self.inner
            .lock()
            .map
            .get(id)
            .filter(|s| s.app == app)
            .cloned()
            .ok_or_else(|| ServiceError::NotFound {
                what: "live session",
                id: id.to_string(),
            })
    }

    /// Sessions starting or running.
    pub fn active(&self) -> usize {
        self.inner.lock().active()
    }

    /// Starts a monitored episode: validates the request, loads the world model,
    /// makes the pre-mission assessment (answered with the session), then the
    /// session's thread plays the episode (simulated) or waits for observations
    /// (external). Call it from the async executor: the blocking parts run on the
    /// session's own thread.
    #[tracing::instrument(skip(self, app, req), fields(app = %app.spec().app))]
    pub async fn start(
        &self,
        app: Arc<dyn Application>,
        req: LiveRequest,
    ) -> Result<(Arc<Session>, Assessment), ServiceError> {
        if self.shutting_down.load(Ordering::SeqCst) {
            return Err(ServiceError::Unavailable(
                "the server is shutting down".into(),
            ));
        }
        let plan = {
            let app = app.clone();
            let models = self.models.clone();
            crate::telemetry::spawn_blocking_with_span(move || build_plan(app, req, &models))
                .await
                .map_err(|e| ServiceError::Internal(e.to_string()))??
        };
        let id = uuid::Uuid::new_v4().to_string();
        let (tx, rx) = mpsc::sync_channel::<Command>(QUEUE);
        let session = Arc::new(Session {
            id: id.clone(),
            app: app.spec().app.clone(),
            mode: plan.mode,
            created_at: rfc3339(now_micros()),
            spec: app.spec().clone(),
            state: Mutex::new(SessionState {
                status: LiveStatus::Starting,
                next_t: 1,
                t: 0,
                observations: 0,
                triggers: 0,
                assessments: 0,
                last_si: None,
                assessment: None,
                compute_seconds: 0.0,
                end: None,
                error: None,
                calibration: None,
            }),
            tx,
            stop: AtomicBool::new(false),
            shutdown: AtomicBool::new(false),
            monitor: serde_json::to_value(&plan.cfg).unwrap_or(Value::Null),
            seq: std::sync::atomic::AtomicI64::new(0),
        });
        {
            let mut sessions = self.inner.lock();
            if sessions.active() >= MAX_ACTIVE {
                return Err(ServiceError::Unavailable(format!(
                    "{MAX_ACTIVE} live sessions are running; stop one or wait"
                )));
            }
            sessions.map.insert(id.clone(), session.clone());
        }
        let stored = self
            .store
            .insert_live_session(&crate::store::NewLiveSession {
                id: &id,
                app: &session.app,
                mode: match plan.mode {
                    LiveMode::Simulated => "simulated",
                    LiveMode::External => "external",
                },
                status: LiveStatus::Starting.as_str(),
                scenario: &serde_json::to_value(&plan.scenario).unwrap_or(Value::Null),
                monitor: &session.monitor,
                summary: &session.status_json(),
            })
            .await;
        if let Err(e) = stored {
            self.inner.lock().map.remove(&id);
            return Err(e.into());
        }
        let (ready_tx, ready_rx) =
            tokio::sync::oneshot::channel::<Result<Assessment, ServiceError>>();
        let worker = worker::Worker {
            session: session.clone(),
            sessions: self.inner.clone(),
            sink: self.sink.clone(),
            store: self.store.clone(),
            models: self.models.clone(),
            rt: tokio::runtime::Handle::current(),
        };
        let spawned = std::thread::Builder::new()
            .name(format!("live-{}", &id[..8]))
            .spawn(move || worker.run(plan, rx, ready_tx));
        if let Err(e) = spawned {
            self.inner.lock().map.remove(&id);
            return Err(ServiceError::Internal(format!(
                "starting the session thread: {e}"
            )));
        }
        match ready_rx.await {
            Ok(Ok(a)) => Ok((session, a)),
            Ok(Err(e)) => {
                self.inner.lock().map.remove(&id);
                Err(e)
            }
            Err(_) => {
                self.inner.lock().map.remove(&id);
                Err(ServiceError::Internal(
                    "the session thread stopped before starting".into(),
                ))
            }
        }
    }

    /// Stops a session (its `end` event follows); a conflict when it already ended.
    pub fn stop(&self, app: &str, id: &str) -> Result<(), ServiceError> {
        let session = self.get(app, id)?;
        if session.is_over() {
            return Err(ServiceError::Conflict(format!(
                "live session `{id}` has ended"
            )));
        }
        session.request_stop();
        Ok(())
    }

    /// Refuses new sessions, stops every running one (end reason `shutdown`) and
    /// waits up to `grace` for them to publish their `end` event and store their
    /// summary. Returns how many were still running when the wait ended.
    #[tracing::instrument(skip(self))]
    pub async fn shutdown(&self, grace: Duration) -> usize {
        self.shutting_down.store(true, Ordering::SeqCst);
        let running: Vec<Arc<Session>> = self
            .inner
            .lock()
            .map
            .values()
            .filter(|s| !s.is_over())
            .cloned()
            .collect();
        for s in &running {
            s.shutdown.store(true, Ordering::SeqCst);
            s.request_stop();
        }
        let deadline = tokio::time::Instant::now() + grace;
        loop {
            let left = running.iter().filter(|s| !s.is_over()).count();
            if left == 0 || tokio::time::Instant::now() >= deadline {
                if left > 0 {
                    tracing::warn!(
                        left,
                        "live sessions still running at the end of the grace period"
                    );
                }
                return left;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }
}

/// Everything the session thread needs.
pub(crate) struct Plan {
    app: Arc<dyn Application>,
    scenario: Scenario,
    mode: LiveMode,
    requests: Vec<crate::competency::ResolvedOutcome>,
    cfg: MonitorConfig,
    kind: ModelKind,
    seed: u64,
    policy: String,
    speed: f64,
    wait: Duration,
    max_steps: Option<usize>,
    initial: Observation,
    /// The application's stored spread–skill calibration, used when the request gives
    /// no `model_error` and it was measured on the loaded world model.
    calibration: Option<crate::competency::Calibration>,
    /// The application's strategy model (`<models>/<app>/strategy.json`, as
    /// assessments use by default): each assessment event then carries the
    /// strategy outcomes of its forecast samples (report §4.7.1). None: no file.
    strategy: Option<Arc<crate::strategy::StrategyModel>>,
}

fn build_plan(
    app: Arc<dyn Application>,
    req: LiveRequest,
    models: &ModelRegistry,
) -> Result<Plan, ServiceError> {
    let outcomes = req.outcomes.unwrap_or_else(|| {
        vec![OutcomeRequest {
            metric: "success".into(),
            thresholds: vec![],
            threshold: None,
            form: Default::default(),
        }]
    });
    let requests = resolve_requests(&outcomes, &app.outcome_metrics())?;
    let mut cfg = req.monitor.unwrap_or_default();
    cfg.validate().map_err(|e| match e {
        CompetencyError::InvalidField { field, message } => {
            ServiceError::field(format!("monitor.{field}"), message)
        }
        other => other.into(),
    })?;
    if cfg.samples > MAX_SAMPLES {
        return Err(ServiceError::field(
            "monitor.samples",
            format!("at most {MAX_SAMPLES} in a live session"),
        ));
    }
    let spec = app.spec().clone();
    cfg.surprise = cfg.surprise.with_spec(&spec);
    if cfg.surprise.sigma_floor.is_empty() {
        cfg.surprise.sigma_floor =
            crate::competency::spec_floors(&spec, crate::competency::DEFAULT_FLOOR_FRAC);
    } else if cfg.surprise.sigma_floor.len() != spec.state.len() {
        return Err(ServiceError::field(
            "monitor.surprise.sigma_floor",
            format!(
                "give one floor per state dimension ({}), or none",
                spec.state.len()
            ),
        ));
    }
    let speed = req.speed.unwrap_or(1.0);
    if !(speed.is_finite() && (0.0..=10_000.0).contains(&speed)) {
        return Err(ServiceError::field(
            "speed",
            "must be between 0 (unpaced) and 10000",
        ));
    }
    let wait = req.wait_for_subscriber_secs.unwrap_or(2.0);
    if !(wait.is_finite() && (0.0..=60.0).contains(&wait)) {
        return Err(ServiceError::field(
            "wait_for_subscriber_secs",
            "must be between 0 and 60",
        ));
    }
    if req.max_steps == Some(0) {
        return Err(ServiceError::field("max_steps", "must be at least 1"));
    }
    let policy = match req.mode {
        LiveMode::Simulated => {
            if req.agent.is_some() {
                return Err(ServiceError::field(
                    "agent",
                    "only for external sessions (a simulated one names its `policy`)",
                ));
            }
            req.policy.unwrap_or_else(|| "agent".into())
        }
        LiveMode::External => {
            if req.policy.is_some() {
                return Err(ServiceError::field(
                    "policy",
                    "only for simulated sessions (an external one names its `agent`)",
                ));
            }
            let agent = req.agent.unwrap_or_else(|| "live".into());
            super::trajectories::check_agent(
                agent.strip_prefix("external:").unwrap_or(&agent),
                "agent",
            )?;
            super::trajectories::external_policy(&agent)
        }
    };
    super::assess::check_scenario(app.as_ref(), &req.scenario)?;
    let calibration = if cfg.surprise.model_error.is_empty() {
        models.calibration(&spec)
    } else {
        None
    };
    let mut initial = app
        .initial_observation(&req.scenario)
        .map_err(|e| ServiceError::from(e).prefixed("scenario."))?;
    match req.mode {
        LiveMode::Simulated => {
            super::episodes::check_policy(app.as_ref(), &policy)?;
            if req.initial_state.is_some() || req.initial_task.is_some() {
                return Err(ServiceError::field(
                    if req.initial_state.is_some() {
                        "initial_state"
                    } else {
                        "initial_task"
                    },
                    "only for external sessions (the simulator starts from the scenario)",
                ));
            }
        }
        LiveMode::External => {
            if let Some(s) = req.initial_state {
                check_vec("initial_state", &s, spec.state.len())?;
                initial.state = s;
            }
            if let Some(k) = req.initial_task {
                check_vec("initial_task", &k, spec.task.len())?;
                initial.task = k;
            }
        }
    }
    Ok(Plan {
        seed: req.seed.unwrap_or(req.scenario.seed),
        app,
        scenario: req.scenario,
        mode: req.mode,
        requests,
        cfg,
        kind: req.kind.unwrap_or_default(),
        policy,
        speed,
        wait: Duration::from_secs_f64(wait),
        max_steps: req.max_steps,
        initial,
        calibration,
        strategy: models
            .strategy_model_file(&spec.app)
            .ok()
            .flatten()
            .map(Arc::new),
    })
}
