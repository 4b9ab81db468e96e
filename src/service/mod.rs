//! The service layer: transport-neutral use cases of the server, called by the HTTP
//! handlers (`api`), the CLI and (next) the V&V harness. Each takes a validated
//! plan (parsed once from a request body or from CLI flags, see the `*Request` types
//! and their `plan` methods) and returns domain results or a typed
//! [`ServiceError`]; none knows HTTP.
//!
//! - [`episodes`]: run a batch of episodes, store the trajectories, summarise them;
//! - [`assess`]: the pre-mission specific competency assessment (GOA);
//! - [`forecast`]: closed-loop world-model forecasts of a scenario;
//! - [`live`]: ET-GOA live sessions (start, observe, stop, shutdown), publishing
//!   their events through an [`live::EventSink`];
//! - [`world_models`]: train an application's world models and install them;
//! - [`conditions`]: the conditions analysis of stored trajectories;
//! - [`competency_models`]: general competency models (build, store, page,
//!   export/import, load for assessments);
//! - [`trajectories`]: bring your own agent — upload trajectories checked against
//!   the application's spec, list stored ones a page at a time;
//! - [`runs`]: V&V runs of the harness (plan, predict-before-simulate, resume, report);
//! - [`strategy_models`]: the strategy model (and statements) predictions use;
//! - [`models`]: the one [`ModelRegistry`] (models directory from the settings, the
//!   loaded world models, the ET-GOA calibration, versioned installs).
//!
//! [`Services`] bundles what they share (store, hub, jobs, registry, live sessions).
//! Layering: `contract` → `app` → core (`pwm`, `logic`, `conditions`,
//! `competency`, …) → `service` → `api` / CLI; this module imports the layers below
//! it and never `api` or a `cli` module.

pub mod assess;
pub mod cluster;
pub mod competency_examples;
pub mod competency_models;
pub mod conditions;
pub mod episodes;
pub mod forecast;
pub mod live;
pub mod models;
pub mod run_queue;
pub mod runs;
pub mod strategies;
pub mod strategy_models;
pub mod trajectories;
pub mod world_models;

use std::sync::Arc;

use crate::app::AppError;
use crate::competency::CompetencyError;
use crate::conditions::ConditionsError;
use crate::config::Settings;
use crate::hub::StreamHub;
use crate::jobs::{JobError, JobRunner};
use crate::pwm::PwmError;
use crate::store::{Store, StoreError};

pub use models::ModelRegistry;

/// Why a use case failed. Front ends map each variant to their own form (an HTTP
/// status and JSON body in `api::error`, a message on the CLI); nothing matches on
/// message text.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// No application with this id.
    #[error("unknown application `{0}`")]
    UnknownApp(String),
    /// An input field is invalid; `path` is its dotted path (`scenarios[2].params.x`).
    #[error("invalid {path}: {reason}")]
    InvalidField {
        /// Dotted path of the field.
        path: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A trained model (world model, agent weights) is missing or unreadable.
    #[error("model unavailable: {0}")]
    ModelUnavailable(String),
    /// No such resource (`what` is its kind: `live session`, `assessment` …).
    #[error("no {what} `{id}`")]
    NotFound {
        /// Kind of resource.
        what: &'static str,
        /// The id asked for.
        id: String,
    },
    /// The request conflicts with the resource's state (session ended, job running).
    #[error("{0}")]
    Conflict(String),
    /// Too much queued work for this resource: slow down.
    #[error("{0}")]
    Busy(String),
    /// The service cannot take this now (capacity reached, shutting down).
    #[error("{0}")]
    Unavailable(String),
    /// A store failure.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// A job-runner failure.
    #[error(transparent)]
    Job(#[from] JobError),
    /// Anything else: a bug or an I/O problem (logged, not shown to clients).
    #[error("{0}")]
    Internal(String),
}

impl ServiceError {
    /// Shorthand for [`ServiceError::InvalidField`].
    pub fn field(path: impl Into<String>, reason: impl Into<String>) -> Self {
        ServiceError::InvalidField {
            path: path.into(),
            reason: reason.into(),
        }
    }

    /// Prefixes an invalid field's path (`prefixed("scenario.")` turns
    /// `params.x` into `scenario.params.x`); other variants are unchanged.
    pub fn prefixed(self, prefix: &str) -> Self {
        match self {
            ServiceError::InvalidField { path, reason } => ServiceError::InvalidField {
                path: format!("{prefix}{path}"),
                reason,
            },
            other => other,
        }
    }

    /// Renames an invalid field (any path becomes `path`); other variants unchanged.
    pub fn renamed(self, path: &str) -> Self {
        match self {
            ServiceError::InvalidField { reason, .. } => ServiceError::field(path, reason),
            other => other,
        }
    }
}

impl From<AppError> for ServiceError {
    fn from(e: AppError) -> Self {
        match e {
            AppError::InvalidField { field, message } => ServiceError::field(field, message),
            AppError::UnknownApp(id) => ServiceError::UnknownApp(id),
            AppError::Model(m) => ServiceError::ModelUnavailable(m),
            AppError::Internal(m) => ServiceError::Internal(m),
        }
    }
}

impl From<CompetencyError> for ServiceError {
    fn from(e: CompetencyError) -> Self {
        match e {
            CompetencyError::InvalidField { field, message } => ServiceError::field(field, message),
            CompetencyError::ModelUnavailable(m) => ServiceError::ModelUnavailable(m),
            CompetencyError::Forecast(m) => ServiceError::Internal(format!("forecast failed: {m}")),
        }
    }
}

impl From<PwmError> for ServiceError {
    fn from(e: PwmError) -> Self {
        match e {
            PwmError::Invalid(field, msg) => ServiceError::field(field, msg),
            PwmError::Model(m) => ServiceError::ModelUnavailable(m),
            other => ServiceError::Internal(other.to_string()),
        }
    }
}

impl From<ConditionsError> for ServiceError {
    fn from(e: ConditionsError) -> Self {
        match e {
            ConditionsError::InvalidField { field, message } => ServiceError::field(field, message),
            ConditionsError::Io(m) => ServiceError::Internal(m),
        }
    }
}

/// Resolves an application id through the one registry ([`crate::app::get`]).
pub fn resolve_app(id: &str) -> Result<Arc<dyn crate::app::Application>, ServiceError> {
    Ok(crate::app::get(id)?)
}

/// What the use cases share; cheap to clone (handles and `Arc`s). The HTTP state
/// holds one; the CLI builds the parts it needs (a [`ModelRegistry`] on its own).
#[derive(Clone)]
pub struct Services {
    /// The effective configuration.
    pub settings: Arc<Settings>,
    /// The SQLite repository.
    pub store: Store,
    /// The background job runner.
    pub jobs: JobRunner,
    /// The stream hub events are published to.
    pub hub: StreamHub,
    /// Trained models: directory, cache, calibration, installs.
    pub models: Arc<ModelRegistry>,
    /// The ET-GOA live sessions.
    pub live: Arc<live::LiveSessions>,
}

impl Services {
    /// Connects and migrates the store, starts the job runner (marking leftover
    /// `running` jobs `interrupted`), and builds the registry and live sessions.
    pub async fn start(settings: Settings) -> anyhow::Result<Services> {
        use anyhow::Context;
        let store = Store::connect(&settings)
            .await
            .with_context(|| format!("opening the database {}", settings.database_url()))?;
        store
            .migrate()
            .await
            .context("applying database migrations")?;
        let interrupted = store
            .interrupt_live_sessions()
            .await
            .context("marking live sessions of a previous process interrupted")?;
        if interrupted > 0 {
            tracing::warn!(
                interrupted,
                "marked live sessions left running by a previous process as interrupted"
            );
        }
        let hub = StreamHub::new(settings.stream.topic_buffer);
        let jobs = JobRunner::new(store.clone(), hub.clone(), settings.jobs.max_concurrent)
            .await
            .context("starting the job runner")?;
        let models = Arc::new(ModelRegistry::from_settings(&settings));
        // Installs are recorded in the database; cluster nodes serve its versions.
        models.share(store.clone(), settings.cluster.role != "all");
        let live = live::LiveSessions::new(Arc::new(hub.clone()), store.clone(), models.clone());
        live.accept_published(&hub);
        Ok(Services {
            settings: Arc::new(settings),
            store,
            jobs,
            hub,
            models,
            live,
        })
    }
}
