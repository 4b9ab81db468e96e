//! Durable live sessions (issue 21, item 5): a restart keeps every session and its
//! history (`GET …/live/{id}`, `GET …/live/{id}/events`, `GET …/live`), a session
//! running when the server went away reads `interrupted`, the history pages in
//! publication order with the `seq` the stream carries, and an external session's
//! observed trajectory is stored at its end with the policy `external:<agent>`.

use std::sync::Arc;
use std::time::Duration;

use rand::SeedableRng;
use serde_json::{Value, json};

use crate::helpers::{ApiClient, spawn_app_in};

fn scenario(seed: u64) -> alpaca::app::Scenario {
    let a = alpaca::app::get("pusher").expect("registered");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    a.sample_scenario(&mut rng, &a.default_range(), false)
        .expect("scenario")
}

fn episode(sc: &alpaca::app::Scenario) -> alpaca::app::Trajectory {
    let app = alpaca::app::get("pusher").unwrap();
    alpaca::app::run_episode(
        app.as_ref(),
        &alpaca::app::EpisodeRequest {
            scenario: sc.clone(),
            policy: "agent".into(),
            expectations: Default::default(),
        },
    )
    .expect("episode")
}

fn step(t: &alpaca::app::Trajectory, k: usize) -> Value {
    json!({"t": k, "state": t.states[k], "task": t.tasks[k], "action": t.actions[k - 1]})
}

async fn start(client: &ApiClient, body: Value) -> String {
    let r = client
        .post("/api/v1/apps/pusher/live", &body)
        .await
        .assert_status(201)
        .json();
    r["id"].as_str().unwrap().to_string()
}

/// Every event of a session, walking the pages of `limit`.
async fn all_events(client: &ApiClient, id: &str, limit: usize) -> Vec<Value> {
    let mut out = Vec::new();
    let mut cursor: Option<String> = None;
    loop {
        let mut path = format!("/api/v1/apps/pusher/live/{id}/events?limit={limit}");
        if let Some(c) = &cursor {
            path.push_str(&format!("&cursor={c}"));
        }
        let page = client.get(&path).await.assert_status(200).json();
        let items = page["items"].as_array().unwrap();
        assert!(items.len() <= limit, "{page}");
        out.extend(items.iter().cloned());
        match page["next_cursor"].as_str() {
            Some(c) => cursor = Some(c.to_string()),
            None => return out,
        }
    }
}

fn kinds(events: &[Value]) -> Vec<&str> {
    events.iter().map(|e| e["kind"].as_str().unwrap()).collect()
}

#[tokio::test]
async fn a_restart_keeps_live_sessions_and_their_history() {
    let dir = Arc::new(tempfile::tempdir().unwrap());
    let first = spawn_app_in(&dir, |_| {}).await;
    let sc = scenario(31);
    let traj = episode(&sc);
    let monitor = json!({"samples": 6, "trigger": {"kind": "surprise", "delta": 0.05}});

    // An external session fed 5 observations, then stopped: it ends and stores the
    // observed trajectory.
    let ended = start(
        &first.client,
        json!({"scenario": sc, "mode": "external", "agent": "my-ppo", "monitor": monitor}),
    )
    .await;
    for k in 1..=5 {
        first
            .client
            .post(
                &format!("/api/v1/apps/pusher/live/{ended}/observations"),
                &step(&traj, k),
            )
            .await
            .assert_status(200);
    }
    first
        .client
        .post_empty(&format!("/api/v1/apps/pusher/live/{ended}/stop"))
        .await
        .assert_status(202);
    let mut doc = Value::Null;
    for _ in 0..500 {
        doc = first
            .client
            .get(&format!("/api/v1/apps/pusher/live/{ended}"))
            .await
            .json();
        if doc["status"] == "ended" {
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert_eq!(doc["status"], "ended", "{doc}");
    let traj_id = doc["end"]["trajectory_id"]
        .as_str()
        .expect("an external session stores its trajectory")
        .to_string();
    let stored = first
        .client
        .get(&format!("/api/v1/trajectories/{traj_id}"))
        .await
        .assert_status(200)
        .json();
    assert_eq!(stored["policy"], "external:my-ppo", "{stored}");
    assert_eq!(stored["states"].as_array().unwrap().len(), 6);
    assert_eq!(stored["actions"].as_array().unwrap().len(), 5);
    let row = |v: &Value| -> Vec<f32> { serde_json::from_value(v.clone()).unwrap() };
    assert_eq!(row(&stored["states"][5]), traj.states[5]);
    assert_eq!(row(&stored["actions"][4]), traj.actions[4]);
    assert_eq!(stored["outcome"]["steps"], 5, "{stored}");

    // An external session still running (3 observations), followed over the
    // websocket: each streamed event carries the `seq` its stored copy has.
    let running = start(
        &first.client,
        json!({"scenario": sc, "mode": "external", "monitor": monitor}),
    )
    .await;
    let topic = format!("live/{running}");
    let mut ws = first.ws().await;
    ws.send(json!({"op": "subscribe", "topic": topic, "id": 1}))
        .await;
    assert_eq!(ws.next_op("status").await["message"], "subscribed");
    for k in 1..=3 {
        first
            .client
            .post(
                &format!("/api/v1/apps/pusher/live/{running}/observations"),
                &step(&traj, k),
            )
            .await
            .assert_status(200);
    }
    let mut streamed = Vec::new();
    while streamed.len() < 6 {
        let v = ws.next_op("event").await;
        if v["topic"] == topic.as_str() {
            streamed.push(v);
        }
    }
    let before = all_events(&first.client, &running, 100).await;
    assert_eq!(before[0]["kind"], "assessment");
    assert_eq!(before[0]["data"]["reason"], "pre-mission");
    assert_eq!(before[0]["t"], 0);
    for s in &streamed {
        let seq = s["data"]["seq"]
            .as_i64()
            .expect("streamed events carry seq");
        let e = before
            .iter()
            .find(|e| e["seq"] == seq)
            .expect("every streamed event is stored");
        assert_eq!(e["kind"], s["kind"]);
        assert_eq!(e["data"], s["data"]);
    }

    // A simulated session in real time: still running at the restart.
    let simulated = start(
        &first.client,
        json!({"scenario": sc, "speed": 1, "wait_for_subscriber_secs": 0, "monitor": monitor}),
    )
    .await;
    let mut sim_obs = 0;
    for _ in 0..500 {
        sim_obs = first
            .client
            .get(&format!(
                "/api/v1/apps/pusher/live/{simulated}/events?kind=observation&limit=1000"
            ))
            .await
            .json()["items"]
            .as_array()
            .unwrap()
            .len();
        if sim_obs >= 2 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert!(sim_obs >= 2, "the simulated session did not run");

    // A new server process on the same database while both rows say `running` (as
    // after a crash: the process that ran them is not this one).
    let second = spawn_app_in(&dir, |_| {}).await;
    for id in [&running, &simulated] {
        let doc = second
            .client
            .get(&format!("/api/v1/apps/pusher/live/{id}"))
            .await
            .assert_status(200)
            .json();
        assert_eq!(doc["status"], "interrupted", "{doc}");
        assert_eq!(doc["id"], id.as_str());
        assert!(doc["monitor"]["trigger"].is_object(), "{doc}");
    }
    let doc = second
        .client
        .get(&format!("/api/v1/apps/pusher/live/{ended}"))
        .await
        .assert_status(200)
        .json();
    assert_eq!(doc["status"], "ended", "{doc}");
    assert_eq!(doc["observations"], 5);
    assert_eq!(doc["end"]["reason"], "stopped");
    assert_eq!(doc["end"]["trajectory_id"], traj_id.as_str());

    // The whole history, in publication order, paged by 4 (several pages).
    let after = all_events(&second.client, &running, 4).await;
    assert_eq!(
        after, before,
        "the history after the restart is the one before"
    );
    let seqs: Vec<i64> = after.iter().map(|e| e["seq"].as_i64().unwrap()).collect();
    assert_eq!(seqs, (1..=after.len() as i64).collect::<Vec<_>>());
    let k = kinds(&after);
    assert_eq!(
        k.iter().filter(|k| **k == "observation").count(),
        3,
        "{k:?}"
    );
    assert_eq!(k.iter().filter(|k| **k == "si").count(), 3, "{k:?}");
    let hist = all_events(&second.client, &ended, 1000).await;
    let k = kinds(&hist);
    assert_eq!(k.first(), Some(&"assessment"));
    assert_eq!(k.last(), Some(&"end"), "{k:?}");
    assert_eq!(k.iter().filter(|k| **k == "si").count(), 5, "{k:?}");
    assert_eq!(
        hist.last().unwrap()["data"]["trajectory_id"],
        traj_id.as_str()
    );
    let si = second
        .client
        .get(&format!("/api/v1/apps/pusher/live/{ended}/events?kind=si"))
        .await
        .assert_status(200)
        .json();
    let ts: Vec<i64> = si["items"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["t"].as_i64().unwrap())
        .collect();
    assert_eq!(ts, [1, 2, 3, 4, 5]);

    // The listing, newest first, one per page.
    let mut listed = Vec::new();
    let mut path = "/api/v1/apps/pusher/live?limit=1".to_string();
    loop {
        let page = second.client.get(&path).await.assert_status(200).json();
        let items = page["items"].as_array().unwrap();
        assert!(items.len() <= 1, "{page}");
        listed.extend(items.iter().cloned());
        match page["next_cursor"].as_str() {
            Some(c) => path = format!("/api/v1/apps/pusher/live?limit=1&cursor={c}"),
            None => break,
        }
    }
    let ids: Vec<&str> = listed.iter().map(|s| s["id"].as_str().unwrap()).collect();
    assert_eq!(ids, [&simulated, &running, &ended]);
    assert_eq!(listed[2]["status"], "ended");
    assert_eq!(listed[2]["mode"], "external");
    assert_eq!(listed[2]["observations"], 5);
    assert_eq!(listed[2]["end_reason"], "stopped");
    assert_eq!(listed[2]["trajectory_id"], traj_id.as_str());
    assert_eq!(listed[0]["status"], "interrupted");
    assert_eq!(listed[0]["mode"], "simulated");
    let only = second
        .client
        .get("/api/v1/apps/pusher/live?status=interrupted")
        .await
        .assert_status(200)
        .json();
    assert_eq!(only["items"].as_array().unwrap().len(), 2, "{only}");
    let uav = second
        .client
        .get("/api/v1/apps/uav/live")
        .await
        .assert_status(200)
        .json();
    assert_eq!(uav["items"], json!([]));

    // Bad queries name the field; unknown sessions are 404 (also under another app).
    let c = &second.client;
    c.get(&format!("/api/v1/apps/pusher/live/{ended}/events?limit=0"))
        .await
        .assert_error(422, "invalid_field");
    let e = c
        .get(&format!("/api/v1/apps/pusher/live/{ended}/events?cursor=x"))
        .await
        .assert_error(422, "invalid_field");
    assert_eq!(e["details"]["field"], "cursor", "{e}");
    let e = c
        .get(&format!(
            "/api/v1/apps/pusher/live/{ended}/events?kind=nope"
        ))
        .await
        .assert_error(422, "invalid_field");
    assert_eq!(e["details"]["field"], "kind", "{e}");
    let e = c
        .get("/api/v1/apps/pusher/live?cursor=nope")
        .await
        .assert_error(422, "invalid_field");
    assert_eq!(e["details"]["field"], "cursor", "{e}");
    c.get("/api/v1/apps/pusher/live/nope/events")
        .await
        .assert_error(404, "not_found");
    c.get(&format!("/api/v1/apps/uav/live/{ended}"))
        .await
        .assert_error(404, "not_found");
    c.get(&format!("/api/v1/apps/uav/live/{ended}/events"))
        .await
        .assert_error(404, "not_found");
    c.get("/api/v1/apps/nope/live")
        .await
        .assert_error(404, "not_found");

    // The old process stopping later does not turn them back into `ended`.
    second.stop().await;
    first.stop().await;
    let third = spawn_app_in(&dir, |_| {}).await;
    for id in [&running, &simulated] {
        let doc = third
            .client
            .get(&format!("/api/v1/apps/pusher/live/{id}"))
            .await
            .json();
        assert_eq!(doc["status"], "interrupted", "{doc}");
    }
    third.stop().await;
}

#[tokio::test]
async fn the_new_routes_are_in_the_contract_with_typed_bodies() {
    let app = crate::helpers::spawn_app().await;
    let doc = app.client.get("/api/v1/openapi.json").await.json();
    let paths = &doc["paths"];
    let schema_of = |path: &str, method: &str, status: &str| {
        paths[path][method]["responses"][status]["content"]["application/json"]["schema"]["$ref"]
            .as_str()
            .unwrap_or("")
            .to_string()
    };
    let cases = [
        ("/api/v1/apps/{app}/live", "LiveSessionPage"),
        ("/api/v1/apps/{app}/live/{id}/events", "LiveEventPage"),
        (
            "/api/v1/apps/{app}/competency-models/{id}/statements/{sid}/trajectories",
            "ExampleTrajectories",
        ),
    ];
    for (path, schema) in cases {
        assert!(
            schema_of(path, "get", "200").ends_with(&format!("/{schema}")),
            "{path}: {}",
            paths[path]
        );
        for status in ["400", "404", "422"] {
            assert!(
                schema_of(path, "get", status).ends_with("/ErrorBody"),
                "{path} {status}"
            );
        }
    }
    assert!(
        paths["/api/v1/apps/{app}/live"]["post"].is_object(),
        "POST kept"
    );
    let svg = &paths["/api/v1/trajectories/{id}/steps/{t}/image.svg"]["get"]["responses"];
    assert!(svg["200"]["content"]["image/svg+xml"].is_object(), "{svg}");
    assert!(svg["422"].is_object() && svg["404"].is_object());
    let tree = &paths["/api/v1/apps/{app}/competency-models/{id}/statements/{sid}/tree.svg"]["get"];
    assert!(tree["responses"]["200"]["content"]["image/svg+xml"].is_object());
    for name in [
        "LiveEvent",
        "LiveSessionSummary",
        "LiveEventPage",
        "LiveSessionPage",
    ] {
        assert!(doc["components"]["schemas"][name].is_object(), "{name}");
    }
    // The replay pictures: the episode cut at t, the whole one at its end, 422
    // beyond, 400 for a non-number, 404 for an unknown trajectory.
    for app_id in ["pusher", "uav"] {
        let a = alpaca::app::get(app_id).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let sc = a
            .sample_scenario(&mut rng, &a.default_range(), false)
            .unwrap();
        let t = alpaca::app::run_episode(
            a.as_ref(),
            &alpaca::app::EpisodeRequest {
                scenario: sc,
                policy: "agent".into(),
                expectations: Default::default(),
            },
        )
        .unwrap();
        let n = t.actions.len();
        assert!(n > 4, "{app_id}: {n} steps");
        let id = app.state.store.insert_trajectory(&t, None).await.unwrap();
        let base = format!("/api/v1/trajectories/{id}");
        let full = app
            .client
            .get(&format!("{base}/image.svg"))
            .await
            .assert_status(200)
            .text;
        let at_end = app
            .client
            .get(&format!("{base}/steps/{n}/image.svg"))
            .await
            .assert_status(200);
        assert_eq!(
            at_end.text, full,
            "{app_id}: the last step is the whole picture"
        );
        let at3 = app
            .client
            .get(&format!("{base}/steps/3/image.svg"))
            .await
            .assert_status(200);
        assert!(
            at3.headers["content-type"]
                .to_str()
                .unwrap()
                .starts_with("image/svg+xml"),
            "{:?}",
            at3.headers
        );
        assert!(
            at3.text.contains(&format!("replay: step 3 of {n}")),
            "{app_id}: {}",
            at3.text
        );
        assert_ne!(at3.text, full);
        let e = app
            .client
            .get(&format!("{base}/steps/{}/image.svg", n + 1))
            .await
            .assert_error(422, "invalid_field");
        assert_eq!(e["details"]["field"], "t", "{e}");
        app.client
            .get(&format!("{base}/steps/x/image.svg"))
            .await
            .assert_status(400);
    }
    app.client
        .get("/api/v1/trajectories/nope/steps/0/image.svg")
        .await
        .assert_error(404, "not_found");
    app.stop().await;
}
