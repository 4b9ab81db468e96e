//! The websocket stream: subscriptions, job progress events, lag reports,
//! garbage frames, keep-alive.

use std::time::Duration;

use futures::StreamExt;
use serde_json::json;
use tokio_tungstenite::tungstenite::Message;

use crate::helpers::{spawn_app, spawn_app_with};

#[tokio::test]
async fn subscriber_receives_a_jobs_progress_and_final_status() {
    // One slot: a blocker holds it, so the job under test is queued until we subscribed.
    let app = spawn_app_with(|s| s.jobs.max_concurrent = 1).await;
    let blocker = app
        .client
        .post(
            "/api/v1/jobs/self-test",
            &json!({"steps": 10000, "step_ms": 5}),
        )
        .await
        .json();
    let r = app
        .client
        .post("/api/v1/jobs/self-test", &json!({"steps": 4}))
        .await
        .assert_status(202)
        .json();
    let topic = r["topic"].as_str().unwrap().to_string();
    let mut ws = app.ws().await;
    ws.send(json!({"op": "subscribe", "topic": topic, "id": 7}))
        .await;
    let ack = ws.next().await;
    assert_eq!(
        (
            ack["op"].as_str(),
            ack["message"].as_str(),
            ack["id"].as_i64()
        ),
        (Some("status"), Some("subscribed"), Some(7))
    );
    app.client
        .post_empty(&format!(
            "/api/v1/jobs/{}/cancel",
            blocker["id"].as_str().unwrap()
        ))
        .await
        .assert_status(202);

    let mut fractions = Vec::new();
    let running = ws.next_op("event").await;
    assert_eq!(
        (running["kind"].as_str(), running["data"]["status"].as_str()),
        (Some("status"), Some("running"))
    );
    assert_eq!(running["topic"], topic.as_str());
    let last = loop {
        let ev = ws.next_op("event").await;
        match ev["kind"].as_str() {
            Some("progress") => fractions.push(ev["data"]["fraction"].as_f64().unwrap()),
            Some("status") => break ev,
            other => panic!("unexpected kind {other:?}"),
        }
    };
    assert_eq!(fractions, vec![0.25, 0.5, 0.75, 1.0]);
    assert_eq!(last["data"]["status"], "succeeded");
    assert_eq!(last["data"]["result"]["steps_done"], 4);
    assert!(last["seq"].as_u64().unwrap() > running["seq"].as_u64().unwrap());
    app.stop().await;
}

#[tokio::test]
async fn garbage_frames_get_error_ops_and_the_socket_stays_up() {
    let app = spawn_app().await;
    let mut ws = app.ws().await;
    ws.send_text("this is not json").await;
    let e = ws.next().await;
    assert_eq!(
        (e["op"].as_str(), e["code"].as_str()),
        (Some("error"), Some("bad_message"))
    );
    ws.send(json!([1, 2, 3])).await;
    assert_eq!(ws.next().await["op"], "error");
    ws.send(json!({"op": "fly", "id": "q1"})).await;
    let e = ws.next().await;
    assert_eq!(
        (e["op"].as_str(), e["id"].as_str()),
        (Some("error"), Some("q1"))
    );
    assert!(e["message"].as_str().unwrap().contains("fly"));
    ws.send(json!({"op": "subscribe", "id": 2})).await;
    let e = ws.next().await;
    assert_eq!(
        (e["op"].as_str(), e["id"].as_i64()),
        (Some("error"), Some(2))
    );
    assert!(e["message"].as_str().unwrap().contains("topic"));
    ws.send(json!({"op": "subscribe", "topic": "bad topic!"}))
        .await;
    assert_eq!(ws.next().await["code"], "bad_topic");
    ws.send(json!({"op": "subscribe", "topic": "a/b", "extra": 1}))
        .await;
    assert!(
        ws.next().await["message"]
            .as_str()
            .unwrap()
            .contains("extra")
    );
    ws.send_raw(Message::binary(vec![0u8, 159, 146, 150])).await;
    assert_eq!(ws.next().await["op"], "error");
    ws.send(json!({"op": "unsubscribe", "topic": "never/subscribed"}))
        .await;
    assert_eq!(ws.next().await["code"], "not_subscribed");
    // Still up: ping/pong and a real subscription work.
    ws.send(json!({"op": "ping", "id": "p"})).await;
    let p = ws.next().await;
    assert_eq!(
        (p["op"].as_str(), p["id"].as_str()),
        (Some("pong"), Some("p"))
    );
    ws.send(json!({"op": "subscribe", "topic": "runs/1"})).await;
    assert_eq!(ws.next().await["message"], "subscribed");
    app.state
        .hub
        .publish("runs/1", "trajectory", json!({"n": 1}));
    let ev = ws.next_op("event").await;
    assert_eq!(
        (ev["kind"].as_str(), ev["data"]["n"].as_i64()),
        (Some("trajectory"), Some(1))
    );
    ws.send(json!({"op": "unsubscribe", "topic": "runs/1"}))
        .await;
    assert_eq!(ws.next().await["message"], "unsubscribed");
    app.client.get("/healthz").await.assert_status(200);
    app.stop().await;
}

#[tokio::test]
async fn slow_clients_get_an_explicit_lagged_count() {
    let app = spawn_app_with(|s| {
        s.stream.topic_buffer = 4;
        s.stream.client_buffer = 1;
    })
    .await;
    let mut ws = app.ws().await;
    ws.send(json!({"op": "subscribe", "topic": "burst"})).await;
    assert_eq!(ws.next().await["message"], "subscribed");
    // Publish far more than the ring holds without yielding to the forwarder.
    for i in 0..1000 {
        app.state.hub.publish("burst", "tick", json!(i));
    }
    let mut received = 0u64;
    let mut missed = 0u64;
    let mut last_data = -1;
    while last_data != 999 {
        let m = ws.next().await;
        match m["op"].as_str() {
            Some("event") => {
                received += 1;
                last_data = m["data"].as_i64().unwrap();
            }
            Some("lagged") => {
                assert_eq!(m["topic"], "burst");
                missed += m["missed"].as_u64().unwrap();
            }
            other => panic!("unexpected {other:?}: {m}"),
        }
    }
    assert!(missed > 0, "a lag was reported");
    assert_eq!(
        received + missed,
        1000,
        "every event is either delivered or counted as missed"
    );
    assert!(
        received <= 5,
        "bounded: at most the ring (+1 in flight) was delivered, got {received}"
    );
    let m = app.client.get("/metrics").await.text;
    assert!(
        m.contains(&format!("alpaca_stream_events_lagged_total {missed}")),
        "{m}"
    );
    app.stop().await;
}

#[tokio::test]
async fn server_pings_and_drops_silent_clients() {
    // Interval 1 s: a silent client is dropped at the first tick after 3 s of
    // silence. The waits below are caps (generous for a loaded machine), not
    // margins: each returns as soon as the awaited thing happens.
    let app = spawn_app_with(|s| s.stream.ping_interval_secs = 1).await;
    let mut ws = app.ws().await;
    // A ping arrives.
    let deadline = tokio::time::Instant::now() + Duration::from_secs(30);
    loop {
        let m = tokio::time::timeout_at(deadline, ws.inner.next())
            .await
            .expect("a ping within 30 s")
            .expect("ws open")
            .expect("ws frame");
        if matches!(m, Message::Ping(_)) {
            break;
        }
    }
    // Now stay silent (no reads, so no pongs): the server drops the client (it sends
    // close 1001 "no pong within 3 ping intervals" first; our client, replying late
    // to queued pings, may see the broken pipe before that frame).
    let clients = |text: &str| {
        text.lines()
            .find(|l| l.starts_with("alpaca_stream_clients "))
            .map(str::to_string)
    };
    assert_eq!(
        clients(&app.client.get("/metrics").await.text).as_deref(),
        Some("alpaca_stream_clients 1")
    );
    let mut now = None;
    for _ in 0..300 {
        now = clients(&app.client.get("/metrics").await.text);
        if now.as_deref() == Some("alpaca_stream_clients 0") {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert_eq!(
        now.as_deref(),
        Some("alpaca_stream_clients 0"),
        "the silent client was not dropped within 30 s"
    );
    let mut ended = false;
    while let Ok(m) = tokio::time::timeout(Duration::from_secs(30), ws.inner.next()).await {
        match m {
            None | Some(Err(_)) => {
                ended = true;
                break;
            }
            Some(Ok(Message::Close(c))) => {
                let frame = c.expect("close frame");
                assert_eq!(u16::from(frame.code), 1001);
                assert!(frame.reason.contains("pong"), "{}", frame.reason);
                ended = true;
                break;
            }
            Some(Ok(_)) => {}
        }
    }
    assert!(ended, "the socket was closed by the server");
    app.stop().await;
}

#[tokio::test]
async fn a_reconnecting_client_resumes_a_subscription_from_the_event_log() {
    // An API node: the relay republishes what workers write to the event log.
    let app = spawn_app_with(|s| {
        s.cluster.role = "api".into();
        s.cluster.poll_ms = 20;
    })
    .await;
    let store = app.state.store.clone();
    let topic = "runs/resume-test";
    let mut first = app.ws().await;
    first.send(json!({"op": "subscribe", "topic": topic})).await;
    assert_eq!(first.next().await["message"], "subscribed");
    // A worker writes three events.
    for idx in 0..3 {
        store
            .append_event(topic, "trajectory", &json!({"idx": idx}), "worker-1")
            .await
            .unwrap();
    }
    let mut seen = Vec::new();
    for _ in 0..3 {
        let ev = first.next_op("event").await;
        assert!(ev.get("replay").is_none(), "{ev}");
        seen.push((
            ev["data"]["idx"].as_i64().unwrap(),
            ev["log_seq"].as_i64().unwrap(),
        ));
    }
    assert_eq!(seen.iter().map(|s| s.0).collect::<Vec<_>>(), vec![0, 1, 2]);
    // The connection drops having handed on only the first event; the client
    // reconnects and resumes after that event's log_seq.
    drop(first);
    let mut again = app.ws().await;
    again
        .send(json!({"op": "subscribe", "topic": topic, "after": seen[0].1, "id": 5}))
        .await;
    let ack = again.next().await;
    assert_eq!(
        (
            ack["message"].as_str(),
            ack["after"].as_i64(),
            ack["id"].as_i64()
        ),
        (Some("subscribed"), Some(seen[0].1), Some(5))
    );
    for (idx, log_seq) in &seen[1..] {
        let ev = again.next().await;
        assert_eq!(
            (
                ev["op"].as_str(),
                ev["replay"].as_bool(),
                ev["data"]["idx"].as_i64(),
                ev["log_seq"].as_i64()
            ),
            (Some("event"), Some(true), Some(*idx), Some(*log_seq)),
            "{ev}"
        );
    }
    let done = again.next().await;
    assert_eq!(
        (
            done["message"].as_str(),
            done["replayed"].as_u64(),
            done["log_seq"].as_i64()
        ),
        (Some("resumed"), Some(2), Some(seen[2].1))
    );
    // Live events follow, each once.
    store
        .append_event(topic, "status", &json!({"status": "succeeded"}), "worker-1")
        .await
        .unwrap();
    let live = again.next_op("event").await;
    assert_eq!(
        (live["kind"].as_str(), live.get("replay").is_none()),
        (Some("status"), true)
    );
    assert!(live["log_seq"].as_i64().unwrap() > seen[2].1);
    // Bad resume points are refused; the socket stays open.
    for bad in [
        json!({"op": "subscribe", "topic": "runs/other", "after": -1}),
        json!({"op": "subscribe", "topic": "runs/other", "after": "x"}),
        json!({"op": "unsubscribe", "topic": topic, "after": 3}),
    ] {
        again.send(bad.clone()).await;
        let e = again.next_op("error").await;
        assert_eq!(e["code"], "bad_message", "{bad}: {e}");
    }
    // Resuming from before what the log still holds says so first.
    store
        .prune_events(alpaca::store::now_micros() + 1)
        .await
        .unwrap();
    let mut late = app.ws().await;
    late.send(json!({"op": "subscribe", "topic": topic, "after": 0}))
        .await;
    assert_eq!(late.next().await["message"], "subscribed");
    let warn = late.next().await;
    assert_eq!(
        (warn["level"].as_str(), warn["message"].as_str()),
        (Some("warning"), Some("pruned")),
        "{warn}"
    );
    assert_eq!(warn["first_log_seq"].as_i64(), live["log_seq"].as_i64());
    let only = late.next().await;
    assert_eq!(
        (only["kind"].as_str(), only["replay"].as_bool()),
        (Some("status"), Some(true))
    );
    assert_eq!(late.next().await["message"], "resumed");
    app.stop().await;
}
