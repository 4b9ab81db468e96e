//! Bring your own agent (issue 21, item 3): `POST /apps/{app}/trajectories` stores
//! trajectories in the shape `alpaca simulate` writes, checked against the spec,
//! with the policy `external:<agent>`; `GET /trajectories` lists them with cursor
//! paging.

use std::collections::BTreeSet;

use rand::SeedableRng;
use serde_json::{Value, json};

use crate::helpers::spawn_app;

/// `n` Pusher trajectories of the random policy, as JSON (what `simulate` writes).
fn simulated(n: u64) -> Vec<Value> {
    let a = alpaca::app::get("pusher").expect("registered");
    (0..n)
        .map(|seed| {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(100 + seed);
            let sc = a
                .sample_scenario(&mut rng, &a.default_range(), false)
                .expect("scenario");
            let t = alpaca::app::run_episode(
                a.as_ref(),
                &alpaca::app::EpisodeRequest {
                    scenario: sc,
                    policy: "random".into(),
                    expectations: Default::default(),
                },
            )
            .expect("episode");
            serde_json::to_value(t).unwrap()
        })
        .collect()
}

#[tokio::test]
async fn uploaded_trajectories_are_stored_and_listed_page_by_page() {
    let app = spawn_app().await;
    let ts = simulated(5);
    let r = app
        .client
        .post(
            "/api/v1/apps/pusher/trajectories",
            &json!({"agent": "my-ppo", "trajectories": ts}),
        )
        .await
        .assert_status(201)
        .json();
    let ids: Vec<String> = r["ids"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap().to_string())
        .collect();
    assert_eq!(ids.len(), 5, "{r}");
    assert_eq!(r["policies"], json!(["external:my-ppo"]));
    let back = app
        .client
        .get(&format!("/api/v1/trajectories/{}", ids[2]))
        .await
        .assert_status(200)
        .json();
    assert_eq!(back["policy"], "external:my-ppo");
    // The same numbers (compared as f32: JSON renders them differently from f64).
    let back: alpaca::app::Trajectory = serde_json::from_value(back).unwrap();
    let sent: alpaca::app::Trajectory = serde_json::from_value(ts[2].clone()).unwrap();
    assert_eq!(
        (
            &back.states,
            &back.actions,
            &back.tasks,
            &back.outcome,
            &back.scenario
        ),
        (
            &sent.states,
            &sent.actions,
            &sent.tasks,
            &sent.outcome,
            &sent.scenario
        )
    );
    // Something else in the store that the filter must leave out.
    app.client
        .post(
            "/api/v1/apps/pusher/episodes",
            &json!({"policy": "random", "episodes": 2, "seed": 1}),
        )
        .await
        .assert_status(201);

    // Two per page: 2 + 2 + 1, every upload once, newest first.
    let mut seen = Vec::new();
    let mut cursor: Option<String> = None;
    let mut pages = 0;
    loop {
        let mut path = "/api/v1/trajectories?policy=external:my-ppo&limit=2".to_string();
        if let Some(c) = &cursor {
            path.push_str(&format!("&cursor={c}"));
        }
        let page = app.client.get(&path).await.assert_status(200).json();
        pages += 1;
        for it in page["items"].as_array().unwrap() {
            assert_eq!(it["policy"], "external:my-ppo", "{it}");
            assert_eq!(it["app"], "pusher");
            seen.push(it["id"].as_str().unwrap().to_string());
        }
        match page["next_cursor"].as_str() {
            Some(c) => cursor = Some(c.to_string()),
            None => {
                assert!(page["next_cursor"].is_null(), "{page}");
                break;
            }
        }
    }
    assert_eq!(pages, 3);
    assert_eq!(seen.len(), 5);
    assert_eq!(
        seen.iter().collect::<BTreeSet<_>>(),
        ids.iter().collect::<BTreeSet<_>>()
    );
    // Filters: app, success.
    let all = app
        .client
        .get("/api/v1/trajectories?app=pusher&limit=500")
        .await
        .assert_status(200)
        .json();
    assert_eq!(all["items"].as_array().unwrap().len(), 7);
    let successes = ts
        .iter()
        .filter(|t| t["outcome"]["success"] == true)
        .count();
    let ok = app
        .client
        .get("/api/v1/trajectories?policy=external:my-ppo&success=true")
        .await
        .assert_status(200)
        .json();
    assert_eq!(ok["items"].as_array().unwrap().len(), successes);
    // Bad queries name the field.
    let e = app
        .client
        .get("/api/v1/trajectories?limit=0")
        .await
        .assert_error(422, "invalid_field");
    assert_eq!(e["details"]["field"], "limit");
    let e = app
        .client
        .get("/api/v1/trajectories?cursor=garbage")
        .await
        .assert_error(422, "invalid_field");
    assert_eq!(e["details"]["field"], "cursor");
    app.client
        .get("/api/v1/trajectories?app=no-such-app")
        .await
        .assert_error(404, "not_found");
    app.client
        .get("/api/v1/trajectories?success=maybe")
        .await
        .assert_error(400, "bad_request");
    app.stop().await;
}

/// Spoils one uploaded trajectory.
type Spoil = Box<dyn Fn(&mut Value)>;

#[tokio::test]
async fn bad_uploads_name_the_trajectory_and_field_and_store_nothing() {
    let app = spawn_app().await;
    let ts = simulated(2);
    let path = "/api/v1/apps/pusher/trajectories";
    let upload = |ts: Vec<Value>| json!({"agent": "my-ppo", "trajectories": ts});
    let cases: Vec<(Spoil, &str)> = vec![
        (
            Box::new(|t| {
                t["states"].as_array_mut().unwrap().pop();
            }),
            "trajectories[1].states",
        ),
        // 1e39 overflows an f32: not finite.
        (
            Box::new(|t| t["states"][3][2] = json!(1e39)),
            "trajectories[1].states[3][2]",
        ),
        (
            Box::new(|t| {
                t["actions"][0].as_array_mut().unwrap().push(json!(0.0));
            }),
            "trajectories[1].actions[0]",
        ),
        (
            Box::new(|t| {
                t["tasks"].as_array_mut().unwrap().pop();
            }),
            "trajectories[1].tasks",
        ),
        (
            Box::new(|t| t["outcome"]["steps"] = json!(1)),
            "trajectories[1].outcome.steps",
        ),
        (
            Box::new(|t| t["rewards"] = json!([])),
            "trajectories[1].rewards",
        ),
        (Box::new(|t| t["app"] = json!("uav")), "trajectories[1].app"),
        (
            Box::new(
                |t| t["events"] = json!([{"step": 99999, "kind": "contact", "subject": "ball", "object": "x", "phase": "instant"}]),
            ),
            "trajectories[1].events[0].step",
        ),
    ];
    for (spoil, field) in cases {
        let mut bad = ts[1].clone();
        spoil(&mut bad);
        let e = app
            .client
            .post(path, &upload(vec![ts[0].clone(), bad]))
            .await
            .assert_error(422, "invalid_field");
        assert_eq!(e["details"]["field"], field, "{e}");
    }
    // Shape errors of the body itself.
    let e = app
        .client
        .post(
            path,
            &json!({"agent": "my-ppo", "trajectories": [], "x": 1}),
        )
        .await
        .assert_error(422, "invalid_field");
    assert_eq!(e["details"]["field"], "x", "{e}");
    let e = app
        .client
        .post(path, &upload(vec![]))
        .await
        .assert_error(422, "invalid_field");
    assert_eq!(e["details"]["field"], "trajectories", "{e}");
    let e = app
        .client
        .post(path, &json!({"agent": "has space", "trajectories": ts}))
        .await
        .assert_error(422, "invalid_field");
    assert_eq!(e["details"]["field"], "agent", "{e}");
    app.client
        .post("/api/v1/apps/no-such-app/trajectories", &upload(ts.clone()))
        .await
        .assert_error(404, "not_found");
    app.client
        .without_token()
        .post(path, &upload(ts.clone()))
        .await
        .assert_error(401, "unauthorized");
    // All or none: nothing was stored by the refused uploads.
    let page = app
        .client
        .get("/api/v1/trajectories")
        .await
        .assert_status(200)
        .json();
    assert_eq!(page["items"], json!([]), "{page}");
    assert!(page["next_cursor"].is_null());
    app.stop().await;
}

/// A JSON-lines body of trajectories.
fn ndjson(ts: &[Value]) -> String {
    let mut s = String::new();
    for t in ts {
        s.push_str(&t.to_string());
        s.push('\n');
    }
    s
}

#[tokio::test]
async fn json_lines_uploads_and_the_run_and_since_filters() {
    let app = spawn_app().await;
    let path = "/api/v1/apps/pusher/trajectories";
    let ts = simulated(3);
    // A first upload, then the instant after it.
    app.client
        .post(
            path,
            &json!({"agent": "before", "trajectories": [ts[0].clone()]}),
        )
        .await
        .assert_status(201);
    std::thread::sleep(std::time::Duration::from_millis(5));
    let since = alpaca::store::rfc3339(alpaca::store::now_micros());
    // JSON lines, with a blank line, the agent in the query.
    let body = format!("{}\n\n{}", ndjson(&ts[1..2]), ndjson(&ts[2..3]));
    let r = app
        .client
        .post_raw(
            &format!("{path}?agent=lines-agent"),
            "application/x-ndjson",
            body,
        )
        .await
        .assert_status(201)
        .json();
    assert_eq!(r["ids"].as_array().unwrap().len(), 2, "{r}");
    assert_eq!(r["policies"], json!(["external:lines-agent"]));
    let ids = r["ids"].clone();
    let page = app
        .client
        .get(&format!("/api/v1/trajectories?since={since}"))
        .await
        .assert_status(200)
        .json();
    let got: Vec<&Value> = page["items"]
        .as_array()
        .unwrap()
        .iter()
        .map(|i| &i["id"])
        .collect();
    assert_eq!(
        got,
        vec![&ids[1], &ids[0]],
        "newest first, only since: {page}"
    );
    // An offset is the same instant.
    let all = app
        .client
        .get("/api/v1/trajectories?since=2000-01-01T01:00:00%2B01:00")
        .await
        .assert_status(200)
        .json();
    assert_eq!(all["items"].as_array().unwrap().len(), 3);
    let e = app
        .client
        .get("/api/v1/trajectories?since=yesterday")
        .await
        .assert_error(422, "invalid_field");
    assert_eq!(e["details"]["field"], "since");
    // `run=` of a run that does not exist (nothing of it stored): an empty page.
    let none = app
        .client
        .get("/api/v1/trajectories?run=no-such-run")
        .await
        .assert_status(200)
        .json();
    assert_eq!(none["items"], json!([]));
    // A bad line names the trajectory (the blank line does not count) and its line.
    let mut spoiled = ts[2].clone();
    spoiled["states"] = json!("nope");
    let body = format!("{}\n\n{}\n", ts[1], spoiled);
    let e = app
        .client
        .post_raw(path, "application/x-ndjson", body)
        .await
        .assert_error(422, "invalid_field");
    assert_eq!(e["details"]["field"], "trajectories[1]", "{e}");
    assert!(e["message"].as_str().unwrap().contains("line 3"), "{e}");
    // Spec checks apply to JSON lines as to JSON.
    let mut short = ts[1].clone();
    short["states"].as_array_mut().unwrap().pop();
    let e = app
        .client
        .post_raw(path, "application/x-ndjson", ndjson(&[short]))
        .await
        .assert_error(422, "invalid_field");
    assert_eq!(e["details"]["field"], "trajectories[0].states", "{e}");
    app.stop().await;
}

#[tokio::test]
async fn a_trajectory_reads_back_as_a_gymnasium_episode_and_as_json_lines() {
    let app = spawn_app().await;
    let ts = simulated(1);
    let r = app
        .client
        .post(
            "/api/v1/apps/pusher/trajectories",
            &json!({"agent": "gym", "trajectories": ts}),
        )
        .await
        .assert_status(201)
        .json();
    let id = r["ids"][0].as_str().unwrap().to_string();
    // The views are of the stored trajectory.
    let stored = app
        .client
        .get(&format!("/api/v1/trajectories/{id}"))
        .await
        .assert_status(200)
        .json();
    let t = &stored;
    let n = t["actions"].as_array().unwrap().len();
    let state_dim = t["states"][0].as_array().unwrap().len();
    let task_dim = t["tasks"][0].as_array().unwrap().len();
    let e = app
        .client
        .get(&format!("/api/v1/trajectories/{id}?format=gymnasium"))
        .await
        .assert_status(200)
        .json();
    assert_eq!(e["total_steps"], n);
    let obs = e["observations"].as_array().unwrap();
    assert_eq!(obs.len(), n + 1);
    assert_eq!(obs[0].as_array().unwrap().len(), state_dim + task_dim);
    assert_eq!(obs[0][0], t["states"][0][0]);
    assert_eq!(obs[0][state_dim], t["tasks"][0][0]);
    assert_eq!(e["actions"], t["actions"]);
    assert_eq!(e["rewards"], t["rewards"]);
    let term = e["terminations"].as_array().unwrap();
    assert_eq!(term.len(), n);
    assert_eq!(term[n - 1], t["outcome"]["terminated"]);
    assert_eq!(e["truncations"][n - 1], t["outcome"]["truncated"]);
    // JSON lines: by `Accept`, and by `format`.
    for rb in [
        app.client
            .request(reqwest::Method::GET, &format!("/api/v1/trajectories/{id}"))
            .header("accept", "application/x-ndjson"),
        app.client.request(
            reqwest::Method::GET,
            &format!("/api/v1/trajectories/{id}?format=ndjson"),
        ),
    ] {
        let r = app.client.send(rb).await.assert_status(200);
        assert_eq!(r.headers["content-type"], "application/x-ndjson");
        let lines: Vec<Value> = r
            .text
            .lines()
            .map(|l| serde_json::from_str(l).expect("a JSON line"))
            .collect();
        assert_eq!(lines.len(), n + 1);
        assert_eq!(lines[0]["kind"], "episode");
        assert_eq!(lines[0]["id"], id.as_str());
        assert_eq!(lines[0]["policy"], "external:gym");
        assert_eq!(lines[1]["kind"], "step");
        assert_eq!(lines[1]["observation"], obs[0]);
        assert_eq!(lines[1]["next_observation"], obs[1]);
        assert_eq!(lines[n]["action"], t["actions"][n - 1]);
        assert_eq!(lines[n]["terminated"], t["outcome"]["terminated"]);
    }
    // The default stays the stored trajectory: the upload's states (as f32).
    let back: alpaca::app::Trajectory = serde_json::from_value(stored.clone()).unwrap();
    let sent: alpaca::app::Trajectory = serde_json::from_value(ts[0].clone()).unwrap();
    assert_eq!(back.states, sent.states);
    app.client
        .get(&format!("/api/v1/trajectories/{id}?format=parquet"))
        .await
        .assert_error(400, "bad_request");
    app.stop().await;
}

#[tokio::test]
async fn analyses_are_built_on_uploaded_trajectories() {
    let app = spawn_app().await;
    // Only uploaded trajectories are stored: whatever the analyses count is theirs.
    // Three JSON-lines uploads of 20 (60 at once would pass the 2 MiB body limit).
    let ts = simulated(60);
    for chunk in ts.chunks(20) {
        app.client
            .post_raw(
                "/api/v1/apps/pusher/trajectories?agent=byo",
                "application/x-ndjson",
                ndjson(chunk),
            )
            .await
            .assert_status(201);
    }
    // Conditions.
    let r = app
        .client
        .post(
            "/api/v1/apps/pusher/conditions",
            &json!({"label": "success", "max_depth": 2, "min_leaf": 5}),
        )
        .await
        .assert_status(202)
        .json();
    assert_eq!(r["trajectories"], 60, "{r}");
    let job = app.wait_job(r["id"].as_str().unwrap()).await;
    assert_eq!(job["status"], "succeeded", "{job}");
    // A competency model (its strategies are mined from the same trajectories).
    let r = app
        .client
        .post(
            "/api/v1/apps/pusher/competency-models",
            &json!({"max_depth": 2, "min_leaf": 5, "min_n": 10}),
        )
        .await
        .assert_status(202)
        .json();
    assert_eq!(r["real"], 60, "{r}");
    let id = r["id"].as_str().unwrap().to_string();
    let job = app.wait_job(&id).await;
    assert_eq!(job["status"], "succeeded", "{job}");
    let model = app
        .client
        .get(&format!("/api/v1/apps/pusher/competency-models/{id}"))
        .await
        .assert_status(200)
        .json();
    assert_eq!(model["data"]["real"], 60, "{model}");
    assert!(
        !model["strategies"].as_array().unwrap().is_empty(),
        "strategies mined from the uploads: {model}"
    );
    app.stop().await;
}
