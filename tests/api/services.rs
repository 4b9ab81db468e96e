//! The service layer seen from outside: the forecast, assessment and live endpoints
//! all load their world model from the directory the settings name (`models.dir`),
//! and a graceful shutdown ends a running live session with its `end` event
//! (reason `shutdown`) and stores what the session had.

use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use alpaca::store::{RecordFilter, RecordKind};
use rand::SeedableRng;
use serde_json::{Value, json};

use crate::helpers::{TestApp, spawn_app_in, spawn_app_with};

fn scenario(seed: u64) -> alpaca::app::Scenario {
    let a = alpaca::app::get("pusher").expect("registered");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    a.sample_scenario(&mut rng, &a.default_range(), true)
        .expect("scenario")
}

/// A models directory holding a copy of the shipped stochastic Pusher world model
/// whose metadata carries the version `version`.
fn models_copy(dir: &Path, version: &str) {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/pusher");
    let dst = dir.join("pusher");
    std::fs::create_dir_all(&dst).unwrap();
    std::fs::copy(
        src.join("pwm-stochastic.safetensors"),
        dst.join("pwm-stochastic.safetensors"),
    )
    .unwrap();
    let mut meta: Value =
        serde_json::from_str(&std::fs::read_to_string(src.join("pwm-stochastic.json")).unwrap())
            .unwrap();
    meta["version"] = json!(version);
    std::fs::write(dst.join("pwm-stochastic.json"), meta.to_string()).unwrap();
}

async fn forecast(app: &TestApp) -> crate::helpers::Resp {
    app.client
        .post(
            "/api/v1/apps/pusher/forecasts",
            &json!({"scenario": scenario(3), "samples": 4, "horizon": 5}),
        )
        .await
}

async fn assessment(app: &TestApp) -> crate::helpers::Resp {
    app.client
        .post(
            "/api/v1/apps/pusher/assessments",
            &json!({"scenario": scenario(3), "outcomes": [{"metric": "success"}], "samples": 4}),
        )
        .await
}

async fn live(app: &TestApp, speed: f64) -> crate::helpers::Resp {
    app.client
        .post(
            "/api/v1/apps/pusher/live",
            &json!({"scenario": scenario(5), "speed": speed, "wait_for_subscriber_secs": 0,
                    "monitor": {"samples": 4}}),
        )
        .await
}

#[tokio::test]
async fn forecasts_assessments_and_live_sessions_load_models_from_the_settings_directory() {
    // An empty models directory: every model user answers 503, none falls back to
    // the repository's models/.
    let empty = tempfile::tempdir().unwrap();
    let dir = empty.path().to_path_buf();
    let app = spawn_app_with(|s| s.models.dir = dir).await;
    forecast(&app).await.assert_error(503, "unavailable");
    assessment(&app).await.assert_error(503, "unavailable");
    live(&app, 0.0).await.assert_error(503, "unavailable");
    app.stop().await;

    // A directory with a marked copy of the model: all three serve that copy.
    let marked = tempfile::tempdir().unwrap();
    models_copy(marked.path(), "settings-dir-copy");
    let dir = marked.path().to_path_buf();
    let app = spawn_app_with(|s| s.models.dir = dir).await;
    let f = forecast(&app).await.assert_status(201).json();
    assert_eq!(f["model_version"], "settings-dir-copy", "{f}");
    let a = assessment(&app).await.assert_status(201).json();
    assert_eq!(a["model"]["version"], "settings-dir-copy", "{a}");
    let l = live(&app, 0.0).await.assert_status(201).json();
    assert_eq!(l["assessment"]["n_samples"], 4, "{l}");
    app.stop().await;
}

#[tokio::test]
async fn shutdown_ends_a_running_live_session_with_its_end_event_and_stores_it() {
    let dir = Arc::new(tempfile::tempdir().unwrap());
    let app = spawn_app_in(&dir, |_| {}).await;
    // Real-time pace: the 10-s episode is still running when the shutdown starts.
    let r = live(&app, 1.0).await.assert_status(201).json();
    let id = r["id"].as_str().unwrap().to_string();
    let mut rx = app.state.hub.subscribe(&format!("live/{id}"));
    // Let it play a few steps.
    let mut steps = 0;
    while steps < 3 {
        let ev = tokio::time::timeout(Duration::from_secs(20), rx.recv())
            .await
            .expect("events while running")
            .expect("topic open");
        if ev.kind == "observation" {
            steps += 1;
        }
    }
    app.stop().await;
    let end = loop {
        let ev = tokio::time::timeout(Duration::from_secs(20), rx.recv())
            .await
            .expect("an end event after shutdown")
            .expect("topic open");
        if ev.kind == "end" {
            let v: Value = serde_json::from_slice(&ev.text).unwrap();
            break v["data"].clone();
        }
    };
    assert_eq!(end["reason"], "shutdown", "{end}");
    let t_end = end["t"].as_u64().unwrap();
    assert!(
        (3..200).contains(&t_end),
        "ended early, at t = {t_end}: {end}"
    );
    let traj_id = end["trajectory_id"]
        .as_str()
        .expect("trajectory stored")
        .to_string();

    // What the session had is in the database after a restart.
    let app = spawn_app_in(&dir, |_| {}).await;
    let records = app
        .state
        .store
        .list_records(
            RecordKind::Assessment,
            &RecordFilter {
                app: Some("pusher"),
                ..RecordFilter::default()
            },
            10,
        )
        .await
        .unwrap();
    let rec = records
        .iter()
        .find(|r| r.data["session"] == id.as_str())
        .expect("the session's summary is stored");
    assert_eq!(rec.data["end"]["reason"], "shutdown");
    assert_eq!(rec.data["end"]["trajectory_id"], traj_id.as_str());
    let traj = app.state.store.get_trajectory(&traj_id).await.unwrap();
    assert_eq!(
        traj.states.len() as u64,
        t_end + 1,
        "every observed step is kept"
    );
    app.stop().await;
}

#[tokio::test]
async fn episodes_check_expectations_like_the_cli() {
    // The CLI and the route share `Expectations::validate`: a negative weight or
    // speed is refused naming the field, before anything runs.
    let app = spawn_app_with(|_| {}).await;
    for (expectations, field) in [
        (json!({"weight": -1.0}), "expectations.weight"),
        (json!({"min_speed": -2.0}), "expectations.min_speed"),
    ] {
        let e = app
            .client
            .post(
                "/api/v1/apps/uav/episodes",
                &json!({"episodes": 1, "expectations": expectations}),
            )
            .await
            .assert_error(422, "invalid_field");
        assert_eq!(e["details"]["field"], field, "{e}");
    }
    let cli = alpaca::app::cli::parse_expectations(Some(r#"{"weight": -1}"#), None).unwrap_err();
    assert!(cli.to_string().contains("expectations.weight"), "{cli}");
    app.stop().await;
}
