//! /healthz, /readyz, /metrics, request ids, config-driven plain HTTP.

use std::sync::Arc;
use std::time::Duration;

use serde_json::json;

use crate::helpers::{http_client, spawn_app, spawn_app_in, spawn_app_with};

#[tokio::test]
async fn health_ready_and_metrics_answer() {
    let app = spawn_app().await;
    let h = app.client.get("/healthz").await.assert_status(200).json();
    assert_eq!(h["status"], "ok");
    app.client.get("/readyz").await.assert_status(200);
    app.client.get("/api/v1/apps").await.assert_status(200);
    app.client.get("/nope").await.assert_status(404);
    let m = app.client.get("/metrics").await.assert_status(200);
    assert!(
        m.headers["content-type"]
            .to_str()
            .unwrap()
            .starts_with("text/plain")
    );
    assert!(
        m.text.contains(
            "alpaca_http_requests_total{method=\"GET\",route=\"/api/v1/apps\",status=\"200\"} 1"
        ),
        "{}",
        m.text
    );
    assert!(
        m.text.contains("route=\"unmatched\",status=\"404\""),
        "{}",
        m.text
    );
    assert!(m.text.contains(
        "alpaca_http_request_duration_seconds_bucket{method=\"GET\",route=\"/healthz\",le=\"+Inf\"}"
    ));
    assert!(
        m.text.contains("alpaca_jobs{status=\"running\"} 0"),
        "{}",
        m.text
    );
    assert!(m.text.contains("alpaca_stream_clients 0"));
    app.stop().await;
}

#[tokio::test]
async fn every_response_has_a_request_id_and_ours_is_echoed() {
    let app = spawn_app().await;
    let r = app.client.get("/healthz").await;
    let id = r.headers["x-request-id"].to_str().unwrap();
    assert_eq!(id.len(), 36, "uuid: {id}");
    let r = app
        .client
        .send(
            app.client
                .request(reqwest::Method::GET, "/nope")
                .header("x-request-id", "abc-123"),
        )
        .await;
    assert_eq!(r.headers["x-request-id"], "abc-123");
    app.stop().await;
}

#[tokio::test]
async fn readyz_fails_after_shutdown_starts_and_tls_is_the_default() {
    let dir = Arc::new(tempfile::tempdir().expect("temp dir"));
    let mut app = spawn_app_in(&dir, |_| {}).await;
    assert!(app.base.starts_with("https://127.0.0.1:"));
    // The generated certificate lives under data/tls and is valid for 127.0.0.1
    // (the client trusts only it, so this request proves both).
    assert!(app.data_dir.join("tls/cert.pem").is_file());
    assert!(app.data_dir.join("tls/key.pem").is_file());
    // A plain-HTTP request to the TLS port does not get an answer.
    let plain = http_client(None)
        .get(app.base.replace("https", "http") + "/healthz")
        .send()
        .await;
    assert!(plain.is_err() || plain.unwrap().status().as_u16() >= 400);
    app.client.get("/readyz").await.assert_status(200);
    app.get_in_process("/readyz").await.assert_status(200);

    // A job in flight that cannot stop at once: it checks for cancellation only
    // between its 4 s steps, so it outlives the 2 s shutdown grace of the tests.
    let r = app
        .client
        .post(
            "/api/v1/jobs/self-test",
            &json!({"steps": 2, "step_ms": 4000}),
        )
        .await
        .assert_status(202)
        .json();
    let id = r["id"].as_str().expect("job id").to_string();
    let mut status = String::new();
    for _ in 0..1000 {
        let j = app.client.get(&format!("/api/v1/jobs/{id}")).await.json();
        status = j["status"].as_str().unwrap_or_default().to_string();
        if status == "running" {
            break;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    assert_eq!(status, "running");

    // The real shutdown path (as on SIGTERM). The listener stops accepting, so
    // `/readyz` is asked in process, over the same state, until it turns 503.
    app.begin_shutdown();
    let mut ready = app.get_in_process("/readyz").await;
    for _ in 0..1000 {
        if ready.status != 200 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
        ready = app.get_in_process("/readyz").await;
    }
    let e = ready.assert_error(503, "unavailable");
    assert!(
        e["message"]
            .as_str()
            .unwrap_or_default()
            .contains("shutting down"),
        "{e}"
    );
    // From outside, nothing answers ready any more (refused, or 503).
    let outside = app.client.http.get(app.url("/readyz")).send().await;
    assert!(
        outside
            .as_ref()
            .map_or(true, |r| r.status().as_u16() == 503),
        "{outside:?}"
    );
    // The shutdown finishes cleanly and records the job that outlived the grace
    // (with the shutdown's reason, not the one a restart gives leftovers).
    app.stop().await;
    let again = spawn_app_in(&dir, |_| {}).await;
    let job = again.client.get(&format!("/api/v1/jobs/{id}")).await.json();
    assert_eq!(job["status"], "interrupted", "{job}");
    assert!(
        job["error"]
            .as_str()
            .unwrap_or_default()
            .contains("shut down before the job finished"),
        "{job}"
    );
    again.stop().await;
}

#[tokio::test]
async fn plain_http_only_when_config_says_so() {
    let app = spawn_app_with(|s| s.server.tls = false).await;
    assert!(app.base.starts_with("http://"));
    app.client.get("/healthz").await.assert_status(200);
    assert!(!app.data_dir.join("tls").exists());
    app.stop().await;
}
