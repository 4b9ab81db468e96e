//! One auth rule for every write (issue 21, item 4): websocket `publish` needs the
//! same bearer token as HTTP writes — on the upgrade (`Authorization` header or the
//! `bearer.<token>` subprotocol) or with an `auth` op — and an audit walks every
//! documented non-GET route and every stream op without a token.

use alpaca::api::stream::{CLIENT_OPS, OpAccess};
use rand::SeedableRng;
use serde_json::{Value, json};

use crate::helpers::{TEST_TOKEN, TestApp, WsClient, spawn_app};

/// A recorded Pusher episode's step `k` as an observation.
fn step(t: &alpaca::app::Trajectory, k: usize) -> Value {
    json!({"t": k, "state": t.states[k], "task": t.tasks[k], "action": t.actions[k - 1]})
}

/// An external Pusher live session and a recorded episode to feed it.
async fn external_session(app: &TestApp) -> (String, alpaca::app::Trajectory) {
    let a = alpaca::app::get("pusher").expect("registered");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(21);
    let sc = a
        .sample_scenario(&mut rng, &a.default_range(), false)
        .expect("scenario");
    let traj = alpaca::app::run_episode(
        a.as_ref(),
        &alpaca::app::EpisodeRequest {
            scenario: sc.clone(),
            policy: "agent".into(),
            expectations: Default::default(),
        },
    )
    .expect("episode");
    let r = app
        .client
        .post(
            "/api/v1/apps/pusher/live",
            &json!({"scenario": sc, "mode": "external", "monitor": {"samples": 4}}),
        )
        .await
        .assert_status(201);
    (r.json()["id"].as_str().unwrap().to_string(), traj)
}

/// Publishes `data` on `topic` and returns the reply (`status` or `error`).
async fn publish(ws: &mut WsClient, topic: &str, data: Value, id: &str) -> Value {
    ws.send(json!({"op": "publish", "topic": topic, "data": data, "id": id}))
        .await;
    loop {
        let v = ws.next().await;
        if v["id"] == id {
            return v;
        }
    }
}

/// Asserts a refused write: an `error` with this code, naming the op and the fix.
fn assert_refused(v: &Value, code: &str) {
    assert_eq!(
        (v["op"].as_str(), v["code"].as_str()),
        (Some("error"), Some(code)),
        "{v}"
    );
    assert_eq!(v["refused_op"], "publish", "{v}");
    let m = v["message"].as_str().unwrap();
    assert!(m.contains("bearer token") && m.contains("auth"), "{m}");
}

fn assert_accepted(v: &Value, t: usize) {
    assert_eq!(
        (v["op"].as_str(), v["message"].as_str()),
        (Some("status"), Some("accepted")),
        "{v}"
    );
    assert_eq!(v["t"], t, "{v}");
}

/// A websocket whose upgrade carries exactly `headers`; returns it with the
/// `connected` status and the 101 response's headers.
async fn ws_with(
    app: &TestApp,
    headers: &[(&str, &str)],
) -> (WsClient, Value, reqwest::header::HeaderMap) {
    let headers: Vec<(String, String)> = headers
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
    let (mut ws, h) = WsClient::connect_with(&app.client, "/api/v1/stream", &headers).await;
    let hello = ws.next().await;
    assert_eq!(hello["message"], "connected", "{hello}");
    (ws, hello, h)
}

#[tokio::test]
async fn websocket_publish_needs_the_write_token() {
    let app = spawn_app().await;
    let (id, traj) = external_session(&app).await;
    let topic = format!("live/{id}");

    // No token: refused (so is a `stop`), the socket stays open, reads still work.
    let (mut anon, hello, _) = ws_with(&app, &[]).await;
    assert_eq!(hello["authenticated"], false, "{hello}");
    let v = publish(&mut anon, &topic, step(&traj, 1), "a1").await;
    assert_refused(&v, "unauthorized");
    assert!(
        v["message"].as_str().unwrap().contains("Authorization"),
        "{v}"
    );
    let v = publish(&mut anon, &topic, json!({"stop": true}), "a2").await;
    assert_refused(&v, "unauthorized");
    // Refused before the topic is looked at: nothing is learnt about session ids.
    let v = publish(&mut anon, "live/no-such-session", step(&traj, 1), "a3").await;
    assert_refused(&v, "unauthorized");
    anon.send(json!({"op": "ping", "id": "p"})).await;
    assert_eq!(anon.next().await["op"], "pong");
    anon.send(json!({"op": "subscribe", "topic": topic, "id": "s"}))
        .await;
    assert_eq!(anon.next().await["message"], "subscribed");

    // A wrong token on the upgrade (header, subprotocol) or a malformed header.
    let bearer_wrong = "Bearer not-the-token-xyz";
    let (mut wrong, hello, _) = ws_with(&app, &[("authorization", bearer_wrong)]).await;
    assert_eq!(hello["authenticated"], false, "{hello}");
    let v = publish(&mut wrong, &topic, step(&traj, 1), "w1").await;
    assert_refused(&v, "forbidden");
    assert!(v["message"].as_str().unwrap().contains("not valid"), "{v}");
    let (mut basic, _, _) = ws_with(&app, &[("authorization", "Basic Zm9vOmJhcg==")]).await;
    let v = publish(&mut basic, &topic, step(&traj, 1), "b1").await;
    assert_refused(&v, "unauthorized");
    assert!(v["message"].as_str().unwrap().contains("malformed"), "{v}");
    let (mut wrong_proto, _, h) = ws_with(
        &app,
        &[(
            "sec-websocket-protocol",
            "alpaca.stream.v1, bearer.not-the-token-xyz",
        )],
    )
    .await;
    assert_eq!(h["sec-websocket-protocol"], "alpaca.stream.v1");
    let v = publish(&mut wrong_proto, &topic, step(&traj, 1), "wp1").await;
    assert_refused(&v, "forbidden");

    // The `auth` op: a wrong token is refused (and leaves the socket unauthenticated),
    // the right one allows the write.
    wrong
        .send(json!({"op": "auth", "token": "still-wrong-xyz", "id": "x"}))
        .await;
    let v = wrong.next().await;
    assert_eq!(
        (v["code"].as_str(), v["id"].as_str()),
        (Some("forbidden"), Some("x")),
        "{v}"
    );
    let v = publish(&mut wrong, &topic, step(&traj, 1), "w2").await;
    assert_refused(&v, "forbidden");
    anon.send(json!({"op": "auth", "id": "y"})).await;
    assert_eq!(anon.next_op("error").await["code"], "bad_message");
    anon.send(json!({"op": "auth", "token": TEST_TOKEN, "id": "z"}))
        .await;
    let v = anon.next_op("status").await;
    assert_eq!(
        (v["message"].as_str(), v["id"].as_str()),
        (Some("authenticated"), Some("z")),
        "{v}"
    );
    // Step 1 is accepted now: none of the refused publishes reached the session
    // (a queued t = 1 would make this one out of time order).
    let v = publish(&mut anon, &topic, step(&traj, 1), "a4").await;
    assert_accepted(&v, 1);
    // A later wrong `auth` takes the right away again.
    anon.send(json!({"op": "auth", "token": "wrong-again-xyz", "id": "z2"}))
        .await;
    assert_eq!(anon.next_op("error").await["code"], "forbidden");
    let v = publish(&mut anon, &topic, step(&traj, 2), "a5").await;
    assert_refused(&v, "forbidden");

    // The right token on the upgrade: the header, then the browser subprotocol (the
    // server selects `alpaca.stream.v1`, never echoes the token).
    let bearer = format!("Bearer {TEST_TOKEN}");
    let (mut ok, hello, _) = ws_with(&app, &[("authorization", bearer.as_str())]).await;
    assert_eq!(hello["authenticated"], true, "{hello}");
    let v = publish(&mut ok, &topic, step(&traj, 2), "o1").await;
    assert_accepted(&v, 2);
    let protocols = format!("alpaca.stream.v1, bearer.{TEST_TOKEN}");
    let (mut browser, hello, h) =
        ws_with(&app, &[("sec-websocket-protocol", protocols.as_str())]).await;
    assert_eq!(hello["authenticated"], true, "{hello}");
    assert_eq!(h["sec-websocket-protocol"], "alpaca.stream.v1");
    let v = publish(&mut browser, &topic, step(&traj, 3), "o2").await;
    assert_accepted(&v, 3);
    // The header decides over the subprotocol.
    let (mut both, hello, _) = ws_with(
        &app,
        &[
            ("authorization", bearer_wrong),
            ("sec-websocket-protocol", protocols.as_str()),
        ],
    )
    .await;
    assert_eq!(hello["authenticated"], false, "{hello}");
    let v = publish(&mut both, &topic, step(&traj, 4), "o3").await;
    assert_refused(&v, "forbidden");
    app.stop().await;
}

/// Fills an OpenAPI path template (`/apps/{app}/jobs/{id}`) with placeholder values.
fn fill(path: &str) -> String {
    let mut out = String::new();
    let mut in_param = false;
    for c in path.chars() {
        match c {
            '{' => {
                in_param = true;
                out.push_str("audit");
            }
            '}' => in_param = false,
            _ if !in_param => out.push(c),
            _ => {}
        }
    }
    out
}

#[tokio::test]
async fn audit_every_write_needs_a_token() {
    let app = spawn_app().await;
    let doc = app
        .client
        .get("/api/v1/openapi.json")
        .await
        .assert_status(200)
        .json();
    let anon = app.client.without_token();
    let wrong = app.client.with_token("not-the-token-xyz");
    let mut audited = Vec::new();
    for (path, item) in doc["paths"].as_object().expect("paths") {
        for (method, op) in item.as_object().unwrap() {
            let m = match method.as_str() {
                "post" => reqwest::Method::POST,
                "put" => reqwest::Method::PUT,
                "patch" => reqwest::Method::PATCH,
                "delete" => reqwest::Method::DELETE,
                _ => continue,
            };
            assert!(
                op.get("security").is_some(),
                "{method} {path} is a write but documents no security requirement"
            );
            let url = fill(path);
            for (client, status, code) in [(&anon, 401, "unauthorized"), (&wrong, 403, "forbidden")]
            {
                let r = client
                    .send(client.request(m.clone(), &url).json(&json!({})))
                    .await;
                assert!(
                    r.status == status,
                    "{method} {url} answered {} without a valid token: {}",
                    r.status,
                    r.text
                );
                r.assert_error(status, code);
            }
            audited.push(format!("{method} {path}"));
        }
    }
    // The walk saw the writes it must (the list grows with the API, never shrinks).
    for must in [
        "post /api/v1/apps/{app}/episodes",
        "post /api/v1/apps/{app}/live/{id}/observations",
        "post /api/v1/jobs/self-test",
    ] {
        assert!(
            audited.iter().any(|a| a == must),
            "{must} not in {audited:?}"
        );
    }

    // The stream: every write op is refused without a token, every open op is not.
    let mut ws = app.ws_anon().await;
    let mut writes = 0;
    for (op, access) in CLIENT_OPS {
        let mut msg = json!({"op": op, "topic": "audit/x", "data": {}, "id": op});
        if *op == "auth" {
            msg = json!({"op": op, "id": op});
        }
        ws.send(msg).await;
        let v = loop {
            let v = ws.next().await;
            if v["id"] == *op {
                break v;
            }
        };
        let refused =
            v["op"] == "error" && matches!(v["code"].as_str(), Some("unauthorized" | "forbidden"));
        match access {
            OpAccess::Write => {
                writes += 1;
                assert!(
                    refused,
                    "stream op `{op}` was not refused without a token: {v}"
                );
                assert_eq!(v["code"], "unauthorized", "{v}");
            }
            OpAccess::Open => assert!(!refused, "read op `{op}` needs no token: {v}"),
        }
    }
    assert!(writes >= 1, "`publish` is a write op");
    app.stop().await;
}
