//! The websocket endpoint `WS /api/v1/stream` that lets clients subscribe to the
//! topics of the stream hub ([`crate::hub::StreamHub`], re-exported here).
//!
//! **Publishing** (from anywhere, sync, never blocks): `state.hub.publish("runs/42",
//! "trajectory", json!({...}))`, or `ctx.publish(...)` inside a job. Topics in use:
//! `jobs/{id}` (kinds `status`, `progress`), `runs/{id}`, `apps/{app}/assessments`.
//! A topic nobody listens to costs nothing (events are dropped, not retained).
//!
//! **Protocol** (JSON text frames, every message an object tagged with `op`, in the
//! spirit of rosbridge / Foxglove WebSocket; an optional `id` in a request is echoed
//! in the reply):
//!
//! | client → server | server → client |
//! |---|---|
//! | `{"op":"subscribe","topic":"jobs/abc","id":1}` | `{"op":"status","level":"info","message":"subscribed","topic":"jobs/abc","id":1}` |
//! | `{"op":"unsubscribe","topic":"jobs/abc"}` | `{"op":"status","level":"info","message":"unsubscribed",…}` |
//! | `{"op":"ping","id":"x"}` | `{"op":"pong","id":"x"}` |
//! | `{"op":"publish","topic":"live/abc","data":{…},"id":2}` | `{"op":"status","level":"info","message":"accepted","topic":"live/abc","id":2,…}` or an `error` (only topics a module registered with [`StreamHub::on_publish`], e.g. `live/{id}` observations) |
//! | anything else | `{"op":"error","code":"bad_message","message":"…","id":…}` (socket stays open) |
//! | | `{"op":"event","topic":"jobs/abc","kind":"progress","seq":7,"ts":"…","data":{…}}` |
//! | | `{"op":"lagged","topic":"jobs/abc","missed":12}` — you were too slow; 12 events skipped |
//!
//! On connect the server sends `{"op":"status","level":"info","message":"connected",
//! "protocol":"alpaca.stream.v1"}`.
//!
//! **Bounded fan-out**: each topic is a `tokio::sync::broadcast` ring of
//! `stream.topic_buffer` events; each client has an outgoing queue of
//! `stream.client_buffer` messages. A slow client never grows memory: it falls
//! behind in the ring and receives a `lagged` message with the exact count it missed.
//! **Keep-alive**: the server pings every `stream.ping_interval_secs` and closes
//! (code 1001, with a reason) a client silent for 3 intervals.

use std::collections::HashMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::extract::State;
use axum::extract::ws::{CloseFrame, Message, Utf8Bytes, WebSocket, WebSocketUpgrade};
use axum::response::Response;
use futures::{SinkExt, StreamExt};
use serde_json::{Value, json};
use tokio::sync::{broadcast, mpsc};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::AppState;
pub use crate::hub::{HubStats, PublishHandler, StreamEvent, StreamHub, validate_topic};

/// The name clients can check in the `connected` status.
pub const PROTOCOL: &str = "alpaca.stream.v1";

/// Routes of this resource (`/stream`, nested under `/api/v1`).
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(stream))
}

/// Websocket stream of events (upgrade with `GET`; see the protocol in the docs page).
#[utoipa::path(
    get,
    path = "/stream",
    tag = "stream",
    responses(
        (status = 101, description = "Switching to the websocket protocol `alpaca.stream.v1`: JSON messages tagged with `op` (subscribe, unsubscribe, ping → status, event, lagged, pong, error)"),
        (status = 400, description = "Not a websocket upgrade request", body = crate::api::error::ErrorBody),
    )
)]
async fn stream(State(state): State<AppState>, ws: WebSocketUpgrade) -> Response {
    let settings = state.settings.stream.clone();
    ws.max_message_size(64 * 1024)
        .max_frame_size(64 * 1024)
        .on_upgrade(move |socket| client_session(socket, state.hub.clone(), settings))
}

async fn client_session(socket: WebSocket, hub: StreamHub, cfg: crate::config::StreamSettings) {
    hub.client_connected(true);
    let (mut sink, mut source) = socket.split();
    let (out_tx, mut out_rx) = mpsc::channel::<Message>(cfg.client_buffer.max(1));
    let writer = tokio::spawn(async move {
        while let Some(msg) = out_rx.recv().await {
            let closing = matches!(msg, Message::Close(_));
            if sink.send(msg).await.is_err() || closing {
                break;
            }
        }
        let _ = sink.close().await;
    });
    let send = |v: Value| {
        let tx = out_tx.clone();
        async move {
            tx.send(Message::Text(Utf8Bytes::from(v.to_string())))
                .await
                .is_ok()
        }
    };
    send(json!({"op": "status", "level": "info", "message": "connected", "protocol": PROTOCOL}))
        .await;

    let mut subs: HashMap<String, tokio::task::JoinHandle<()>> = HashMap::new();
    let interval = Duration::from_secs(cfg.ping_interval_secs.max(1));
    let mut ticker = tokio::time::interval_at(tokio::time::Instant::now() + interval, interval);
    let mut last_seen = Instant::now();
    let mut closing = hub.closing();
    loop {
        if *closing.borrow_and_update() {
            let _ = out_tx
                .send(Message::Close(Some(CloseFrame {
                    code: 1001,
                    reason: Utf8Bytes::from_static("server shutting down"),
                })))
                .await;
            break;
        }
        tokio::select! {
            _ = closing.changed() => continue,
            frame = source.next() => {
                let Some(Ok(frame)) = frame else { break };
                last_seen = Instant::now();
                match frame {
                    Message::Text(text) => {
                        let reply = handle_client_message(text.as_str(), &hub, &out_tx, &mut subs, &cfg);
                        if !send(reply).await { break; }
                    }
                    Message::Binary(_) => {
                        let reply = error_msg("bad_message", "binary frames are not supported; send JSON text", None);
                        if !send(reply).await { break; }
                    }
                    Message::Ping(_) | Message::Pong(_) => {}
                    Message::Close(_) => break,
                }
            }
            _ = ticker.tick() => {
                if last_seen.elapsed() > interval * 3 {
                    let _ = out_tx.send(Message::Close(Some(CloseFrame {
                        code: 1001,
                        reason: Utf8Bytes::from_static("no pong within 3 ping intervals"),
                    }))).await;
                    break;
                }
                if out_tx.send(Message::Ping(bytes::Bytes::from_static(b"alpaca"))).await.is_err() { break; }
            }
        }
    }
    for (_, task) in subs.drain() {
        task.abort();
    }
    drop(out_tx);
    let _ = tokio::time::timeout(Duration::from_secs(2), writer).await;
    hub.client_connected(false);
}

fn error_msg(code: &str, message: &str, id: Option<&Value>) -> Value {
    let mut v = json!({"op": "error", "code": code, "message": message});
    if let Some(id) = id {
        v["id"] = id.clone();
    }
    v
}

fn status_msg(message: &str, topic: &str, id: Option<&Value>) -> Value {
    let mut v = json!({"op": "status", "level": "info", "message": message, "topic": topic});
    if let Some(id) = id {
        v["id"] = id.clone();
    }
    v
}

fn handle_client_message(
    text: &str,
    hub: &StreamHub,
    out_tx: &mpsc::Sender<Message>,
    subs: &mut HashMap<String, tokio::task::JoinHandle<()>>,
    cfg: &crate::config::StreamSettings,
) -> Value {
    let msg: Value = match serde_json::from_str(text) {
        Ok(v) => v,
        Err(e) => return error_msg("bad_message", &format!("not JSON: {e}"), None),
    };
    let Some(obj) = msg.as_object() else {
        return error_msg(
            "bad_message",
            "expected a JSON object with an `op` field",
            None,
        );
    };
    let id = obj.get("id").filter(|v| !v.is_null());
    if let Some(bad) = obj
        .keys()
        .find(|k| !matches!(k.as_str(), "op" | "id" | "topic" | "data"))
    {
        return error_msg(
            "bad_message",
            &format!("unknown field `{bad}` (expected op, topic, data, id)"),
            id,
        );
    }
    let Some(op) = obj.get("op").and_then(Value::as_str) else {
        return error_msg("bad_message", "missing string field `op`", id);
    };
    let topic = || -> Result<String, Value> {
        let t = obj.get("topic").and_then(Value::as_str).ok_or_else(|| {
            error_msg(
                "bad_message",
                &format!("`{op}` needs a string field `topic`"),
                id,
            )
        })?;
        validate_topic(t).map_err(|m| error_msg("bad_topic", &m, id))?;
        Ok(t.to_string())
    };
    match op {
        "subscribe" => {
            let topic = match topic() {
                Ok(t) => t,
                Err(e) => return e,
            };
            if subs.get(&topic).is_some_and(|t| !t.is_finished()) {
                return status_msg("already subscribed", &topic, id);
            }
            if subs.len() >= cfg.max_subscriptions {
                return error_msg(
                    "too_many_subscriptions",
                    &format!("at most {} subscriptions per client", cfg.max_subscriptions),
                    id,
                );
            }
            let rx = hub.subscribe(&topic);
            let task = tokio::spawn(forward(rx, out_tx.clone(), topic.clone(), hub.clone()));
            subs.insert(topic.clone(), task);
            status_msg("subscribed", &topic, id)
        }
        "unsubscribe" => {
            let topic = match topic() {
                Ok(t) => t,
                Err(e) => return e,
            };
            match subs.remove(&topic) {
                Some(task) => {
                    task.abort();
                    status_msg("unsubscribed", &topic, id)
                }
                None => error_msg(
                    "not_subscribed",
                    &format!("not subscribed to `{topic}`"),
                    id,
                ),
            }
        }
        "publish" => {
            let topic = match topic() {
                Ok(t) => t,
                Err(e) => return e,
            };
            let Some(data) = obj.get("data") else {
                return error_msg("bad_message", "`publish` needs a field `data`", id);
            };
            let Some(handler) = hub.publish_handler(&topic) else {
                return error_msg(
                    "not_publishable",
                    &format!("topic `{topic}` does not accept published messages"),
                    id,
                );
            };
            match handler(&topic, data.clone()) {
                Ok(ack) => {
                    let mut v = status_msg("accepted", &topic, id);
                    if let (Some(o), Value::Object(extra)) = (v.as_object_mut(), ack) {
                        for (k, x) in extra {
                            o.entry(k).or_insert(x);
                        }
                    }
                    v
                }
                Err((code, message)) => {
                    let mut v = error_msg(&code, &message, id);
                    v["topic"] = Value::String(topic);
                    v
                }
            }
        }
        "ping" => {
            let mut v = json!({"op": "pong"});
            if let Some(id) = id {
                v["id"] = id.clone();
            }
            v
        }
        other => error_msg(
            "bad_message",
            &format!("unknown op `{other}` (expected subscribe, unsubscribe, publish, ping)"),
            id,
        ),
    }
}

async fn forward(
    mut rx: broadcast::Receiver<Arc<StreamEvent>>,
    out: mpsc::Sender<Message>,
    topic: String,
    hub: StreamHub,
) {
    loop {
        let msg = match rx.recv().await {
            Ok(ev) => {
                hub.count_delivered();
                Message::Text(
                    Utf8Bytes::try_from(ev.text.clone())
                        .unwrap_or_else(|_| Utf8Bytes::from_static("{}")),
                )
            }
            Err(broadcast::error::RecvError::Lagged(n)) => {
                hub.count_lagged(n);
                Message::Text(Utf8Bytes::from(
                    json!({"op": "lagged", "topic": topic, "missed": n}).to_string(),
                ))
            }
            Err(broadcast::error::RecvError::Closed) => break,
        };
        // Waits when the client's queue is full: the broadcast ring keeps the backlog
        // (bounded) and reports what fell off as `lagged`.
        if out.send(msg).await.is_err() {
            break;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn hub_delivers_and_reports_lag() {
        let hub = StreamHub::new(4);
        assert_eq!(hub.publish("t", "k", json!(1)), 0, "nobody listening");
        let mut rx = hub.subscribe("t");
        for i in 0..10 {
            hub.publish("t", "k", json!(i));
        }
        match rx.recv().await {
            Err(broadcast::error::RecvError::Lagged(n)) => assert_eq!(n, 6),
            other => panic!("expected lag, got {other:?}"),
        }
        let ev = rx.recv().await.unwrap();
        let v: Value = serde_json::from_slice(&ev.text).unwrap();
        assert_eq!(
            (v["op"].as_str(), v["data"].as_i64(), v["topic"].as_str()),
            (Some("event"), Some(6), Some("t"))
        );
        drop(rx);
        assert_eq!(hub.publish("t", "k", json!(0)), 0);
        assert!(hub.topics().is_empty());
    }

    #[test]
    fn topics_are_validated() {
        assert!(validate_topic("jobs/123e4567-e89b").is_ok());
        assert!(validate_topic("apps/pusher/assessments").is_ok());
        assert!(validate_topic("").is_err());
        assert!(validate_topic("a b").is_err());
        assert!(validate_topic(&"x".repeat(201)).is_err());
    }
}
