//! `alpaca conditions features|tree` on Pusher episodes of the shipped agent, and
//! `alpaca bench trees`.

use std::path::Path;

use alpaca::app::{EpisodeRequest, Expectations};
use rand::SeedableRng;
use serde_json::Value;

use crate::{alpaca, arg, json};

/// Writes `n` Pusher episodes of the shipped agent as JSON lines; returns their
/// success flags in file order.
fn write_episodes(path: &Path, n: usize) -> Vec<bool> {
    let app = alpaca::app::get("pusher").expect("pusher registered");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(21);
    let reqs: Vec<EpisodeRequest> = (0..n)
        .map(|_| EpisodeRequest {
            scenario: app
                .sample_scenario(&mut rng, &app.default_range(), false)
                .expect("scenario"),
            policy: "agent".into(),
            expectations: Expectations::default(),
        })
        .collect();
    let mut text = String::new();
    let mut success = Vec::new();
    for r in alpaca::app::run_episodes_parallel(app.as_ref(), &reqs) {
        let t = r.expect("episode");
        success.push(t.outcome.success);
        text.push_str(&serde_json::to_string(&t).expect("json"));
        text.push('\n');
    }
    std::fs::write(path, text).expect("write episodes");
    success
}

/// The feature summary without its timing.
fn summary_counts(v: &Value) -> Value {
    let mut s = v.clone();
    if let Some(o) = s.as_object_mut() {
        o.remove("seconds");
    }
    s
}

#[test]
fn conditions_features_and_tree_on_pusher_episodes() {
    let dir = tempfile::tempdir().expect("temp dir");
    let d = dir.path();
    let episodes = d.join("episodes.jsonl");
    let success = write_episodes(&episodes, 60);
    let n_success = success.iter().filter(|s| **s).count();
    assert!(
        n_success > 0 && n_success < 60,
        "mixed labels needed: {n_success}/60"
    );

    // Features → CSV: one row per episode, one column per kept feature.
    let csv = d.join("features.csv");
    let f = json(&alpaca(
        d,
        &[
            "conditions",
            "features",
            "--app",
            "pusher",
            "--episodes",
            arg(&episodes),
            "--out",
            arg(&csv),
        ],
    ));
    assert_eq!(f["samples"], 60, "{f}");
    assert_eq!(f["format"], "csv", "{f}");
    let s = &f["features"];
    let kept = s["kept"].as_u64().expect("kept") as usize;
    assert!(kept > 0, "{s}");
    assert_eq!(
        kept as u64,
        s["continuous"].as_u64().unwrap_or(0) + s["binary"].as_u64().unwrap_or(0),
        "{s}"
    );
    assert_eq!(
        s["generated"].as_u64(),
        Some(
            kept as u64
                + s["dropped_constant"].as_u64().unwrap_or(0)
                + s["dropped_duplicate"].as_u64().unwrap_or(0)
        ),
        "{s}"
    );
    let text = std::fs::read_to_string(&csv).expect("csv written");
    let rows: Vec<&str> = text.lines().collect();
    assert_eq!(rows.len(), 61, "header + 60 rows");
    assert!(rows[0].starts_with("sample,"), "{}", rows[0]);
    for (i, r) in rows[1..].iter().enumerate() {
        let cells: Vec<&str> = r.split(',').collect();
        assert_eq!(cells.len(), kept + 1, "row {i}");
        assert_eq!(cells[0], i.to_string());
        assert!(
            cells[1..]
                .iter()
                .all(|c| c.parse::<f64>().is_ok_and(f64::is_finite)),
            "row {i}: {r}"
        );
    }

    // A tree on success: the same features, a held-out quarter, counts that add up.
    let svg = d.join("tree.svg");
    let t = json(&alpaca(
        d,
        &[
            "conditions",
            "tree",
            "--app",
            "pusher",
            "--episodes",
            arg(&episodes),
            "--label",
            "success",
            "--max-depth",
            "2",
            "--min-leaf",
            "5",
            "--svg",
            arg(&svg),
        ],
    ));
    assert_eq!(t["label"], "success", "{t}");
    assert_eq!(t["task"], "classification", "{t}");
    assert_eq!(t["samples"], 60);
    assert_eq!(summary_counts(&t["features"]), summary_counts(s));
    let n_train = t["n_train"].as_u64().expect("n_train");
    assert_eq!(t["held_out"]["n"].as_u64(), Some(60 - n_train), "{t}");
    assert_eq!(n_train, 45, "a quarter held out");
    let nodes = t["tree"]["nodes"].as_array().expect("nodes");
    assert_eq!(
        nodes[0]["n"], n_train,
        "the root holds the training samples"
    );
    let root: Vec<u64> = serde_json::from_value(nodes[0]["counts"].clone()).expect("counts");
    assert_eq!(root.iter().sum::<u64>(), n_train);
    // Leaves partition the root, class by class.
    let mut leaves = vec![0u64; root.len()];
    for n in nodes.iter().filter(|n| n["split"].is_null()) {
        let c: Vec<u64> = serde_json::from_value(n["counts"].clone()).expect("counts");
        assert!(n["depth"].as_u64().is_some_and(|d| d <= 2), "{n}");
        assert!(n["n"].as_u64().is_some_and(|k| k >= 5), "min leaf: {n}");
        for (l, x) in leaves.iter_mut().zip(c) {
            *l += x;
        }
    }
    assert_eq!(leaves, root);
    let acc = t["held_out"]["accuracy"].as_f64().expect("accuracy");
    assert!(
        (0.0..=1.0).contains(&acc) && (acc * 15.0 - (acc * 15.0).round()).abs() < 1e-9,
        "{acc}"
    );
    assert!(
        !t["statements"].as_array().expect("statements").is_empty(),
        "{t}"
    );
    let picture = std::fs::read_to_string(&svg).expect("svg written");
    assert!(
        picture.starts_with("<svg"),
        "{}",
        &picture[..picture.len().min(60)]
    );
}

#[test]
fn bench_trees_recovers_a_planted_rule() {
    let dir = tempfile::tempdir().expect("temp dir");
    let v = json(&alpaca(
        dir.path(),
        &[
            "bench",
            "trees",
            "--samples",
            "400",
            "--features",
            "60",
            "--binary-fraction",
            "0.5",
            "--noise",
            "0",
            "--max-depth",
            "6",
            "--seed",
            "3",
            "--threads",
            "1",
        ],
    ));
    assert_eq!(v["impl"], "alpaca", "{v}");
    assert_eq!(v["samples"], 400, "{v}");
    assert_eq!(v["features"], 60, "{v}");
    assert_eq!(
        (v["continuous"].as_u64(), v["binary"].as_u64()),
        (Some(30), Some(30)),
        "{v}"
    );
    assert_eq!(v["threads"], 1);
    assert!(
        v["depth"].as_u64().is_some_and(|d| (1..=6).contains(&d)),
        "{v}"
    );
    // Without label noise the planted rule is found again on the held-out quarter.
    let acc = v["held_out_accuracy"].as_f64().expect("accuracy");
    assert!(acc >= PLANTED_MIN_ACCURACY, "{v}");
}

/// Least held-out accuracy on the noiseless planted rule.
const PLANTED_MIN_ACCURACY: f64 = 0.95;
