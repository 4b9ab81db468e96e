//! `POST /api/v1/apps/{app}/assessments` (pre-mission GOA) and `GET …/{id}`:
//! a small real assessment with the shipped world models, its stored copy, the fan
//! chart link, and bad input named by field.

use rand::SeedableRng;
use serde_json::{Value, json};

use crate::helpers::spawn_app;

fn scenario(app: &str, seed: u64) -> Value {
    let a = alpaca::app::get(app).expect("registered");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let sc = a
        .sample_scenario(&mut rng, &a.default_range(), true)
        .expect("scenario");
    serde_json::to_value(sc).expect("json")
}

/// The label of a GOA score, from the table in the docs of `Label`: an independent
/// copy of the cut points, in the API's spelling.
fn label_of(score: f64) -> &'static str {
    if score < -0.6 {
        "very_bad"
    } else if score < -0.2 {
        "bad"
    } else if score <= 0.2 {
        "fair"
    } else if score <= 0.6 {
        "good"
    } else {
        "very_good"
    }
}

/// P(X ≤ k) for X ~ Binomial(n, p), by direct summation.
fn binomial_cdf(k: usize, n: usize, p: f64) -> f64 {
    let mut c = 1.0f64; // C(n, i)
    let mut sum = 0.0;
    for i in 0..=k {
        if i > 0 {
            c *= (n + 1 - i) as f64 / i as f64;
        }
        sum += c * p.powi(i as i32) * (1.0 - p).powi((n - i) as i32);
    }
    sum
}

/// The p in [0, 1] where the decreasing `f(p)` crosses `target` (bisection).
fn solve_decreasing(f: impl Fn(f64) -> f64, target: f64) -> f64 {
    let (mut lo, mut hi) = (0.0f64, 1.0f64);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if f(mid) > target { lo = mid } else { hi = mid }
    }
    0.5 * (lo + hi)
}

/// The Clopper–Pearson interval of k successes in n at `confidence`, from its
/// definition: the lower end solves P(X ≥ k) = α/2, the upper P(X ≤ k) = α/2.
fn clopper_pearson(k: usize, n: usize, confidence: f64) -> [f64; 2] {
    let a = (1.0 - confidence) / 2.0;
    let lo = if k == 0 {
        0.0
    } else {
        // P(X ≥ k) = 1 − P(X ≤ k−1) grows with p: solve its complement.
        solve_decreasing(|p| binomial_cdf(k - 1, n, p), 1.0 - a)
    };
    let hi = if k == n {
        1.0
    } else {
        solve_decreasing(|p| binomial_cdf(k, n, p), a)
    };
    [lo, hi]
}

#[test]
fn the_clopper_pearson_oracle_has_the_closed_forms_at_the_edges() {
    // k = 0: [0, 1 − (α/2)^(1/n)]; k = n: [(α/2)^(1/n), 1].
    let [lo, hi] = clopper_pearson(0, 4, 0.8);
    assert_eq!(lo, 0.0);
    assert!((hi - (1.0 - 0.1f64.powf(0.25))).abs() < 1e-12, "{hi}");
    let [lo, hi] = clopper_pearson(4, 4, 0.8);
    assert!((lo - 0.1f64.powf(0.25)).abs() < 1e-12, "{lo}");
    assert_eq!(hi, 1.0);
    // k = 1, n = 2: the lower end solves 1 − (1 − p)² = α/2.
    let [lo, _] = clopper_pearson(1, 2, 0.8);
    assert!((lo - (1.0 - 0.9f64.sqrt())).abs() < 1e-12, "{lo}");
}

#[tokio::test]
async fn pusher_assessment_has_goa_labels_statements_and_a_fan_chart() {
    let app = spawn_app().await;
    let body = json!({
        "scenario": scenario("pusher", 3),
        "outcomes": [
            {"metric": "success"},
            {"metric": "time_to_goal", "threshold": 8.0},
            {"metric": "hand_travel", "thresholds": [2.0, 4.0, 6.0], "threshold": 4.0}
        ],
        "samples": 12,
        "seed": 7
    });
    let r = app
        .client
        .post("/api/v1/apps/pusher/assessments", &body)
        .await
        .assert_status(201);
    let v = r.json();
    let id = v["id"].as_str().expect("id").to_string();
    let a = &v["assessment"];
    assert_eq!(a["n_samples"], 12, "{v}");
    let outs = a["outcomes"].as_array().expect("outcomes");
    assert_eq!(outs.len(), 3);
    for o in outs {
        let g = o["goa"]["score"].as_f64().expect("score");
        assert!((-1.0..=1.0).contains(&g), "{o}");
        let ci = o["goa_ci"].as_array().expect("ci");
        assert!(
            ci[0].as_f64().unwrap() <= g + 1e-9 && g <= ci[1].as_f64().unwrap() + 1e-9,
            "{o}"
        );
        assert_eq!(o["label"], label_of(g), "{o}");
        let p = o["p_acceptable"].as_f64().unwrap();
        let pci = o["p_acceptable_ci"].as_array().unwrap();
        assert!(
            pci[0].as_f64().unwrap() <= p && p <= pci[1].as_f64().unwrap(),
            "{o}"
        );
    }
    // Pass/fail outcome: GOA = 2·P(success) − 1.
    let p = outs[0]["p_acceptable"].as_f64().unwrap();
    assert!((outs[0]["goa"]["score"].as_f64().unwrap() - (2.0 * p - 1.0)).abs() < 1e-9);
    assert_eq!(outs[2]["bin_probabilities"].as_array().unwrap().len(), 4);
    let statements: Vec<&str> = v["statements"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(Value::as_str)
        .collect();
    assert!(
        statements
            .iter()
            .any(|s| s.contains("confident") && s.contains("n=12")),
        "{statements:?}"
    );
    assert!(
        statements.iter().any(|s| s.contains("90% CI")),
        "{statements:?}"
    );
    // The fan chart of the forecast behind the assessment.
    let link = v["fan_chart"].as_str().expect("fan chart link");
    assert!(link.starts_with("/api/v1/apps/pusher/forecasts/"), "{link}");
    let img = app.client.get(link).await.assert_status(200);
    assert!(
        img.text.starts_with("<svg"),
        "{}",
        &img.text[..img.text.len().min(80)]
    );
    // Stored: GET answers the same assessment.
    let got = app
        .client
        .get(&format!("/api/v1/apps/pusher/assessments/{id}"))
        .await
        .assert_status(200)
        .json();
    assert_eq!(got["assessment"], v["assessment"]);
    assert_eq!(got["id"], id.as_str());
    assert!(got["created_at"].is_string());
    // Deterministic for a seed.
    let again = app
        .client
        .post("/api/v1/apps/pusher/assessments", &body)
        .await
        .assert_status(201)
        .json();
    assert_eq!(again["assessment"], v["assessment"]);
    assert_ne!(again["id"], v["id"]);
    // Another application's path does not see it.
    app.client
        .get(&format!("/api/v1/apps/uav/assessments/{id}"))
        .await
        .assert_error(404, "not_found");
    app.client
        .get("/api/v1/apps/pusher/assessments/no-such-id")
        .await
        .assert_error(404, "not_found");
    app.stop().await;
}

#[tokio::test]
async fn uav_assessment_from_the_simulator_reference() {
    let app = spawn_app().await;
    let r = app
        .client
        .post(
            "/api/v1/apps/uav/assessments",
            &json!({
                "scenario": scenario("uav", 4),
                "outcomes": [{"metric": "success"}],
                "samples": 4,
                "forecaster": "simulator",
                "confidence": 0.8,
                "interval": "clopper_pearson"
            }),
        )
        .await
        .assert_status(201);
    let v = r.json();
    assert_eq!(v["forecaster"], "simulator");
    assert_eq!(v["assessment"]["confidence"], 0.8);
    assert_eq!(v["assessment"]["n_samples"], 4);
    assert!(v["fan_chart"].is_null());
    // The one pass/fail outcome: k of 4 simulated flights succeeded.
    let o = &v["assessment"]["outcomes"][0];
    assert_eq!(o["metric"], "success", "{o}");
    assert_eq!(o["n"], 4, "{o}");
    let p = o["p_acceptable"].as_f64().expect("p_acceptable");
    let k = (p * 4.0).round() as usize;
    assert_eq!(k as f64 / 4.0, p, "{o}");
    // Its interval is Clopper–Pearson's for k/4 at 80 %, and GOA's is 2·that − 1.
    let cp = clopper_pearson(k, 4, 0.8);
    let pci: Vec<f64> = serde_json::from_value(o["p_acceptable_ci"].clone()).expect("ci");
    let gci: Vec<f64> = serde_json::from_value(o["goa_ci"].clone()).expect("ci");
    for i in 0..2 {
        assert!((pci[i] - cp[i]).abs() < 1e-9, "k={k}: {pci:?} vs {cp:?}");
        assert!((gci[i] - (2.0 * cp[i] - 1.0)).abs() < 1e-9, "{gci:?}");
    }
    // GOA of a pass/fail outcome is 2p − 1; its label is that score's.
    let g = o["goa"]["score"].as_f64().expect("score");
    assert!((g - (2.0 * p - 1.0)).abs() < 1e-12, "{o}");
    assert_eq!(o["label"], label_of(g), "{o}");
    assert!(
        v["statements"][0].as_str().unwrap().contains("80% CI"),
        "{}",
        v["statements"]
    );
    app.stop().await;
}

#[tokio::test]
async fn bad_assessment_requests_name_the_field() {
    let app = spawn_app().await;
    let post = |body: Value| {
        let c = app.client.clone();
        async move { c.post("/api/v1/apps/pusher/assessments", &body).await }
    };
    let sc = scenario("pusher", 1);
    let cases: Vec<(Value, &str)> = vec![
        (
            json!({"scenario": sc, "outcomes": [{"metric": "hand_travel", "thresholds": [4.0, 2.0], "threshold": 2.0}]}),
            "outcomes[0].thresholds",
        ),
        (
            json!({"scenario": sc, "outcomes": [{"metric": "success"}, {"metric": "teleports"}]}),
            "outcomes[1].metric",
        ),
        (
            json!({"scenario": sc, "outcomes": [{"metric": "success", "threshold": 1.0}]}),
            "outcomes[0].thresholds",
        ),
        (
            json!({"scenario": sc, "outcomes": [{"metric": "time_to_goal"}]}),
            "outcomes[0].threshold",
        ),
        (json!({"scenario": sc, "outcomes": []}), "outcomes"),
        (
            json!({"scenario": sc, "outcomes": [{"metric": "success"}], "samples": 100000}),
            "samples",
        ),
        (
            json!({"scenario": sc, "outcomes": [{"metric": "success"}], "samples": 1}),
            "samples",
        ),
        (
            json!({"scenario": sc, "outcomes": [{"metric": "success"}], "forecaster": "simulator", "samples": 501}),
            "samples",
        ),
        (
            json!({"scenario": sc, "outcomes": [{"metric": "success"}], "confidence": 1.5}),
            "confidence",
        ),
        (
            json!({"scenario": scenario("uav", 1), "outcomes": [{"metric": "success"}]}),
            "scenario.app",
        ),
        (
            json!({"scenario": sc, "outcomes": [{"metric": "success"}], "policy": "psychic"}),
            "policy",
        ),
    ];
    for (body, field) in cases {
        let e = post(body.clone()).await.assert_error(422, "invalid_field");
        assert_eq!(e["details"]["field"], field, "{body} → {e}");
    }
    // A scenario parameter out of its range is named with its path.
    let mut bad = sc.clone();
    let key = bad["params"]
        .as_object()
        .and_then(|m| m.keys().next().cloned())
        .expect("a parameter");
    bad["params"][&key] = json!(1.0e9);
    let e = post(json!({"scenario": bad, "outcomes": [{"metric": "success"}]}))
        .await
        .assert_error(422, "invalid_field");
    assert!(
        e["details"]["field"]
            .as_str()
            .unwrap()
            .starts_with("scenario."),
        "{e}"
    );
    // Unknown request field, unknown application.
    let e = post(json!({"scenario": sc, "outcomes": [{"metric": "success"}], "sample": 3}))
        .await
        .assert_error(422, "invalid_field");
    assert_eq!(e["details"]["field"], "sample", "{e}");
    app.client
        .post(
            "/api/v1/apps/nope/assessments",
            &json!({"scenario": sc, "outcomes": [{"metric": "success"}]}),
        )
        .await
        .assert_error(404, "not_found");
    // Writes need a token.
    let r = app
        .client
        .without_token()
        .post(
            "/api/v1/apps/pusher/assessments",
            &json!({"scenario": sc, "outcomes": [{"metric": "success"}]}),
        )
        .await;
    assert_eq!(r.status, 401);
    app.stop().await;
}
