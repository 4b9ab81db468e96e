//! Episodes over HTTP: small batches answered directly and stored, trajectories and
//! their pictures fetched back, large batches as a job, bad input naming the field.

use serde_json::json;

use crate::helpers::spawn_app;

#[tokio::test]
async fn small_batch_is_answered_directly_and_stored() {
    let app = spawn_app().await;
    let r = app
        .client
        .post(
            "/api/v1/apps/pusher/episodes",
            &json!({"policy": "random", "episodes": 2, "seed": 3}),
        )
        .await
        .assert_status(201)
        .json();
    let ids = r["ids"].as_array().unwrap();
    assert_eq!(ids.len(), 2);
    assert_eq!(r["trajectories"].as_array().unwrap().len(), 2);
    assert_eq!(r["summary"]["episodes"], 2);
    let id = ids[0].as_str().unwrap();
    let t = app
        .client
        .get(&format!("/api/v1/trajectories/{id}"))
        .await
        .assert_status(200)
        .json();
    assert_eq!(t["app"], "pusher");
    assert_eq!(t["scenario"], r["trajectories"][0]["scenario"]);
    assert_eq!(t["states"], r["trajectories"][0]["states"]);
    assert_eq!(
        t["outcome"]["steps"],
        r["trajectories"][0]["outcome"]["steps"]
    );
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
    assert!(svg.text.starts_with("<svg") && svg.text.contains("polyline"));
    // Replaying the returned scenario gives the same trajectory.
    let again = app
        .client
        .post(
            "/api/v1/apps/pusher/episodes",
            &json!({"policy": "random", "scenarios": [t["scenario"]], "store": false}),
        )
        .await
        .assert_status(201)
        .json();
    assert_eq!(again["trajectories"][0]["states"], t["states"]);
    assert!(again["ids"].as_array().unwrap().is_empty());
    app.stop().await;
}

#[tokio::test]
async fn large_batch_becomes_a_job() {
    let app = spawn_app().await;
    let r = app
        .client
        .post(
            "/api/v1/apps/pusher/episodes",
            &json!({"policy": "random", "episodes": 40, "seed": 1}),
        )
        .await
        .assert_status(202)
        .json();
    let job = app.wait_job(r["id"].as_str().unwrap()).await;
    assert_eq!(job["status"], "succeeded", "{job}");
    assert_eq!(job["result"]["episodes"], 40);
    let ids = job["result"]["ids"].as_array().unwrap();
    assert_eq!(ids.len(), 40);
    app.client
        .get(&format!(
            "/api/v1/trajectories/{}",
            ids[39].as_str().unwrap()
        ))
        .await
        .assert_status(200);
    app.stop().await;
}

#[tokio::test]
async fn bad_episode_requests_name_the_field() {
    let app = spawn_app().await;
    app.client
        .post("/api/v1/apps/nope/episodes", &json!({"episodes": 1}))
        .await
        .assert_error(404, "not_found");
    let e = app
        .client
        .post(
            "/api/v1/apps/pusher/episodes",
            &json!({"policy": "random", "episodes": -1}),
        )
        .await
        .assert_error(422, "invalid_field");
    assert_eq!(e["details"]["field"], "episodes");
    let mut s = app
        .client
        .post(
            "/api/v1/apps/pusher/episodes",
            &json!({"policy": "random", "store": false}),
        )
        .await
        .assert_status(201)
        .json()["trajectories"][0]["scenario"]
        .clone();
    s["params"]["ball_x"] = json!(0.499);
    let e = app
        .client
        .post(
            "/api/v1/apps/pusher/episodes",
            &json!({"policy": "random", "scenarios": [s]}),
        )
        .await
        .assert_error(422, "invalid_field");
    assert_eq!(e["details"]["field"], "scenarios[0].params.ball_x", "{e}");
    let e = app
        .client
        .post("/api/v1/apps/pusher/episodes", &json!({"policy": "dance"}))
        .await
        .assert_error(422, "invalid_field");
    assert_eq!(e["details"]["field"], "policy");
    let e = app
        .client
        .post(
            "/api/v1/apps/pusher/episodes",
            &json!({"policy": "random", "condition": "tiny"}),
        )
        .await
        .assert_error(422, "invalid_field");
    assert_eq!(e["details"]["field"], "condition");
    app.client
        .get("/api/v1/trajectories/does-not-exist")
        .await
        .assert_error(404, "not_found");
    app.stop().await;
}
