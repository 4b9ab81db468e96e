//! The HTTP API (axum 0.8 + utoipa): shared state, router, middleware.
//!
//! # Adding a resource (one file + one line)
//!
//! Create `src/api/<resource>.rs` exposing `pub fn router() -> OpenApiRouter<AppState>`
//! with paths **relative to `/api/v1`**, each handler annotated with
//! `#[utoipa::path(...)]` (so it appears in `/api/v1/openapi.json` and the docs page),
//! then add `pub mod <resource>;` and one `.merge(<resource>::router())` line in
//! [`v1_router`]. Pattern (see `apps.rs`, `jobs.rs`):
//!
//! ```ignore
//! use axum::extract::{Path, State};
//! use utoipa_axum::{router::OpenApiRouter, routes};
//! use crate::api::{ApiError, AppState, Json, ErrorBody};
//!
//! pub fn router() -> OpenApiRouter<AppState> {
//!     OpenApiRouter::new().routes(routes!(create_thing)).routes(routes!(get_thing))
//! }
//!
//! #[utoipa::path(post, path = "/apps/{app}/things", tag = "things",
//!     params(("app" = String, Path, description = "Application id")),
//!     request_body = NewThing,
//!     responses((status = 201, body = Thing), (status = 422, body = ErrorBody)),
//!     security(("bearer" = [])))]
//! async fn create_thing(State(st): State<AppState>, Path(app): Path<String>,
//!                       Json(req): Json<NewThing>) -> Result<(StatusCode, Json<Thing>), ApiError> {
//!     let app = crate::service::resolve_app(&app)?;  // unknown app → 404 JSON
//!     let thing = Thing::try_from(req)?;            // AppError::InvalidField → 422 naming the field
//!     let id = st.store.insert_record(...).await?;  // StoreError → 404/500
//!     Ok((StatusCode::CREATED, Json(thing)))
//! }
//! ```
//!
//! What you get for free: every non-GET/HEAD/OPTIONS request must carry
//! `Authorization: Bearer <token>` (401 missing/malformed, 403 unknown token — the
//! [`auth`] middleware; extract [`auth::Authenticated`] to require a token on a GET);
//! [`Json`] (our extractor) turns bad bodies into our error shape (415 wrong content
//! type, 400 malformed JSON, 422 wrong type/unknown/missing field with
//! `details.field`, 413 too large); [`ApiError`] for every failure; request ids
//! (`x-request-id`), a tracing span per request, per-route metrics, a timeout, and
//! early answers that reach HTTP/2 clients every time ([`body`]: the request body
//! lives until the response is sent, then what nobody read is drained, bounded, so
//! the stream is not reset under a client that is still uploading).
//! Handlers parse, call a use case of [`crate::service`] and render; orchestration a
//! CLI command or the V&V harness also needs belongs there, not here. Domain errors
//! convert into [`ApiError`] in one place ([`error`]). Heavy work goes to
//! `state.jobs` (`jobs.spawn`, returns at once) or
//! [`crate::telemetry::spawn_blocking_with_span`] — never the async executor.
//! Events go to `state.hub` (`hub.publish(topic, kind, json)`).

pub mod apps;
pub mod assessments;
pub mod auth;
pub mod body;
pub mod competency_examples;
pub mod competency_models;
pub mod conditions;
pub mod contract;
pub mod episodes;
pub mod error;
pub mod forecasts;
pub mod health;
pub mod jobs;
pub mod json;
pub mod live;
pub mod live_history;
pub mod metrics;
pub mod openapi;
pub mod runs;
pub mod schemas;
pub mod strategies;
pub mod stream;
pub mod tls;
pub mod trajectories;
pub mod trajectory_replay;
pub mod ui;
pub mod world_models;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use axum::Router;
use axum::body::Body;
use axum::extract::{DefaultBodyLimit, Request};
use axum::http::{HeaderName, HeaderValue, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use tower::ServiceBuilder;
use tower_http::limit::RequestBodyLimitLayer;
use tower_http::request_id::{
    MakeRequestUuid, PropagateRequestIdLayer, RequestId, SetRequestIdLayer,
};
use tower_http::timeout::TimeoutLayer;
use tower_http::trace::TraceLayer;
use utoipa_axum::router::OpenApiRouter;

pub use error::{ApiError, ErrorBody};
pub use json::Json;

use crate::config::Settings;
use crate::service::Services;

/// Everything a handler needs: the [`Services`] (store, jobs, hub, model registry,
/// live sessions — reachable directly, `state.store`, through `Deref`) plus what
/// only the HTTP front end has. Cheap to clone (all `Arc`s / pools).
#[derive(Clone)]
pub struct AppState {
    /// The transport-neutral services the handlers call.
    pub services: Services,
    /// Request/job metrics.
    pub metrics: Arc<metrics::Metrics>,
    /// Accepted bearer tokens.
    pub auth: Arc<auth::Tokens>,
    /// False while starting and once shutdown began (`/readyz` answers 503).
    pub ready: Arc<AtomicBool>,
    /// Recent forecasts kept for their fan charts.
    pub recent_forecasts: Arc<forecasts::RecentForecasts>,
}

impl std::ops::Deref for AppState {
    type Target = Services;

    fn deref(&self) -> &Services {
        &self.services
    }
}

impl AppState {
    /// Builds the state: starts the services (connects and migrates the store, starts
    /// the job runner, marking leftover `running` jobs `interrupted`).
    pub async fn new(settings: Settings, tokens: auth::Tokens) -> anyhow::Result<AppState> {
        let services = Services::start(settings).await?;
        Ok(AppState {
            services,
            metrics: Arc::new(metrics::Metrics::default()),
            auth: Arc::new(tokens),
            ready: Arc::new(AtomicBool::new(false)),
            recent_forecasts: Arc::default(),
        })
    }

    /// True when `/readyz` should answer 200.
    pub fn is_ready(&self) -> bool {
        self.ready.load(Ordering::SeqCst)
    }
}

/// The versioned resources, nested under `/api/v1`. **Add yours here, one line.**
pub fn v1_router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .merge(openapi::router())
        .merge(apps::router())
        .merge(conditions::router())
        .merge(competency_models::router())
        .merge(jobs::router())
        .merge(stream::router())
        .merge(forecasts::router())
        .merge(episodes::router())
        .merge(trajectories::router())
        .merge(assessments::router())
        .merge(live::router())
        .merge(live_history::router())
        .merge(competency_examples::router())
        .merge(trajectory_replay::router())
        .merge(world_models::router())
        .merge(runs::router())
        .merge(strategies::router())
}

/// The whole application: routes, fallbacks, middleware, state.
pub fn router(state: AppState) -> Router {
    let (api, doc) = OpenApiRouter::with_openapi(openapi::base_document())
        .merge(health::router())
        .nest("/api/v1", v1_router())
        .split_for_parts();
    let doc = openapi::finish_document(doc);
    // The operator dashboard (`/ui/`): pages, not API, so outside the document.
    let api = api.merge(ui::router());
    let limit = state.settings.server.body_limit_bytes;
    let timeout = Duration::from_secs(state.settings.server.request_timeout_secs);
    let x_request_id = HeaderName::from_static("x-request-id");
    // Router::layer: the last layer added is the outermost.
    api.fallback(fallback_404)
        .method_not_allowed_fallback(fallback_405)
        .layer(RequestBodyLimitLayer::new(limit))
        .layer(DefaultBodyLimit::max(limit))
        .layer(middleware::from_fn_with_state(
            state.clone(),
            auth::require_token_for_writes,
        ))
        .layer(TimeoutLayer::with_status_code(
            StatusCode::REQUEST_TIMEOUT,
            timeout,
        ))
        .layer(middleware::from_fn(normalize_errors))
        .layer(middleware::from_fn_with_state(
            state.clone(),
            metrics::track,
        ))
        .layer(
            ServiceBuilder::new()
                .layer(SetRequestIdLayer::new(
                    x_request_id.clone(),
                    MakeRequestUuid,
                ))
                .layer(TraceLayer::new_for_http().make_span_with(make_span))
                .layer(PropagateRequestIdLayer::new(x_request_id)),
        )
        .layer(axum::Extension(Arc::new(doc)))
        // Outermost: early answers (401, 404, 413 …) reach HTTP/2 clients (`body`).
        .layer(middleware::from_fn_with_state(
            body::Drain::from_settings(&state.settings),
            body::hold_request_body,
        ))
        .with_state(state)
}

fn make_span(req: &Request<Body>) -> tracing::Span {
    let id = req
        .extensions()
        .get::<RequestId>()
        .and_then(|r| r.header_value().to_str().ok())
        .unwrap_or("-");
    tracing::info_span!("request", method = %req.method(), path = %req.uri().path(), request_id = %id)
}

async fn fallback_404(req: Request) -> ApiError {
    ApiError::new(
        StatusCode::NOT_FOUND,
        "not_found",
        format!("no route {} {}", req.method(), req.uri().path()),
    )
}

async fn fallback_405(req: Request) -> ApiError {
    ApiError::new(
        StatusCode::METHOD_NOT_ALLOWED,
        "method_not_allowed",
        format!(
            "method {} is not allowed on {}",
            req.method(),
            req.uri().path()
        ),
    )
}

/// Turns any error response that is not already our JSON shape (a 413 from the body
/// limit, a 408 timeout, an axum `Path`/`Query` rejection …) into it, keeping the
/// original text as the message.
async fn normalize_errors(req: Request, next: Next) -> Response {
    let resp = next.run(req).await;
    let status = resp.status();
    if !(status.is_client_error() || status.is_server_error()) {
        return resp;
    }
    let is_json = resp
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.starts_with("application/json"));
    if is_json {
        return resp;
    }
    let (parts, body) = resp.into_parts();
    let text = axum::body::to_bytes(body, 4096)
        .await
        .map(|b| String::from_utf8_lossy(&b).trim().to_string())
        .unwrap_or_default();
    let message = if text.is_empty() {
        status.canonical_reason().unwrap_or("error").to_string()
    } else {
        text
    };
    let mut out = ApiError::new(status, ApiError::code_for_status(status), message).into_response();
    for (k, v) in parts.headers.iter() {
        if k != header::CONTENT_TYPE && k != header::CONTENT_LENGTH {
            out.headers_mut().insert(k.clone(), v.clone());
        }
    }
    if status == StatusCode::PAYLOAD_TOO_LARGE {
        out.headers_mut()
            .insert(header::CONNECTION, HeaderValue::from_static("close"));
    }
    out
}
