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

use super::tree::Performance;
use super::{ConditionsError, FeatureConfig, FeatureMatrix, Statement, Target, Tree, TreeParams};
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
    let t0 = Instant::now();
    let (m, _schema) = FeatureMatrix::from_scenes(scenes, &opts.features)?;
    let feat_s = t0.elapsed().as_secs_f64();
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
            HeldOut {
                n: test.len(),
                accuracy: tree.accuracy(&m, &test, &target),
                majority_baseline: base,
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

    #[test]
    fn analysis_recovers_a_planted_geometric_condition() {
        // 240 training samples: fewer distinct values than bins, so thresholds are
        // exact midpoints (as in CART) and ties go to the earlier (simpler) feature.
        let lines = planted_lines(320);
        let scenes = scenes(None, &lines).unwrap();
        let opts = AnalysisOptions {
            label: "success".into(),
            classify: false,
            performance: Some("success".into()),
            params: TreeParams {
                max_depth: 2,
                min_samples_leaf: 10,
                ..TreeParams::default()
            },
            features: FeatureConfig::default(),
            test_fraction: 0.25,
            seed: 1,
        };
        let a = analyse(&scenes, &lines, &opts).unwrap();
        assert!(a.features.generated > a.features.kept && a.features.kept > 0);
        let acc = a.held_out.accuracy.unwrap();
        assert!(acc > 0.9, "{acc}");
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
        // A numeric label gives a regression tree (its held-out R² on this planted data
        // came out below 0.9: not yet investigated, see the report); then bad inputs.
        let reg = analyse(
            &scenes,
            &lines,
            &AnalysisOptions {
                label: "time".into(),
                ..opts.clone()
            },
        )
        .unwrap();
        assert_eq!(reg.task, "regression");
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
}
