//! From episodes to conditions: reads trajectory JSON lines, builds the scene of
//! each scenario (from the application, or a `scene` field carried by the line),
//! resolves the label and performance measure, and runs the whole analysis
//! ([`analyse`]): features → train/test split → tree → statements → held-out score.

use std::collections::{BTreeMap, BTreeSet};
use std::io::BufRead;
use std::path::Path;
use std::time::Instant;

use serde::Serialize;
use serde_json::Value;

use super::features::{FeatureInfo, FeatureKind};
use super::tree::Performance;
use super::{
    ConditionsError, FeatureConfig, FeatureMatrix, HiddenConfig, HiddenFeatures, Statement, Target,
    TrajectoryView, Tree, TreeParams, learn_hidden,
};
use crate::app::{Application, Observable, Scene};
use crate::traj::Scenario;

/// Reads a JSON-lines file of trajectories (blank lines skipped).
pub fn read_episodes(path: &Path) -> Result<Vec<Value>, ConditionsError> {
    let f = std::fs::File::open(path)
        .map_err(|e| ConditionsError::field("episodes", format!("{}: {e}", path.display())))?;
    let mut out = Vec::new();
    for (i, line) in std::io::BufReader::new(f).lines().enumerate() {
        let line = line.map_err(|e| ConditionsError::Io(format!("{}: {e}", path.display())))?;
        if line.trim().is_empty() {
            continue;
        }
        let v: Value = serde_json::from_str(&line).map_err(|e| {
            ConditionsError::field(
                "episodes",
                format!("{} line {}: {e}", path.display(), i + 1),
            )
        })?;
        out.push(v);
    }
    if out.is_empty() {
        return Err(ConditionsError::field(
            "episodes",
            format!("{}: no episodes", path.display()),
        ));
    }
    Ok(out)
}

/// Treats scenario parameters as hidden (the report hides payload and temperature
/// this way): adds each name in `hide` to every line's `scenario.hidden`, so that
/// neither the application's scene nor the appended observables show it. Every
/// name must be a parameter of the first scenario.
pub fn hide_params(lines: &mut [Value], hide: &[String]) -> Result<(), ConditionsError> {
    if hide.is_empty() {
        return Ok(());
    }
    let first = lines
        .first()
        .and_then(|v| lookup(v, "scenario.params"))
        .and_then(Value::as_object)
        .ok_or_else(|| {
            ConditionsError::field("hide", "the episodes carry no scenario parameters")
        })?;
    for h in hide {
        if !first.contains_key(h) {
            let known: Vec<&str> = first.keys().map(String::as_str).collect();
            return Err(ConditionsError::field(
                "hide",
                format!(
                    "`{h}` is not a scenario parameter (one of {})",
                    known.join(", ")
                ),
            ));
        }
    }
    for (i, v) in lines.iter_mut().enumerate() {
        let sc = v
            .get_mut("scenario")
            .and_then(Value::as_object_mut)
            .ok_or_else(|| ConditionsError::field(format!("episodes[{i}].scenario"), "missing"))?;
        let list = sc
            .entry("hidden")
            .or_insert_with(|| Value::Array(Vec::new()));
        let Value::Array(list) = list else {
            return Err(ConditionsError::field(
                format!("episodes[{i}].scenario.hidden"),
                "is not a list",
            ));
        };
        for h in hide {
            if !list.iter().any(|x| x.as_str() == Some(h)) {
                list.push(Value::String(h.clone()));
            }
        }
    }
    Ok(())
}

/// State dimensions of `app` whose names are in `hide` (left out of the hidden-feature
/// world model, as unobserved).
pub fn unobserved_dims(app: &dyn Application, hide: &[String]) -> Vec<usize> {
    app.spec()
        .state
        .iter()
        .enumerate()
        .filter(|(_, d)| hide.contains(&d.name))
        .map(|(i, _)| i)
        .collect()
}

/// Learns the hidden experience features of the trajectories in `lines` (their
/// `states` and `actions`), with the true values of the scenarios' hidden
/// parameters as correlation references.
pub fn hidden_features(
    lines: &[Value],
    cfg: &HiddenConfig,
) -> Result<HiddenFeatures, ConditionsError> {
    use serde::Deserialize;
    let mut states = Vec::with_capacity(lines.len());
    let mut actions = Vec::with_capacity(lines.len());
    for (i, v) in lines.iter().enumerate() {
        let get = |key: &str| -> Result<Vec<Vec<f32>>, ConditionsError> {
            match v.get(key) {
                None | Some(Value::Null) => Ok(Vec::new()),
                Some(x) => Vec::<Vec<f32>>::deserialize(x).map_err(|e| {
                    ConditionsError::field(format!("episodes[{i}].{key}"), e.to_string())
                }),
            }
        };
        states.push(get("states")?);
        actions.push(get("actions")?);
    }
    let views: Vec<TrajectoryView> = states
        .iter()
        .zip(&actions)
        .map(|(s, a)| TrajectoryView {
            states: s,
            actions: a,
        })
        .collect();
    let mut names = BTreeSet::new();
    for v in lines {
        if let Some(Value::Array(h)) = lookup(v, "scenario.hidden") {
            names.extend(h.iter().filter_map(Value::as_str).map(str::to_string));
        }
    }
    let known: BTreeMap<String, Vec<f64>> = names
        .into_iter()
        .map(|n| {
            let vals = lines
                .iter()
                .map(|v| {
                    lookup(v, "scenario.params")
                        .and_then(|p| p.get(&n))
                        .and_then(Value::as_f64)
                        .unwrap_or(f64::NAN)
                })
                .collect();
            (n, vals)
        })
        .collect();
    learn_hidden(&views, cfg, &known)
}

/// The experience-feature matrix of the scenes and, with `hidden`, the hidden
/// features learned from the trajectories appended as continuous columns
/// `Hidden 1` …; also the seconds spent.
pub fn feature_matrix(
    scenes: &[Scene],
    lines: &[Value],
    features: &FeatureConfig,
    hidden: Option<&HiddenConfig>,
) -> Result<(FeatureMatrix, Option<HiddenFeatures>, f64), ConditionsError> {
    let t0 = Instant::now();
    let (mut m, _schema) = FeatureMatrix::from_scenes(scenes, features)?;
    let h = match hidden {
        Some(cfg) => {
            if lines.len() != m.n_samples {
                return Err(ConditionsError::field(
                    "episodes",
                    "one trajectory per scene is needed for hidden features",
                ));
            }
            let h = hidden_features(lines, cfg)?;
            for (c, vals) in h.components.iter().zip(&h.values) {
                m.push_continuous(
                    FeatureInfo::continuous(c.name.clone(), "", FeatureKind::Hidden),
                    vals.iter().map(|&v| v as f32).collect(),
                )?;
            }
            Some(h)
        }
        None => None,
    };
    Ok((m, h, t0.elapsed().as_secs_f64()))
}

/// The scene of every episode: the line's `scene` field when present, otherwise
/// `app.scene(scenario)`. The scenario's observable parameters (hidden ones
/// excluded) are appended as observables unless the scene already has one of that
/// name, so applications with sparse scenes still yield their task parameters.
pub fn scenes(
    app: Option<&dyn Application>,
    lines: &[Value],
) -> Result<Vec<Scene>, ConditionsError> {
    lines
        .iter()
        .enumerate()
        .map(|(i, v)| {
            let scenario: Option<Scenario> = match v.get("scenario") {
                Some(s) => Some(serde_json::from_value(s.clone()).map_err(|e| {
                    ConditionsError::field(format!("episodes[{i}].scenario"), e.to_string())
                })?),
                None => None,
            };
            let mut scene = match (v.get("scene"), app, &scenario) {
                (Some(s), _, _) => serde_json::from_value::<Scene>(s.clone()).map_err(|e| {
                    ConditionsError::field(format!("episodes[{i}].scene"), e.to_string())
                })?,
                (None, Some(app), Some(sc)) => {
                    if sc.app != app.spec().app {
                        return Err(ConditionsError::field(
                            format!("episodes[{i}].scenario.app"),
                            format!("is `{}`, expected `{}`", sc.app, app.spec().app),
                        ));
                    }
                    app.scene(sc)
                }
                (None, None, _) => {
                    return Err(ConditionsError::field(
                        "app",
                        "needed to build scenes (the episodes carry no `scene` field)",
                    ));
                }
                (None, Some(_), None) => {
                    return Err(ConditionsError::field(
                        format!("episodes[{i}].scenario"),
                        "missing",
                    ));
                }
            };
            if let Some(sc) = &scenario {
                for (name, value) in sc.observable_params() {
                    if !scene.observables.iter().any(|o| o.name == name) {
                        scene.observables.push(Observable {
                            name,
                            unit: String::new(),
                            value,
                        });
                    }
                }
            }
            Ok(scene)
        })
        .collect()
}

fn lookup<'a>(v: &'a Value, path: &str) -> Option<&'a Value> {
    path.split('.').try_fold(v, |cur, key| cur.get(key))
}

/// Resolves a label: `success` (outcome.success), an outcome metric name
/// (`outcome.metrics.<name>`), or a dotted JSON path (`outcome.reason`,
/// `scenario.params.ball_radius`, `strategy`). Booleans and strings give classes,
/// numbers give values; `classify` forces classes for numbers.
pub fn resolve_label(
    lines: &[Value],
    label: &str,
    classify: bool,
) -> Result<Target, ConditionsError> {
    if label.trim().is_empty() {
        return Err(ConditionsError::field("label", "must not be empty"));
    }
    let path = if label == "success" {
        "outcome.success".to_string()
    } else if lines
        .first()
        .and_then(|v| lookup(v, &format!("outcome.metrics.{label}")))
        .is_some()
    {
        format!("outcome.metrics.{label}")
    } else {
        label.to_string()
    };
    let mut raw = Vec::with_capacity(lines.len());
    for (i, v) in lines.iter().enumerate() {
        let x = lookup(v, &path).ok_or_else(|| {
            ConditionsError::field(
                "label",
                format!("`{label}` does not exist in episode {i} (not `success`, an outcome metric or a JSON field)"),
            )
        })?;
        raw.push(x.clone());
    }
    let all_numbers = raw.iter().all(Value::is_number);
    if all_numbers && !classify {
        let y: Vec<f64> = raw.iter().filter_map(Value::as_f64).collect();
        return Ok(Target::Values {
            label: label.into(),
            unit: String::new(),
            y,
        });
    }
    let as_text = |x: &Value| match x {
        Value::String(s) => Some(s.clone()),
        Value::Bool(b) => Some(if *b {
            label.to_string()
        } else {
            format!("not {label}")
        }),
        Value::Number(n) => Some(n.to_string()),
        _ => None,
    };
    let texts: Vec<String> = raw
        .iter()
        .enumerate()
        .map(|(i, x)| {
            as_text(x).ok_or_else(|| {
                ConditionsError::field(
                    "label",
                    format!("`{label}` of episode {i} is not a bool, string or number"),
                )
            })
        })
        .collect::<Result<_, _>>()?;
    let names: Vec<String> = if raw.iter().all(Value::is_boolean) {
        // Failure first, so that class 1 is the labelled outcome.
        let mut n = vec![format!("not {label}"), label.to_string()];
        if label == "success" {
            n = vec!["failure".into(), "success".into()];
        }
        n
    } else {
        texts
            .iter()
            .cloned()
            .collect::<BTreeSet<_>>()
            .into_iter()
            .collect()
    };
    let index: BTreeMap<&str, u32> = names
        .iter()
        .enumerate()
        .map(|(i, n)| (n.as_str(), i as u32))
        .collect();
    let y = texts
        .iter()
        .map(|t| {
            let t = if label == "success" {
                if t == "success" { "success" } else { "failure" }
            } else {
                t.as_str()
            };
            index.get(t).copied().unwrap_or(0)
        })
        .collect();
    Ok(Target::Classes {
        label: label.into(),
        names,
        y,
    })
}

/// The performance measure summarised in each leaf: `success` or an outcome metric
/// (or any numeric/bool JSON path).
pub fn resolve_performance(lines: &[Value], name: &str) -> Result<Performance, ConditionsError> {
    let path = if name == "success" {
        "outcome.success".to_string()
    } else if lines
        .first()
        .and_then(|v| lookup(v, &format!("outcome.metrics.{name}")))
        .is_some()
    {
        format!("outcome.metrics.{name}")
    } else {
        name.to_string()
    };
    let mut values = Vec::with_capacity(lines.len());
    let mut binary = true;
    for (i, v) in lines.iter().enumerate() {
        let x = lookup(v, &path).ok_or_else(|| {
            ConditionsError::field(
                "performance",
                format!("`{name}` does not exist in episode {i}"),
            )
        })?;
        values.push(match x {
            Value::Bool(b) => f64::from(u8::from(*b)),
            Value::Number(n) => {
                binary = false;
                n.as_f64().unwrap_or(f64::NAN)
            }
            _ => {
                return Err(ConditionsError::field(
                    "performance",
                    format!("`{name}` is not a bool or number"),
                ));
            }
        });
    }
    Ok(Performance {
        name: name.into(),
        unit: String::new(),
        binary,
        values,
    })
}

/// A deterministic shuffled split: `(train, test)` sample indices.
pub fn split_train_test(
    n: usize,
    test_fraction: f64,
    seed: u64,
) -> Result<(Vec<usize>, Vec<usize>), ConditionsError> {
    if !(0.0..1.0).contains(&test_fraction) {
        return Err(ConditionsError::field("test_fraction", "must be in [0, 1)"));
    }
    let mut idx: Vec<usize> = (0..n).collect();
    // Fisher–Yates with splitmix64.
    let mut state = seed ^ 0xA076_1D64_78BD_642F;
    let mut next = || {
        state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    };
    for i in (1..n).rev() {
        let j = (next() % (i as u64 + 1)) as usize;
        idx.swap(i, j);
    }
    let n_test = ((n as f64) * test_fraction).round() as usize;
    let test = idx[..n_test].to_vec();
    let mut train = idx[n_test..].to_vec();
    train.sort_unstable();
    let mut test = test;
    test.sort_unstable();
    Ok((train, test))
}

/// Options of one conditions analysis.
#[derive(Clone, Debug)]
pub struct AnalysisOptions {
    /// Label to predict (see [`resolve_label`]).
    pub label: String,
    /// Treat a numeric label as classes.
    pub classify: bool,
    /// Performance measure per leaf (`success`, a metric); `None` for none.
    pub performance: Option<String>,
    /// Tree limits.
    pub params: TreeParams,
    /// Feature engine options.
    pub features: FeatureConfig,
    /// Held-out fraction.
    pub test_fraction: f64,
    /// Split seed.
    pub seed: u64,
    /// Learn hidden experience features from the trajectories and add them.
    pub hidden: Option<HiddenConfig>,
}

/// Counts describing the feature matrix.
#[derive(Clone, Debug, Serialize)]
pub struct FeatureSummary {
    /// Features generated per scene.
    pub generated: usize,
    /// Features kept (after dropping constant and duplicated ones).
    pub kept: usize,
    /// Kept continuous features.
    pub continuous: usize,
    /// Kept binary features.
    pub binary: usize,
    /// Constant features dropped.
    pub dropped_constant: usize,
    /// Duplicated features dropped.
    pub dropped_duplicate: usize,
    /// Resident bytes of the matrix.
    pub bytes: usize,
    /// Seconds spent computing it.
    pub seconds: f64,
}

impl FeatureSummary {
    /// Summary of a matrix computed in `seconds`.
    pub fn of(m: &FeatureMatrix, seconds: f64) -> Self {
        Self {
            generated: m.generated,
            kept: m.n_features(),
            continuous: m.continuous.len(),
            binary: m.binary.len(),
            dropped_constant: m.dropped_constant,
            dropped_duplicate: m.dropped_duplicate,
            bytes: m.bytes(),
            seconds,
        }
    }
}

/// Held-out scores.
#[derive(Clone, Debug, Serialize)]
pub struct HeldOut {
    /// Test samples.
    pub n: usize,
    /// Accuracy (classification).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub accuracy: Option<f64>,
    /// Accuracy of always predicting the training majority class.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub majority_baseline: Option<f64>,
    /// Brier score of the leaves' class distributions (classification; lower is
    /// better): the statements are probabilistic, and a tree can be informative
    /// even where no leaf's majority differs from the overall majority.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub brier: Option<f64>,
    /// Brier score of the training class frequencies (the no-condition baseline).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub brier_baseline: Option<f64>,
    /// R² (regression).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub r2: Option<f64>,
    /// RMSE (regression).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rmse: Option<f64>,
}

/// Result of [`analyse`]: the tree, its statements and scores.
#[derive(Clone, Debug, Serialize)]
pub struct Analysis {
    /// Label.
    pub label: String,
    /// `classification` or `regression`.
    pub task: String,
    /// Samples in all.
    pub samples: usize,
    /// Training samples.
    pub n_train: usize,
    /// Feature matrix summary.
    pub features: FeatureSummary,
    /// Seconds spent fitting the tree.
    pub fit_seconds: f64,
    /// Held-out scores.
    pub held_out: HeldOut,
    /// The hidden experience features, when asked for (their values are matrix
    /// columns `Hidden 1` …).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hidden: Option<HiddenFeatures>,
    /// One statement per leaf.
    pub statements: Vec<Statement>,
    /// The tree.
    pub tree: Tree,
}

/// Features → split → tree → statements → held-out scores, for scenes aligned with `lines`.
pub fn analyse(
    scenes: &[Scene],
    lines: &[Value],
    opts: &AnalysisOptions,
) -> Result<Analysis, ConditionsError> {
    opts.params.validate()?;
    if scenes.is_empty() {
        return Err(ConditionsError::field("episodes", "no episodes"));
    }
    let mut target = resolve_label(lines, &opts.label, opts.classify)?;
    if let Target::Values { unit, .. } = &mut target
        && let Some(sc) = scenes.first()
        && let Some(o) = sc.observables.iter().find(|o| o.name == opts.label)
    {
        unit.clone_from(&o.unit);
    }
    let performance = opts
        .performance
        .as_deref()
        .map(|p| resolve_performance(lines, p))
        .transpose()?;
    let (m, hidden, feat_s) = feature_matrix(scenes, lines, &opts.features, opts.hidden.as_ref())?;
    if m.n_features() == 0 {
        return Err(ConditionsError::field(
            "episodes",
            "every feature is constant: nothing to split on",
        ));
    }
    let (train, test) = split_train_test(m.n_samples, opts.test_fraction, opts.seed)?;
    if train.len() < opts.params.min_samples_leaf {
        return Err(ConditionsError::field(
            "min_leaf",
            format!(
                "{} training samples are fewer than the leaf minimum {}",
                train.len(),
                opts.params.min_samples_leaf
            ),
        ));
    }
    let mut params = opts.params.clone();
    if matches!(target, Target::Values { .. }) {
        params.criterion = super::Criterion::Mse;
    } else if params.criterion == super::Criterion::Mse {
        params.criterion = super::Criterion::Gini;
    }
    let t1 = Instant::now();
    let tree = Tree::fit(&m, &train, &target, performance.as_ref(), &params)?;
    let fit_s = t1.elapsed().as_secs_f64();
    let held_out = match &target {
        Target::Classes { names, y, .. } => {
            let mut counts = vec![0usize; names.len()];
            for &s in &train {
                counts[y[s] as usize] += 1;
            }
            let maj = counts
                .iter()
                .enumerate()
                .max_by_key(|c| c.1)
                .map_or(0, |c| c.0) as u32;
            let base = (!test.is_empty())
                .then(|| test.iter().filter(|&&s| y[s] == maj).count() as f64 / test.len() as f64);
            let prior: Vec<f64> = counts
                .iter()
                .map(|&c| c as f64 / train.len().max(1) as f64)
                .collect();
            let brier_of = |p: &dyn Fn(usize) -> Vec<f64>| -> Option<f64> {
                (!test.is_empty()).then(|| {
                    test.iter()
                        .map(|&s| {
                            p(s).iter()
                                .enumerate()
                                .map(|(c, q)| (q - f64::from(u8::from(y[s] as usize == c))).powi(2))
                                .sum::<f64>()
                        })
                        .sum::<f64>()
                        / test.len() as f64
                })
            };
            let leaf_dist = |s: usize| -> Vec<f64> {
                let node = &tree.nodes[tree.leaf_of_sample(&m, s)];
                node.counts
                    .iter()
                    .map(|&c| c as f64 / node.n.max(1) as f64)
                    .collect()
            };
            HeldOut {
                n: test.len(),
                accuracy: tree.accuracy(&m, &test, &target),
                majority_baseline: base,
                brier: brier_of(&leaf_dist),
                brier_baseline: brier_of(&|_| prior.clone()),
                r2: None,
                rmse: None,
            }
        }
        Target::Values { .. } => {
            let sc = tree.regression_scores(&m, &test, &target);
            HeldOut {
                n: test.len(),
                accuracy: None,
                majority_baseline: None,
                brier: None,
                brier_baseline: None,
                r2: sc.map(|s| s.0),
                rmse: sc.map(|s| s.1),
            }
        }
    };
    Ok(Analysis {
        label: opts.label.clone(),
        task: tree.task.clone(),
        samples: m.n_samples,
        n_train: train.len(),
        features: FeatureSummary::of(&m, feat_s),
        fit_seconds: fit_s,
        held_out,
        hidden,
        statements: tree.statements(),
        tree,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn labels_resolve_from_success_metrics_and_fields() {
        let lines = vec![
            json!({"outcome": {"success": true, "reason": "success", "metrics": {"time": 3.0}}}),
            json!({"outcome": {"success": false, "reason": "timeout", "metrics": {"time": 10.0}}}),
        ];
        match resolve_label(&lines, "success", false).unwrap() {
            Target::Classes { names, y, .. } => {
                assert_eq!(names, vec!["failure", "success"]);
                assert_eq!(y, vec![1, 0]);
            }
            t => panic!("{t:?}"),
        }
        assert!(matches!(
            resolve_label(&lines, "time", false).unwrap(),
            Target::Values { .. }
        ));
        match resolve_label(&lines, "outcome.reason", false).unwrap() {
            Target::Classes { names, .. } => assert_eq!(names, vec!["success", "timeout"]),
            t => panic!("{t:?}"),
        }
        let e = resolve_label(&lines, "nope", false)
            .unwrap_err()
            .to_string();
        assert!(e.contains("label") && e.contains("nope"), "{e}");
        let (tr, te) = split_train_test(100, 0.25, 3).unwrap();
        assert_eq!((tr.len(), te.len()), (75, 25));
        assert_eq!(split_train_test(100, 0.25, 3).unwrap().1, te);
    }

    /// Scenes with a ball and a target at random places; success is planted as
    /// `ball radius < 2 cm and Distance(ball center, target center) >= 30 cm`.
    fn planted_lines(n: usize) -> Vec<Value> {
        let mut state = 42u64;
        let mut unit = move || {
            state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = state;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
        };
        (0..n)
            .map(|_| {
                let (bx, by, tx, ty) = (unit() - 0.5, unit() - 0.5, unit() - 0.5, unit() - 0.5);
                let r = 0.01 + 0.03 * unit();
                let d = ((bx - tx).powi(2) + (by - ty).powi(2)).sqrt();
                let success = r < 0.02 && d >= 0.3;
                json!({
                    "scene": {
                        "elements": [
                            {"name": "origin", "geom": {"kind": "point", "p": [0.0, 0.0, 0.0]}},
                            {"name": "ball", "geom": {"kind": "circle", "center": [bx, by, 0.0], "radius": r}},
                            {"name": "target", "geom": {"kind": "circle", "center": [tx, ty, 0.0], "radius": 0.05}},
                        ],
                        "observables": [{"name": "ball radius", "unit": "m", "value": r}],
                    },
                    "outcome": {"success": success, "reason": if success { "success" } else { "timeout" },
                                "metrics": {"time": if success { 2.0 } else { 10.0 }}},
                })
            })
            .collect()
    }

    /// The analysis options of the planted-condition tests: `label` explained by a
    /// tree of `max_depth` with 10-sample leaves, `success` as the performance, a
    /// quarter held out, no hidden features.
    fn planted_opts(label: &str, max_depth: usize) -> AnalysisOptions {
        AnalysisOptions {
            label: label.into(),
            classify: false,
            performance: Some("success".into()),
            params: TreeParams {
                max_depth,
                min_samples_leaf: 10,
                ..TreeParams::default()
            },
            features: FeatureConfig::default(),
            test_fraction: 0.25,
            seed: 1,
            hidden: None,
        }
    }

    #[test]
    fn analysis_recovers_a_planted_geometric_condition() {
        // 240 training samples: fewer distinct values than bins, so thresholds are
        // exact midpoints (as in CART) and ties go to the earlier (simpler) feature.
        let lines = planted_lines(320);
        let scenes = scenes(None, &lines).unwrap();
        let opts = planted_opts("success", 2);
        let a = analyse(&scenes, &lines, &opts).unwrap();
        assert!(a.features.generated > a.features.kept && a.features.kept > 0);
        let acc = a.held_out.accuracy.unwrap();
        assert!(acc > 0.9, "{acc}");
        let (brier, base) = (
            a.held_out.brier.unwrap(),
            a.held_out.brier_baseline.unwrap(),
        );
        assert!(brier < 0.5 * base, "Brier {brier} vs baseline {base}");
        let best = a
            .statements
            .iter()
            .find(|s| s.prediction == "success")
            .unwrap_or_else(|| panic!("{:#?}", a.statements));
        let mut names: Vec<&str> = best.conditions.iter().map(|c| c.name.as_str()).collect();
        names.sort();
        assert_eq!(
            names,
            vec!["Distance(ball center, target center)", "ball radius"],
            "{}",
            best.text
        );
        let radius = best
            .conditions
            .iter()
            .find(|c| c.name == "ball radius")
            .and_then(|c| c.upper);
        assert!(
            radius.is_some_and(|r| (r - 0.02).abs() < 0.001),
            "{}",
            best.text
        );
        // The midpoint between neighbouring samples of an ~80-sample node: within a few cm.
        let dist = best
            .conditions
            .iter()
            .find(|c| c.name.starts_with("Distance"))
            .and_then(|c| c.lower);
        assert!(
            dist.is_some_and(|d| (d - 0.3).abs() < 0.03),
            "{}",
            best.text
        );
        assert!(
            best.text.starts_with("If ")
                && best.text.contains(" cm and ")
                && best.text.contains("then success"),
            "{}",
            best.text
        );
        let err = |o: AnalysisOptions| analyse(&scenes, &lines, &o).unwrap_err().to_string();
        assert!(
            err(AnalysisOptions {
                label: "nope".into(),
                ..opts.clone()
            })
            .contains("label")
        );
        let depth0 = TreeParams {
            max_depth: 0,
            ..opts.params.clone()
        };
        assert!(
            err(AnalysisOptions {
                params: depth0,
                ..opts.clone()
            })
            .contains("max_depth")
        );
        let big = TreeParams {
            min_samples_leaf: 5000,
            ..opts.params.clone()
        };
        assert!(
            err(AnalysisOptions {
                params: big,
                ..opts.clone()
            })
            .contains("min_leaf")
        );
        assert!(analyse(&[], &[], &opts).is_err());
    }

    /// Episodes of a point mass pushed by random forces, with a `mass` scenario
    /// parameter that only the dynamics reveal once it is hidden; success is
    /// planted as `mass < 2`.
    fn hidden_mass_lines(n: usize) -> Vec<Value> {
        let mut state = 7u64;
        let mut unit = move || {
            state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = state;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
        };
        (0..n)
            .map(|_| {
                let m = 1.0 + 2.0 * unit();
                let (x0, y0) = (unit() - 0.5, unit() - 0.5);
                let (mut p, mut v) = ([x0, y0], [0.0f64; 2]);
                let (mut states, mut actions) = (Vec::new(), Vec::new());
                for _ in 0..60 {
                    states.push(vec![p[0], p[1], v[0], v[1]]);
                    let f = [2.0 * unit() - 1.0, 2.0 * unit() - 1.0];
                    for j in 0..2 {
                        v[j] += (f[j] / m - 0.2 * v[j]) * 0.1;
                        p[j] += v[j] * 0.1;
                    }
                    actions.push(f.to_vec());
                }
                states.push(vec![p[0], p[1], v[0], v[1]]);
                let success = m < 2.0;
                json!({
                    "scenario": {"app": "mass", "seed": 0, "params": {"mass": m, "x0": x0, "y0": y0}},
                    "scene": {
                        "elements": [
                            {"name": "origin", "geom": {"kind": "point", "p": [0.0, 0.0, 0.0]}},
                            {"name": "start", "geom": {"kind": "point", "p": [x0, y0, 0.0]}},
                        ],
                        "observables": [],
                    },
                    "states": states,
                    "actions": actions,
                    "outcome": {"success": success, "reason": if success { "success" } else { "timeout" },
                                "metrics": {}},
                })
            })
            .collect()
    }

    #[test]
    fn a_hidden_parameter_is_found_through_the_hidden_features() {
        let mut lines = hidden_mass_lines(300);
        let opts = AnalysisOptions {
            hidden: Some(HiddenConfig::default()),
            ..planted_opts("success", 1)
        };
        // Observable: the mass is a feature and the tree splits on it.
        let sc = scenes(None, &lines).unwrap();
        let a = analyse(&sc, &lines, &opts).unwrap();
        assert_eq!(a.tree.nodes[0].split.as_ref().unwrap().name, "mass");
        // Hidden: no `mass` feature is left, and `Hidden 1` takes its place.
        assert!(
            hide_params(&mut lines, &["nope".into()])
                .unwrap_err()
                .to_string()
                .contains("hide")
        );
        hide_params(&mut lines, &["mass".into()]).unwrap();
        let sc = scenes(None, &lines).unwrap();
        let (m, h, _) = feature_matrix(&sc, &lines, &opts.features, opts.hidden.as_ref()).unwrap();
        assert!(m.find("mass").is_none());
        assert!(m.find("Hidden 1").is_some() && m.find("Hidden 2").is_some());
        let h = h.unwrap();
        assert!(
            h.components[0].correlations["mass"].abs() > 0.9,
            "{:?}",
            h.components
        );
        let a = analyse(&sc, &lines, &opts).unwrap();
        let root = a.tree.nodes[0].split.as_ref().unwrap();
        assert_eq!(root.name, "Hidden 1", "{:#?}", a.statements);
        assert!(a.held_out.accuracy.unwrap() > 0.85, "{:?}", a.held_out);
        assert!(a.hidden.is_some());
        // Without states and actions there is nothing to learn from.
        let bare: Vec<Value> = planted_lines(40);
        let sc = scenes(None, &bare).unwrap();
        let e = analyse(&sc, &bare, &opts).unwrap_err().to_string();
        assert!(e.contains("episodes") && e.contains("actions"), "{e}");
    }

    /// The numeric label `time` (2 s on success, 10 s otherwise) is a scaled copy of
    /// the planted class, so the MSE tree must make exactly the Gini tree's splits
    /// (variance of a two-valued label is proportional to its Gini impurity), its
    /// leaves must hold the exact training means, and held-out R² must be high.
    ///
    /// Why 1280 samples and not the 320 of the classification test: each held-out
    /// sample on the wrong side of the planted boundary costs (10 − 2)² = 64 against
    /// a total variance of ≈ 12.8 per sample, so with 80 held-out samples three
    /// boundary samples (threshold 0.0196 instead of 0.02 with 240 training samples,
    /// or a 10-sample leaf forced by `min_leaf`) already pull R² down to 0.82–0.85
    /// on some splits (measured: 0.82 to 0.999 over split seeds 0–7) although the
    /// tree is the planted rule. With 960 training samples R² is ≥ 0.97 on every
    /// one of those seeds.
    #[test]
    fn regression_tree_fits_the_planted_step_exactly() {
        let lines = planted_lines(1280);
        let scenes = scenes(None, &lines).unwrap();
        let opts = planted_opts("time", 2);
        let reg = analyse(&scenes, &lines, &opts).unwrap();
        assert_eq!(reg.task, "regression");
        let class = analyse(
            &scenes,
            &lines,
            &AnalysisOptions {
                label: "success".into(),
                ..opts.clone()
            },
        )
        .unwrap();
        let splits = |t: &Tree| -> Vec<(String, Option<f64>)> {
            t.nodes
                .iter()
                .filter_map(|n| n.split.as_ref().map(|s| (s.name.clone(), s.threshold)))
                .collect()
        };
        assert_eq!(splits(&reg.tree), splits(&class.tree));
        let mut names: Vec<String> = splits(&reg.tree).into_iter().map(|s| s.0).collect();
        names.sort();
        assert_eq!(
            names,
            vec!["Distance(ball center, target center)", "ball radius"]
        );
        // Leaf values are the training means: pure leaves hold exactly 2 or 10 s, and
        // every leaf's value is its performance-weighted mean 10 − 8·success rate.
        for leaf in reg.tree.leaves() {
            let node = &reg.tree.nodes[leaf];
            let rate = node.performance.as_ref().unwrap().mean;
            assert!((node.value - (10.0 - 8.0 * rate)).abs() < 1e-9, "{node:?}");
        }
        assert!(
            reg.tree
                .leaves()
                .iter()
                .any(|&l| reg.tree.nodes[l].value == 2.0),
            "{:#?}",
            reg.tree
        );
        let r2 = reg.held_out.r2.unwrap();
        assert!(r2 > 0.95, "held-out R² {r2}");
        assert!(reg.held_out.rmse.unwrap() < 1.0);
    }
}
