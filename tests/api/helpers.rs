//! Test harness shared by every module of this test binary.
//!
//! ```ignore
//! use crate::helpers::{spawn_app, TEST_TOKEN};
//!
//! #[tokio::test]
//! async fn my_endpoint_works() {
//!     let app = spawn_app().await;                         // real server: TLS, random port, temp SQLite
//!     let r = app.client.post("/api/v1/things", &json!({"x": 1})).await;   // bearer token attached
//!     r.assert_status(201);
//!     let err = app.client.get("/api/v1/things/nope").await.assert_error(404, "not_found");
//!     let mut ws = app.ws().await;                         // websocket client, `connected` already read
//!     ws.send(json!({"op": "subscribe", "topic": "jobs/x"})).await;
//!     let ev = ws.next_op("event").await;                  // skips other ops, times out after 10 s
//!     app.state.store.insert_trajectory(&t, None).await;   // direct access to the same state
//!     app.stop().await;                                    // graceful shutdown
//! }
//! ```
//!
//! `spawn_app_with(|s| s.jobs.max_concurrent = 1)` adjusts settings;
//! `spawn_app_in(&dir, …)` reuses a data directory (restart tests).

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use alpaca::api::AppState;
use alpaca::config::{ConfigSources, Secret, Settings};
use alpaca::server::Server;
use futures::{SinkExt, StreamExt};
use serde_json::Value;
use tokio_tungstenite::WebSocketStream;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::protocol::Role;

/// The bearer token every test server accepts.
pub const TEST_TOKEN: &str = "test-token-0123456789";

/// A running server.
pub struct TestApp {
    /// `https://127.0.0.1:PORT`.
    pub base: String,
    /// The same state the server uses (store, jobs, hub, settings).
    pub state: AppState,
    /// Client with [`TEST_TOKEN`].
    pub client: ApiClient,
    /// The data directory (database, tls/, dev-token).
    pub data_dir: PathBuf,
    /// The self-signed certificate (PEM) the client trusts.
    pub cert_pem: Vec<u8>,
    shutdown: Option<tokio::sync::oneshot::Sender<()>>,
    task: Option<tokio::task::JoinHandle<anyhow::Result<()>>>,
    _dir: Option<Arc<tempfile::TempDir>>,
}

/// Test settings: `config/test.toml` over the defaults, a fresh data dir, TLS on,
/// port 0, [`TEST_TOKEN`].
pub fn test_settings(data_dir: &Path) -> Settings {
    let mut s = Settings::load_from(&ConfigSources {
        config_dir: Some(PathBuf::from(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/config"
        ))),
        env_name: Some("test".into()),
        file: None,
        env_vars: vec![],
    })
    .expect("test config loads");
    s.data_dir = data_dir.to_path_buf();
    s.server.port = 0;
    s.server.host = "127.0.0.1".into();
    s.server.tls = true;
    s.auth.tokens = vec![Secret::new(TEST_TOKEN)];
    s
}

/// A server on a fresh temp directory.
pub async fn spawn_app() -> TestApp {
    spawn_app_with(|_| {}).await
}

/// A server on a fresh temp directory, settings adjusted by `f`.
pub async fn spawn_app_with(f: impl FnOnce(&mut Settings)) -> TestApp {
    let dir = Arc::new(tempfile::tempdir().expect("temp dir"));
    spawn_app_in(&dir, f).await
}

/// A server on an existing temp directory (keeps it alive as long as the app).
pub async fn spawn_app_in(dir: &Arc<tempfile::TempDir>, f: impl FnOnce(&mut Settings)) -> TestApp {
    let mut settings = test_settings(dir.path());
    f(&mut settings);
    let tls = settings.server.tls;
    let server = Server::build(settings).await.expect("server builds");
    let base = server.base_url();
    let state = server.state().clone();
    let cert_pem = server
        .tls_files()
        .map(|f| std::fs::read(&f.cert).expect("cert readable"))
        .unwrap_or_default();
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let task = tokio::spawn(server.run_until(async move {
        let _ = rx.await;
    }));
    let http = http_client(if tls { Some(&cert_pem) } else { None });
    let app = TestApp {
        client: ApiClient {
            http,
            base: base.clone(),
            token: Some(TEST_TOKEN.into()),
        },
        base,
        state,
        data_dir: dir.path().to_path_buf(),
        cert_pem,
        shutdown: Some(tx),
        task: Some(task),
        _dir: Some(dir.clone()),
    };
    // Wait until it answers.
    for _ in 0..200 {
        if app.client.get("/healthz").await.status == 200 {
            return app;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    panic!("test server did not come up at {}", app.base);
}

/// A reqwest client trusting `cert_pem` (HTTP/1.1 only — the websocket upgrade needs
/// it —, no proxy).
pub fn http_client(cert_pem: Option<&[u8]>) -> reqwest::Client {
    let mut b = reqwest::Client::builder()
        .no_proxy()
        .http1_only()
        .timeout(Duration::from_secs(20));
    if let Some(pem) = cert_pem {
        b = b
            .add_root_certificate(reqwest::Certificate::from_pem(pem).expect("valid PEM"))
            .tls_built_in_root_certs(false)
            .https_only(true);
    }
    b.build().expect("client builds")
}

impl TestApp {
    /// Full URL of a path.
    pub fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    /// Graceful shutdown (as on SIGTERM); waits for it to finish.
    pub async fn stop(mut self) {
        if let Some(tx) = self.shutdown.take() {
            let _ = tx.send(());
        }
        if let Some(task) = self.task.take() {
            task.await
                .expect("server task")
                .expect("server shut down cleanly");
        }
    }

    /// Starts the graceful shutdown (as on SIGTERM) without waiting for it; a later
    /// [`TestApp::stop`] waits for it to finish.
    pub fn begin_shutdown(&mut self) {
        if let Some(tx) = self.shutdown.take() {
            let _ = tx.send(());
        }
    }

    /// `GET path` answered in process by the router over the same state, without
    /// the network: what the server answers once its listener has closed (during
    /// the graceful shutdown) or before it opens.
    pub async fn get_in_process(&self, path: &str) -> Resp {
        use tower::ServiceExt;
        let req = axum::http::Request::get(path)
            .body(axum::body::Body::empty())
            .expect("request builds");
        let r = alpaca::api::router(self.state.clone())
            .oneshot(req)
            .await
            .expect("the router is infallible");
        let status = r.status().as_u16();
        let headers = r.headers().clone();
        let body = axum::body::to_bytes(r.into_body(), usize::MAX)
            .await
            .expect("body read");
        Resp {
            status,
            headers,
            text: String::from_utf8_lossy(&body).into_owned(),
        }
    }

    /// A websocket client on `/api/v1/stream`, authenticated with [`TEST_TOKEN`] on
    /// the upgrade (the `connected` status already read).
    pub async fn ws(&self) -> WsClient {
        self.ws_of(&self.client).await
    }

    /// A websocket client on `/api/v1/stream` without any token (reads only).
    pub async fn ws_anon(&self) -> WsClient {
        self.ws_of(&self.client.without_token()).await
    }

    /// A websocket client of `client` (its token, if any, in the `Authorization`
    /// header of the upgrade), the `connected` status already read.
    pub async fn ws_of(&self, client: &ApiClient) -> WsClient {
        let mut ws = WsClient::connect(client, "/api/v1/stream").await;
        let hello = ws.next().await;
        assert_eq!(hello["op"], "status", "{hello}");
        assert_eq!(hello["message"], "connected", "{hello}");
        ws
    }

    /// Polls a job until it is final (10 s at most); returns its record.
    pub async fn wait_job(&self, id: &str) -> Value {
        for _ in 0..1000 {
            let r = self.client.get(&format!("/api/v1/jobs/{id}")).await;
            let v = r.json();
            if !matches!(v["status"].as_str(), Some("queued" | "running")) {
                return v;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        panic!("job {id} did not finish");
    }
}

impl Drop for TestApp {
    fn drop(&mut self) {
        if let Some(tx) = self.shutdown.take() {
            let _ = tx.send(());
        }
    }
}

/// A response, read whole.
#[derive(Debug)]
pub struct Resp {
    /// Status code.
    pub status: u16,
    /// Headers.
    pub headers: reqwest::header::HeaderMap,
    /// Body text.
    pub text: String,
}

impl Resp {
    /// The body as JSON (panics with the body when it is not).
    pub fn json(&self) -> Value {
        serde_json::from_str(&self.text).unwrap_or_else(|e| panic!("not JSON ({e}): {}", self.text))
    }

    /// Asserts the status; returns self.
    pub fn assert_status(self, status: u16) -> Self {
        assert_eq!(self.status, status, "body: {}", self.text);
        self
    }

    /// Asserts our error shape with this status and code; returns the `error` object.
    pub fn assert_error(&self, status: u16, code: &str) -> Value {
        assert_eq!(self.status, status, "body: {}", self.text);
        let ct = self
            .headers
            .get("content-type")
            .and_then(|v| v.to_str().ok())
            .unwrap_or("");
        assert!(
            ct.starts_with("application/json"),
            "content-type {ct}, body {}",
            self.text
        );
        let v = self.json();
        let obj = v.as_object().expect("object");
        assert_eq!(obj.len(), 1, "only `error` at top level: {v}");
        let e = &v["error"];
        assert_eq!(e["code"], code, "{v}");
        assert!(e["message"].as_str().is_some_and(|m| !m.is_empty()), "{v}");
        assert!(e["details"].is_object(), "{v}");
        e.clone()
    }
}

/// A typed client for the API.
#[derive(Clone)]
pub struct ApiClient {
    /// The underlying client.
    pub http: reqwest::Client,
    /// Base URL.
    pub base: String,
    /// Bearer token sent with every request, if any.
    pub token: Option<String>,
}

impl ApiClient {
    /// The same client without a token.
    pub fn without_token(&self) -> ApiClient {
        ApiClient {
            token: None,
            ..self.clone()
        }
    }

    /// The same client with another token.
    pub fn with_token(&self, token: &str) -> ApiClient {
        ApiClient {
            token: Some(token.into()),
            ..self.clone()
        }
    }

    /// A request builder with the token attached.
    pub fn request(&self, method: reqwest::Method, path: &str) -> reqwest::RequestBuilder {
        let mut rb = self.http.request(method, format!("{}{path}", self.base));
        if let Some(t) = &self.token {
            rb = rb.bearer_auth(t);
        }
        rb
    }

    /// Sends and reads the whole response.
    pub async fn send(&self, rb: reqwest::RequestBuilder) -> Resp {
        let r = rb.send().await.expect("request sent");
        let status = r.status().as_u16();
        let headers = r.headers().clone();
        let text = r.text().await.expect("body read");
        Resp {
            status,
            headers,
            text,
        }
    }

    /// `GET path`.
    pub async fn get(&self, path: &str) -> Resp {
        self.send(self.request(reqwest::Method::GET, path)).await
    }

    /// `POST path` with a JSON body.
    pub async fn post(&self, path: &str, body: &Value) -> Resp {
        self.send(self.request(reqwest::Method::POST, path).json(body))
            .await
    }

    /// `POST path` with a raw body and content type.
    pub async fn post_raw(
        &self,
        path: &str,
        content_type: &str,
        body: impl Into<reqwest::Body>,
    ) -> Resp {
        self.send(
            self.request(reqwest::Method::POST, path)
                .header("content-type", content_type)
                .body(body),
        )
        .await
    }

    /// `POST path` without a body.
    pub async fn post_empty(&self, path: &str) -> Resp {
        self.send(self.request(reqwest::Method::POST, path)).await
    }
}

/// A websocket client (JSON text messages).
pub struct WsClient {
    /// The socket.
    pub inner: WebSocketStream<reqwest::Upgraded>,
}

impl WsClient {
    /// Opens a websocket on `path` through the client's TLS connection (reqwest
    /// HTTP/1.1 upgrade), sending the client's token (if any) as `Authorization`.
    pub async fn connect(client: &ApiClient, path: &str) -> WsClient {
        let mut headers = Vec::new();
        if let Some(t) = &client.token {
            headers.push(("authorization".to_string(), format!("Bearer {t}")));
        }
        let (ws, _) = WsClient::connect_with(client, path, &headers).await;
        ws
    }

    /// Opens a websocket on `path` with exactly these extra upgrade headers (the
    /// client's token is not added); returns it with the 101 response's headers.
    pub async fn connect_with(
        client: &ApiClient,
        path: &str,
        headers: &[(String, String)],
    ) -> (WsClient, reqwest::header::HeaderMap) {
        let mut rb = client.http.get(format!("{}{path}", client.base));
        for (k, v) in headers {
            rb = rb.header(k.as_str(), v.as_str());
        }
        let resp = rb
            .header("connection", "upgrade")
            .header("upgrade", "websocket")
            .header("sec-websocket-version", "13")
            .header("sec-websocket-key", "dGhlIHNhbXBsZSBub25jZQ==")
            .send()
            .await
            .expect("upgrade request sent");
        assert_eq!(resp.status().as_u16(), 101, "websocket upgrade refused");
        let response_headers = resp.headers().clone();
        let upgraded = resp.upgrade().await.expect("upgraded");
        let ws = WsClient {
            inner: WebSocketStream::from_raw_socket(upgraded, Role::Client, None).await,
        };
        (ws, response_headers)
    }

    /// Sends a JSON message.
    pub async fn send(&mut self, v: Value) {
        self.inner
            .send(Message::text(v.to_string()))
            .await
            .expect("ws send");
    }

    /// Sends a raw text frame.
    pub async fn send_text(&mut self, s: &str) {
        self.inner
            .send(Message::text(s.to_string()))
            .await
            .expect("ws send");
    }

    /// Sends a raw frame.
    pub async fn send_raw(&mut self, m: Message) {
        self.inner.send(m).await.expect("ws send");
    }

    /// The next JSON text message (10 s at most; pings are answered by the library).
    pub async fn next(&mut self) -> Value {
        let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
        loop {
            let msg = tokio::time::timeout_at(deadline, self.inner.next())
                .await
                .expect("ws message within 10 s")
                .expect("ws open")
                .expect("ws frame");
            match msg {
                Message::Text(t) => return serde_json::from_str(t.as_str()).expect("JSON message"),
                Message::Close(c) => panic!("socket closed: {c:?}"),
                _ => continue,
            }
        }
    }

    /// The next message with this `op`, skipping others.
    pub async fn next_op(&mut self, op: &str) -> Value {
        loop {
            let v = self.next().await;
            if v["op"] == op {
                return v;
            }
        }
    }
}
