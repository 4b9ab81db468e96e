//! Conditions over HTTP: a job over stored Pusher trajectories → tree, statements,
//! SVG; bad requests answer 4xx naming the field.

use std::collections::BTreeMap;

use alpaca::app::{Outcome, ScenarioRange, Trajectory};
use rand::SeedableRng;
use serde_json::json;

use crate::helpers::spawn_app;

/// Valid Pusher scenarios with a planted outcome: success when the ball is small.
fn planted_trajectories(n: u64) -> Vec<Trajectory> {
    let app = alpaca::app::get("pusher").expect("pusher is registered");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    (0..n)
        .map(|_| {
            let scenario = app
                .sample_scenario(&mut rng, &ScenarioRange::default(), false)
                .expect("scenario");
            let r = scenario.params["ball_radius"];
            let success = r < 0.025;
            Trajectory {
                id: None,
                app: "pusher".into(),
                scenario,
                policy: "test".into(),
                states: vec![],
                tasks: vec![],
                actions: vec![],
                rewards: vec![],
                events: vec![],
                outcome: Outcome {
                    success,
                    steps: 10,
                    terminated: success,
                    truncated: !success,
                    reason: if success { "success" } else { "timeout" }.into(),
                    metrics: BTreeMap::from([(
                        "time_to_goal".to_string(),
                        if success { 2.0 } else { 10.0 },
                    )]),
                },
            }
        })
        .collect()
}

#[tokio::test]
async fn conditions_job_finds_the_planted_condition_and_draws_it() {
    let app = spawn_app().await;
    let ts = planted_trajectories(120);
    app.state
        .store
        .insert_trajectories(&ts, None)
        .await
        .expect("stored");
    let r = app
        .client
        .post(
            "/api/v1/apps/pusher/conditions",
            &json!({"label": "success", "max_depth": 2, "min_leaf": 5}),
        )
        .await
        .assert_status(202)
        .json();
    assert_eq!(r["trajectories"], 120);
    let id = r["id"].as_str().unwrap().to_string();
    let job = app.wait_job(&id).await;
    assert_eq!(job["status"], "succeeded", "{job}");
    let got = app
        .client
        .get(&format!("/api/v1/apps/pusher/conditions/{id}"))
        .await
        .assert_status(200)
        .json();
    let result = &got["result"];
    let root = &result["tree"]["nodes"][0]["split"];
    // `ball radius` (the scene observable) or its exact duplicate `Radius(ball edge)`.
    let root_name = root["name"].as_str().unwrap();
    assert!(
        root_name.contains("radius") || root_name.contains("Radius"),
        "{root}"
    );
    assert!(
        (root["threshold"].as_f64().unwrap() - 0.025).abs() < 0.003,
        "{root}"
    );
    assert!(
        result["held_out"]["accuracy"].as_f64().unwrap() >= 0.95,
        "{result}"
    );
    assert!(
        result["features"]["generated"].as_u64().unwrap() > 10_000,
        "{}",
        result["features"]
    );
    let texts: Vec<&str> = result["statements"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["text"].as_str().unwrap())
        .collect();
    assert!(
        texts
            .iter()
            .any(|t| t.starts_with("If ") && t.contains("then success 100%")),
        "{texts:?}"
    );
    let svg = app
        .client
        .get(&format!("/api/v1/apps/pusher/conditions/{id}/image.svg"))
        .await
        .assert_status(200);
    assert!(svg.text.starts_with("<svg"), "{}", svg.text);
    app.client
        .get("/api/v1/apps/pusher/conditions/nope")
        .await
        .assert_error(404, "not_found");
    app.stop().await;
}

#[tokio::test]
async fn bad_conditions_requests_name_the_field() {
    let app = spawn_app().await;
    let empty = app
        .client
        .post(
            "/api/v1/apps/pusher/conditions",
            &json!({"label": "success"}),
        )
        .await
        .assert_error(422, "invalid_field");
    assert_eq!(empty["details"]["field"], "episodes", "{empty}");
    app.state
        .store
        .insert_trajectories(&planted_trajectories(30), None)
        .await
        .expect("stored");
    for (body, field) in [
        (json!({"label": "success", "max_depth": 0}), "max_depth"),
        (json!({"label": "no_such_label"}), "label"),
        (json!({"label": "success", "min_leaf": 50}), "min_leaf"),
        (
            json!({"label": "success", "criterion": "chaos"}),
            "criterion",
        ),
        (
            json!({"label": "success", "hidden_features": 0}),
            "hidden_features",
        ),
        // The planted trajectories carry no states: nothing to learn hidden features from.
        (
            json!({"label": "success", "hidden_features": 2}),
            "hidden_features",
        ),
        (
            json!({"label": "success", "hide": ["no_such_param"]}),
            "hide",
        ),
    ] {
        let e = app
            .client
            .post("/api/v1/apps/pusher/conditions", &body)
            .await
            .assert_error(422, "invalid_field");
        assert_eq!(e["details"]["field"], field, "{body} → {e}");
    }
    app.client
        .post("/api/v1/apps/nope/conditions", &json!({"label": "success"}))
        .await
        .assert_error(404, "not_found");
    app.stop().await;
}
