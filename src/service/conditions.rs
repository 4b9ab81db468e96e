//! The conditions analysis (report §4.5): experience features of an application's
//! stored trajectories (observable scene features, optionally learned hidden
//! features) → a decision tree over a label → statements about the performance in
//! each leaf. [`prepare`] checks a request at once (a typo is an invalid field, not a
//! failed job) and loads the trajectories; [`ConditionsPlan::analyse`] does the
//! heavy part, off the executor (in a job for the HTTP API).

use std::sync::Arc;

use serde::Deserialize;

use super::ServiceError;
use crate::app::Application;
use crate::conditions::dataset::{self, Analysis, AnalysisOptions};
use crate::conditions::{ConditionsError, Criterion, FeatureConfig, TreeParams};
use crate::store::Store;

/// Body of `POST /apps/{app}/conditions`.
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ConditionsRequest {
    /// Label to predict: `success`, an outcome metric, or a dotted JSON field of a
    /// trajectory (`outcome.reason`).
    pub label: String,
    /// Performance measure per leaf (`success` or a metric; default `success`).
    #[serde(default)]
    pub performance: Option<String>,
    /// Maximum depth (default 3).
    #[serde(default)]
    pub max_depth: Option<usize>,
    /// Minimum training samples per leaf (default 20).
    #[serde(default)]
    pub min_leaf: Option<usize>,
    /// Maximum number of leaves.
    #[serde(default)]
    pub max_leaves: Option<usize>,
    /// `gini` (default) or `entropy` for class labels.
    #[serde(default)]
    pub criterion: Option<String>,
    /// Held-out fraction (default 0.25).
    #[serde(default)]
    pub test_fraction: Option<f64>,
    /// Split seed (default 0).
    #[serde(default)]
    pub seed: Option<u64>,
    /// Use at most this many stored trajectories, newest first (default 10000).
    #[serde(default)]
    pub limit: Option<usize>,
    /// Learn this many hidden experience features (report §4.5.2, 1–16) from the
    /// trajectories' states and actions and add them as `Hidden 1` … (default: none).
    #[serde(default)]
    pub hidden_features: Option<usize>,
    /// Scenario parameters to treat as hidden (e.g. `["payload", "temperature"]`):
    /// left out of the observable features and, as state dimensions of the same
    /// name, of the hidden-feature world model.
    #[serde(default)]
    pub hide: Option<Vec<String>>,
}

/// A checked analysis with its data, ready to run.
pub struct ConditionsPlan {
    app: Arc<dyn Application>,
    lines: Vec<serde_json::Value>,
    opts: AnalysisOptions,
    /// The effective settings (what a job records as its parameters).
    pub params: serde_json::Value,
}

impl ConditionsPlan {
    /// Number of trajectories analysed.
    pub fn len(&self) -> usize {
        self.lines.len()
    }

    /// True when there is nothing to analyse (never, for a prepared plan).
    pub fn is_empty(&self) -> bool {
        self.lines.is_empty()
    }

    /// Builds the scenes, the features and the tree. Blocking; `progress(fraction,
    /// message)` is told each phase, `cancelled()` is checked between phases.
    #[tracing::instrument(skip_all, fields(app = %self.app.spec().app, trajectories = self.len()))]
    pub fn analyse(
        &self,
        progress: &mut dyn FnMut(f64, &str),
        cancelled: &dyn Fn() -> bool,
    ) -> Result<Analysis, ServiceError> {
        progress(0.05, "building scenes");
        let scenes = dataset::scenes(Some(self.app.as_ref()), &self.lines)?;
        if cancelled() {
            return Err(ServiceError::Conflict("cancelled".into()));
        }
        progress(0.2, "features and tree");
        Ok(dataset::analyse(&scenes, &self.lines, &self.opts)?)
    }
}

/// The analysis options of a request (tree limits, label, performance).
pub fn options(req: &ConditionsRequest) -> Result<AnalysisOptions, ServiceError> {
    let criterion = match req.criterion.as_deref().unwrap_or("gini") {
        "gini" => Criterion::Gini,
        "entropy" => Criterion::Entropy,
        other => {
            return Err(ServiceError::field(
                "criterion",
                format!("`{other}` is not gini or entropy"),
            ));
        }
    };
    let params = TreeParams {
        criterion,
        max_depth: req.max_depth.unwrap_or(3),
        max_leaves: req.max_leaves,
        min_samples_leaf: req.min_leaf.unwrap_or(20),
        ..TreeParams::default()
    };
    params.validate()?;
    if params.max_depth > 20 {
        return Err(ServiceError::field(
            "max_depth",
            "must be at most 20 (statements must stay readable)",
        ));
    }
    let test_fraction = req.test_fraction.unwrap_or(0.25);
    if !(0.0..1.0).contains(&test_fraction) {
        return Err(ServiceError::field("test_fraction", "must be in [0, 1)"));
    }
    if req.label.trim().is_empty() {
        return Err(ServiceError::field("label", "must not be empty"));
    }
    let performance = match req.performance.as_deref() {
        None => Some("success".to_string()),
        Some("none") => None,
        Some(p) => Some(p.to_string()),
    };
    Ok(AnalysisOptions {
        label: req.label.clone(),
        classify: false,
        performance,
        params,
        features: FeatureConfig::default(),
        test_fraction,
        seed: req.seed.unwrap_or(0),
        hidden: None,
    })
}

/// Checks `req` against `app` and loads its stored trajectories (newest first, up to
/// `limit`).
#[tracing::instrument(skip_all, fields(app = %app.spec().app))]
pub async fn prepare(
    store: &Store,
    app: Arc<dyn Application>,
    req: ConditionsRequest,
) -> Result<ConditionsPlan, ServiceError> {
    let app_id = app.spec().app.clone();
    let opts = options(&req)?;
    let limit = req.limit.unwrap_or(10_000);
    if limit == 0 || limit > 100_000 {
        return Err(ServiceError::field("limit", "must be between 1 and 100000"));
    }
    let trajectories = store.list_trajectories(&app_id, limit).await?;
    if trajectories.is_empty() {
        return Err(ServiceError::field(
            "episodes",
            format!("no stored trajectories of `{app_id}`: simulate some first"),
        ));
    }
    if trajectories.len() < opts.params.min_samples_leaf {
        return Err(ServiceError::field(
            "min_leaf",
            format!(
                "{} stored trajectories are fewer than the leaf minimum {}",
                trajectories.len(),
                opts.params.min_samples_leaf
            ),
        ));
    }
    let mut opts = opts;
    let mut lines: Vec<serde_json::Value> = trajectories
        .iter()
        .map(serde_json::to_value)
        .collect::<Result<_, _>>()
        .map_err(|e| ServiceError::Internal(e.to_string()))?;
    let hide = req.hide.clone().unwrap_or_default();
    dataset::hide_params(&mut lines, &hide)?;
    if let Some(k) = req.hidden_features {
        let h = crate::conditions::HiddenConfig {
            components: k,
            unobserved: dataset::unobserved_dims(app.as_ref(), &hide),
            ..Default::default()
        };
        h.validate().map_err(|e| match e {
            ConditionsError::InvalidField { message, .. } => {
                ServiceError::field("hidden_features", message)
            }
            e => ServiceError::from(e),
        })?;
        let long = trajectories
            .iter()
            .filter(|t| t.actions.len() >= h.min_steps && t.states.len() > t.actions.len())
            .count();
        if long < 3 * k {
            return Err(ServiceError::field(
                "hidden_features",
                format!(
                    "{long} stored trajectories have states and at least {} actions: too few to learn {k} hidden features",
                    h.min_steps
                ),
            ));
        }
        opts.hidden = Some(h);
    }
    // Labels are checked before the job starts so that a typo is a 422, not a failed job.
    dataset::resolve_label(&lines, &opts.label, opts.classify)?;
    if let Some(p) = &opts.performance {
        dataset::resolve_performance(&lines, p).map_err(ServiceError::from)?;
    }
    let n = lines.len();
    let params = serde_json::json!({
        "label": opts.label, "performance": opts.performance, "max_depth": opts.params.max_depth,
        "min_leaf": opts.params.min_samples_leaf, "max_leaves": opts.params.max_leaves,
        "test_fraction": opts.test_fraction, "seed": opts.seed, "trajectories": n,
        "hidden_features": req.hidden_features, "hide": hide,
    });
    Ok(ConditionsPlan {
        app,
        lines,
        opts,
        params,
    })
}
