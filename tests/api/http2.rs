//! Early answers over HTTP/2 and HTTP/1.1 (issue 21, item 2): a 401 (no token), 403
//! (wrong token), 404 (unknown route), 405 (method not allowed), 413 (too large) or
//! 415 (not JSON) given before the request
//! body is read reaches the client with its JSON error *every* time, whatever the
//! size of the body. Each case runs in a loop: the failure was a race (h2 reset the
//! stream with `CANCEL` when the handler dropped an unread body before the response
//! was sent), not a deterministic error.

use reqwest::Version;

use crate::helpers::{TEST_TOKEN, TestApp, spawn_app_with};

/// How many times each case is sent.
const ROUNDS: usize = 60;

/// The body limit of the test server (small, so "too large" is cheap).
const LIMIT: usize = 64 * 1024;

/// A client that speaks only HTTP/2 (ALPN `h2` over TLS), or only HTTP/1.1.
fn client(app: &TestApp, version: Version) -> reqwest::Client {
    let b = reqwest::Client::builder()
        .no_proxy()
        .timeout(std::time::Duration::from_secs(20))
        .add_root_certificate(reqwest::Certificate::from_pem(&app.cert_pem).expect("PEM"))
        .tls_built_in_root_certs(false)
        .https_only(true);
    let b = if version == Version::HTTP_2 {
        b.http2_prior_knowledge()
    } else {
        b.http1_only()
    };
    b.build().expect("client builds")
}

/// One early-answer case: a POST with a body and what it must answer.
struct Case {
    name: &'static str,
    path: &'static str,
    token: Option<&'static str>,
    body_len: usize,
    /// The body the raw HTTP/2 client announces (more than the 1 MiB stream window).
    raw_len: usize,
    status: u16,
    code: &'static str,
    /// The request's `Content-Type`.
    content_type: &'static str,
}

/// A JSON body of exactly `len` bytes (`{"episodes":1,"pad":"xxx…"}`, or the bare
/// 14-byte `{"episodes":1}` the issue's curl loop sends).
fn body(len: usize) -> String {
    let bare = r#"{"episodes":1}"#;
    if len <= bare.len() {
        return bare.to_string();
    }
    let head = r#"{"episodes":1,"pad":""#;
    let pad = len.saturating_sub(head.len() + 2);
    format!("{head}{}\"}}", "x".repeat(pad))
}

/// Sends the case `ROUNDS` times; returns the failures (transport errors, wrong
/// status, wrong version or not our JSON error), described.
async fn run(
    client: &reqwest::Client,
    app: &TestApp,
    version: Version,
    case: &Case,
) -> Vec<String> {
    let mut failures = Vec::new();
    let body = body(case.body_len);
    for round in 0..ROUNDS {
        let mut rb = client
            .post(app.url(case.path))
            .header("content-type", case.content_type)
            .body(body.clone());
        if let Some(t) = case.token {
            rb = rb.bearer_auth(t);
        }
        let r = match rb.send().await {
            Ok(r) => r,
            Err(e) => {
                failures.push(format!("round {round}: no response: {e:?}"));
                continue;
            }
        };
        let (status, got_version) = (r.status().as_u16(), r.version());
        let text = match r.text().await {
            Ok(t) => t,
            Err(e) => {
                failures.push(format!(
                    "round {round}: {status} but the body failed: {e:?}"
                ));
                continue;
            }
        };
        let code = serde_json::from_str::<serde_json::Value>(&text)
            .ok()
            .and_then(|v| v["error"]["code"].as_str().map(str::to_string));
        if status != case.status || got_version != version || code.as_deref() != Some(case.code) {
            failures.push(format!(
                "round {round}: {got_version:?} {status} {code:?}: {}",
                text.chars().take(200).collect::<String>()
            ));
        }
    }
    failures
}

const JSON: &str = "application/json";

fn cases() -> Vec<Case> {
    const EPISODES: &str = "/api/v1/apps/pusher/episodes";
    vec![
        Case {
            name: "401 small",
            path: EPISODES,
            token: None,
            body_len: 14,
            raw_len: RAW_BODY,
            status: 401,
            code: "unauthorized",
            content_type: JSON,
        },
        Case {
            name: "401 large",
            path: EPISODES,
            token: None,
            body_len: 60_000,
            raw_len: RAW_BODY,
            status: 401,
            code: "unauthorized",
            content_type: JSON,
        },
        Case {
            name: "403 large",
            path: EPISODES,
            token: Some("not-the-token-xyz"),
            body_len: 60_000,
            raw_len: RAW_BODY,
            status: 403,
            code: "forbidden",
            content_type: JSON,
        },
        Case {
            name: "404 large",
            path: "/api/v1/no/such/route",
            token: Some(TEST_TOKEN),
            body_len: 60_000,
            raw_len: RAW_BODY,
            status: 404,
            code: "not_found",
            content_type: JSON,
        },
        Case {
            name: "413",
            path: EPISODES,
            token: Some(TEST_TOKEN),
            body_len: 3 * LIMIT,
            raw_len: RAW_TOO_LARGE,
            status: 413,
            code: "payload_too_large",
            content_type: JSON,
        },
        Case {
            name: "405 large",
            path: "/api/v1/apps",
            token: Some(TEST_TOKEN),
            body_len: 60_000,
            raw_len: RAW_BODY,
            status: 405,
            code: "method_not_allowed",
            content_type: JSON,
        },
        Case {
            name: "415 small",
            path: EPISODES,
            token: Some(TEST_TOKEN),
            body_len: 14,
            raw_len: RAW_BODY,
            status: 415,
            code: "unsupported_media_type",
            content_type: "text/plain",
        },
        Case {
            name: "415 large",
            path: EPISODES,
            token: Some(TEST_TOKEN),
            body_len: 60_000,
            raw_len: RAW_BODY,
            status: 415,
            code: "unsupported_media_type",
            content_type: "text/plain",
        },
        Case {
            name: "413 unauthenticated",
            path: EPISODES,
            token: None,
            body_len: 3 * LIMIT,
            raw_len: RAW_TOO_LARGE,
            status: 401,
            code: "unauthorized",
            content_type: JSON,
        },
    ]
}

async fn every_early_answer_arrives(version: Version) {
    let app = spawn_app_with(|s| s.server.body_limit_bytes = LIMIT).await;
    let client = client(&app, version);
    let mut report = Vec::new();
    for case in cases() {
        let failures = run(&client, &app, version, &case).await;
        if !failures.is_empty() {
            report.push(format!(
                "{:?} {}: {} of {ROUNDS} failed, first: {}",
                version,
                case.name,
                failures.len(),
                failures[0]
            ));
        }
    }
    // The server is fine afterwards and a good request still works on this client.
    let r = client
        .post(app.url("/api/v1/jobs/self-test"))
        .bearer_auth(TEST_TOKEN)
        .json(&serde_json::json!({"steps": 1}))
        .send()
        .await
        .expect("request");
    assert_eq!(r.status().as_u16(), 202);
    assert_eq!(r.version(), version);
    assert!(report.is_empty(), "{}", report.join("\n"));
    app.stop().await;
}

#[tokio::test]
async fn early_answers_reach_http2_clients_every_time() {
    every_early_answer_arrives(Version::HTTP_2).await;
}

#[tokio::test]
async fn early_answers_reach_http1_clients_every_time() {
    every_early_answer_arrives(Version::HTTP_11).await;
}

/// Bodies of the raw HTTP/2 client: more than hyper's 1 MiB stream window, so they
/// can only be sent whole if the server reads (drains) them; under, and over, the
/// default 2 MiB body limit of that test's server.
const RAW_BODY: usize = 1536 * 1024;
const RAW_TOO_LARGE: usize = 3 * 1024 * 1024;

/// What a raw HTTP/2 client (the `h2` crate, cleartext prior knowledge) sees when it
/// sends a POST's headers announcing `len` bytes and waits for the complete
/// answer *before* sending any of the body — so the server always answers early, no
/// race — and then sends the whole body: the status, the JSON error code, and `Ok`
/// when the upload could finish, or how the server ended the stream instead.
async fn raw_h2_early_answer(
    addr: &str,
    path: &str,
    token: Option<&str>,
    content_type: &str,
    len: usize,
) -> Result<(u16, Option<String>), String> {
    use futures::future::poll_fn;
    let tcp = tokio::net::TcpStream::connect(addr)
        .await
        .map_err(|e| format!("connect: {e}"))?;
    let (client, conn) = h2::client::handshake(tcp)
        .await
        .map_err(|e| format!("handshake: {e}"))?;
    tokio::spawn(conn);
    let mut client = client.ready().await.map_err(|e| format!("ready: {e}"))?;
    let mut req = http::Request::post(format!("http://{addr}{path}"))
        .header("content-type", content_type)
        .header("content-length", len.to_string());
    if let Some(t) = token {
        req = req.header("authorization", format!("Bearer {t}"));
    }
    let req = req.body(()).expect("request");
    let (resp, mut send) = client
        .send_request(req, false)
        .map_err(|e| format!("send_request: {e}"))?;
    let resp = resp.await.map_err(|e| format!("no response: {e}"))?;
    let status = resp.status().as_u16();
    let mut body = resp.into_body();
    let mut text = Vec::new();
    while let Some(chunk) = body.data().await {
        let chunk = chunk.map_err(|e| format!("{status}, body cut: {e}"))?;
        let _ = body.flow_control().release_capacity(chunk.len());
        text.extend_from_slice(&chunk);
    }
    let code = serde_json::from_slice::<serde_json::Value>(&text)
        .ok()
        .and_then(|v| v["error"]["code"].as_str().map(str::to_string));
    // Now the body, as flow control allows.
    let mut sent = 0usize;
    while sent < len {
        send.reserve_capacity(len - sent);
        let refused = match poll_fn(|cx| send.poll_capacity(cx)).await {
            Some(Ok(0)) => continue,
            Some(Ok(n)) => {
                let n = n.min(len - sent);
                match send.send_data(bytes::Bytes::from(vec![b' '; n]), sent + n == len) {
                    Ok(()) => {
                        sent += n;
                        continue;
                    }
                    Err(e) => e.to_string(),
                }
            }
            Some(Err(e)) => e.to_string(),
            None => "stream closed".to_string(),
        };
        let reset = match poll_fn(|cx| std::task::Poll::Ready(send.poll_reset(cx))).await {
            std::task::Poll::Ready(r) => format!("{r:?}"),
            std::task::Poll::Pending => "none seen yet".to_string(),
        };
        return Err(format!(
            "{status} {code:?} answered, then the upload was cut after {sent} of {len} bytes: {refused} (reset {reset})"
        ));
    }
    // The connection is still good.
    let mut client = client
        .ready()
        .await
        .map_err(|e| format!("ready again: {e}"))?;
    let (resp, _) = client
        .send_request(
            http::Request::get(format!("http://{addr}/healthz"))
                .body(())
                .unwrap(),
            true,
        )
        .map_err(|e| format!("second request: {e}"))?;
    let second = resp.await.map_err(|e| format!("second response: {e}"))?;
    if second.status() != 200 {
        return Err(format!("/healthz answered {}", second.status()));
    }
    Ok((status, code))
}

#[tokio::test]
async fn early_answers_let_the_http2_upload_finish() {
    // Cleartext HTTP/2 (prior knowledge) to reach the frames; TLS changes nothing
    // here. The default body limit (2 MiB).
    let app = spawn_app_with(|s| s.server.tls = false).await;
    assert_eq!(app.state.settings.server.body_limit_bytes, 2 * 1024 * 1024);
    let addr = app.base.trim_start_matches("http://").to_string();
    let rounds = 10;
    let mut report = Vec::new();
    for case in cases() {
        let mut failures = Vec::new();
        for round in 0..rounds {
            match raw_h2_early_answer(
                &addr,
                case.path,
                case.token,
                case.content_type,
                case.raw_len,
            )
            .await
            {
                Ok((status, code))
                    if status == case.status && code.as_deref() == Some(case.code) => {}
                Ok(other) => failures.push(format!("round {round}: {other:?}")),
                Err(e) => failures.push(format!("round {round}: {e}")),
            }
        }
        if !failures.is_empty() {
            report.push(format!(
                "{}: {} of {rounds} failed, first: {}",
                case.name,
                failures.len(),
                failures[0]
            ));
        }
    }
    assert!(report.is_empty(), "{}", report.join("\n"));
    app.stop().await;
}

/// A request whose body never finishes is answered 408 with our JSON error once
/// `server.request_timeout_secs` passed — over HTTP/2 (a raw `h2` client announcing
/// a body it never sends) and HTTP/1.1 (a raw TCP client sending half the
/// announced body), several times each, and the server goes on serving.
#[tokio::test]
async fn a_stalled_body_is_answered_408() {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let app = spawn_app_with(|s| {
        s.server.tls = false;
        s.server.request_timeout_secs = 1;
    })
    .await;
    let addr = app.base.trim_start_matches("http://").to_string();
    for round in 0..3 {
        // HTTP/2: headers only, the body never comes.
        let tcp = tokio::net::TcpStream::connect(&addr)
            .await
            .expect("connect");
        let (client, conn) = h2::client::handshake(tcp).await.expect("handshake");
        tokio::spawn(conn);
        let mut client = client.ready().await.expect("ready");
        let req = http::Request::post(format!("http://{addr}/api/v1/apps/pusher/episodes"))
            .header("content-type", JSON)
            .header("content-length", "100")
            .header("authorization", format!("Bearer {TEST_TOKEN}"))
            .body(())
            .unwrap();
        let (resp, _send) = client.send_request(req, false).expect("send_request");
        let t0 = std::time::Instant::now();
        let resp = tokio::time::timeout(std::time::Duration::from_secs(10), resp)
            .await
            .expect("an answer within 10 s")
            .expect("a response, not a reset");
        assert_eq!(resp.status().as_u16(), 408, "h2 round {round}");
        assert!(t0.elapsed() >= std::time::Duration::from_millis(900));
        let mut body = resp.into_body();
        let mut text = Vec::new();
        while let Some(chunk) = body.data().await {
            text.extend_from_slice(&chunk.expect("body"));
        }
        let v: serde_json::Value = serde_json::from_slice(&text).expect("JSON error");
        assert_eq!(v["error"]["code"], "timeout", "{v}");

        // HTTP/1.1: half the announced body, then silence.
        let mut tcp = tokio::net::TcpStream::connect(&addr)
            .await
            .expect("connect");
        let head = format!(
            "POST /api/v1/apps/pusher/episodes HTTP/1.1\r\nhost: {addr}\r\ncontent-type: application/json\r\nauthorization: Bearer {TEST_TOKEN}\r\ncontent-length: 100\r\n\r\n{{\"episodes\":"
        );
        tcp.write_all(head.as_bytes()).await.expect("write");
        let mut got = Vec::new();
        let _ = tokio::time::timeout(std::time::Duration::from_secs(10), async {
            let mut buf = [0u8; 4096];
            loop {
                match tcp.read(&mut buf).await {
                    Ok(0) | Err(_) => break,
                    Ok(n) => {
                        got.extend_from_slice(&buf[..n]);
                        if got.windows(4).any(|w| w == b"\r\n\r\n")
                            && String::from_utf8_lossy(&got).contains("\"timeout\"")
                        {
                            break;
                        }
                    }
                }
            }
        })
        .await;
        let text = String::from_utf8_lossy(&got);
        assert!(text.starts_with("HTTP/1.1 408"), "h1 round {round}: {text}");
        assert!(
            text.contains("\"code\":\"timeout\""),
            "h1 round {round}: {text}"
        );
    }
    assert_eq!(app.client.get("/healthz").await.status, 200);
    app.stop().await;
}
