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
    let r = app
        .client
        .post(
            "/api/v1/apps/pusher/forecasts",
            &json!({"scenario": pusher_scenario(), "samples": 10, "horizon": 6, "seed": 1,
                    "policy": "random", "trajectories": true}),
        )
        .await
        .assert_status(201)
        .json();
    let p = r["p_success"].as_f64().expect("p_success");
    assert!((0.0..=1.0).contains(&p));
    assert_eq!(r["summary"]["mean"].as_array().map(Vec::len), Some(7));
    assert_eq!(
        r["trajectories"]["states"].as_array().map(Vec::len),
        Some(10)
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
