//! Strategy models over HTTP: a build job over stored trajectories (given by
//! id), its stored document, a strategy's picture; bad inputs answer 422
//! naming the field, unknown ids 404.

use std::time::Duration;

use alpaca::app::{EpisodeRequest, Expectations, Trajectory, run_episode};
use rand::SeedableRng;
use serde_json::{Value, json};

use crate::helpers::{TestApp, spawn_app};

const BASE: &str = "/api/v1/apps/pusher/strategies";

fn field(v: &Value) -> &str {
    v["error"]["details"]["field"].as_str().unwrap_or("")
}

fn episodes(app_id: &str, n: usize, seed: u64) -> Vec<Trajectory> {
    let app = alpaca::app::get(app_id).expect("registered");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let scenario = app
                .sample_scenario(&mut rng, &Default::default(), false)
                .expect("scenario");
            run_episode(
                app.as_ref(),
                &EpisodeRequest {
                    scenario,
                    policy: "random".into(),
                    expectations: Expectations::default(),
                },
            )
            .expect("episode")
        })
        .collect()
}

/// Polls a job until it is final (the pipeline trains small networks: up to 5 min).
async fn wait_long(app: &TestApp, id: &str) -> Value {
    for _ in 0..3000 {
        let v = app.client.get(&format!("/api/v1/jobs/{id}")).await.json();
        if !matches!(v["status"].as_str(), Some("queued" | "running")) {
            return v;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    panic!("job {id} did not finish");
}

#[tokio::test]
async fn a_strategy_build_runs_as_a_job_is_stored_and_draws_its_strategies() {
    let app = spawn_app().await;
    // Checked before any data: the field is named.
    for (body, f) in [
        (json!({"distance": "manhattan"}), "distance"),
        (json!({"k_max": 1}), "k_max"),
        (json!({"deliberate": "plugin"}), "deliberate"),
        (json!({"limit": 0}), "limit"),
        (json!({}), "limit"),
    ] {
        let r = app.client.post(BASE, &body).await.assert_status(422).json();
        assert_eq!(field(&r), f, "{body}: {r}");
    }
    let pusher = episodes("pusher", 40, 7);
    let ids = app
        .state
        .store
        .insert_trajectories(&pusher, None)
        .await
        .expect("stored");
    let uav = app
        .state
        .store
        .insert_trajectories(&episodes("uav", 1, 3), None)
        .await
        .expect("stored");
    // A trajectory of another application, an unknown id, too few, twice.
    let mut mixed = ids[..25].to_vec();
    mixed.insert(3, uav[0].clone());
    let r = app
        .client
        .post(BASE, &json!({"trajectory_ids": mixed}))
        .await
        .assert_status(422)
        .json();
    assert_eq!(field(&r), "trajectory_ids[3]", "{r}");
    assert!(
        r["error"]["message"].as_str().unwrap().contains("uav"),
        "{r}"
    );
    let r = app
        .client
        .post(BASE, &json!({"trajectory_ids": ["nope"]}))
        .await
        .assert_status(422)
        .json();
    assert_eq!(field(&r), "trajectory_ids[0]", "{r}");
    let r = app
        .client
        .post(BASE, &json!({"trajectory_ids": &ids[..5]}))
        .await
        .assert_status(422)
        .json();
    assert_eq!(field(&r), "trajectory_ids", "{r}");
    let r = app
        .client
        .post(
            BASE,
            &json!({"trajectory_ids": [&ids[0], &ids[1], &ids[0]]}),
        )
        .await
        .assert_status(422)
        .json();
    assert_eq!(field(&r), "trajectory_ids[2]", "{r}");
    // Unknown application: 404.
    app.client
        .post("/api/v1/apps/nope/strategies", &json!({}))
        .await
        .assert_status(404);

    let started = app
        .client
        .post(
            BASE,
            &json!({"trajectory_ids": ids, "symmetry": false, "formula_timeout_s": 2, "k_max": 3}),
        )
        .await
        .assert_status(202)
        .json();
    assert_eq!(started["trajectories"], 40);
    let id = started["id"].as_str().unwrap().to_string();
    assert_eq!(started["topic"], format!("jobs/{id}"));
    let job = wait_long(&app, &id).await;
    assert_eq!(job["status"], "succeeded", "{job}");
    assert!(job["result"]["strategies"].as_u64().unwrap() >= 2, "{job}");

    let doc = app
        .client
        .get(&format!("{BASE}/{id}"))
        .await
        .assert_status(200)
        .json();
    assert_eq!(doc["status"], "ready");
    assert_eq!(doc["params"]["trajectories"], 40);
    assert_eq!(doc["params"]["by_ids"], true);
    assert_eq!(doc["params"]["deliberate"], "neural");
    let model = &doc["model"];
    assert_eq!(model["app"], "pusher");
    assert_eq!(model["n_trajectories"], 40);
    assert!(model["features"].as_array().unwrap().len() >= 10);
    let cat = model["categories"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["strategies"].as_array().is_some_and(|s| s.len() >= 2))
        .expect("a category with strategies");
    let sid = cat["strategies"][0]["id"].as_str().unwrap();
    // Every build trajectory is labelled, with its store id.
    let labelled = model["trajectories"].as_array().unwrap();
    assert_eq!(labelled.len(), 40);
    assert!(
        labelled
            .iter()
            .all(|t| ids.contains(&t["id"].as_str().unwrap().to_string()))
    );
    let url = doc["images"][sid].as_str().unwrap();
    assert_eq!(url, format!("{BASE}/{id}/strategies/{sid}/image.svg"));

    let r = app
        .client
        .get(&format!("{url}?members=3"))
        .await
        .assert_status(200);
    assert_eq!(r.headers["content-type"], "image/svg+xml");
    assert!(
        r.text.starts_with("<svg"),
        "{}",
        &r.text[..80.min(r.text.len())]
    );
    // the members are the renderer's own documents, stacked
    let members = cat["strategies"][0]["count"].as_u64().unwrap().min(3) as usize;
    assert_eq!(r.text.matches("<svg").count(), 1 + members, "{members}");
    assert_eq!(r.text.matches(r#"<g opacity="0.45">"#).count(), members - 1);
    // bad picture requests
    let r = app
        .client
        .get(&format!("{url}?members=0"))
        .await
        .assert_status(422)
        .json();
    assert_eq!(field(&r), "members", "{r}");
    app.client
        .get(&format!("{BASE}/{id}/strategies/c9.s9/image.svg"))
        .await
        .assert_status(404);
    app.client
        .get(&format!("{BASE}/no-such-build"))
        .await
        .assert_status(404);
    // a build of pusher is not found under another application
    app.client
        .get(&format!("/api/v1/apps/uav/strategies/{id}"))
        .await
        .assert_status(404);
}
