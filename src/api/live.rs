//! Live monitoring with ET-GOA (report §4.7.2): `POST /api/v1/apps/{app}/live`
//! starts a monitored episode, `GET …/live/{id}` tells its status,
//! `POST …/live/{id}/observations` feeds an external session, `POST …/live/{id}/stop`
//! ends one. Events go to the stream topic `live/{id}`.
//!
//! Two modes:
//! - `simulated` (default): our simulator and agent play the scenario, in real time
//!   (`speed: 1`), accelerated (`speed: 10` = ten times faster) or unpaced
//!   (`speed: 0`). The episode waits up to `wait_for_subscriber_secs` (default 2)
//!   for a subscriber on `live/{id}` before its first step, so a client that
//!   subscribes right after the POST sees every event.
//! - `external`: the client plays the episode and sends each observation, over HTTP
//!   (`POST …/observations`, answered with the step's report) or over the websocket
//!   (`{"op":"publish","topic":"live/{id}","data":{"t":1,"state":[…],"action":[…]}}`,
//!   answered `accepted` or `error`). A bad observation (wrong dimension, out of
//!   time order, not finite) is refused with the field named; the session goes on.
//!   The session ends on `stop`, at the application's horizon, or after
//!   [`IDLE_SECS`] without an observation; its actual outcome is then evaluated from
//!   the observed states (`Application::evaluate`).
//!
//! Events on `live/{id}` (`kind`, `data`): `assessment` (t, reason, GOA per outcome
//! with label and statements; the pre-mission one has `t: 0`), `observation` (t,
//! state, task, action), `si` (t, Surprise Index, most surprising dimension),
//! `trigger` (t, reason: SI ≤ δ), `error` (a message the session refused or a
//! failed re-forecast), `end` (reason, the actual outcome and whether each requested
//! outcome met its threshold, counts, the stored trajectory id for simulated runs).
//!
//! Each session owns a dedicated OS thread that owns its world-model forecaster
//! (`tch` tensors are `!Sync`; forecasting never runs on the async executor). At
//! most [`MAX_ACTIVE`] sessions run at once; the last [`KEEP_ENDED`] ended ones stay
//! readable. Sessions live in memory (not across restarts); a simulated episode's
//! trajectory and each session's final summary are stored.

use std::collections::{HashMap, VecDeque};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, RecvTimeoutError, SyncSender, TrySendError};
use std::time::{Duration, Instant};

use axum::extract::{Path, State};
use axum::http::StatusCode;
use parking_lot::Mutex;
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::assessments::{check_policy, check_scenario, scenario_error};
use super::stream::StreamHub;
use super::{ApiError, AppState, Json};
use crate::app::{Application, Expectations, Observation, Trajectory};
use crate::competency::forecasters::PwmForecaster;
use crate::competency::{
    Assessment, CompetencyError, EtGoa, MonitorConfig, ObservedStep, OutcomeRequest, StepReport,
    check_observation, check_vec, resolve_requests,
};
use crate::pwm::ModelKind;
use crate::store::{NewRecord, RecordKind, Store, now_micros, rfc3339};
use crate::traj::{Outcome, Scenario, Spec};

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

/// Routes of this resource (nested under `/api/v1`).
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(create_live))
        .routes(routes!(get_live))
        .routes(routes!(post_observation))
        .routes(routes!(stop_live))
}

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
}

#[derive(Clone, Debug)]
struct SessionState {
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

type Reply = tokio::sync::oneshot::Sender<Result<StepReport, CompetencyError>>;

enum Command {
    Observe(ObservedStep, Option<Reply>),
    Stop,
}

struct Session {
    id: String,
    app: String,
    mode: LiveMode,
    created_at: String,
    spec: Spec,
    state: Mutex<SessionState>,
    tx: SyncSender<Command>,
    stop: AtomicBool,
}

impl Session {
    fn topic(&self) -> String {
        format!("live/{}", self.id)
    }

    fn status_json(&self) -> Value {
        let s = self.state.lock().clone();
        json!({
            "id": self.id, "app": self.app, "mode": self.mode, "status": s.status,
            "topic": self.topic(), "created_at": self.created_at,
            "t": s.t, "observations": s.observations, "triggers": s.triggers,
            "assessments": s.assessments, "last_si": s.last_si,
            "compute_seconds": s.compute_seconds, "assessment": s.assessment,
            "end": s.end, "error": s.error, "calibration": s.calibration,
        })
    }

    /// Asks the session to end: a simulated one at its next step; an external one
    /// after the observations queued before the stop (at once when the queue is full).
    fn request_stop(&self) {
        if self.mode == LiveMode::Simulated || self.tx.try_send(Command::Stop).is_err() {
            self.stop.store(true, Ordering::SeqCst);
        }
        if self.mode == LiveMode::Simulated {
            let _ = self.tx.try_send(Command::Stop);
        }
    }

    /// Validates an external observation against the time order and the spec and
    /// queues it for the session's thread (nothing changes when it is refused).
    fn submit(&self, obs: ObservedStep, reply: Option<Reply>) -> Result<usize, ApiError> {
        if self.mode != LiveMode::External {
            return Err(ApiError::conflict(
                "this session runs our simulator; observations are accepted by external sessions only",
            ));
        }
        let mut st = self.state.lock();
        match st.status {
            LiveStatus::Ended | LiveStatus::Failed => {
                return Err(ApiError::conflict(format!(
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
            Err(TrySendError::Full(_)) => Err(ApiError::new(
                StatusCode::TOO_MANY_REQUESTS,
                "busy",
                format!("{QUEUE} observations are waiting for this session: slow down"),
            )),
            Err(TrySendError::Disconnected(_)) => Err(ApiError::conflict(format!(
                "live session `{}` has ended",
                self.id
            ))),
        }
    }
}

/// The live sessions of a server (in the state's extensions).
pub struct LiveService {
    inner: Arc<Mutex<Sessions>>,
}

#[derive(Default)]
struct Sessions {
    map: HashMap<String, Arc<Session>>,
    ended: VecDeque<String>,
}

impl Sessions {
    fn active(&self) -> usize {
        self.map
            .values()
            .filter(|s| {
                matches!(
                    s.state.lock().status,
                    LiveStatus::Starting | LiveStatus::Running
                )
            })
            .count()
    }

    fn mark_ended(&mut self, id: &str) {
        self.ended.push_back(id.to_string());
        while self.ended.len() > KEEP_ENDED {
            if let Some(old) = self.ended.pop_front() {
                self.map.remove(&old);
            }
        }
    }
}

impl LiveService {
    /// A service whose external sessions also accept observations published on the
    /// websocket topic `live/{id}`.
    pub fn new(hub: &StreamHub) -> Self {
        let inner: Arc<Mutex<Sessions>> = Arc::default();
        let weak = Arc::downgrade(&inner);
        hub.on_publish(
            "live/",
            Arc::new(move |topic: &str, data: Value| {
                let id = topic.trim_start_matches("live/");
                let session = weak
                    .upgrade()
                    .and_then(|s| s.lock().map.get(id).cloned())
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
                match session.submit(obs, None) {
                    Ok(t) => Ok(json!({"t": t})),
                    Err(e) => {
                        let body = e.body();
                        let field = body["error"]["details"]["field"].clone();
                        let msg = body["error"]["message"]
                            .as_str()
                            .unwrap_or("refused")
                            .to_string();
                        let code = if field.is_null() {
                            body["error"]["code"]
                                .as_str()
                                .unwrap_or("refused")
                                .to_string()
                        } else {
                            "bad_observation".to_string()
                        };
                        Err((code, msg))
                    }
                }
            }),
        );
        Self { inner }
    }

    fn get(&self, app: &str, id: &str) -> Result<Arc<Session>, ApiError> {
        self.inner
            .lock()
            .map
            .get(id)
            .filter(|s| s.app == app)
            .cloned()
            .ok_or_else(|| ApiError::not_found("live session", id))
    }
}

fn service(st: &AppState) -> Arc<LiveService> {
    let hub = st.hub.clone();
    st.ext.get_or_init(move || LiveService::new(&hub))
}

fn models_dir() -> PathBuf {
    std::env::var_os("ALPACA_MODELS_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("models"))
}

/// Everything the session thread needs.
struct Plan {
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
    calibration: Option<crate::competency::cli::Calibration>,
}

fn build_plan(app: Arc<dyn Application>, req: LiveRequest) -> Result<Plan, ApiError> {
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
            ApiError::invalid_field(format!("monitor.{field}"), message)
        }
        other => other.into(),
    })?;
    if cfg.samples > MAX_SAMPLES {
        return Err(ApiError::invalid_field(
            "monitor.samples",
            format!("at most {MAX_SAMPLES} in a live session"),
        ));
    }
    let spec = app.spec().clone();
    cfg.surprise = cfg.surprise.with_spec(&spec);
    if cfg.surprise.sigma_floor.is_empty() {
        cfg.surprise.sigma_floor =
            crate::competency::cli::spec_floors(&spec, crate::competency::cli::DEFAULT_FLOOR_FRAC);
    } else if cfg.surprise.sigma_floor.len() != spec.state.len() {
        return Err(ApiError::invalid_field(
            "monitor.surprise.sigma_floor",
            format!(
                "give one floor per state dimension ({}), or none",
                spec.state.len()
            ),
        ));
    }
    let speed = req.speed.unwrap_or(1.0);
    if !(speed.is_finite() && (0.0..=10_000.0).contains(&speed)) {
        return Err(ApiError::invalid_field(
            "speed",
            "must be between 0 (unpaced) and 10000",
        ));
    }
    let wait = req.wait_for_subscriber_secs.unwrap_or(2.0);
    if !(wait.is_finite() && (0.0..=60.0).contains(&wait)) {
        return Err(ApiError::invalid_field(
            "wait_for_subscriber_secs",
            "must be between 0 and 60",
        ));
    }
    if req.max_steps == Some(0) {
        return Err(ApiError::invalid_field("max_steps", "must be at least 1"));
    }
    let policy = req.policy.unwrap_or_else(|| "agent".into());
    check_scenario(app.as_ref(), &req.scenario)?;
    let calibration = if cfg.surprise.model_error.is_empty() {
        let path = crate::competency::cli::Calibration::default_path(&models_dir(), &spec.app);
        path.exists()
            .then(|| crate::competency::cli::Calibration::read(&path))
            .and_then(|r| {
                r.map_err(|e| tracing::warn!(error = %format!("{e:#}"), "ignoring the ET-GOA calibration"))
                    .ok()
            })
            .filter(|c| {
                c.app == spec.app && c.model_error.iter().all(|r| r.len() == spec.state.len())
            })
    } else {
        None
    };
    let mut initial = app
        .initial_observation(&req.scenario)
        .map_err(scenario_error)?;
    match req.mode {
        LiveMode::Simulated => {
            check_policy(app.as_ref(), &policy)?;
            if req.initial_state.is_some() || req.initial_task.is_some() {
                return Err(ApiError::invalid_field(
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
    })
}

/// Starts a monitored episode: makes the pre-mission assessment, then (simulated)
/// plays the episode or (external) waits for observations. 201 with the id, the
/// stream topic and the pre-mission assessment.
#[utoipa::path(
    post,
    path = "/apps/{app}/live",
    tag = "live",
    params(("app" = String, Path, description = "Application id, e.g. `pusher`")),
    request_body = LiveRequest,
    responses(
        (status = 201, description = "Session started: `id`, `topic` (`live/{id}`), `assessment` (pre-mission)", body = Object),
        (status = 404, description = "Unknown application", body = crate::error::ErrorBody),
        (status = 422, description = "Invalid field (named in `details.field`)", body = crate::error::ErrorBody),
        (status = 503, description = "No trained world model, or too many live sessions", body = crate::error::ErrorBody)
    ),
    security(("bearer" = []))
)]
async fn create_live(
    State(st): State<AppState>,
    Path(app_id): Path<String>,
    Json(req): Json<LiveRequest>,
) -> Result<(StatusCode, Json<Value>), ApiError> {
    let app = crate::app::get(&app_id)?;
    let plan = {
        let app = app.clone();
        crate::telemetry::spawn_blocking_with_span(move || build_plan(app, req))
            .await
            .map_err(ApiError::internal)??
    };
    let svc = service(&st);
    let id = uuid::Uuid::new_v4().to_string();
    let (tx, rx) = mpsc::sync_channel::<Command>(QUEUE);
    let session = Arc::new(Session {
        id: id.clone(),
        app: app_id.clone(),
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
    });
    {
        let mut sessions = svc.inner.lock();
        if sessions.active() >= MAX_ACTIVE {
            return Err(ApiError::unavailable(format!(
                "{MAX_ACTIVE} live sessions are running; stop one or wait"
            )));
        }
        sessions.map.insert(id.clone(), session.clone());
    }
    let (ready_tx, ready_rx) = tokio::sync::oneshot::channel::<Result<Assessment, ApiError>>();
    let worker = Worker {
        session: session.clone(),
        sessions: svc.inner.clone(),
        hub: st.hub.clone(),
        store: st.store.clone(),
        rt: tokio::runtime::Handle::current(),
    };
    let spawned = std::thread::Builder::new()
        .name(format!("live-{}", &id[..8]))
        .spawn(move || worker.run(plan, rx, ready_tx));
    if let Err(e) = spawned {
        svc.inner.lock().map.remove(&id);
        return Err(ApiError::internal(format!(
            "starting the session thread: {e}"
        )));
    }
    let pre = match ready_rx.await {
        Ok(Ok(a)) => a,
        Ok(Err(e)) => {
            svc.inner.lock().map.remove(&id);
            return Err(e);
        }
        Err(_) => {
            svc.inner.lock().map.remove(&id);
            return Err(ApiError::internal(
                "the session thread stopped before starting",
            ));
        }
    };
    let mut body = session.status_json();
    if let Some(o) = body.as_object_mut() {
        o.insert("assessment".into(), json!(pre));
    }
    Ok((StatusCode::CREATED, Json(body)))
}

/// A live session's status: counts, the current assessment, the end summary.
#[utoipa::path(
    get,
    path = "/apps/{app}/live/{id}",
    tag = "live",
    params(
        ("app" = String, Path, description = "Application id"),
        ("id" = String, Path, description = "Session id")
    ),
    responses(
        (status = 200, description = "Status", body = Object),
        (status = 404, description = "Unknown session", body = crate::error::ErrorBody)
    )
)]
async fn get_live(
    State(st): State<AppState>,
    Path((app, id)): Path<(String, String)>,
) -> Result<Json<Value>, ApiError> {
    Ok(Json(service(&st).get(&app, &id)?.status_json()))
}

/// Feeds an external session one observation; answers its step report (Surprise
/// Index, whether it triggered a re-assessment, the new assessment). The same
/// events go to `live/{id}`.
#[utoipa::path(
    post,
    path = "/apps/{app}/live/{id}/observations",
    tag = "live",
    params(
        ("app" = String, Path, description = "Application id"),
        ("id" = String, Path, description = "Session id")
    ),
    request_body = ObservedStep,
    responses(
        (status = 200, description = "The step report", body = StepReport),
        (status = 404, description = "Unknown session", body = crate::error::ErrorBody),
        (status = 409, description = "The session ended, or is not external", body = crate::error::ErrorBody),
        (status = 422, description = "Bad observation: wrong dimension, out of time order, not finite (field named); the session goes on", body = crate::error::ErrorBody),
        (status = 429, description = "Too many queued observations", body = crate::error::ErrorBody)
    ),
    security(("bearer" = []))
)]
async fn post_observation(
    State(st): State<AppState>,
    Path((app, id)): Path<(String, String)>,
    Json(obs): Json<ObservedStep>,
) -> Result<Json<StepReport>, ApiError> {
    let session = service(&st).get(&app, &id)?;
    let (tx, rx) = tokio::sync::oneshot::channel();
    session.submit(obs, Some(tx))?;
    match rx.await {
        Ok(r) => Ok(Json(r?)),
        Err(_) => Err(ApiError::conflict(format!(
            "live session `{id}` ended before this observation was processed"
        ))),
    }
}

/// Stops a session (202); its `end` event follows on the stream.
#[utoipa::path(
    post,
    path = "/apps/{app}/live/{id}/stop",
    tag = "live",
    params(
        ("app" = String, Path, description = "Application id"),
        ("id" = String, Path, description = "Session id")
    ),
    responses(
        (status = 202, description = "Stopping", body = Object),
        (status = 404, description = "Unknown session", body = crate::error::ErrorBody),
        (status = 409, description = "Already ended", body = crate::error::ErrorBody)
    ),
    security(("bearer" = []))
)]
async fn stop_live(
    State(st): State<AppState>,
    Path((app, id)): Path<(String, String)>,
) -> Result<(StatusCode, Json<Value>), ApiError> {
    let session = service(&st).get(&app, &id)?;
    if matches!(
        session.state.lock().status,
        LiveStatus::Ended | LiveStatus::Failed
    ) {
        return Err(ApiError::conflict(format!("live session `{id}` has ended")));
    }
    session.request_stop();
    Ok((
        StatusCode::ACCEPTED,
        Json(json!({"id": id, "status": "stopping"})),
    ))
}

/// What a simulated episode recorded so far.
struct Recorded {
    states: Vec<Vec<f32>>,
    tasks: Vec<Vec<f32>>,
    actions: Vec<Vec<f32>>,
    rewards: Vec<f32>,
    events: Vec<crate::traj::Event>,
}

/// The session's thread: owns the forecaster and the ET-GOA monitor.
struct Worker {
    session: Arc<Session>,
    sessions: Arc<Mutex<Sessions>>,
    hub: StreamHub,
    store: Store,
    rt: tokio::runtime::Handle,
}

fn assessment_event(t: usize, reason: &str, a: &Assessment) -> Value {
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
        "statements": a.statements, "assessment": a,
    })
}

impl Worker {
    fn publish(&self, kind: &str, data: Value) {
        self.hub.publish(&self.session.topic(), kind, data);
    }

    /// The thread's body: a panic in the forecaster fails the session instead of
    /// leaving it hanging.
    fn run(
        self,
        plan: Plan,
        rx: mpsc::Receiver<Command>,
        ready: tokio::sync::oneshot::Sender<Result<Assessment, ApiError>>,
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
        ready: tokio::sync::oneshot::Sender<Result<Assessment, ApiError>>,
    ) {
        let model = match PwmForecaster::load_default(
            plan.app.clone(),
            &models_dir(),
            plan.scenario.stochastic,
        ) {
            Ok(m) => m,
            Err(e) => {
                self.fail(&e.to_string());
                let _ = ready.send(Err(e.into()));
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
                self.publish("assessment", assessment_event(0, "pre-mission", &pre));
                self.run_simulated(&plan, &mut monitor, &rx);
            }
            LiveMode::External => {
                self.session.state.lock().status = LiveStatus::Running;
                self.publish("assessment", assessment_event(0, "pre-mission", &pre));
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
            if self.hub.topics().iter().any(|(t, n)| *t == topic && *n > 0) {
                return;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Publishes a step's events and updates the status.
    fn report(&self, obs: &ObservedStep, r: &StepReport) {
        self.publish(
            "observation",
            json!({"t": obs.t, "state": obs.state, "task": obs.task, "action": obs.action}),
        );
        self.publish(
            "si",
            json!({
                "t": r.t, "si": r.surprise.si, "dim": r.surprise.dim, "dim_name": r.dim_name,
                "samples_at_t": r.surprise.n, "triggered": r.triggered,
            }),
        );
        if r.triggered {
            self.publish(
                "trigger",
                json!({"t": r.t, "si": r.surprise.si, "dim_name": r.dim_name, "reason": r.reason}),
            );
            if let Some(a) = &r.assessment {
                self.publish(
                    "assessment",
                    assessment_event(r.t, r.reason.as_deref().unwrap_or("re-assessed"), a),
                );
            }
        } else if let Some(reason) = &r.reason {
            // A trigger whose re-forecast failed: the last assessment stands.
            self.publish(
                "error",
                json!({"t": r.t, "message": reason, "fatal": false}),
            );
        }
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
                Ok(r) => self.report(&observed, &r),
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
                        Ok(r) => self.report(&obs, r),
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
        self.finish(plan, monitor, end_reason, false, &outcome, None);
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
            s.status = LiveStatus::Ended;
            s.end = Some(end.clone());
            s.compute_seconds = monitor.compute_seconds();
        }
        self.publish("end", end);
        self.sessions.lock().mark_ended(&self.session.id);
    }
}
