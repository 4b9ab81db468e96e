//! "Maintain strategy" (report §4.8): a per-step score of how much a predicted
//! control step looks like a strategy, for planners that score candidate action
//! sequences over predicted states (the UAV planner's rollouts, the Pusher
//! agent's primitive previews; `Expectations::strategy_score`).
//!
//! The classifier's nearest-medoid rule applied to one predicted step: the step
//! `(from, action, to)` becomes a one-step trajectory (the two states, the action
//! or, when the caller has none, the action bounds' midpoint), its abstract
//! levels are projected on the strategy's category, and the score is
//! `d_other − d_target`, the Hamming distance to the nearest row of any other
//! strategy's medoid minus that to the nearest row of the target's medoid (in
//! [−1, 1]; positive when the step is closer to the target strategy). Because
//! the trajectory has two real states, features of change (rotation, momentum
//! change, climbing, gliding) read what the step does. Simplification: the
//! formula-based part of the classifier needs whole traces and is not used per
//! step, and segment features that need a longer history (contact length) see
//! one step only.

use std::sync::Arc;

use super::abstraction::levels_of;
use super::model::{StrategyError, StrategyModel, app_features};
use crate::contract::{Application, Outcome, StrategyScore, Trajectory};
use crate::traj::Scenario;

fn invalid(field: &str, message: String) -> StrategyError {
    StrategyError::InvalidField {
        field: field.into(),
        message,
    }
}

/// The category id of a strategy id of the model, if it has it.
pub fn category_of<'a>(model: &'a StrategyModel, strategy: &str) -> Option<&'a str> {
    model
        .categories
        .iter()
        .find(|c| c.strategies.iter().any(|s| s.id == strategy))
        .map(|c| c.id.as_str())
}

/// The per-step score of `strategy` (see the module docs) for the scenario whose
/// task vector is `task` (held constant, as the world models do).
pub fn state_score(
    model: &StrategyModel,
    app: Arc<dyn Application>,
    scenario: &Scenario,
    strategy: &str,
    task: Vec<f32>,
) -> Result<StrategyScore, StrategyError> {
    let cat = model
        .categories
        .iter()
        .find(|c| c.strategies.iter().any(|s| s.id == strategy))
        .ok_or_else(|| {
            invalid(
                "expectations.maintain_strategy",
                format!("unknown strategy `{strategy}`"),
            )
        })?;
    let features = app_features(app.as_ref())?;
    let kept_names: Vec<&str> = model
        .features
        .iter()
        .filter(|r| r.kept)
        .map(|r| r.name.as_str())
        .collect();
    let kept: Vec<usize> = kept_names
        .iter()
        .map(|n| {
            features
                .iter()
                .position(|f| f.name == *n)
                .ok_or_else(|| invalid("model.features", format!("`{n}` is not a feature")))
        })
        .collect::<Result<_, _>>()?;
    let cols: Vec<usize> = cat
        .features
        .iter()
        .map(|n| {
            kept_names
                .iter()
                .position(|k| k == n)
                .ok_or_else(|| invalid("model.categories", format!("`{n}` is not kept")))
        })
        .collect::<Result<_, _>>()?;
    let mut target: Vec<Vec<u8>> = Vec::new();
    let mut others: Vec<Vec<u8>> = Vec::new();
    for s in &cat.strategies {
        let rows = s.medoid_trajectory.levels.clone();
        if s.id == strategy {
            target.extend(rows);
        } else {
            others.extend(rows);
        }
    }
    let action: Vec<f32> = app
        .spec()
        .action
        .iter()
        .map(|d| 0.5 * (d.low + d.high))
        .collect();
    // The category's columns among all the application's features.
    let sel: Vec<usize> = cols.iter().map(|&c| kept[c]).collect();
    // The step's trajectory carries the scenario without its parameters (feature
    // values read states, tasks, actions and events only: see
    // `Application::feature_values`), so that a call clones no parameter map —
    // planners call this for every candidate at every predicted step.
    let scenario = Scenario {
        params: Default::default(),
        hidden: Vec::new(),
        ..scenario.clone()
    };
    Ok(Arc::new(move |from: &[f32], act: &[f32], to: &[f32]| {
        let t = Trajectory {
            id: None,
            app: String::new(),
            scenario: scenario.clone(),
            policy: "forecast".into(),
            states: vec![from.to_vec(), to.to_vec()],
            tasks: vec![task.clone(), task.clone()],
            actions: vec![if act.len() == action.len() {
                act.to_vec()
            } else {
                action.clone()
            }],
            rewards: vec![0.0],
            events: Vec::new(),
            outcome: Outcome {
                success: false,
                steps: 1,
                terminated: false,
                truncated: false,
                reason: String::new(),
                metrics: Default::default(),
            },
        };
        let Ok(lv) = levels_of(app.as_ref(), &features, &t) else {
            return 0.0;
        };
        let Some(full) = lv.first() else { return 0.0 };
        let w = sel.len().max(1) as f64;
        let near = |rows: &[Vec<u8>]| {
            rows.iter()
                .map(|m| {
                    sel.iter()
                        .zip(m)
                        .filter(|&(&i, l)| full.get(i) != Some(l))
                        .count() as f64
                        / w
                })
                .fold(f64::INFINITY, f64::min)
        };
        let (dt, mut d_o) = (near(&target), near(&others));
        if !d_o.is_finite() {
            d_o = 1.0;
        }
        if !dt.is_finite() {
            return 0.0;
        }
        (d_o - dt) as f32
    }))
}
