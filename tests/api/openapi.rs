//! The OpenAPI document lists every route; the docs page renders it.

use crate::helpers::spawn_app;

/// Every route the foundation serves (other modules add theirs to the same document).
const ROUTES: &[(&str, &str)] = &[
    ("get", "/healthz"),
    ("get", "/readyz"),
    ("get", "/metrics"),
    ("get", "/api/v1/openapi.json"),
    ("get", "/api/v1/docs"),
    ("get", "/api/v1/apps"),
    ("get", "/api/v1/apps/{app}"),
    ("get", "/api/v1/jobs"),
    ("get", "/api/v1/jobs/{id}"),
    ("post", "/api/v1/jobs/{id}/cancel"),
    ("post", "/api/v1/jobs/self-test"),
    ("get", "/api/v1/stream"),
];

#[tokio::test]
async fn openapi_document_parses_and_lists_every_route() {
    let app = spawn_app().await;
    let doc = app
        .client
        .get("/api/v1/openapi.json")
        .await
        .assert_status(200)
        .json();
    assert!(
        doc["openapi"].as_str().unwrap().starts_with("3."),
        "{}",
        doc["openapi"]
    );
    assert_eq!(doc["info"]["title"], "alpaca");
    let paths = doc["paths"].as_object().unwrap();
    for (method, path) in ROUTES {
        let op = paths.get(*path).and_then(|p| p.get(*method));
        assert!(op.is_some(), "{method} {path} missing from the document");
        assert!(
            op.unwrap()["responses"]
                .as_object()
                .is_some_and(|r| !r.is_empty())
        );
    }
    // Every documented GET without path parameters really is served.
    for (path, item) in paths {
        if item.get("get").is_some() && !path.contains('{') && path != "/api/v1/stream" {
            let status = app.client.get(path).await.status;
            assert_eq!(status, 200, "GET {path}");
        }
    }
    // Mutating operations require the bearer token and document 401/403.
    let cancel = &paths["/api/v1/jobs/{id}/cancel"]["post"];
    assert_eq!(cancel["security"][0]["bearer"], serde_json::json!([]));
    assert!(cancel["responses"].get("401").is_some() && cancel["responses"].get("403").is_some());
    assert!(doc["components"]["securitySchemes"]["bearer"]["scheme"] == "bearer");
    assert!(doc["components"]["schemas"]["ErrorBody"].is_object());
    app.stop().await;
}

#[tokio::test]
async fn docs_page_is_self_contained_html_listing_routes() {
    let app = spawn_app().await;
    let r = app.client.get("/api/v1/docs").await.assert_status(200);
    assert!(
        r.headers["content-type"]
            .to_str()
            .unwrap()
            .starts_with("text/html")
    );
    for (_, path) in ROUTES {
        assert!(
            r.text.contains(&format!("<code>{path}</code>")),
            "{path} not on the docs page"
        );
    }
    assert!(
        !r.text.contains("http://") && !r.text.contains("https://"),
        "no external resources"
    );
    assert!(!r.text.contains("<script"), "no scripts needed");
    app.stop().await;
}
