//! `alpaca pwm train|eval|diagnose`, `alpaca forecast` and `alpaca bench forecast`
//! on the linear-Gaussian toy (`lingauss`), whose success rule is known: the
//! position `p` (state 0) comes within 0.1 of the goal at some step after the start.

use serde_json::{Value, json};

use crate::{alpaca, arg, json, json_lines};

/// First step `t ≥ 1` at which the toy's position is within 0.1 of `goal`.
fn first_reach(states: &[Vec<f32>], goal: f32) -> Option<usize> {
    states
        .iter()
        .enumerate()
        .skip(1)
        .find(|(_, s)| (s[0] - goal).abs() < 0.1)
        .map(|(t, _)| t)
}

fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = v.fold((0.0, 0.0), |(s, n), x| (s + x, n + 1.0));
    s / n
}

fn toy_scenario(p0: f64, goal: f64, seed: u64) -> Value {
    json!({"app": "lingauss", "seed": seed, "stochastic": true,
           "params": {"p0": p0, "v0": 0.0, "goal": goal, "noise_std": 0.05},
           "hidden": ["noise_std"]})
}

#[test]
fn pwm_train_then_eval_forecast_and_diagnose_the_toy_model() {
    let dir = tempfile::tempdir().expect("temp dir");
    let d = dir.path();
    // A tiny stochastic model (2 members, hidden 8, 2 epochs of each phase).
    let v = json(&alpaca(
        d,
        &[
            "pwm",
            "train",
            "--app",
            "lingauss",
            "--stochastic",
            "--episodes",
            "24",
            "--epochs",
            "2",
            "--members",
            "2",
            "--hidden",
            "8",
            "--batch",
            "8",
            "--window",
            "0",
            "--baseline-batch",
            "64",
            "--threads",
            "1",
        ],
    ));
    assert_eq!(v["app"], "lingauss", "{v}");
    assert_eq!(v["trajectories"], 24, "{v}");
    for k in ["ensemble_loss", "vae_loss", "baseline_loss"] {
        let l = v[k].as_array().expect(k);
        assert!(
            l.len() == 2 && l.iter().all(|x| x.as_f64().is_some_and(f64::is_finite)),
            "{k}: {v}"
        );
    }
    let artefact = v["artefact"].as_str().expect("artefact");
    assert!(artefact.ends_with("lingauss/pwm-stochastic"), "{artefact}");
    assert!(d.join("models/lingauss").is_dir());

    // Calibration: the Brier score splits into calibration + irreducible parts,
    // each recomputable from the per-scenario table.
    let r = json(&alpaca(
        d,
        &[
            "pwm",
            "eval",
            "--app",
            "lingauss",
            "--stochastic",
            "--scenarios",
            "3",
            "--samples",
            "16",
            "--rollouts",
            "8",
            "--json",
        ],
    ));
    assert_eq!(
        (r["app"].as_str(), r["scenarios"].as_u64()),
        (Some("lingauss"), Some(3)),
        "{r}"
    );
    assert_eq!(r["event"], "success", "{r}");
    let per = r["per_scenario"].as_array().expect("per_scenario");
    assert_eq!(per.len(), 3);
    let observed: Vec<f64> = per
        .iter()
        .map(|s| s["observed"].as_f64().expect("observed"))
        .collect();
    for f in &observed {
        // A frequency over 8 rollouts.
        assert_eq!((f * 8.0).round() / 8.0, *f, "{r}");
    }
    let irreducible = mean(observed.iter().map(|f| f * (1.0 - f)));
    assert!(
        (r["irreducible"].as_f64().expect("irreducible") - irreducible).abs() < 1e-9,
        "{r}"
    );
    let models = r["models"].as_array().expect("models");
    let kinds: Vec<&str> = models.iter().filter_map(|m| m["kind"].as_str()).collect();
    assert_eq!(kinds, ["vae", "baseline", "ensemble"]);
    for (i, m) in models.iter().enumerate() {
        let cal = mean(per.iter().zip(&observed).map(|(s, f)| {
            let p = s["forecast"][i].as_f64().expect("forecast");
            (p - f).powi(2)
        }));
        let got = m["calibration"].as_f64().expect("calibration");
        assert!((got - cal).abs() < 1e-9, "{}: {got} vs {cal}", kinds[i]);
        let brier = m["brier"].as_f64().expect("brier");
        assert!(
            (brier - (cal + irreducible)).abs() < 1e-9,
            "{}: {brier}",
            kinds[i]
        );
    }

    // Forecasts of two input lines (a plain scenario, and one with a history): each
    // sample's outcome follows the toy's rule, and the probabilities are shares.
    let input = d.join("scenarios.jsonl");
    // The history's last state is already within 0.1 of that goal: every sample
    // succeeds at step 1 (the history's steps count).
    let with_history = json!({"scenario": toy_scenario(-0.2, -0.1, 8),
        "history": {"states": [[-0.2, 0.0], [-0.19, 0.1]], "actions": [[0.5]]}});
    std::fs::write(
        &input,
        format!("{}\n\n{}\n", toy_scenario(0.0, 0.12, 7), with_history),
    )
    .expect("write");
    let lines = json_lines(&alpaca(
        d,
        &[
            "forecast",
            "--app",
            "lingauss",
            "--scenarios",
            arg(&input),
            "--samples",
            "16",
            "--horizon",
            "12",
            "--kind",
            "ensemble",
            "--trajectories",
            "--threshold",
            "time_to_goal<=1.05",
            "--seed",
            "3",
        ],
    ));
    assert_eq!(lines.len(), 2);
    for (f, (line, goal, history)) in lines.iter().zip([(1, 0.12f32, 0usize), (3, -0.1, 1)]) {
        // (Messages name the line, not the whole forecast with its trajectories.)
        assert_eq!(f["line"], line, "line {}", f["line"]);
        assert_eq!(f["samples"], 16);
        assert_eq!(f["kind"], "ensemble");
        assert_eq!(f["start_step"], history as u64, "line {line}");
        let states: Vec<Vec<Vec<f32>>> =
            serde_json::from_value(f["trajectories"]["states"].clone()).expect("states");
        assert_eq!(states.len(), 16);
        let mut reached = 0;
        let mut within = 0;
        for s in &states {
            assert_eq!(s.len(), 13, "horizon 12 + the start");
            let mut full: Vec<Vec<f32>> = if history > 0 {
                vec![vec![-0.2, 0.0]]
            } else {
                vec![]
            };
            full.extend(s.iter().cloned());
            if let Some(t) = first_reach(&full, goal) {
                reached += 1;
                within += usize::from(t <= 10);
            }
        }
        assert_eq!(
            f["p_success"].as_f64(),
            Some(reached as f64 / 16.0),
            "line {line}"
        );
        assert_eq!(
            f["probabilities"]["time_to_goal<=1.05"].as_f64(),
            Some(within as f64 / 16.0),
            "line {line}: {}",
            f["probabilities"]
        );
    }

    // Diagnosis of the same model.
    let g = json(&alpaca(
        d,
        &[
            "pwm",
            "diagnose",
            "--app",
            "lingauss",
            "--stochastic",
            "--episodes",
            "3",
        ],
    ));
    assert_eq!(g["app"], "lingauss", "{g}");
    assert_eq!(g["episodes"], 3, "{g}");
    assert_eq!(g["state_names"], json!(["p", "v"]), "{g}");
    // `evaluate` on the simulator's own states gives the simulator's outcome.
    assert_eq!(g["evaluate_agreement"], 1.0, "{g}");
    assert!(!g["errors"].as_array().expect("errors").is_empty(), "{g}");
}

#[test]
fn bench_forecast_times_the_requested_configurations() {
    let dir = tempfile::tempdir().expect("temp dir");
    let rows = json_lines(&alpaca(
        dir.path(),
        &[
            "bench",
            "forecast",
            "--sizes",
            "8x5,4x3",
            "--reps",
            "1",
            "--no-python",
            "--kinds",
            "ensemble-f32,vae",
        ],
    ));
    let got: Vec<(String, u64, u64)> = rows
        .iter()
        .map(|r| {
            (
                r["kind"].as_str().expect("kind").to_string(),
                r["samples"].as_u64().expect("samples"),
                r["steps"].as_u64().expect("steps"),
            )
        })
        .collect();
    let want: Vec<(String, u64, u64)> = [
        ("ensemble", 8, 5),
        ("vae", 8, 5),
        ("ensemble", 4, 3),
        ("vae", 4, 3),
    ]
    .into_iter()
    .map(|(k, n, t)| (k.to_string(), n, t))
    .collect();
    assert_eq!(got, want);
    for r in &rows {
        assert_eq!(r["implementation"], "rust", "{r}");
        assert!(r["median_ms"].as_f64().is_some_and(|m| m > 0.0), "{r}");
    }
}
