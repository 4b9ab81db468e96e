//! Live monitoring (`POST /api/v1/apps/{app}/live`, stream topic `live/{id}`):
//! a websocket client follows a simulated episode to its end; an external session
//! is surprised by an injected disturbance and stays quiet on an undisturbed replay;
//! bad observations are refused with the field named and the session survives.

use rand::SeedableRng;
use serde_json::{Value, json};

use crate::helpers::{TestApp, WsClient, spawn_app};

fn scenario(app: &str, seed: u64, stochastic: bool) -> alpaca::app::Scenario {
    let a = alpaca::app::get(app).expect("registered");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    a.sample_scenario(&mut rng, &a.default_range(), stochastic)
        .expect("scenario")
}

/// Events of a topic until (and including) `end`.
async fn follow(ws: &mut WsClient, topic: &str) -> Vec<Value> {
    let mut events = Vec::new();
    loop {
        let v = ws.next().await;
        if v["op"] == "lagged" {
            panic!("lagged: {v}");
        }
        if v["op"] != "event" || v["topic"] != topic {
            continue;
        }
        let end = v["kind"] == "end";
        events.push(v);
        if end {
            return events;
        }
    }
}

async fn subscribe(app: &TestApp, topic: &str) -> WsClient {
    let mut ws = app.ws().await;
    ws.send(json!({"op": "subscribe", "topic": topic, "id": 1}))
        .await;
    let st = ws.next_op("status").await;
    assert_eq!(st["message"], "subscribed", "{st}");
    ws
}

#[tokio::test]
async fn websocket_client_follows_a_simulated_episode_to_its_end() {
    let app = spawn_app().await;
    let r = app
        .client
        .post(
            "/api/v1/apps/pusher/live",
            &json!({
                "scenario": scenario("pusher", 11, false),
                "speed": 0,
                "wait_for_subscriber_secs": 10,
                "outcomes": [{"metric": "success"}, {"metric": "hand_travel", "threshold": 4.0}],
                "monitor": {"samples": 8, "trigger": {"kind": "surprise", "delta": 0.05}}
            }),
        )
        .await
        .assert_status(201);
    let v = r.json();
    let id = v["id"].as_str().unwrap().to_string();
    let topic = format!("live/{id}");
    assert_eq!(v["topic"], topic.as_str());
    assert_eq!(v["assessment"]["n_samples"], 8, "{v}");
    let mut ws = subscribe(&app, &topic).await;
    let events = follow(&mut ws, &topic).await;
    let kinds: Vec<&str> = events.iter().filter_map(|e| e["kind"].as_str()).collect();
    // The pre-mission assessment opens the stream.
    assert_eq!(kinds[0], "assessment", "{kinds:?}");
    assert_eq!(events[0]["data"]["t"], 0);
    assert_eq!(events[0]["data"]["outcomes"].as_array().unwrap().len(), 2);
    assert!(events[0]["data"]["outcomes"][0]["label"].is_string());
    // Strategy outcomes of the forecast samples (report §4.7.1), labelled by the
    // shipped strategy model: per category the shares of its strategies sum to one.
    let so = &events[0]["data"]["strategy_outcomes"];
    assert_eq!(so["samples"], 8, "{so}");
    let cats = so["categories"].as_array().expect("strategy outcomes");
    assert!(!cats.is_empty(), "{so}");
    for c in cats {
        let total: f64 = c["strategies"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| s["p"].as_f64().unwrap())
            .sum();
        assert!((total - 1.0).abs() < 1e-9, "{c}");
        assert!(
            c["strategies"][0]["statement"]
                .as_str()
                .unwrap()
                .contains("confident")
        );
    }
    // Every re-assessment carries its own.
    for e in events.iter().filter(|e| e["kind"] == "assessment").skip(1) {
        assert!(
            e["data"]["strategy_outcomes"]["categories"].is_array(),
            "{e}"
        );
    }
    // Every step is observed, in order, each with its Surprise Index.
    let obs_t: Vec<u64> = events
        .iter()
        .filter(|e| e["kind"] == "observation")
        .map(|e| e["data"]["t"].as_u64().unwrap())
        .collect();
    assert!(!obs_t.is_empty());
    assert_eq!(obs_t, (1..=obs_t.len() as u64).collect::<Vec<_>>());
    let si: Vec<&Value> = events.iter().filter(|e| e["kind"] == "si").collect();
    assert_eq!(si.len(), obs_t.len());
    for e in &si {
        let x = e["data"]["si"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&x), "{e}");
    }
    // Every trigger is followed by its re-assessment.
    let triggers = kinds.iter().filter(|k| **k == "trigger").count();
    let assessments = kinds.iter().filter(|k| **k == "assessment").count();
    assert_eq!(assessments, triggers + 1, "{kinds:?}");
    // The end carries the actual outcome, checked against the thresholds.
    let end = &events.last().unwrap()["data"];
    assert_eq!(end["reason"], "episode ended", "{end}");
    assert_eq!(end["t"].as_u64().unwrap(), *obs_t.last().unwrap());
    let success = end["outcome"]["success"].as_bool().unwrap();
    assert_eq!(end["actual"][0]["metric"], "success");
    assert_eq!(end["actual"][0]["acceptable"], success, "{end}");
    assert_eq!(end["actual"][1]["metric"], "hand_travel");
    assert_eq!(end["assessments"].as_u64().unwrap(), assessments as u64);
    // The episode was stored; the status says it ended.
    let tid = end["trajectory_id"].as_str().expect("stored trajectory");
    let t = app
        .client
        .get(&format!("/api/v1/trajectories/{tid}"))
        .await
        .assert_status(200)
        .json();
    assert_eq!(t["states"].as_array().unwrap().len(), obs_t.len() + 1);
    let st = app
        .client
        .get(&format!("/api/v1/apps/pusher/live/{id}"))
        .await
        .assert_status(200)
        .json();
    assert_eq!(st["status"], "ended", "{st}");
    assert_eq!(st["observations"].as_u64().unwrap(), obs_t.len() as u64);
    // The status tells the resolved settings, δ included (the dashboard draws it).
    assert_eq!(st["monitor"]["trigger"]["delta"], 0.05, "{st}");
    assert_eq!(st["monitor"]["samples"], 8, "{st}");
    // Ended: stopping again or feeding it is a conflict.
    app.client
        .post_empty(&format!("/api/v1/apps/pusher/live/{id}/stop"))
        .await
        .assert_error(409, "conflict");
    app.stop().await;
}

/// A recorded Pusher episode to replay.
fn recorded() -> (alpaca::app::Scenario, alpaca::app::Trajectory) {
    let app = alpaca::app::get("pusher").unwrap();
    let sc = scenario("pusher", 21, false);
    let t = alpaca::app::run_episode(
        app.as_ref(),
        &alpaca::app::EpisodeRequest {
            scenario: sc.clone(),
            policy: "agent".into(),
            expectations: Default::default(),
        },
    )
    .expect("episode");
    (sc, t)
}

/// σ floors of `frac` × each Pusher state dimension's nominal range.
fn floors(frac: f64) -> Vec<f64> {
    let app = alpaca::app::get("pusher").unwrap();
    app.spec()
        .state
        .iter()
        .map(|d| frac * f64::from(d.high - d.low))
        .collect()
}

async fn external(app: &TestApp, sc: &alpaca::app::Scenario) -> String {
    // A tolerance of 10% of each dimension's range and δ = 0.01: the shipped Pusher
    // world model's own error over a few steps is several % of the range.
    let r = app
        .client
        .post(
            "/api/v1/apps/pusher/live",
            &json!({
                "scenario": sc, "mode": "external",
                "monitor": {"samples": 12, "trigger": {"kind": "surprise", "delta": 0.01},
                            "surprise": {"sigma_floor": floors(0.1)}}
            }),
        )
        .await
        .assert_status(201);
    r.json()["id"].as_str().unwrap().to_string()
}

fn step(t: &alpaca::app::Trajectory, k: usize) -> Value {
    json!({"t": k, "state": t.states[k], "task": t.tasks[k], "action": t.actions[k - 1]})
}

#[tokio::test]
async fn external_session_is_surprised_by_a_disturbance_and_quiet_on_a_replay() {
    let app = spawn_app().await;
    let (sc, traj) = recorded();
    let steps = 12.min(traj.actions.len());
    assert!(steps >= 12, "episode too short: {}", traj.actions.len());
    // Undisturbed replay over HTTP: no trigger.
    let quiet = external(&app, &sc).await;
    let mut sis = Vec::new();
    for k in 1..=steps {
        let r = app
            .client
            .post(
                &format!("/api/v1/apps/pusher/live/{quiet}/observations"),
                &step(&traj, k),
            )
            .await
            .assert_status(200)
            .json();
        assert_eq!(r["t"], k);
        sis.push((
            r["surprise"]["si"].as_f64().unwrap(),
            r["triggered"].as_bool().unwrap(),
        ));
    }
    let fired = sis.iter().filter(|(_, f)| *f).count();
    assert_eq!(fired, 0, "triggers on an undisturbed replay: {sis:?}");
    // The same replay with the ball knocked sideways at step 8 by five σ floors
    // (half its nominal x range), over the websocket.
    let pushed = external(&app, &sc).await;
    let topic = format!("live/{pushed}");
    let mut ws = subscribe(&app, &topic).await;
    let k_push = 8;
    for k in 1..=steps {
        let mut s = step(&traj, k);
        if k >= k_push {
            let x = s["state"][4].as_f64().unwrap();
            s["state"][4] = json!(x + 5.0 * floors(0.1)[4]);
        }
        ws.send(json!({"op": "publish", "topic": topic, "data": s, "id": k}))
            .await;
        let ack = ws.next_op("status").await;
        assert_eq!(ack["message"], "accepted", "{ack}");
        assert_eq!(ack["id"], k);
    }
    app.client
        .post_empty(&format!("/api/v1/apps/pusher/live/{pushed}/stop"))
        .await
        .assert_status(202);
    let events = follow(&mut ws, &topic).await;
    let triggers: Vec<&Value> = events.iter().filter(|e| e["kind"] == "trigger").collect();
    assert!(!triggers.is_empty(), "no trigger after the disturbance");
    assert_eq!(triggers[0]["data"]["t"], k_push, "{}", triggers[0]);
    assert_eq!(triggers[0]["data"]["dim_name"], "ball_x", "{}", triggers[0]);
    let si_at_push = events
        .iter()
        .find(|e| e["kind"] == "si" && e["data"]["t"] == k_push)
        .unwrap();
    assert!(
        si_at_push["data"]["si"].as_f64().unwrap() < 0.01,
        "{si_at_push}"
    );
    // Re-assessed right after the trigger.
    let pos = events.iter().position(|e| e["kind"] == "trigger").unwrap();
    assert_eq!(events[pos + 1]["kind"], "assessment");
    assert_eq!(events[pos + 1]["data"]["t"], k_push);
    let end = &events.last().unwrap()["data"];
    assert_eq!(end["reason"], "stopped");
    assert_eq!(end["t"], steps);
    assert_eq!(end["actual"][0]["metric"], "success");
    app.client
        .post_empty(&format!("/api/v1/apps/pusher/live/{quiet}/stop"))
        .await
        .assert_status(202);
    app.stop().await;
}

#[tokio::test]
async fn bad_observations_are_refused_and_the_session_survives() {
    let app = spawn_app().await;
    let (sc, traj) = recorded();
    let id = external(&app, &sc).await;
    let path = format!("/api/v1/apps/pusher/live/{id}/observations");
    let mut short = step(&traj, 1);
    short["state"] = json!([0.0, 1.0]);
    let e = app
        .client
        .post(&path, &short)
        .await
        .assert_error(422, "invalid_field");
    assert_eq!(e["details"]["field"], "state", "{e}");
    assert!(e["message"].as_str().unwrap().contains("dimension"), "{e}");
    let e = app
        .client
        .post(&path, &step(&traj, 2))
        .await
        .assert_error(422, "invalid_field");
    assert_eq!(e["details"]["field"], "t", "{e}");
    assert!(e["message"].as_str().unwrap().contains("time order"), "{e}");
    let mut huge = step(&traj, 1);
    huge["state"][3] = json!(1e300);
    let e = app
        .client
        .post(&path, &huge)
        .await
        .assert_error(422, "invalid_field");
    assert_eq!(e["details"]["field"], "state[3]", "{e}");
    let mut no_action = step(&traj, 1);
    no_action.as_object_mut().unwrap().remove("action");
    let e = app
        .client
        .post(&path, &no_action)
        .await
        .assert_error(422, "invalid_field");
    assert_eq!(e["details"]["field"], "action", "{e}");
    // Still alive: the right observation is accepted.
    let r = app
        .client
        .post(&path, &step(&traj, 1))
        .await
        .assert_status(200)
        .json();
    assert_eq!(r["t"], 1);
    // Over the websocket: the same refusals, then acceptance.
    let topic = format!("live/{id}");
    let mut ws = subscribe(&app, &topic).await;
    ws.send(json!({"op": "publish", "topic": topic, "data": step(&traj, 3), "id": "a"}))
        .await;
    let err = ws.next_op("error").await;
    assert_eq!(err["code"], "bad_observation", "{err}");
    assert_eq!(err["id"], "a");
    assert!(
        err["message"].as_str().unwrap().contains("time order"),
        "{err}"
    );
    ws.send(json!({"op": "publish", "topic": topic, "data": {"t": 2, "state": "x"}, "id": "b"}))
        .await;
    let err = ws.next_op("error").await;
    assert_eq!(err["code"], "bad_observation", "{err}");
    ws.send(json!({"op": "publish", "topic": "live/nope", "data": step(&traj, 2)}))
        .await;
    let err = ws.next_op("error").await;
    assert_eq!(err["code"], "not_found", "{err}");
    ws.send(json!({"op": "publish", "topic": "jobs/x", "data": {}}))
        .await;
    let err = ws.next_op("error").await;
    assert_eq!(err["code"], "not_publishable", "{err}");
    ws.send(json!({"op": "publish", "topic": topic, "data": step(&traj, 2), "id": "c"}))
        .await;
    let ok = ws.next_op("status").await;
    assert_eq!(ok["message"], "accepted", "{ok}");
    // The stream reports the accepted step.
    loop {
        let v = ws.next_op("event").await;
        if v["kind"] == "si" && v["data"]["t"] == 2 {
            break;
        }
    }
    let st = app
        .client
        .get(&format!("/api/v1/apps/pusher/live/{id}"))
        .await
        .assert_status(200)
        .json();
    assert_eq!(st["status"], "running", "{st}");
    assert_eq!(st["t"], 2, "{st}");
    // Stop it; afterwards observations are a conflict.
    app.client
        .post_empty(&format!("/api/v1/apps/pusher/live/{id}/stop"))
        .await
        .assert_status(202);
    let events = follow(&mut ws, &topic).await;
    assert_eq!(events.last().unwrap()["data"]["reason"], "stopped");
    app.client
        .post(&path, &step(&traj, 3))
        .await
        .assert_error(409, "conflict");
    app.stop().await;
}

#[tokio::test]
async fn bad_live_requests_name_the_field() {
    let app = spawn_app().await;
    let sc = serde_json::to_value(scenario("pusher", 1, false)).unwrap();
    let cases: Vec<(Value, &str)> = vec![
        (
            json!({"scenario": sc, "monitor": {"trigger": {"kind": "surprise", "delta": 1.5}}}),
            "monitor.trigger.delta",
        ),
        (
            json!({"scenario": sc, "monitor": {"samples": 1}}),
            "monitor.samples",
        ),
        (
            json!({"scenario": sc, "monitor": {"samples": 5000}}),
            "monitor.samples",
        ),
        (
            json!({"scenario": sc, "outcomes": [{"metric": "warp_speed"}]}),
            "outcomes[0].metric",
        ),
        (
            json!({"scenario": sc, "outcomes": [{"metric": "hand_travel", "thresholds": [3.0, 1.0], "threshold": 1.0}]}),
            "outcomes[0].thresholds",
        ),
        (json!({"scenario": sc, "speed": -1}), "speed"),
        (json!({"scenario": sc, "max_steps": 0}), "max_steps"),
        (json!({"scenario": sc, "policy": "psychic"}), "policy"),
        (
            json!({"scenario": serde_json::to_value(scenario("uav", 1, false)).unwrap()}),
            "scenario.app",
        ),
        (
            json!({"scenario": sc, "mode": "external", "initial_state": [1.0]}),
            "initial_state",
        ),
    ];
    for (body, field) in cases {
        let e = app
            .client
            .post("/api/v1/apps/pusher/live", &body)
            .await
            .assert_error(422, "invalid_field");
        assert_eq!(e["details"]["field"], field, "{body} → {e}");
    }
    app.client
        .get("/api/v1/apps/pusher/live/nope")
        .await
        .assert_error(404, "not_found");
    // A simulated session takes no observations; stop ends it.
    let r = app
        .client
        .post(
            "/api/v1/apps/pusher/live",
            &json!({"scenario": sc, "speed": 1, "wait_for_subscriber_secs": 0, "monitor": {"samples": 4}}),
        )
        .await
        .assert_status(201)
        .json();
    let id = r["id"].as_str().unwrap();
    app.client
        .post(
            &format!("/api/v1/apps/pusher/live/{id}/observations"),
            &json!({"t": 1, "state": [0.0]}),
        )
        .await
        .assert_error(409, "conflict");
    app.client
        .post_empty(&format!("/api/v1/apps/pusher/live/{id}/stop"))
        .await
        .assert_status(202);
    for _ in 0..500 {
        let st = app
            .client
            .get(&format!("/api/v1/apps/pusher/live/{id}"))
            .await
            .json();
        if st["status"] == "ended" {
            assert_eq!(st["end"]["reason"], "stopped", "{st}");
            assert_eq!(st["end"]["complete"], false, "{st}");
            app.stop().await;
            return;
        }
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
    panic!("the stopped session did not end");
}
