//! The API error type, [`ApiError`]: every failure the HTTP API reports has one JSON
//! shape, `{"error": {"code": "...", "message": "...", "details": {...}}}`, with the
//! matching 4xx/5xx status.
//!
//! Handlers return `Result<_, ApiError>` and use `?`. This file is the one place
//! where domain errors become HTTP: [`ServiceError`] (`InvalidField` → 422 with
//! `details.field`, `UnknownApp`/`NotFound` → 404, `Conflict` → 409, `Busy` → 429,
//! `ModelUnavailable`/`Unavailable` → 503, `Internal` → 500), and every error that
//! converts into it (`AppError`, `CompetencyError`, `PwmError`, `ConditionsError`),
//! plus `anyhow::Error`, `sqlx::Error`, [`crate::store::StoreError`] and
//! [`crate::jobs::JobError`] (500 unless typed otherwise; the cause is logged, not shown). Build others with the
//! constructors: [`ApiError::invalid_field`], [`ApiError::not_found`],
//! [`ApiError::conflict`], [`ApiError::bad_request`] …
//!
//! Codes are stable snake_case strings clients can match on: `bad_request`,
//! `invalid_json`, `invalid_field`, `unsupported_media_type`, `payload_too_large`,
//! `unauthorized`, `forbidden`, `not_found`, `method_not_allowed`, `conflict`,
//! `timeout`, `unavailable`, `internal`.

use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Serialize;
use serde_json::{Value, json};

use crate::service::ServiceError;

/// One API failure: status, machine code, human message, structured details.
#[derive(Debug, Clone)]
pub struct ApiError {
    /// HTTP status.
    pub status: StatusCode,
    /// Stable machine-readable code.
    pub code: String,
    /// Human-readable message (safe to show; internal causes are logged instead).
    pub message: String,
    /// Structured details (`{"field": "params.x"}` …), `{}` when none.
    pub details: Value,
}

/// The JSON body of every error response (for the OpenAPI document).
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct ErrorBody {
    /// The error.
    pub error: ErrorObject,
}

/// The `error` member of [`ErrorBody`].
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct ErrorObject {
    /// Stable machine-readable code, e.g. `invalid_field`.
    pub code: String,
    /// Human-readable message.
    pub message: String,
    /// Structured details, e.g. `{"field": "params.ball_radius"}`.
    #[schema(value_type = Object)]
    pub details: Value,
}

impl ApiError {
    /// Any status/code/message.
    pub fn new(status: StatusCode, code: impl Into<String>, message: impl Into<String>) -> Self {
        ApiError {
            status,
            code: code.into(),
            message: message.into(),
            details: json!({}),
        }
    }

    /// Adds structured details.
    pub fn with_details(mut self, details: Value) -> Self {
        self.details = details;
        self
    }

    /// 400 `bad_request`.
    pub fn bad_request(message: impl Into<String>) -> Self {
        Self::new(StatusCode::BAD_REQUEST, "bad_request", message)
    }

    /// 422 `invalid_field` naming the field (dotted path).
    pub fn invalid_field(field: impl Into<String>, message: impl Into<String>) -> Self {
        let field = field.into();
        let message = message.into();
        Self::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_field",
            format!("invalid {field}: {message}"),
        )
        .with_details(json!({ "field": field, "reason": message }))
    }

    /// 404 `not_found`, e.g. `not_found("job", id)`.
    pub fn not_found(what: &str, id: impl std::fmt::Display) -> Self {
        Self::new(
            StatusCode::NOT_FOUND,
            "not_found",
            format!("no {what} `{id}`"),
        )
        .with_details(json!({ "resource": what, "id": id.to_string() }))
    }

    /// 409 `conflict`.
    pub fn conflict(message: impl Into<String>) -> Self {
        Self::new(StatusCode::CONFLICT, "conflict", message)
    }

    /// 401 `unauthorized`.
    pub fn unauthorized(message: impl Into<String>) -> Self {
        Self::new(StatusCode::UNAUTHORIZED, "unauthorized", message)
    }

    /// 403 `forbidden`.
    pub fn forbidden(message: impl Into<String>) -> Self {
        Self::new(StatusCode::FORBIDDEN, "forbidden", message)
    }

    /// 503 `unavailable`.
    pub fn unavailable(message: impl Into<String>) -> Self {
        Self::new(StatusCode::SERVICE_UNAVAILABLE, "unavailable", message)
    }

    /// 500 `internal`: logs `cause` (with its chain) and tells the client only that
    /// something went wrong.
    pub fn internal(cause: impl std::fmt::Display) -> Self {
        tracing::error!(error = %cause, "internal error");
        Self::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            "internal",
            "internal server error",
        )
    }

    /// The default code for a status (used when normalising foreign error responses).
    pub fn code_for_status(status: StatusCode) -> &'static str {
        match status.as_u16() {
            400 => "bad_request",
            401 => "unauthorized",
            403 => "forbidden",
            404 => "not_found",
            405 => "method_not_allowed",
            408 => "timeout",
            409 => "conflict",
            413 => "payload_too_large",
            415 => "unsupported_media_type",
            422 => "invalid_field",
            429 => "too_many_requests",
            503 => "unavailable",
            s if s >= 500 => "internal",
            _ => "bad_request",
        }
    }

    /// The JSON body.
    pub fn body(&self) -> Value {
        json!({ "error": { "code": self.code, "message": self.message, "details": self.details } })
    }
}

impl std::fmt::Display for ApiError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} {}: {}",
            self.status.as_u16(),
            self.code,
            self.message
        )
    }
}

impl std::error::Error for ApiError {}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let body = self.body().to_string();
        let mut resp = (
            self.status,
            [(header::CONTENT_TYPE, "application/json")],
            body,
        )
            .into_response();
        if self.status == StatusCode::UNAUTHORIZED {
            resp.headers_mut().insert(
                header::WWW_AUTHENTICATE,
                header::HeaderValue::from_static("Bearer"),
            );
        }
        resp
    }
}

impl From<ServiceError> for ApiError {
    fn from(e: ServiceError) -> Self {
        match e {
            ServiceError::InvalidField { path, reason } => ApiError::invalid_field(path, reason),
            ServiceError::UnknownApp(app) => ApiError::new(
                StatusCode::NOT_FOUND,
                "not_found",
                format!("unknown application `{app}`"),
            )
            .with_details(json!({ "resource": "app", "id": app })),
            ServiceError::ModelUnavailable(m) => {
                ApiError::unavailable(if m.starts_with("world model unavailable") {
                    m
                } else {
                    format!("model unavailable: {m}")
                })
            }
            ServiceError::NotFound { what, id } => ApiError::not_found(what, id),
            ServiceError::Conflict(m) => ApiError::conflict(m),
            ServiceError::Busy(m) => ApiError::new(StatusCode::TOO_MANY_REQUESTS, "busy", m),
            ServiceError::Unavailable(m) => ApiError::unavailable(m),
            ServiceError::Store(s) => s.into(),
            ServiceError::Job(j) => j.into(),
            ServiceError::Internal(m) => ApiError::internal(m),
        }
    }
}

impl From<crate::app::AppError> for ApiError {
    fn from(e: crate::app::AppError) -> Self {
        ServiceError::from(e).into()
    }
}

impl From<crate::competency::CompetencyError> for ApiError {
    fn from(e: crate::competency::CompetencyError) -> Self {
        ServiceError::from(e).into()
    }
}

impl From<crate::pwm::PwmError> for ApiError {
    fn from(e: crate::pwm::PwmError) -> Self {
        ServiceError::from(e).into()
    }
}

impl From<crate::conditions::ConditionsError> for ApiError {
    fn from(e: crate::conditions::ConditionsError) -> Self {
        ServiceError::from(e).into()
    }
}

impl From<anyhow::Error> for ApiError {
    fn from(e: anyhow::Error) -> Self {
        ApiError::internal(format!("{e:#}"))
    }
}

impl From<sqlx::Error> for ApiError {
    fn from(e: sqlx::Error) -> Self {
        ApiError::internal(format!("database: {e}"))
    }
}

impl From<crate::store::StoreError> for ApiError {
    fn from(e: crate::store::StoreError) -> Self {
        match e {
            crate::store::StoreError::NotFound { what, id } => ApiError::not_found(what, id),
            other => ApiError::internal(other),
        }
    }
}

impl From<crate::jobs::JobError> for ApiError {
    fn from(e: crate::jobs::JobError) -> Self {
        match e {
            crate::jobs::JobError::NotFound(id) => ApiError::not_found("job", id),
            crate::jobs::JobError::AlreadyFinished { id, status } => {
                ApiError::conflict(format!("job `{id}` already finished ({status})"))
                    .with_details(json!({ "id": id, "status": status }))
            }
            crate::jobs::JobError::ShuttingDown => {
                ApiError::unavailable("the server is shutting down")
            }
            crate::jobs::JobError::Store(s) => s.into(),
        }
    }
}
