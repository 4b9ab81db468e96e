//! `alpaca logic learn|check` and `alpaca bench logic`.

use serde_json::Value;

use crate::{alpaca, alpaca_fails, arg, json, json_lines, repo_file};

/// `(positives satisfied, negatives satisfied, accuracy)` of a `logic check` report,
/// after checking its per-trace list against them.
fn check_counts(v: &Value) -> (u64, u64, f64) {
    let traces = v["traces"].as_array().expect("traces");
    let count = |label: &str| {
        traces
            .iter()
            .filter(|t| t["label"] == label && t["holds"] == true)
            .count() as u64
    };
    let (ps, ns) = (count("positive"), count("negative"));
    assert_eq!(v["positives_satisfied"], ps, "{v}");
    assert_eq!(v["negatives_satisfied"], ns, "{v}");
    (ps, ns, v["accuracy"].as_f64().expect("accuracy"))
}

#[test]
fn logic_check_reports_the_truth_value_on_every_trace() {
    let dir = tempfile::tempdir().expect("temp dir");
    let gx1 = repo_file("tests/data/ltl/flie_GX1.trace");
    let v = json(&alpaca(
        dir.path(),
        &["logic", "check", "--formula", "G(x1)", "--input", arg(&gx1)],
    ));
    assert_eq!(v["formula"], "G x1", "{v}");
    assert_eq!(v["size"], 2);
    assert_eq!(v["traces"].as_array().map(Vec::len), Some(5));
    assert_eq!(check_counts(&v), (3, 0, 1.0));
    // The noisy Gaglione file: its formula is false on one of 11 positives.
    let noisy = repo_file("tests/data/ltl/gaglione_misclass5_ab0000.trace");
    let v = json(&alpaca(
        dir.path(),
        &[
            "logic",
            "check",
            "--formula",
            "G(!(x0))",
            "--input",
            arg(&noisy),
        ],
    ));
    assert_eq!(check_counts(&v), (10, 0, 19.0 / 20.0));
    assert_eq!(
        v["traces"][6],
        serde_json::json!({"label": "positive", "index": 6, "holds": false})
    );
    // Lasso files need --lasso truncate.
    let lasso = repo_file("tests/data/ltl/flie_0007_lasso.trace");
    // (`--formula=…`: a value starting with `-` would read as an option.)
    let f = "--formula=->(F(x1),U(!(x0),x1))";
    let e = alpaca_fails(dir.path(), &["logic", "check", f, "--input", arg(&lasso)]);
    assert!(e.contains("lasso suffix"), "{e}");
    let v = json(&alpaca(
        dir.path(),
        &[
            "logic",
            "check",
            f,
            "--input",
            arg(&lasso),
            "--lasso",
            "truncate",
        ],
    ));
    assert_eq!(check_counts(&v), (10, 0, 1.0));
}

#[test]
fn logic_learn_binary_finds_a_separating_formula_that_check_confirms() {
    let dir = tempfile::tempdir().expect("temp dir");
    let input = repo_file("tests/data/ltl/scarlet_Ab0.trace");
    let v = json(&alpaca(
        dir.path(),
        &["logic", "learn", "--input", arg(&input), "--timeout", "20"],
    ));
    assert_eq!(v["mode"], "binary");
    assert_eq!(v["errors"], 0, "{v}");
    assert_eq!(v["accuracy"], 1.0, "{v}");
    assert_eq!(v["within_max_error"], true, "{v}");
    assert_eq!(v["timed_out"], false, "{v}");
    assert!(v["english"].as_str().is_some_and(|s| !s.is_empty()), "{v}");
    let formula = v["formula"].as_str().expect("formula");
    // The learned formula, checked by the other command: true on all 10 positives,
    // false on all 10 negatives.
    let c = json(&alpaca(
        dir.path(),
        &[
            "logic",
            "check",
            &format!("--formula={formula}"),
            "--input",
            arg(&input),
        ],
    ));
    assert_eq!(check_counts(&c), (10, 0, 1.0), "{formula}");
    assert_eq!(c["size"], v["size"]);
}

#[test]
fn logic_learn_signal_unsupervised_and_one_class_modes() {
    let dir = tempfile::tempdir().expect("temp dir");
    // Signal: positives have a speed peak above 3, negatives stay below 2.
    let signal = dir.path().join("signal.json");
    std::fs::write(
        &signal,
        r#"{"positive_traces": [{"speed": [0.5, 3.5, 1.0]}, {"speed": [1.0, 1.2, 4.0, 0.3]}, {"speed": [3.2]}],
            "negative_traces": [{"speed": [0.5, 1.5, 1.0]}, {"speed": [1.9, 0.2]}, {"speed": [0.1, 0.1, 1.1, 1.8]}]}"#,
    )
    .expect("write");
    let v = json(&alpaca(
        dir.path(),
        &[
            "logic",
            "learn",
            "--mode",
            "signal",
            "--input",
            arg(&signal),
            "--timeout",
            "20",
        ],
    ));
    assert_eq!(v["mode"], "signal");
    assert_eq!(v["errors"], 0, "{v}");
    let f = v["formula"].as_str().expect("formula");
    assert!(f.contains("speed"), "{f}");
    // Unsupervised: two clusters of the 6 traces of the Scarlet example.
    let example = repo_file("tests/data/ltl/scarlet_example.trace");
    let v = json(&alpaca(
        dir.path(),
        &[
            "logic",
            "learn",
            "--mode",
            "unsupervised",
            "--k",
            "2",
            "--input",
            arg(&example),
            "--timeout",
            "20",
        ],
    ));
    assert_eq!(v["mode"], "unsupervised");
    let labels: Vec<u64> = serde_json::from_value(v["labels"].clone()).expect("labels");
    assert_eq!(labels.len(), 6, "{v}");
    let clusters = v["clusters"].as_array().expect("clusters");
    assert_eq!(clusters.len(), 2, "{v}");
    // The clusters partition the traces as the labels say, and each cluster's
    // formula (accuracy 1) holds exactly on its members, as `logic check` confirms.
    let mut seen = [false; 6];
    for (ci, c) in clusters.iter().enumerate() {
        let members: Vec<usize> = serde_json::from_value(c["members"].clone()).expect("members");
        for &m in &members {
            assert!(!seen[m], "trace {m} in two clusters: {v}");
            seen[m] = true;
            assert_eq!(labels[m], ci as u64, "{v}");
        }
        assert_eq!(c["accuracy"], 1.0, "{c}");
        let formula = format!("--formula={}", c["formula"].as_str().expect("formula"));
        let chk = json(&alpaca(
            dir.path(),
            &["logic", "check", &formula, "--input", arg(&example)],
        ));
        let holds: Vec<usize> = chk["traces"]
            .as_array()
            .expect("traces")
            .iter()
            .enumerate()
            .filter(|(_, t)| t["holds"] == true)
            .map(|(i, _)| i)
            .collect();
        assert_eq!(holds, members, "{formula}");
    }
    assert!(seen.iter().all(|s| *s), "{v}");
    // One-class: positives only; the chain ends in the most specific formula.
    let pos = dir.path().join("positives.json");
    std::fs::write(
        &pos,
        r#"{"positive_traces": [{"a": [0, 1, 1], "b": [0, 0, 1]}, {"a": [1, 1], "b": [0, 1]}, {"a": [0, 0, 1, 1], "b": [0, 0, 0, 1]}]}"#,
    )
    .expect("write");
    let v = json(&alpaca(
        dir.path(),
        &[
            "logic",
            "learn",
            "--mode",
            "one-class",
            "--input",
            arg(&pos),
            "--timeout",
            "20",
        ],
    ));
    assert_eq!(v["mode"], "one-class");
    let chain = v["chain"].as_array().expect("chain");
    assert!(!chain.is_empty(), "{v}");
    assert_eq!(v["formula"], chain[chain.len() - 1]["formula"], "{v}");
    // From simple to specific: each formula accepts every positive (rechecked with
    // `logic check`), and fewer and fewer of the random probe traces.
    let mut last_probe = f64::INFINITY;
    for c in chain {
        assert_eq!(c["accuracy"], 1.0, "{c}");
        let formula = format!("--formula={}", c["formula"].as_str().expect("formula"));
        let chk = json(&alpaca(
            dir.path(),
            &["logic", "check", &formula, "--input", arg(&pos)],
        ));
        assert_eq!(check_counts(&chk), (3, 0, 1.0), "{formula}");
        let probe = c["probe_acceptance"].as_f64().expect("probe_acceptance");
        assert!(probe <= last_probe, "{v}");
        last_probe = probe;
    }
}

#[test]
fn bench_logic_quick_prints_one_line_per_case_and_a_summary() {
    let dir = tempfile::tempdir().expect("temp dir");
    let lines = json_lines(&alpaca(
        dir.path(),
        &[
            "bench",
            "logic",
            "--quick",
            "--props",
            "2",
            "--timeout",
            "5",
        ],
    ));
    let (summary, cases) = lines.split_last().expect("output");
    assert_eq!(summary["summary"], true, "{summary}");
    assert_eq!(summary["cases"], cases.len() as u64, "{summary}");
    assert!(!cases.is_empty());
    let separating = cases.iter().filter(|c| c["separates"] == true).count();
    assert_eq!(summary["separating"], separating as u64, "{summary}");
    for c in cases {
        assert_eq!(c["props"], 2, "{c}");
        assert!(
            matches!(c["case"].as_str(), Some("small" | "medium")),
            "{c}"
        );
        assert!(c["learned_size"].as_u64().is_some(), "{c}");
    }
    assert!(summary["worst_seconds_large"].is_null(), "{summary}");
}
