//! The UAV application over HTTP: episodes with operator expectations in the body,
//! the flight-path picture (top and side views), and bad scenarios / expectations
//! answered with the offending field.

use serde_json::{Value, json};

use crate::helpers::{TestApp, spawn_app};

const EPISODES: &str = "/api/v1/apps/uav/episodes";

/// A sampled UAV scenario (from the server itself, so it is valid).
async fn sampled_scenario(app: &TestApp, seed: u64) -> Value {
    app.client
        .post(
            EPISODES,
            &json!({"policy": "pilot", "episodes": 1, "seed": seed, "store": false}),
        )
        .await
        .assert_status(201)
        .json()["trajectories"][0]["scenario"]
        .clone()
}

/// A strong headwind on the way to the goals (both ahead), no buildings.
fn headwind(mut s: Value) -> Value {
    let p = &mut s["params"];
    for (k, v) in [
        ("start_alt", 60.0),
        ("start_yaw", 0.0),
        ("start_speed", 14.0),
        ("goal0_distance", 400.0),
        ("goal0_bearing", 0.0),
        ("goal0_alt", 60.0),
        ("goal1_distance", 400.0),
        ("goal1_bearing", 0.3),
        ("goal1_alt", 70.0),
        ("wind_speed", 8.0),
        ("wind_from", 0.0),
        ("wind_vertical", 0.0),
        ("gust_amplitude", 0.0),
        ("temperature", 20.0),
        ("payload", 0.3),
        ("battery_init", 1.0),
        ("n_buildings", 0.0),
    ] {
        p[k] = json!(v);
    }
    s
}

fn ground_speeds(t: &Value) -> Vec<f64> {
    t["states"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| {
            let v = |i: usize| s[i].as_f64().unwrap();
            (v(6) * v(6) + v(7) * v(7) + v(8) * v(8)).sqrt()
        })
        .collect()
}

#[tokio::test]
async fn uav_agent_honours_the_min_speed_expectation_in_the_body() {
    let app = spawn_app().await;
    let s = headwind(sampled_scenario(&app, 11).await);
    let free = app
        .client
        .post(EPISODES, &json!({"policy": "agent", "scenarios": [s]}))
        .await
        .assert_status(201)
        .json();
    let fast = app
        .client
        .post(
            EPISODES,
            &json!({"policy": "agent", "scenarios": [s],
                    "expectations": {"min_speed": 12.0, "weight": 1.0}}),
        )
        .await
        .assert_status(201)
        .json();
    assert_eq!(fast["ids"].as_array().unwrap().len(), 1);
    let (tf, tq) = (&free["trajectories"][0], &fast["trajectories"][0]);
    assert_eq!(tq["app"], "uav");
    assert_eq!(tq["scenario"], s);
    assert_eq!(tq["actions"][0].as_array().unwrap().len(), 4);
    assert_eq!(tq["states"][0].as_array().unwrap().len(), 18);
    // Against an 8 m/s headwind the free agent flies at ~6 m/s over the ground;
    // asked for 12 m/s it flies faster (mean over the flight after 2 s).
    let mean = |t: &Value| {
        let v = ground_speeds(t);
        let tail = &v[10.min(v.len() - 1)..];
        tail.iter().sum::<f64>() / tail.len() as f64
    };
    assert!(
        mean(tq) > mean(tf) + 1.0,
        "mean ground speed with min_speed 12: {} vs without: {}",
        mean(tq),
        mean(tf)
    );
    let m = |t: &Value| t["outcome"]["metrics"]["min_speed"].as_f64().unwrap();
    assert!(m(tq) > m(tf), "min_speed {} vs {}", m(tq), m(tf));
    // The stored copy is the answered one.
    let id = fast["ids"][0].as_str().unwrap();
    let stored = app
        .client
        .get(&format!("/api/v1/trajectories/{id}"))
        .await
        .assert_status(200)
        .json();
    assert_eq!(stored["states"], tq["states"]);
    app.stop().await;
}

#[tokio::test]
async fn uav_trajectory_image_has_top_and_side_views() {
    let app = spawn_app().await;
    let r = app
        .client
        .post(
            EPISODES,
            &json!({"policy": "pilot", "episodes": 1, "seed": 5, "condition": "calm"}),
        )
        .await
        .assert_status(201)
        .json();
    let id = r["ids"][0].as_str().unwrap();
    let svg = app
        .client
        .get(&format!("/api/v1/trajectories/{id}/image.svg"))
        .await
        .assert_status(200);
    assert!(
        svg.headers["content-type"]
            .to_str()
            .unwrap()
            .starts_with("image/svg+xml")
    );
    let text = &svg.text;
    assert!(text.starts_with("<svg"), "{text}");
    assert!(text.contains("top view") && text.contains("side view"));
    assert!(
        text.matches("<polyline").count() >= 2,
        "a path in each view"
    );
    assert!(text.contains("goal 0") && text.contains("goal 1"));
    app.stop().await;
}

#[tokio::test]
async fn uav_bad_input_is_refused_naming_the_field() {
    let app = spawn_app().await;
    let s = sampled_scenario(&app, 2).await;
    let post = |body: Value| {
        let client = app.client.clone();
        async move { client.post(EPISODES, &body).await }
    };
    // Out of range.
    let mut bad = s.clone();
    bad["params"]["wind_speed"] = json!(30.0);
    let e = post(json!({"policy": "pilot", "scenarios": [bad]}))
        .await
        .assert_error(422, "invalid_field");
    assert_eq!(
        e["details"]["field"], "scenarios[0].params.wind_speed",
        "{e}"
    );
    // Missing parameter.
    let mut bad = s.clone();
    bad["params"].as_object_mut().unwrap().remove("temperature");
    let e = post(json!({"policy": "pilot", "scenarios": [s, bad]}))
        .await
        .assert_error(422, "invalid_field");
    assert_eq!(
        e["details"]["field"], "scenarios[1].params.temperature",
        "{e}"
    );
    // Not a number (JSON has no NaN: `null`, and the bare token).
    let mut bad = s.clone();
    bad["params"]["payload"] = Value::Null;
    let e = post(json!({"policy": "pilot", "scenarios": [bad]}))
        .await
        .assert_error(422, "invalid_field");
    let field = e["details"]["field"].as_str().unwrap_or_default();
    assert!(field.ends_with("params.payload"), "{e}");
    let raw = serde_json::to_string(&json!({"policy": "pilot", "scenarios": [s]}))
        .unwrap()
        .replacen("\"payload\":", "\"payload\":NaN,\"x\":", 1);
    app.client
        .post_raw(EPISODES, "application/json", raw)
        .await
        .assert_error(400, "invalid_json");
    // Bad expectations.
    let e = post(json!({"policy": "agent", "scenarios": [s],
                        "expectations": {"min_speed": -3.0}}))
    .await
    .assert_error(422, "invalid_field");
    assert_eq!(e["details"]["field"], "expectations.min_speed", "{e}");
    let e = post(json!({"policy": "agent", "scenarios": [s],
                        "expectations": {"min_speed": "fast"}}))
    .await
    .assert_error(422, "invalid_field");
    assert!(
        e["details"]["field"]
            .as_str()
            .unwrap_or_default()
            .starts_with("expectations"),
        "{e}"
    );
    // A sampling range beyond the parameter's bounds, an unknown condition/policy.
    let e = post(json!({"policy": "pilot", "episodes": 1,
                        "range": {"params": {"payload": {"min": 0.0, "max": 9.0}}}}))
    .await
    .assert_error(422, "invalid_field");
    assert_eq!(e["details"]["field"], "range.payload", "{e}");
    let e = post(json!({"policy": "pilot", "condition": "hurricane"}))
        .await
        .assert_error(422, "invalid_field");
    assert_eq!(e["details"]["field"], "condition");
    assert!(
        e["message"].as_str().unwrap().contains("strong_headwind"),
        "{e}"
    );
    let e = post(json!({"policy": "autopilot"}))
        .await
        .assert_error(422, "invalid_field");
    assert_eq!(e["details"]["field"], "policy");
    app.stop().await;
}
