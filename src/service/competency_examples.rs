//! Example trajectories of a competency statement (issue 22's drill-down): the
//! stored trajectories of the application whose scenario satisfies the statement's
//! condition — [`CompetencyModel::matching`]'s computation (the scene, then the
//! model's condition features, then [`GeneralStatement::holds`]), batched over all
//! scenarios with `features.values_many` so the model's layout matrix is built once,
//! and `matching` scenario by scenario when the batch cannot be computed — and,
//! for a statement about a strategy, whose behaviour the model's strategy model
//! labels with that strategy. Those are the trajectories that fall in the
//! statement's leaf; also the statement's tree with the root→leaf path highlighted.
//!
//! Simplification: the [`SCAN`] most recent stored trajectories of the application
//! are examined (the answer says how many), not every one; a trajectory whose
//! scenario lacks a feature the condition needs (its scene cannot be computed) is
//! counted in `unchecked` and left out.

use serde::{Deserialize, Serialize};
use std::collections::HashMap;

use super::ServiceError;
use super::competency_models as models;
use crate::competency::model::{CompetencyModel, GeneralStatement};
use crate::store::{Store, TrajectorySummary};

/// Most recent stored trajectories examined per request.
pub const SCAN: usize = 2000;
/// Page sizes: default and maximum.
pub const PAGE: (usize, usize) = (20, 200);

/// Query of `GET …/statements/{sid}/trajectories`.
#[derive(Debug, Default, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct ExamplesQuery {
    /// Page size, 1–200 (default 20).
    #[param(minimum = 1, maximum = 200)]
    pub limit: Option<usize>,
    /// `next_cursor` of the previous page (omit for the first page).
    pub cursor: Option<String>,
}

/// One page of a statement's leaf trajectories, newest first.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct ExampleTrajectories {
    /// The statement (its id).
    pub statement: String,
    /// The statement's sentence.
    pub text: String,
    /// The trajectories of this page (summaries; `GET /trajectories/{id}` has the rest).
    pub items: Vec<TrajectorySummary>,
    /// Pass as `cursor` for the next page; `null` on the last page.
    pub next_cursor: Option<String>,
    /// Trajectories in the leaf among those examined, over all pages.
    pub matched: usize,
    /// Stored trajectories examined (the most recent, at most [`SCAN`]).
    pub scanned: usize,
    /// Examined trajectories whose scenario could not be checked (left out).
    pub unchecked: usize,
    /// True when the strategy was checked too (a statement about a strategy).
    pub by_strategy: bool,
}

/// The statement `sid` (its id, or its index) of a model.
pub fn statement<'a>(
    model: &'a CompetencyModel,
    sid: &str,
) -> Result<&'a GeneralStatement, ServiceError> {
    model
        .statements
        .iter()
        .find(|s| s.id == sid || s.index.to_string() == sid)
        .ok_or_else(|| ServiceError::NotFound {
            what: "statement",
            id: format!("{sid}` of competency model `{}", model.id),
        })
}

/// The trajectories in statement `sid`'s leaf of model `id` of `app`, a page at a time.
pub async fn examples(
    store: &Store,
    app: &str,
    id: &str,
    sid: &str,
    q: ExamplesQuery,
) -> Result<ExampleTrajectories, ServiceError> {
    let application = super::resolve_app(app)?;
    let limit = q.limit.unwrap_or(PAGE.0);
    if limit == 0 || limit > PAGE.1 {
        return Err(ServiceError::field(
            "limit",
            format!("1 to {}, got {limit}", PAGE.1),
        ));
    }
    let start = match q.cursor.as_deref() {
        None | Some("") => 0,
        Some(c) => c.parse::<usize>().map_err(|_| {
            ServiceError::field("cursor", "not a cursor this server gave (use next_cursor)")
        })?,
    };
    let model = models::get(store, app, id).await?;
    let stmt = statement(&model, sid)?.clone();
    let (statement_id, text) = (stmt.id.clone(), stmt.text.clone());
    let summaries = store
        .list_trajectory_summaries(Some(app), None, SCAN)
        .await?;
    let mut full = store.list_trajectories(app, SCAN).await?;
    full.reverse(); // newest first, as the summaries
    let (matched_ids, unchecked, by_strategy) =
        crate::telemetry::spawn_blocking_with_span(move || -> Result<_, ServiceError> {
            let mut ids = Vec::new();
            let mut kept = Vec::new();
            let mut unchecked = 0;
            // The condition features of every scenario at once (the same
            // computation as `CompetencyModel::matching`, batched: the feature
            // matrix over the model's layout is built once); when the batch fails
            // (a scenario whose scene cannot be computed), scenario by scenario.
            let lines: Vec<serde_json::Value> = full
                .iter()
                .map(|t| serde_json::json!({ "scenario": t.scenario }))
                .collect();
            let batch = crate::conditions::dataset::scenes(Some(application.as_ref()), &lines)
                .ok()
                .filter(|_| {
                    full.iter().all(|t| {
                        application.validate_scenario(&t.scenario).is_ok()
                            && t.scenario.app == model.app
                    })
                })
                .and_then(|scenes| model.features.values_many(&scenes).ok());
            match batch {
                Some((names, rows)) => {
                    for (t, row) in full.iter().zip(rows) {
                        let lookup =
                            |name: &str| names.iter().position(|n| n == name).map(|i| row[i]);
                        match stmt.holds(&lookup) {
                            Ok(true) => kept.push(t.clone()),
                            Ok(false) => {}
                            Err(_) => unchecked += 1,
                        }
                    }
                }
                None => {
                    for t in &full {
                        match model.matching(application.as_ref(), &t.scenario) {
                            Ok(list) if list.iter().any(|s| s.id == stmt.id) => {
                                kept.push(t.clone())
                            }
                            Ok(_) => {}
                            Err(_) => unchecked += 1,
                        }
                    }
                }
            }
            let by_strategy = stmt.strategy.is_some() && model.strategy_model.is_some();
            if let (Some(want), Some(sm)) = (&stmt.strategy, &model.strategy_model) {
                let labels = sm
                    .label(application.as_ref(), &kept)
                    .map_err(|e| ServiceError::Internal(format!("labelling strategies: {e}")))?;
                for l in labels {
                    if l.labels.get(&want.category) == Some(&want.strategy)
                        && let Some(id) = &kept[l.index].id
                    {
                        ids.push(id.clone());
                    }
                }
            } else {
                ids.extend(kept.iter().filter_map(|t| t.id.clone()));
            }
            Ok((ids, unchecked, by_strategy))
        })
        .await
        .map_err(|e| ServiceError::Internal(e.to_string()))??;
    let by_id: HashMap<&str, &TrajectorySummary> =
        summaries.iter().map(|s| (s.id.as_str(), s)).collect();
    let matched: Vec<TrajectorySummary> = matched_ids
        .iter()
        .filter_map(|i| by_id.get(i.as_str()).map(|s| (*s).clone()))
        .collect();
    if start > matched.len() {
        return Err(ServiceError::field(
            "cursor",
            format!("{start} is beyond the end ({} match)", matched.len()),
        ));
    }
    let end = (start + limit).min(matched.len());
    let scanned = summaries.len();
    Ok(ExampleTrajectories {
        statement: statement_id,
        text,
        next_cursor: (end < matched.len()).then(|| end.to_string()),
        items: matched[start..end].to_vec(),
        matched: matched.len(),
        scanned,
        unchecked,
        by_strategy,
    })
}

/// The SVG of statement `sid`'s tree with the path from the root to its leaf
/// highlighted.
pub async fn statement_tree_svg(
    store: &Store,
    app: &str,
    id: &str,
    sid: &str,
) -> Result<String, ServiceError> {
    let model = models::get(store, app, id).await?;
    let stmt = statement(&model, sid)?;
    let tree = model
        .trees
        .iter()
        .find(|t| t.id == stmt.tree)
        .ok_or_else(|| ServiceError::NotFound {
            what: "tree",
            id: format!("{}` of competency model `{id}", stmt.tree),
        })?;
    Ok(crate::conditions::tree_svg_highlight(
        &tree.tree,
        Some(stmt.leaf),
    ))
}
