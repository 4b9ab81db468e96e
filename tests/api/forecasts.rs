//! `POST /api/v1/apps/{app}/forecasts` and the fan chart: validation naming the
//! field, and a small real forecast with the shipped Pusher world model.

use rand::SeedableRng;
use serde_json::{Value, json};

use crate::helpers::spawn_app;

fn pusher_scenario() -> Value {
    let app = alpaca::app::get("pusher").expect("pusher registered");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let sc = app
        .sample_scenario(&mut rng, &app.default_range(), true)
        .expect("scenario");
    serde_json::to_value(sc).expect("json")
}

#[tokio::test]
async fn forecast_validation_names_the_field() {
    let app = spawn_app().await;
    app.client
        .post(
            "/api/v1/apps/no-such-app/forecasts",
            &json!({"scenario": pusher_scenario()}),
        )
        .await
        .assert_error(404, "not_found");
    let e = app
        .client
        .post(
            "/api/v1/apps/pusher/forecasts",
            &json!({"scenario": pusher_scenario(), "samples": 0}),
        )
        .await
        .assert_error(422, "invalid_field");
    assert_eq!(e["details"]["field"], "samples");
    let e = app
        .client
        .post(
            "/api/v1/apps/pusher/forecasts",
            &json!({"scenario": pusher_scenario(), "samples": 10_000_000}),
        )
        .await
        .assert_error(422, "invalid_field");
    assert_eq!(e["details"]["field"], "samples");
    let e = app
        .client
        .post(
            "/api/v1/apps/pusher/forecasts",
            &json!({"scenario": pusher_scenario(), "thresholds": ["time_to_goal<=x"]}),
        )
        .await
        .assert_error(422, "invalid_field");
    assert_eq!(e["details"]["field"], "thresholds[0]");
    let e = app
        .client
        .post(
            "/api/v1/apps/pusher/forecasts",
            &json!({"scenario": pusher_scenario(), "horizon": 0, "policy": "random"}),
        )
        .await
        .assert_error(422, "invalid_field");
    assert_eq!(e["details"]["field"], "horizon");
    let e = app
        .client
        .post(
            "/api/v1/apps/pusher/forecasts",
            &json!({"scenario": pusher_scenario(), "horizon": 1_000_000, "policy": "random"}),
        )
        .await
        .assert_error(422, "invalid_field");
    assert_eq!(e["details"]["field"], "horizon");
    let mut wrong_dim = pusher_scenario();
    wrong_dim["params"]
        .as_object_mut()
        .expect("params object")
        .remove("ball_radius");
    let e = app
        .client
        .post(
            "/api/v1/apps/pusher/forecasts",
            &json!({"scenario": wrong_dim, "policy": "random"}),
        )
        .await
        .assert_error(422, "invalid_field");
    assert!(
        e["details"]["field"]
            .as_str()
            .is_some_and(|f| f.starts_with("scenario")),
        "{e}"
    );
    let e = app
        .client
        .post(
            "/api/v1/apps/pusher/forecasts",
            &json!({"scenario": pusher_scenario(), "policy": "random",
                    "history": {"states": [[0.0, 1.0]], "actions": []}}),
        )
        .await
        .assert_error(422, "invalid_field");
    assert_eq!(e["details"]["field"], "history.states[0]");
    app.stop().await;
}

#[tokio::test]
async fn forecast_returns_probabilities_summary_and_a_fan_chart() {
    let app = spawn_app().await;
    let scenario = pusher_scenario();
    let r = app
        .client
        .post(
            "/api/v1/apps/pusher/forecasts",
            &json!({"scenario": scenario, "samples": 10, "horizon": 6, "seed": 1,
                    "policy": "random", "trajectories": true}),
        )
        .await
        .assert_status(201)
        .json();
    // Re-evaluate the returned trajectories with the application itself: the
    // outcomes and `p_success` are those of these samples.
    let pusher = alpaca::app::get("pusher").expect("pusher registered");
    let sc: alpaca::traj::Scenario = serde_json::from_value(scenario.clone()).expect("scenario");
    let task = pusher.initial_observation(&sc).expect("observation").task;
    let states: Vec<Vec<Vec<f32>>> =
        serde_json::from_value(r["trajectories"]["states"].clone()).expect("states");
    let outcomes: Vec<alpaca::traj::Outcome> =
        serde_json::from_value(r["trajectories"]["outcomes"].clone()).expect("outcomes");
    assert_eq!(outcomes.len(), 10);
    let mut distances = Vec::new();
    let mut successes = 0;
    for (smp, returned) in states.iter().zip(&outcomes) {
        assert_eq!(smp.len(), 7, "horizon 6 + the start state");
        let o = pusher.evaluate(&sc, smp, &vec![task.clone(); smp.len()]);
        assert_eq!(&o, returned);
        successes += usize::from(o.success);
        distances.push(o.metrics["final_distance"]);
    }
    let p = r["p_success"].as_f64().expect("p_success");
    assert_eq!(p, successes as f64 / 10.0, "{}", r["p_success"]);
    // A threshold's probability is the share of these samples meeting it: the same
    // request (same seed, same samples) asking for the median final distance.
    distances.sort_by(f64::total_cmp);
    let cut = distances[4];
    let meeting = distances.iter().filter(|&&d| d <= cut).count();
    let threshold = format!("final_distance<={cut}");
    let again = app
        .client
        .post(
            "/api/v1/apps/pusher/forecasts",
            &json!({"scenario": scenario, "samples": 10, "horizon": 6, "seed": 1,
                    "policy": "random", "trajectories": true, "thresholds": [threshold]}),
        )
        .await
        .assert_status(201)
        .json();
    assert_eq!(again["trajectories"]["states"], r["trajectories"]["states"]);
    let key = format!("final_distance<={cut}");
    assert_eq!(
        again["probabilities"][&key].as_f64(),
        Some(meeting as f64 / 10.0),
        "{}",
        again["probabilities"]
    );
    let id = r["id"].as_str().expect("id").to_string();
    let img = app
        .client
        .get(&format!(
            "/api/v1/apps/pusher/forecasts/{id}/image.svg?dims=0,1,2"
        ))
        .await
        .assert_status(200);
    assert!(img.text.starts_with("<svg"), "{}", img.text);
    let e = app
        .client
        .get(&format!(
            "/api/v1/apps/pusher/forecasts/{id}/image.svg?dims=99"
        ))
        .await
        .assert_error(422, "invalid_field");
    assert_eq!(e["details"]["field"], "dims");
    app.client
        .get("/api/v1/apps/pusher/forecasts/nope/image.svg")
        .await
        .assert_error(404, "not_found");
    app.stop().await;
}
