//! `POST /api/v1/apps/{app}/forecasts` (closed-loop world-model forecast of a
//! scenario, optionally from an observed history) and
//! `GET /api/v1/apps/{app}/forecasts/{id}/image.svg` (fan chart).
//!
//! The world models come from the server's [`crate::service::ModelRegistry`]
//! (`models.dir` in the settings; loaded once per application and variant, shared
//! with assessments and live sessions); forecasting runs on the blocking pool
//! (libtorch never runs on the async executor). The last [`KEEP`] forecasts'
//! summaries are kept in memory ([`RecentForecasts`]) for the fan-chart endpoint.

use std::collections::VecDeque;

use parking_lot::Mutex;

use axum::extract::{Path, Query, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
use serde_json::Value;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::{ApiError, AppState, Json};
use crate::pwm::StepSummary;
use crate::service::forecast::forecast;
pub use crate::service::forecast::{ForecastRequest, HistoryBody};

/// Forecast summaries kept for the image endpoint.
pub const KEEP: usize = 64;

/// Routes of this resource (nested under `/api/v1`).
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(create_forecast))
        .routes(routes!(forecast_image))
}

struct Stored {
    app: String,
    dims: Vec<String>,
    dt: f32,
    start_step: usize,
    summary: StepSummary,
}

impl Stored {
    /// What the fan chart needs from a forecast of `spec`'s application.
    fn new(spec: &crate::traj::Spec, f: &crate::pwm::Forecast) -> Self {
        Self {
            app: spec.app.clone(),
            dims: spec
                .state
                .iter()
                .map(|d| format!("{} [{}]", d.name, d.unit))
                .collect(),
            dt: spec.dt,
            start_step: f.start_step,
            summary: f.summary.clone(),
        }
    }
}

/// Summaries of the last [`KEEP`] forecasts (and assessments), for the fan chart.
#[derive(Default)]
pub struct RecentForecasts {
    recent: Mutex<VecDeque<(String, Stored)>>,
}

impl RecentForecasts {
    /// Keeps a forecast's per-step summary for the fan-chart endpoint (the last
    /// [`KEEP`]) and returns its id: `GET /apps/{app}/forecasts/{id}/image.svg`.
    pub fn remember(&self, spec: &crate::traj::Spec, f: &crate::pwm::Forecast) -> String {
        self.keep(Stored::new(spec, f))
    }

    /// Appends `stored` under a new id, dropping the oldest beyond [`KEEP`].
    fn keep(&self, stored: Stored) -> String {
        let id = uuid::Uuid::new_v4().to_string();
        let mut recent = self.recent.lock();
        recent.push_back((id.clone(), stored));
        while recent.len() > KEEP {
            recent.pop_front();
        }
        id
    }
}

/// Forecasts a scenario: `p_success`, threshold probabilities, metric
/// distributions, per-step mean/quantiles and the aleatoric/epistemic split
/// (and the samples with `trajectories: true`). 201 with an `id` for the fan chart.
#[utoipa::path(
    post,
    path = "/apps/{app}/forecasts",
    tag = "forecasts",
    params(("app" = String, Path, description = "Application id, e.g. `pusher`")),
    request_body = ForecastRequest,
    responses(
        (status = 201, description = "The forecast (same JSON as `alpaca forecast`) with its `id`", body = crate::api::schemas::ForecastDocument),
        (status = 404, description = "Unknown application", body = crate::api::error::ErrorBody),
        (status = 422, description = "Invalid field (named in `details.field`)", body = crate::api::error::ErrorBody),
        (status = 503, description = "No trained world model", body = crate::api::error::ErrorBody)
    ),
    security(("bearer" = []))
)]
async fn create_forecast(
    State(st): State<AppState>,
    Path(app): Path<String>,
    Json(req): Json<ForecastRequest>,
) -> Result<(StatusCode, Json<Value>), ApiError> {
    let app = crate::service::resolve_app(&app)?;
    let models = st.models.clone();
    let (report, stored) = crate::telemetry::spawn_blocking_with_span(move || {
        let plan = req.plan(app)?;
        let f = forecast(&models, &plan)?;
        Ok::<_, crate::service::ServiceError>((
            f.report(plan.trajectories),
            Stored::new(plan.app.spec(), &f),
        ))
    })
    .await
    .map_err(ApiError::internal)??;
    let id = st.recent_forecasts.keep(stored);
    let mut report = report;
    if let Some(o) = report.as_object_mut() {
        o.insert("id".into(), Value::String(id));
    }
    Ok((StatusCode::CREATED, Json(report)))
}

/// Query of the fan chart.
#[derive(Debug, Deserialize, utoipa::IntoParams)]
pub struct ImageQuery {
    /// Comma-separated state-dimension indices to draw (default `0,1`).
    pub dims: Option<String>,
}

/// A fan chart of a recent forecast: per chosen state dimension, the mean, the
/// 50% and 90% bands, and a strip splitting the variance into aleatoric (orange)
/// and epistemic (blue) shares.
#[utoipa::path(
    get,
    path = "/apps/{app}/forecasts/{id}/image.svg",
    tag = "forecasts",
    params(
        ("app" = String, Path, description = "Application id"),
        ("id" = String, Path, description = "Forecast id from the POST"),
        ImageQuery
    ),
    responses(
        (status = 200, description = "SVG image", content_type = "image/svg+xml", body = String),
        (status = 404, description = "Unknown forecast", body = crate::api::error::ErrorBody),
        (status = 422, description = "Invalid dims", body = crate::api::error::ErrorBody)
    )
)]
async fn forecast_image(
    State(st): State<AppState>,
    Path((app, id)): Path<(String, String)>,
    Query(q): Query<ImageQuery>,
) -> Result<Response, ApiError> {
    let recent = st.recent_forecasts.recent.lock();
    let Some((_, f)) = recent.iter().find(|(i, s)| *i == id && s.app == app) else {
        return Err(ApiError::not_found("forecast", &id));
    };
    let s_dim = f.dims.len();
    let dims: Vec<usize> = match &q.dims {
        None => (0..s_dim.min(2)).collect(),
        Some(text) => text
            .split(',')
            .map(|p| {
                p.trim()
                    .parse::<usize>()
                    .ok()
                    .filter(|&d| d < s_dim)
                    .ok_or_else(|| {
                        ApiError::invalid_field("dims", format!("`{p}` is not in 0..{s_dim}"))
                    })
            })
            .collect::<Result<_, _>>()?,
    };
    if dims.is_empty() || dims.len() > 12 {
        return Err(ApiError::invalid_field("dims", "choose 1 to 12 dimensions"));
    }
    let svg = fan_chart(f, &dims);
    Ok(([(header::CONTENT_TYPE, "image/svg+xml")], svg).into_response())
}

fn fan_chart(f: &Stored, dims: &[usize]) -> String {
    use std::fmt::Write;
    let (w, ph, strip, pad) = (640.0f32, 160.0f32, 14.0f32, 40.0f32);
    let height = dims.len() as f32 * (ph + strip + 30.0) + 20.0;
    let mut out = String::new();
    let _ = write!(
        out,
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{height}\" font-family=\"sans-serif\" font-size=\"11\">"
    );
    let sm = &f.summary;
    let t_n = sm.mean.len();
    for (row, &d) in dims.iter().enumerate() {
        let y0 = 20.0 + row as f32 * (ph + strip + 30.0);
        let col = |v: &Vec<Vec<f32>>| -> Vec<f32> {
            v.iter().map(|r| r.get(d).copied().unwrap_or(0.0)).collect()
        };
        let (q05, q25, q50, q75, q95, mean) = (
            col(&sm.q05),
            col(&sm.q25),
            col(&sm.q50),
            col(&sm.q75),
            col(&sm.q95),
            col(&sm.mean),
        );
        let _ = q50;
        let lo = q05.iter().copied().fold(f32::INFINITY, f32::min);
        let hi = q95.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let span = if (hi - lo).abs() < 1e-9 { 1.0 } else { hi - lo };
        let x = |t: usize| pad + (w - 2.0 * pad) * t as f32 / (t_n.max(2) - 1) as f32;
        let y = |v: f32| y0 + ph - ph * (v - lo) / span;
        let band = |a: &[f32], b: &[f32]| {
            let mut pts: Vec<String> = (0..t_n)
                .map(|t| format!("{:.1},{:.1}", x(t), y(a[t])))
                .collect();
            pts.extend(
                (0..t_n)
                    .rev()
                    .map(|t| format!("{:.1},{:.1}", x(t), y(b[t]))),
            );
            pts.join(" ")
        };
        let _ = write!(
            out,
            "<text x=\"{pad}\" y=\"{:.1}\">{} (t₀ = step {}, dt = {} s)</text>",
            y0 - 4.0,
            f.dims.get(d).map(String::as_str).unwrap_or("?"),
            f.start_step,
            f.dt
        );
        let _ = write!(
            out,
            "<rect x=\"{pad}\" y=\"{y0}\" width=\"{}\" height=\"{ph}\" fill=\"none\" stroke=\"#999\"/>",
            w - 2.0 * pad
        );
        let _ = write!(
            out,
            "<polygon points=\"{}\" fill=\"#4a78c2\" fill-opacity=\"0.2\"/>",
            band(&q05, &q95)
        );
        let _ = write!(
            out,
            "<polygon points=\"{}\" fill=\"#4a78c2\" fill-opacity=\"0.4\"/>",
            band(&q25, &q75)
        );
        let line: Vec<String> = (0..t_n)
            .map(|t| format!("{:.1},{:.1}", x(t), y(mean[t])))
            .collect();
        let _ = write!(
            out,
            "<polyline points=\"{}\" fill=\"none\" stroke=\"#1b3d7a\" stroke-width=\"1.5\"/>",
            line.join(" ")
        );
        let _ = write!(
            out,
            "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\">{hi:.3}</text>",
            pad - 2.0,
            y0 + 10.0
        );
        let _ = write!(
            out,
            "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\">{lo:.3}</text>",
            pad - 2.0,
            y0 + ph
        );
        // Variance split strip: epistemic share (blue) over aleatoric (orange).
        let sy = y0 + ph + 4.0;
        let cw = (w - 2.0 * pad) / t_n.max(1) as f32;
        for t in 0..t_n {
            let a = sm
                .aleatoric_var
                .get(t)
                .and_then(|r| r.get(d))
                .copied()
                .unwrap_or(0.0);
            let e = sm
                .epistemic_var
                .get(t)
                .and_then(|r| r.get(d))
                .copied()
                .unwrap_or(0.0);
            let share = if a + e > 0.0 { e / (a + e) } else { 0.0 };
            let xs = pad + cw * t as f32;
            let _ = write!(
                out,
                "<rect x=\"{xs:.1}\" y=\"{sy:.1}\" width=\"{:.2}\" height=\"{:.1}\" fill=\"#e8871e\"/>",
                cw + 0.2,
                strip * (1.0 - share)
            );
            let _ = write!(
                out,
                "<rect x=\"{xs:.1}\" y=\"{:.1}\" width=\"{:.2}\" height=\"{:.1}\" fill=\"#4a78c2\"/>",
                sy + strip * (1.0 - share),
                cw + 0.2,
                strip * share
            );
        }
        let _ = write!(
            out,
            "<text x=\"{pad}\" y=\"{:.1}\">mean, 50%/90% bands; strip: aleatoric (orange) vs epistemic (blue) variance share</text>",
            sy + strip + 12.0
        );
    }
    out.push_str("</svg>");
    out
}
