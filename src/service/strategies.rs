//! Strategy models (report §4.4) as a use case: build one from an application's
//! stored trajectories (all of them newest first, or a given list of ids) in a
//! background job, store it in SQLite (`strategy_models`, one JSON document
//! per build), read it back, and draw a strategy's member trajectories over
//! each other with the application's renderer.
//!
//! The pipeline itself is [`crate::strategy::build`]; this module checks the
//! request (422 naming the field: unknown `distance`, `k_max` < 2, too few
//! trajectories, an id that is not stored or is a trajectory of another
//! application), loads the trajectories, runs the job and stores the result.

use std::collections::{BTreeMap, HashSet};
use std::sync::Arc;
use std::time::Duration;

use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use super::{ServiceError, Services};
use crate::app::{Application, Trajectory};
use crate::jobs::JobCtx;
use crate::store::{JsonRecord, NewRecord, RecordKind, Store, StoreError};
use crate::strategy::{BuildConfig, Distance, StrategyError, StrategyModel};

/// Job kind of a strategy build.
pub const JOB_KIND: &str = "strategies";
/// Status of a finished build.
pub const READY: &str = "ready";
/// Status while the build runs.
pub const BUILDING: &str = "building";
/// Most trajectories one build takes.
pub const MAX_TRAJECTORIES: usize = 20_000;
/// Most member trajectories one strategy picture draws.
pub const MAX_DRAWN: usize = 12;

impl From<StrategyError> for ServiceError {
    fn from(e: StrategyError) -> Self {
        match e {
            StrategyError::InvalidField { field, message } => ServiceError::field(field, message),
            StrategyError::App(a) => a.into(),
            StrategyError::Internal(m) => ServiceError::Internal(m),
        }
    }
}

/// Body of `POST /apps/{app}/strategies` (every field optional).
#[derive(Clone, Debug, Default, Deserialize, Serialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct StrategiesRequest {
    /// Build over exactly these stored trajectories (ids, each once, all of
    /// this application). Without it: the application's stored trajectories,
    /// newest first, up to `limit`.
    #[serde(default)]
    pub trajectory_ids: Option<Vec<String>>,
    /// Without `trajectory_ids`: at most this many stored trajectories, newest
    /// first (default 10000, 1–20000).
    #[serde(default)]
    pub limit: Option<usize>,
    /// Distance between abstract trajectories: `dtw` (default; Hamming step
    /// cost, warping penalty 0.5), `edit` or `stretch`.
    #[serde(default)]
    pub distance: Option<String>,
    /// Largest number of strategies per category tried (default 6, at least 2).
    #[serde(default)]
    pub k_max: Option<usize>,
    /// Smallest share of trajectories a strategy must hold (default 0.05, in [0, 0.5)).
    #[serde(default)]
    pub min_support: Option<f64>,
    /// Time limit of each formula search in seconds (default 20, 0.1–120).
    #[serde(default)]
    pub formula_timeout_s: Option<f64>,
    /// Run symmetry detection for the *relevant* score (default true; it needs
    /// at least 100 trajectories and trains one discriminator per candidate).
    #[serde(default)]
    pub symmetry: Option<bool>,
    /// Estimator of the deliberate score: `neural` (default; the autoregressive
    /// classifier of `strategy::mi`) or `knn` (leave-one-out k-NN).
    #[serde(default)]
    pub deliberate: Option<String>,
}

/// A checked request.
#[derive(Clone)]
pub struct StrategiesPlan {
    /// The application.
    pub app: Arc<dyn Application>,
    /// Pipeline options.
    pub config: BuildConfig,
    /// The ids asked for, if any.
    pub ids: Option<Vec<String>>,
    /// Stored trajectories to load without ids.
    pub limit: usize,
}

impl StrategiesRequest {
    /// Checks the options (not the data); errors name the field.
    pub fn plan(self, app: Arc<dyn Application>) -> Result<StrategiesPlan, ServiceError> {
        let mut cfg = BuildConfig::default();
        if let Some(d) = &self.distance {
            cfg.distance = Distance::parse(d).ok_or_else(|| {
                ServiceError::field(
                    "distance",
                    format!("`{d}` is not one of `dtw`, `edit`, `stretch`"),
                )
            })?;
        }
        if let Some(k) = self.k_max {
            if k < 2 {
                return Err(ServiceError::field(
                    "k_max",
                    "must be at least 2 (a category needs two strategies)",
                ));
            }
            if k > 20 {
                return Err(ServiceError::field("k_max", "must be at most 20"));
            }
            cfg.k_max = k;
        }
        if let Some(s) = self.min_support {
            if !(0.0..0.5).contains(&s) {
                return Err(ServiceError::field("min_support", "must be in [0, 0.5)"));
            }
            cfg.min_support = s;
        }
        if let Some(t) = self.formula_timeout_s {
            if !(0.1..=120.0).contains(&t) {
                return Err(ServiceError::field(
                    "formula_timeout_s",
                    "must be in [0.1, 120]",
                ));
            }
            cfg.formula_timeout = Duration::from_secs_f64(t);
        }
        if let Some(s) = self.symmetry {
            cfg.symmetry.enabled = s;
        }
        match self.deliberate.as_deref() {
            None | Some("neural") => cfg.neural_mi = true,
            Some("knn") => cfg.neural_mi = false,
            Some(other) => {
                return Err(ServiceError::field(
                    "deliberate",
                    format!("`{other}` is not `neural` or `knn`"),
                ));
            }
        }
        let limit = self.limit.unwrap_or(10_000);
        if limit == 0 || limit > MAX_TRAJECTORIES {
            return Err(ServiceError::field(
                "limit",
                format!("must be between 1 and {MAX_TRAJECTORIES}"),
            ));
        }
        if let Some(ids) = &self.trajectory_ids {
            if ids.len() > MAX_TRAJECTORIES {
                return Err(ServiceError::field(
                    "trajectory_ids",
                    format!("at most {MAX_TRAJECTORIES} ids"),
                ));
            }
            let mut seen = HashSet::new();
            for (i, id) in ids.iter().enumerate() {
                if !seen.insert(id.as_str()) {
                    return Err(ServiceError::field(
                        format!("trajectory_ids[{i}]"),
                        format!("`{id}` is listed twice"),
                    ));
                }
            }
        }
        cfg.validate()?;
        Ok(StrategiesPlan {
            app,
            config: cfg,
            ids: self.trajectory_ids,
            limit,
        })
    }
}

impl StrategiesPlan {
    /// Loads the trajectories: the listed ids (each stored and of this
    /// application) or the newest stored ones; refuses fewer than the pipeline
    /// needs.
    pub async fn load(&self, store: &Store) -> Result<Vec<Trajectory>, ServiceError> {
        let app_id = self.app.spec().app.clone();
        let need = self.config.min_trajectories;
        let ts = match &self.ids {
            Some(ids) => {
                let mut ts = Vec::with_capacity(ids.len());
                for (i, id) in ids.iter().enumerate() {
                    let t = store.get_trajectory(id).await.map_err(|e| match e {
                        StoreError::NotFound { .. } => ServiceError::field(
                            format!("trajectory_ids[{i}]"),
                            format!("no stored trajectory `{id}`"),
                        ),
                        other => other.into(),
                    })?;
                    if t.app != app_id {
                        return Err(ServiceError::field(
                            format!("trajectory_ids[{i}]"),
                            format!(
                                "trajectory `{id}` belongs to application `{}`, not `{app_id}`",
                                t.app
                            ),
                        ));
                    }
                    ts.push(t);
                }
                if ts.len() < need {
                    return Err(ServiceError::field(
                        "trajectory_ids",
                        format!("{} trajectories; at least {need} are needed", ts.len()),
                    ));
                }
                ts
            }
            None => {
                let ts = store.list_trajectories(&app_id, self.limit).await?;
                if ts.len() < need {
                    return Err(ServiceError::field(
                        "limit",
                        format!(
                            "{} stored trajectories of `{app_id}` (with this limit); at least \
                             {need} are needed: simulate more",
                            ts.len()
                        ),
                    ));
                }
                ts
            }
        };
        if let Some(i) = ts.iter().position(|t| t.actions.is_empty()) {
            let field = if self.ids.is_some() {
                format!("trajectory_ids[{i}]")
            } else {
                "limit".to_string()
            };
            return Err(ServiceError::field(
                field,
                format!(
                    "trajectory `{}` has no steps",
                    ts[i].id.as_deref().unwrap_or("?")
                ),
            ));
        }
        Ok(ts)
    }

    /// The effective settings (the job's parameters and the stored document's).
    pub fn params(&self, n: usize) -> StrategyParams {
        StrategyParams {
            trajectories: n,
            by_ids: self.ids.is_some(),
            distance: self.config.distance.name().to_string(),
            k_max: self.config.k_max,
            min_support: self.config.min_support,
            formula_timeout_s: self.config.formula_timeout.as_secs_f64(),
            symmetry: self.config.symmetry.enabled,
            deliberate: if self.config.neural_mi {
                "neural"
            } else {
                "knn"
            }
            .into(),
        }
    }
}

/// The settings a build ran with.
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct StrategyParams {
    /// Trajectories built on.
    pub trajectories: usize,
    /// Whether they were given as ids (else: the newest stored ones).
    pub by_ids: bool,
    /// Distance name (`dtw`, `edit`, `stretch`).
    pub distance: String,
    /// Largest k tried.
    pub k_max: usize,
    /// Support floor of a strategy.
    pub min_support: f64,
    /// Formula search time limit.
    pub formula_timeout_s: f64,
    /// Whether symmetry detection was asked for.
    pub symmetry: bool,
    /// Estimator of the deliberate score (`neural` or `knn`).
    pub deliberate: String,
}

/// A stored strategy build: its settings and, once finished, the model.
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct StrategyModelDoc {
    /// Id (= the job id).
    pub id: String,
    /// Application id.
    pub app: String,
    /// `building` or `ready`.
    pub status: String,
    /// When the build started (RFC 3339).
    pub created_at: String,
    /// The settings.
    pub params: StrategyParams,
    /// Where each strategy's picture is: strategy id → URL.
    pub images: BTreeMap<String, String>,
    /// The model (null while building): features table, symmetries,
    /// granularity, categories with strategies, formulas, English, support,
    /// member / non-member accuracy, and the labels of the build trajectories.
    pub model: Option<StrategyModel>,
}

/// A started build.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct StrategiesStarted {
    /// Job id, also the id of the strategy model it builds.
    pub id: String,
    /// Stream topic of its progress, `jobs/{id}`.
    pub topic: String,
    /// Where to poll the job.
    pub job_url: String,
    /// Where the model will be.
    pub url: String,
    /// Trajectories it builds on.
    pub trajectories: usize,
}

fn images(app: &str, id: &str, model: Option<&StrategyModel>) -> BTreeMap<String, String> {
    model
        .map(|m| {
            m.categories
                .iter()
                .flat_map(|c| c.strategies.iter())
                .map(|s| {
                    (
                        s.id.clone(),
                        format!(
                            "/api/v1/apps/{app}/strategies/{id}/strategies/{}/image.svg",
                            s.id
                        ),
                    )
                })
                .collect()
        })
        .unwrap_or_default()
}

/// Checks the request, loads the trajectories and starts the build job. The
/// document (status `building`, id = job id) is stored first; the job publishes
/// progress on `jobs/{id}`; on success the model is stored and the status
/// becomes `ready`; a failed or cancelled build is deleted.
#[tracing::instrument(skip(services, req))]
pub async fn start(
    services: &Services,
    app_id: &str,
    req: StrategiesRequest,
) -> Result<StrategiesStarted, ServiceError> {
    let request = serde_json::to_value(&req).map_err(|e| ServiceError::Internal(e.to_string()))?;
    let build = PreparedStrategies::prepare(&services.store, app_id, req).await?;
    let n = build.ts.len();
    let job_params =
        serde_json::to_value(&build.params).map_err(|e| ServiceError::Internal(e.to_string()))?;
    let id = match super::run_queue::dispatch_job(
        services,
        JOB_KIND,
        Some(app_id),
        job_params.clone(),
        &request,
        &[(0, 1)],
    )
    .await?
    {
        Some(id) => id,
        None => {
            let store = services.store.clone();
            let handle = tokio::runtime::Handle::current();
            services
                .jobs
                .spawn(JOB_KIND, Some(app_id), job_params, move |ctx| {
                    build.run(&ctx, &store, &handle)
                })
                .await?
        }
    };
    Ok(StrategiesStarted {
        topic: format!("jobs/{id}"),
        job_url: format!("/api/v1/jobs/{id}"),
        url: format!("/api/v1/apps/{app_id}/strategies/{id}"),
        id,
        trajectories: n,
    })
}

/// A checked strategies request with its trajectories: what [`start`] runs
/// in-process, and what a worker node rebuilds from the job's stored request
/// (`cluster::jobs`).
pub struct PreparedStrategies {
    app: String,
    plan: StrategiesPlan,
    ts: Vec<Trajectory>,
    params: StrategyParams,
}

impl PreparedStrategies {
    /// Checks the request and loads the trajectories (422 naming the field).
    pub async fn prepare(
        store: &Store,
        app_id: &str,
        req: StrategiesRequest,
    ) -> Result<PreparedStrategies, ServiceError> {
        let app = super::resolve_app(app_id)?;
        let plan = req.plan(app)?;
        let ts = plan.load(store).await?;
        let params = plan.params(ts.len());
        Ok(PreparedStrategies {
            app: app_id.to_string(),
            plan,
            ts,
            params,
        })
    }

    /// The build job's body (blocking; `handle` runs the store calls): the
    /// document `ctx.id()` (status `building`) is stored first, progress goes to
    /// `ctx`, on success the model is stored `ready`; a failed or cancelled
    /// build is deleted. Answers the job's result.
    pub fn run(
        self,
        ctx: &JobCtx,
        store: &Store,
        handle: &tokio::runtime::Handle,
    ) -> anyhow::Result<Value> {
        let PreparedStrategies {
            app: app_s,
            plan,
            ts,
            params,
        } = self;
        let n = ts.len();
        let id = ctx.id().to_string();
        let mut doc = StrategyModelDoc {
            id: id.clone(),
            app: app_s.clone(),
            status: BUILDING.into(),
            created_at: crate::store::rfc3339(crate::store::now_micros()),
            params,
            images: BTreeMap::new(),
            model: None,
        };
        let stub = serde_json::to_value(&doc)?;
        handle.block_on(store.insert_record(
            RecordKind::StrategyModel,
            NewRecord::new(&app_s, &stub).status(BUILDING).with_id(&id),
        ))?;
        ctx.progress(
            0.05,
            format!(
                "strategy pipeline over {n} trajectories (abstraction, scores, \
                 symmetries, categories, clustering, formulas)"
            ),
        );
        let built = crate::strategy::build(plan.app.as_ref(), &ts, &plan.config);
        if ctx.is_cancelled() {
            let _ = handle.block_on(store.delete_record(RecordKind::StrategyModel, &id));
            anyhow::bail!("cancelled");
        }
        match built {
            Ok(model) => {
                ctx.progress(0.95, "storing the model");
                let summary = json!({
                    "strategy_model_id": id,
                    "categories": model.categories.len(),
                    "strategies": model.categories.iter().map(|c| c.strategies.len()).sum::<usize>(),
                    "seconds": model.seconds,
                    "url": format!("/api/v1/apps/{app_s}/strategies/{id}"),
                });
                doc.images = images(&app_s, &id, Some(&model));
                doc.model = Some(model);
                doc.status = READY.into();
                let v = serde_json::to_value(&doc)?;
                handle.block_on(store.update_record(
                    RecordKind::StrategyModel,
                    &id,
                    Some(READY),
                    Some(&v),
                ))?;
                Ok(summary)
            }
            Err(e) => {
                if let Err(d) = handle.block_on(store.delete_record(RecordKind::StrategyModel, &id))
                {
                    tracing::warn!(error = %d, "could not delete a failed strategy build");
                }
                Err(ServiceError::from(e).into())
            }
        }
    }
}

fn from_record(rec: &JsonRecord) -> Result<StrategyModelDoc, ServiceError> {
    serde_json::from_value(rec.data.clone()).map_err(|e| {
        ServiceError::Internal(format!(
            "stored strategy model {} is unreadable: {e}",
            rec.id
        ))
    })
}

/// The stored build `id` of `app` (building or ready); unknown ids and builds
/// of another application are not found.
pub async fn get(store: &Store, app: &str, id: &str) -> Result<StrategyModelDoc, ServiceError> {
    super::resolve_app(app)?;
    let not_found = || ServiceError::NotFound {
        what: "strategy model",
        id: id.to_string(),
    };
    let rec = store
        .get_record(RecordKind::StrategyModel, id)
        .await
        .map_err(|e| match e {
            StoreError::NotFound { .. } => not_found(),
            other => other.into(),
        })?;
    if rec.app != app {
        return Err(not_found());
    }
    from_record(&rec)
}

/// An SVG of up to `members` (1–[`MAX_DRAWN`], default 5) trajectories that
/// follow strategy `sid` of build `id`, each drawn by the application's
/// renderer and stacked over each other (the first opaque, the others
/// translucent, their white backgrounds removed): the medoid's trajectory
/// first, then the other members in build order. Not found: an unknown
/// build, one still building, an unknown strategy id, or members that are
/// no longer stored.
pub async fn image(
    store: &Store,
    app_id: &str,
    id: &str,
    sid: &str,
    members: Option<usize>,
) -> Result<String, ServiceError> {
    let app = super::resolve_app(app_id)?;
    let k = members.unwrap_or(5);
    if !(1..=MAX_DRAWN).contains(&k) {
        return Err(ServiceError::field(
            "members",
            format!("must be between 1 and {MAX_DRAWN}"),
        ));
    }
    let doc = get(store, app_id, id).await?;
    let Some(model) = doc.model.as_ref().filter(|_| doc.status == READY) else {
        return Err(ServiceError::NotFound {
            what: "strategy model (still building)",
            id: id.to_string(),
        });
    };
    let Some((cat, strat)) = model.categories.iter().find_map(|c| {
        c.strategies
            .iter()
            .find(|s| s.id == sid)
            .map(|s| (c.id.clone(), s))
    }) else {
        return Err(ServiceError::NotFound {
            what: "strategy",
            id: sid.to_string(),
        });
    };
    let mut ids: Vec<String> = Vec::new();
    if let Some(m) = &strat.medoid_trajectory.id {
        ids.push(m.clone());
    }
    for t in &model.trajectories {
        if ids.len() >= k {
            break;
        }
        if t.labels.get(&cat).map(String::as_str) == Some(sid)
            && let Some(tid) = &t.id
            && !ids.contains(tid)
        {
            ids.push(tid.clone());
        }
    }
    ids.truncate(k);
    let mut svgs = Vec::with_capacity(ids.len());
    for tid in &ids {
        match store.get_trajectory(tid).await {
            Ok(t) => svgs.push(app.render_svg(&t)),
            Err(StoreError::NotFound { .. }) => continue,
            Err(e) => return Err(e.into()),
        }
    }
    if svgs.is_empty() {
        return Err(ServiceError::NotFound {
            what: "stored member trajectory of strategy",
            id: sid.to_string(),
        });
    }
    Ok(overlay(&svgs, &format!("{sid}: {}", strat.english)))
}

/// Stacks standalone SVG documents of the same canvas: the first as it is,
/// the others at 45% opacity without their white background rectangle; a
/// `<title>` names the picture.
pub fn overlay(svgs: &[String], title: &str) -> String {
    let first = svgs.first().map(String::as_str).unwrap_or("");
    let attr = |name: &str| -> String {
        let key = format!(" {name}=\"");
        first
            .find(&key)
            .and_then(|p| {
                let rest = &first[p + key.len()..];
                rest.find('"').map(|e| rest[..e].to_string())
            })
            .unwrap_or_else(|| "600".into())
    };
    let (w, h) = (attr("width"), attr("height"));
    let esc = |s: &str| {
        s.replace('&', "&amp;")
            .replace('<', "&lt;")
            .replace('>', "&gt;")
    };
    let mut out = format!(
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}"><title>{}</title>"#,
        esc(title)
    );
    for (i, s) in svgs.iter().enumerate() {
        let body = s.trim_start_matches(|c: char| c.is_whitespace());
        let body = match body.strip_prefix("<?xml") {
            Some(rest) => rest.split_once("?>").map_or(rest, |(_, b)| b),
            None => body,
        };
        if i == 0 {
            out.push_str(body);
        } else {
            let body = body.replacen(r#"<rect width="100%" height="100%" fill="white"/>"#, "", 1);
            out.push_str(r#"<g opacity="0.45">"#);
            out.push_str(&body);
            out.push_str("</g>");
        }
    }
    out.push_str("</svg>");
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requests_are_checked_naming_the_field() {
        let app = crate::app::get("pusher").expect("pusher");
        let bad = |r: StrategiesRequest| match r.plan(app.clone()) {
            Err(ServiceError::InvalidField { path, .. }) => path,
            Err(e) => panic!("{e}"),
            Ok(_) => panic!("accepted"),
        };
        let req = |f: fn(&mut StrategiesRequest)| {
            let mut r = StrategiesRequest::default();
            f(&mut r);
            r
        };
        assert_eq!(
            bad(req(|r| r.distance = Some("manhattan".into()))),
            "distance"
        );
        assert_eq!(bad(req(|r| r.k_max = Some(1))), "k_max");
        assert_eq!(bad(req(|r| r.min_support = Some(0.7))), "min_support");
        assert_eq!(bad(req(|r| r.limit = Some(0))), "limit");
        assert_eq!(
            bad(req(|r| r.deliberate = Some("plugin".into()))),
            "deliberate"
        );
        assert_eq!(
            bad(req(
                |r| r.trajectory_ids = Some(vec!["a".into(), "a".into()])
            )),
            "trajectory_ids[1]"
        );
        let ok = req(|r| {
            r.distance = Some("edit".into());
            r.k_max = Some(2);
        })
        .plan(app.clone())
        .expect("valid");
        assert_eq!(ok.config.distance, Distance::Edit);
        assert_eq!(ok.config.k_max, 2);
    }

    #[test]
    fn overlay_stacks_the_renderers_documents() {
        let a = r#"<svg xmlns="http://www.w3.org/2000/svg" width="300" height="200" viewBox="0 0 300 200"><rect width="100%" height="100%" fill="white"/><circle r="1"/></svg>"#;
        let s = overlay(&[a.to_string(), a.to_string()], "c1.s1: a <b>");
        assert!(
            s.starts_with(r#"<svg xmlns="http://www.w3.org/2000/svg" width="300" height="200""#)
        );
        assert_eq!(s.matches("<circle").count(), 2);
        // only the first keeps its white background
        assert_eq!(s.matches(r#"fill="white""#).count(), 1);
        assert!(s.contains("<title>c1.s1: a &lt;b&gt;</title>"));
        assert!(s.contains(r#"<g opacity="0.45">"#));
    }
}
