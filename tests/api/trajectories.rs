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
