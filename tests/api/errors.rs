//! One JSON error shape for every bad input, and the server stays up.

use serde_json::json;

use crate::helpers::{spawn_app, spawn_app_with};

const SELF_TEST: &str = "/api/v1/jobs/self-test";

#[tokio::test]
async fn unknown_routes_methods_and_resources_are_json_errors() {
    let app = spawn_app().await;
    let e = app
        .client
        .get("/api/v1/nope")
        .await
        .assert_error(404, "not_found");
    assert!(e["message"].as_str().unwrap().contains("/api/v1/nope"));
    app.client
        .post("/no/such/route", &json!({}))
        .await
        .assert_error(404, "not_found");
    let e = app
        .client
        .get("/api/v1/apps/no-such-app")
        .await
        .assert_error(404, "not_found");
    assert_eq!(e["details"]["id"], "no-such-app");
    app.client
        .get("/api/v1/jobs/no-such-job")
        .await
        .assert_error(404, "not_found");
    app.client
        .post_empty("/api/v1/jobs/no-such-job/cancel")
        .await
        .assert_error(404, "not_found");
    app.client
        .send(app.client.request(reqwest::Method::PUT, "/healthz"))
        .await
        .assert_error(405, "method_not_allowed");
    app.client
        .send(app.client.request(reqwest::Method::DELETE, "/api/v1/apps"))
        .await
        .assert_error(405, "method_not_allowed");
    app.client
        .get("/api/v1/jobs?status=weird")
        .await
        .assert_error(400, "bad_request");
    app.client
        .get("/api/v1/jobs?limit=0")
        .await
        .assert_error(422, "invalid_field");
    app.client.get("/healthz").await.assert_status(200);
    app.stop().await;
}

#[tokio::test]
async fn bad_json_bodies_name_the_problem() {
    let app = spawn_app().await;
    let c = &app.client;
    c.post_raw(SELF_TEST, "text/plain", r#"{"steps":1}"#)
        .await
        .assert_error(415, "unsupported_media_type");
    c.post_empty(SELF_TEST)
        .await
        .assert_error(415, "unsupported_media_type");
    let e = c
        .post_raw(SELF_TEST, "application/json", r#"{"steps":1"#)
        .await
        .assert_error(400, "invalid_json");
    assert!(e["message"].as_str().unwrap().contains("line 1"), "{e}");
    c.post_raw(SELF_TEST, "application/json", "")
        .await
        .assert_error(400, "invalid_json");

    let e = c
        .post(SELF_TEST, &json!({"steps": "ten"}))
        .await
        .assert_error(422, "invalid_field");
    assert_eq!(e["details"]["field"], "steps", "{e}");
    let e = c
        .post(SELF_TEST, &json!({"steps": 1, "bogus": true}))
        .await
        .assert_error(422, "invalid_field");
    assert_eq!(e["details"]["field"], "bogus", "{e}");
    let e = c
        .post(SELF_TEST, &json!({"step_ms": 1}))
        .await
        .assert_error(422, "invalid_field");
    assert_eq!(e["details"]["field"], "steps", "{e}");
    let e = c
        .post(SELF_TEST, &json!(42))
        .await
        .assert_error(422, "invalid_field");
    assert!(e["message"].as_str().unwrap().contains("expected"), "{e}");
    let e = c
        .post(SELF_TEST, &json!({"steps": 0}))
        .await
        .assert_error(422, "invalid_field");
    assert_eq!(e["details"]["field"], "steps", "{e}");
    let e = c
        .post(SELF_TEST, &json!({"steps": 1, "step_ms": 99999}))
        .await
        .assert_error(422, "invalid_field");
    assert_eq!(e["details"]["field"], "step_ms", "{e}");
    // None of this started a job; the server still answers.
    assert!(
        c.get("/api/v1/jobs")
            .await
            .json()
            .as_array()
            .unwrap()
            .is_empty()
    );
    c.get("/healthz").await.assert_status(200);
    app.stop().await;
}

#[tokio::test]
async fn oversized_bodies_are_413() {
    let app = spawn_app_with(|s| s.server.body_limit_bytes = 4096).await;
    let big = format!(r#"{{"steps": 1, "pad": "{}"}}"#, "x".repeat(10_000));
    app.client
        .post_raw(SELF_TEST, "application/json", big)
        .await
        .assert_error(413, "payload_too_large");
    app.client.get("/healthz").await.assert_status(200);
    app.client
        .post(SELF_TEST, &json!({"steps": 1}))
        .await
        .assert_status(202);
    app.stop().await;
}
