//! Specific competency assessments (report §4.7): Generalized Outcome Assessment
//! (GOA) over Monte-Carlo forecast samples before a mission, and Event-Triggered GOA
//! (ET-GOA) with the Surprise Index while it runs.
//!
//! Where to start:
//! - [`OutcomeRequest`] → [`resolve_requests`] → [`assess`] gives an [`Assessment`]
//!   (GOA per outcome, [`Label`], probability of meeting the user's threshold with a
//!   finite-sample interval, expected value with a bootstrap interval, statements
//!   such as "52% confident that time to reach the goal is at most 15 s (90% CI
//!   44–60%, n=100)").
//! - [`goa_raw`] / [`goa_ordinal`]: the two GOA forms on their own.
//! - [`surprise_index`] with a [`SurpriseConfig`]: Gaussian, Mahalanobis or KDE SI.
//! - [`Forecaster`] + [`EtGoa`]: online monitoring; [`Trigger::Periodic`] is the
//!   periodic-GOA reference. [`synthetic`] holds a system with a known forecast
//!   distribution for tests and benchmarks.
//!
//! The module never names a concrete application: metrics come from
//! [`crate::app::Application::outcome_metrics`], forecasts from any [`Forecaster`].

pub mod bench;
mod calibration;
pub mod cli;
mod etgoa;
pub mod forecasters;
pub mod general;
mod goa;
pub mod model;
mod outcomes;
pub mod stats;
mod surprise;
pub mod synthetic;

pub use calibration::{Calibration, DEFAULT_FLOOR_FRAC, spec_floors};
pub use etgoa::{
    ActualOutcome, EtGoa, Forecaster, History, MonitorConfig, ObservedStep, Samples, StepReport,
    Trigger, check_observation, check_vec,
};
pub use goa::{Goa, Label, goa_ordinal, goa_raw, squash};
pub use outcomes::{
    AssessConfig, Assessment, GoaForm, OutcomeAssessment, OutcomeRequest, ResolvedOutcome, assess,
    fmt_num, metric_value, resolve_requests,
};
pub use stats::ProportionInterval;
pub use surprise::{
    DimCorrection, Surprise, SurpriseConfig, SurpriseMethod, surprise_index, surprise_index_at,
};

/// Errors of the competency layer.
#[derive(Debug, thiserror::Error)]
pub enum CompetencyError {
    /// A request field is invalid; `field` is its dotted path (`outcomes[1].thresholds`).
    #[error("invalid {field}: {message}")]
    InvalidField {
        /// Dotted path of the field.
        field: String,
        /// What is wrong with it.
        message: String,
    },
    /// The forecaster failed.
    #[error("forecast failed: {0}")]
    Forecast(String),
    /// The forecaster's trained model is missing or unreadable.
    #[error("world model unavailable: {0}")]
    ModelUnavailable(String),
}

impl CompetencyError {
    /// Shorthand for [`CompetencyError::InvalidField`].
    pub fn field(field: impl Into<String>, message: impl Into<String>) -> Self {
        CompetencyError::InvalidField {
            field: field.into(),
            message: message.into(),
        }
    }
}

impl From<crate::app::AppError> for CompetencyError {
    fn from(e: crate::app::AppError) -> Self {
        match e {
            crate::app::AppError::InvalidField { field, message } => {
                CompetencyError::InvalidField { field, message }
            }
            crate::app::AppError::Model(m) => CompetencyError::ModelUnavailable(m),
            other => CompetencyError::Forecast(other.to_string()),
        }
    }
}
