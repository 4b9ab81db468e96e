//! Bearer tokens on mutating endpoints: 401 without/malformed, 403 unknown, reads open.

use serde_json::json;

use crate::helpers::{spawn_app, spawn_app_with};

#[tokio::test]
async fn mutating_endpoints_need_a_valid_token() {
    let app = spawn_app().await;
    let body = json!({"steps": 1});
    let anon = app.client.without_token();
    let e = anon
        .post("/api/v1/jobs/self-test", &body)
        .await
        .assert_error(401, "unauthorized");
    assert!(e["message"].as_str().unwrap().contains("Bearer"));
    let r = anon.post("/api/v1/jobs/self-test", &body).await;
    assert_eq!(r.headers["www-authenticate"], "Bearer");
    let malformed = anon
        .send(
            anon.request(reqwest::Method::POST, "/api/v1/jobs/self-test")
                .header("authorization", "Basic Zm9vOmJhcg==")
                .json(&body),
        )
        .await;
    malformed.assert_error(401, "unauthorized");
    app.client
        .with_token("not-the-token-xyz")
        .post("/api/v1/jobs/self-test", &body)
        .await
        .assert_error(403, "forbidden");
    anon.post_empty("/api/v1/jobs/some-id/cancel")
        .await
        .assert_error(401, "unauthorized");
    // Nothing was started by the refused requests.
    assert!(
        app.client
            .get("/api/v1/jobs")
            .await
            .json()
            .as_array()
            .unwrap()
            .is_empty()
    );
    // Reads need no token; the right token works.
    anon.get("/api/v1/jobs").await.assert_status(200);
    app.client
        .post("/api/v1/jobs/self-test", &body)
        .await
        .assert_status(202);
    app.stop().await;
}

#[tokio::test]
async fn dev_token_is_generated_when_none_is_configured() {
    let app = spawn_app_with(|s| {
        s.auth.tokens.clear();
        s.auth.dev_token = true;
    })
    .await;
    let token = std::fs::read_to_string(app.data_dir.join("dev-token"))
        .unwrap()
        .trim()
        .to_string();
    assert!(token.starts_with("dev-"));
    let dev = app.state.auth.dev_token.as_ref().unwrap();
    assert!(dev.generated);
    let body = json!({"steps": 1});
    app.client
        .post("/api/v1/jobs/self-test", &body)
        .await
        .assert_error(403, "forbidden");
    app.client
        .with_token(&token)
        .post("/api/v1/jobs/self-test", &body)
        .await
        .assert_status(202);
    app.stop().await;
}
