//! Jobs over HTTP: success, failure, cancellation, restart → interrupted.

use std::sync::Arc;
use std::time::Duration;

use serde_json::json;

use crate::helpers::{spawn_app, spawn_app_in};

#[tokio::test]
async fn self_test_job_succeeds_and_failures_are_recorded() {
    let app = spawn_app().await;
    let r = app
        .client
        .post("/api/v1/jobs/self-test", &json!({"steps": 3}))
        .await
        .assert_status(202)
        .json();
    let id = r["id"].as_str().unwrap().to_string();
    assert_eq!(r["topic"], format!("jobs/{id}"));
    let job = app.wait_job(&id).await;
    assert_eq!(job["status"], "succeeded", "{job}");
    assert_eq!(job["result"]["steps_done"], 3);
    assert_eq!(job["progress"], 1.0);
    assert_eq!(job["kind"], "self_test");
    assert!(job["started_at"].is_string() && job["finished_at"].is_string());

    let r = app
        .client
        .post(
            "/api/v1/jobs/self-test",
            &json!({"steps": 5, "fail_after": 2}),
        )
        .await
        .json();
    let failed = app.wait_job(r["id"].as_str().unwrap()).await;
    assert_eq!(failed["status"], "failed");
    assert!(
        failed["error"].as_str().unwrap().contains("after 2 steps"),
        "{failed}"
    );

    let listed = app
        .client
        .get("/api/v1/jobs?status=succeeded")
        .await
        .assert_status(200)
        .json();
    assert_eq!(listed.as_array().unwrap().len(), 1);
    app.stop().await;
}

#[tokio::test]
async fn running_job_can_be_cancelled_once() {
    let app = spawn_app().await;
    let r = app
        .client
        .post(
            "/api/v1/jobs/self-test",
            &json!({"steps": 10000, "step_ms": 5}),
        )
        .await
        .json();
    let id = r["id"].as_str().unwrap().to_string();
    // Wait until it runs and has made progress.
    for _ in 0..500 {
        let j = app.client.get(&format!("/api/v1/jobs/{id}")).await.json();
        if j["status"] == "running" && j["progress"].as_f64().unwrap() > 0.0 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let c = app
        .client
        .post_empty(&format!("/api/v1/jobs/{id}/cancel"))
        .await
        .assert_status(202)
        .json();
    assert_eq!(c["id"], id.as_str());
    let job = app.wait_job(&id).await;
    assert_eq!(job["status"], "cancelled", "{job}");
    assert!(job["progress"].as_f64().unwrap() < 1.0);
    let e = app
        .client
        .post_empty(&format!("/api/v1/jobs/{id}/cancel"))
        .await
        .assert_error(409, "conflict");
    assert_eq!(e["details"]["status"], "cancelled");
    app.stop().await;
}

#[tokio::test]
async fn restart_with_a_running_job_shows_it_interrupted() {
    let dir = Arc::new(tempfile::tempdir().unwrap());
    let first = spawn_app_in(&dir, |_| {}).await;
    let r = first
        .client
        .post(
            "/api/v1/jobs/self-test",
            &json!({"steps": 10000, "step_ms": 5}),
        )
        .await
        .json();
    let id = r["id"].as_str().unwrap().to_string();
    for _ in 0..500 {
        if first.client.get(&format!("/api/v1/jobs/{id}")).await.json()["status"] == "running" {
            break;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    // A new server process starts on the same database while the row says `running`
    // (as after a crash: the process that ran the job is not this one).
    let second = spawn_app_in(&dir, |_| {}).await;
    let job = second
        .client
        .get(&format!("/api/v1/jobs/{id}"))
        .await
        .assert_status(200)
        .json();
    assert_eq!(job["status"], "interrupted", "{job}");
    assert!(
        job["error"].as_str().unwrap().contains("interrupted"),
        "{job}"
    );
    assert!(job["finished_at"].is_string());
    second.stop().await;
    // The old process finishing later does not resurrect it.
    let store = first.state.store.clone();
    first.stop().await;
    let _ = store;
    let third = spawn_app_in(&dir, |_| {}).await;
    assert_eq!(
        third.client.get(&format!("/api/v1/jobs/{id}")).await.json()["status"],
        "interrupted"
    );
    third.stop().await;
}

#[tokio::test]
async fn graceful_shutdown_cancels_cooperative_jobs_and_records_it() {
    let dir = Arc::new(tempfile::tempdir().unwrap());
    let app = spawn_app_in(&dir, |_| {}).await;
    let r = app
        .client
        .post(
            "/api/v1/jobs/self-test",
            &json!({"steps": 10000, "step_ms": 5}),
        )
        .await
        .json();
    let id = r["id"].as_str().unwrap().to_string();
    tokio::time::sleep(Duration::from_millis(100)).await;
    app.stop().await;
    let again = spawn_app_in(&dir, |_| {}).await;
    let job = again.client.get(&format!("/api/v1/jobs/{id}")).await.json();
    assert_eq!(job["status"], "cancelled", "{job}");
    again.stop().await;
}
