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
//! in the reply). Each client op is a *read* (open to anyone, like HTTP `GET`) or a
//! *write* (needs a bearer token, like every HTTP write); [`CLIENT_OPS`] is the table
//! the dispatcher enforces:
//!
//! | client → server | access | server → client |
//! |---|---|---|
//! | `{"op":"subscribe","topic":"jobs/abc","id":1}` | read | `{"op":"status","level":"info","message":"subscribed","topic":"jobs/abc","id":1}` |
//! | `{"op":"subscribe","topic":"runs/abc","after":41}` (resume) | read | `subscribed`, then the stored events of the topic after `log_seq` 41 (`"replay": true`), then `{"op":"status","level":"info","message":"resumed","topic":…,"replayed":n,"log_seq":…}`, then live events |
//! | `{"op":"unsubscribe","topic":"jobs/abc"}` | read | `{"op":"status","level":"info","message":"unsubscribed",…}` |
//! | `{"op":"ping","id":"x"}` | read | `{"op":"pong","id":"x"}` |
//! | `{"op":"auth","token":"…","id":3}` | open | `{"op":"status","level":"info","message":"authenticated","id":3}`, or `{"op":"error","code":"forbidden",…}` (the connection is then *not* authenticated, whatever it was before) |
//! | `{"op":"publish","topic":"live/abc","data":{…},"id":2}` | **write** | `{"op":"status","level":"info","message":"accepted","topic":"live/abc","id":2,…}` or an `error` (only topics a module registered with [`StreamHub::on_publish`], e.g. `live/{id}` observations); without a token `{"op":"error","code":"unauthorized",…}`, with a refused one `{"op":"error","code":"forbidden",…}` |
//! | anything else | | `{"op":"error","code":"bad_message","message":"…","id":…}` (socket stays open) |
//! | | | `{"op":"event","topic":"jobs/abc","kind":"progress","seq":7,"ts":"…","data":{…}}` (plus `"log_seq":41` for an event of the cluster's event log) |
//! | | | `{"op":"lagged","topic":"jobs/abc","missed":12}` — you were too slow; 12 events skipped |
//!
//! On connect the server sends `{"op":"status","level":"info","message":"connected",
//! "protocol":"alpaca.stream.v1","authenticated":true|false}`.
//!
//! **Resuming** (issue 23): the events that went through the cluster's event log
//! (`cluster_events`: everything worker nodes publish — a queued run's
//! trajectories, metrics and status, a job's progress) carry `log_seq`, their
//! position in the log, the same on every API node. A client that lost its
//! connection reconnects (to any API node) and subscribes with `"after": <the
//! last log_seq it saw>`: the events of that topic stored after it are sent first
//! (in order, each with `"replay": true`), then the `resumed` status, then live
//! events; a live event already replayed is not sent twice. When the log was
//! pruned past the resume point (`cluster.event_retention_secs`) a
//! `{"op":"status","level":"warning","message":"pruned",…,"first_log_seq":n}`
//! comes first. Events published on the node itself (a single `all` node's runs
//! and jobs, live sessions) are not logged: there `after` replays nothing.
//!
//! **Authentication** (the same tokens as the HTTP API, [`super::auth`]): a write op
//! is accepted once the connection carries a valid token, given either on the upgrade
//! request — the `Authorization: Bearer <token>` header, or, for browsers that cannot
//! set headers, the subprotocols `Sec-WebSocket-Protocol: alpaca.stream.v1,
//! bearer.<token>` (`new WebSocket(url, ["alpaca.stream.v1", "bearer." + token])`;
//! the server answers with the protocol `alpaca.stream.v1`, never the token) — or
//! later with an `auth` op. The `Authorization` header, when present, decides over a
//! `bearer.` subprotocol. A missing, malformed or unknown token does not refuse the
//! upgrade (reads stay open): the writes are refused with an `error` naming the reason
//! (`unauthorized`: none given; `forbidden`: the one given is not valid) and the socket
//! stays open.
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
use axum::http::{HeaderMap, header};
use axum::response::Response;
use futures::{SinkExt, StreamExt};
use serde_json::{Value, json};
use tokio::sync::{broadcast, mpsc, oneshot};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::AppState;
use super::auth::{self, Tokens};
pub use crate::hub::{HubStats, PublishHandler, StreamEvent, StreamHub, validate_topic};
use crate::store::Store;

/// The name clients can check in the `connected` status, and the websocket
/// subprotocol the server selects when a client offers it.
pub const PROTOCOL: &str = "alpaca.stream.v1";

/// The prefix of the subprotocol that carries a bearer token (`bearer.<token>`), for
/// clients (browsers) that cannot set an `Authorization` header on the upgrade.
pub const BEARER_PROTOCOL_PREFIX: &str = "bearer.";

/// What a client op needs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OpAccess {
    /// Reads (or authenticates): open to every client, as HTTP `GET` is.
    Open,
    /// Changes state: needs a valid bearer token, as every HTTP write does.
    Write,
}

/// Every op a client may send and what it needs: the one table the dispatcher checks
/// before running an op (an op missing here is refused as unknown).
pub const CLIENT_OPS: &[(&str, OpAccess)] = &[
    ("subscribe", OpAccess::Open),
    ("unsubscribe", OpAccess::Open),
    ("ping", OpAccess::Open),
    ("auth", OpAccess::Open),
    ("publish", OpAccess::Write),
];

/// The access an op needs, `None` for an unknown op.
pub fn op_access(op: &str) -> Option<OpAccess> {
    CLIENT_OPS.iter().find(|(o, _)| *o == op).map(|(_, a)| *a)
}

/// A connection's credentials, as the upgrade request or the last `auth` op left them.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Credentials {
    /// No token given: reads only.
    Anonymous,
    /// A token was given and refused: reads only. `code` is the HTTP API's for the
    /// same credentials (`unauthorized`: malformed, `forbidden`: unknown token).
    Refused {
        /// `unauthorized` or `forbidden`.
        code: String,
        /// Why, naming where the token came from.
        reason: String,
    },
    /// A valid token: reads and writes.
    Authenticated,
}

impl Credentials {
    /// The credentials of an upgrade request: its `Authorization` header if it has
    /// one, else a `bearer.<token>` subprotocol, else none.
    pub fn from_upgrade(tokens: &Tokens, headers: &HeaderMap) -> Credentials {
        if let Some(value) = headers.get(header::AUTHORIZATION) {
            return match auth::check_authorization(tokens, Some(value)) {
                Ok(()) => Credentials::Authenticated,
                Err(e) => Credentials::refused(e, "Authorization header"),
            };
        }
        let offered = headers
            .get_all(header::SEC_WEBSOCKET_PROTOCOL)
            .iter()
            .filter_map(|v| v.to_str().ok())
            .flat_map(|v| v.split(','))
            .map(str::trim)
            .find_map(|p| p.strip_prefix(BEARER_PROTOCOL_PREFIX));
        match offered {
            None => Credentials::Anonymous,
            Some(token) => Credentials::from_token(tokens, token, "the `bearer.` subprotocol"),
        }
    }

    fn from_token(tokens: &Tokens, token: &str, source: &str) -> Credentials {
        match auth::check_token(tokens, token) {
            Ok(()) => Credentials::Authenticated,
            Err(e) => Credentials::refused(e, source),
        }
    }

    fn refused(e: super::ApiError, source: &str) -> Credentials {
        Credentials::Refused {
            code: e.code,
            reason: format!("{source}: {}", e.message),
        }
    }

    /// Whether writes are allowed.
    pub fn is_authenticated(&self) -> bool {
        *self == Credentials::Authenticated
    }

    /// The refusal of a write op `op` under these credentials (`None`: allowed).
    fn refuse_write(&self, op: &str, id: Option<&Value>) -> Option<Value> {
        let (code, message) = match self {
            Credentials::Authenticated => return None,
            Credentials::Anonymous => (
                "unauthorized",
                format!(
                    "`{op}` changes state and needs a bearer token: send `Authorization: Bearer \
                     <token>` (or the subprotocol `{BEARER_PROTOCOL_PREFIX}<token>`) on the \
                     upgrade request, or {{\"op\":\"auth\",\"token\":\"<token>\"}} first"
                ),
            ),
            Credentials::Refused { code, reason: why } => (
                code.as_str(),
                format!(
                    "`{op}` changes state and needs a valid bearer token; {why}; send a valid \
                     one with {{\"op\":\"auth\",\"token\":\"<token>\"}}"
                ),
            ),
        };
        let mut v = error_msg(code, &message, id);
        v["refused_op"] = Value::String(op.to_string());
        Some(v)
    }
}

/// Routes of this resource (`/stream`, nested under `/api/v1`).
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(stream))
}

/// Websocket stream of events (upgrade with `GET`; see the protocol in the docs page).
#[utoipa::path(
    get,
    path = "/stream",
    tag = "stream",
    description = "Websocket upgrade to the protocol `alpaca.stream.v1`: JSON messages tagged with `op`. \
Reads are open to every client: `subscribe`, `unsubscribe`, `ping` (→ `status`, `event`, `lagged`, `pong`, `error`). \
A `subscribe` with `\"after\": <log_seq>` resumes a subscription: the topic's events of the cluster's event log after that \
position are replayed first (`\"replay\": true`), then a `resumed` status, then live events (events of the log carry `log_seq`). \
Writes (`publish`, e.g. observations into an external live session on `live/{id}`) need the same bearer token \
as HTTP writes: on the upgrade (`Authorization: Bearer <token>`, or the subprotocols \
`alpaca.stream.v1, bearer.<token>` for browsers, answered with `alpaca.stream.v1`) or with an \
`{\"op\":\"auth\",\"token\":\"<token>\"}` message; otherwise they are refused with an `error` \
(`unauthorized` without a token, `forbidden` with an invalid one) and the socket stays open.",
    params(
        ("authorization" = Option<String>, Header, description = "`Bearer <token>`: allows the write ops (`publish`)"),
        ("sec-websocket-protocol" = Option<String>, Header, description = "`alpaca.stream.v1` and, for browsers, `bearer.<token>` (allows the write ops)"),
    ),
    responses(
        (status = 101, description = "Switching to the websocket protocol `alpaca.stream.v1`: JSON messages tagged with `op` (subscribe, unsubscribe, ping, auth → status, event, lagged, pong, error; publish needs a token)"),
        (status = 400, description = "Not a websocket upgrade request", body = crate::api::error::ErrorBody),
    )
)]
async fn stream(
    State(state): State<AppState>,
    headers: HeaderMap,
    ws: WebSocketUpgrade,
) -> Response {
    let settings = state.settings.stream.clone();
    let credentials = Credentials::from_upgrade(&state.auth, &headers);
    let tokens = state.auth.clone();
    ws.protocols([PROTOCOL])
        .max_message_size(64 * 1024)
        .max_frame_size(64 * 1024)
        .on_upgrade(move |socket| {
            client_session(
                socket,
                state.hub.clone(),
                state.store.clone(),
                settings,
                tokens,
                credentials,
            )
        })
}

async fn client_session(
    socket: WebSocket,
    hub: StreamHub,
    store: Store,
    cfg: crate::config::StreamSettings,
    tokens: Arc<Tokens>,
    mut credentials: Credentials,
) {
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
    send(json!({
        "op": "status", "level": "info", "message": "connected", "protocol": PROTOCOL,
        "authenticated": credentials.is_authenticated(),
    }))
    .await;

    let mut subs: HashMap<String, tokio::task::JoinHandle<()>> = HashMap::new();
    // Resumed subscriptions wait for their `subscribed` reply to go out first.
    let mut starts: Vec<oneshot::Sender<()>> = Vec::new();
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
                        let mut client = Client { hub: &hub, store: &store, out_tx: &out_tx, subs: &mut subs, starts: &mut starts, cfg: &cfg, tokens: &tokens, credentials: &mut credentials };
                        let reply = client.handle(text.as_str());
                        if !send(reply).await { break; }
                        for go in starts.drain(..) {
                            let _ = go.send(());
                        }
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

/// One client's side of the protocol: its subscriptions and credentials.
struct Client<'a> {
    hub: &'a StreamHub,
    store: &'a Store,
    out_tx: &'a mpsc::Sender<Message>,
    subs: &'a mut HashMap<String, tokio::task::JoinHandle<()>>,
    starts: &'a mut Vec<oneshot::Sender<()>>,
    cfg: &'a crate::config::StreamSettings,
    tokens: &'a Tokens,
    credentials: &'a mut Credentials,
}

impl Client<'_> {
    /// Handles one text frame; returns the reply.
    fn handle(&mut self, text: &str) -> Value {
        let Client {
            hub,
            store,
            out_tx,
            subs,
            starts,
            cfg,
            tokens,
            credentials,
        } = self;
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
        if let Some(bad) = obj.keys().find(|k| {
            !matches!(
                k.as_str(),
                "op" | "id" | "topic" | "data" | "token" | "after"
            )
        }) {
            return error_msg(
                "bad_message",
                &format!("unknown field `{bad}` (expected op, topic, data, token, after, id)"),
                id,
            );
        }
        let Some(op) = obj.get("op").and_then(Value::as_str) else {
            return error_msg("bad_message", "missing string field `op`", id);
        };
        let Some(access) = op_access(op) else {
            let known: Vec<&str> = CLIENT_OPS.iter().map(|(o, _)| *o).collect();
            return error_msg(
                "bad_message",
                &format!("unknown op `{op}` (expected {})", known.join(", ")),
                id,
            );
        };
        // The one auth rule: checked here, before the op looks at its topic or data.
        if access == OpAccess::Write
            && let Some(refusal) = credentials.refuse_write(op, id)
        {
            return refusal;
        }
        if op != "subscribe" && obj.contains_key("after") {
            return error_msg(
                "bad_message",
                &format!("`after` belongs to the `subscribe` op, not `{op}`"),
                id,
            );
        }
        if op != "auth" && obj.contains_key("token") {
            return error_msg(
                "bad_message",
                &format!("`token` belongs to the `auth` op, not `{op}`"),
                id,
            );
        }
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
                let after = match obj.get("after") {
                    None | Some(Value::Null) => None,
                    Some(v) => match v.as_i64().filter(|n| *n >= 0) {
                        Some(n) => Some(n),
                        None => {
                            return error_msg(
                                "bad_message",
                                "`after` must be a non-negative integer: the last `log_seq` received",
                                id,
                            );
                        }
                    },
                };
                // Subscribed before the replay reads the log: an event logged in
                // between is in both, and `forward` drops the live copy.
                let rx = hub.subscribe(&topic);
                let task = match after {
                    None => tokio::spawn(forward(
                        rx,
                        out_tx.clone(),
                        topic.clone(),
                        hub.clone(),
                        None,
                    )),
                    Some(after) => {
                        let (go_tx, go_rx) = oneshot::channel();
                        starts.push(go_tx);
                        tokio::spawn(resume(
                            rx,
                            out_tx.clone(),
                            topic.clone(),
                            hub.clone(),
                            (*store).clone(),
                            after,
                            go_rx,
                        ))
                    }
                };
                subs.insert(topic.clone(), task);
                let mut v = status_msg("subscribed", &topic, id);
                if let Some(a) = after {
                    v["after"] = json!(a);
                }
                v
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
            "auth" => {
                let Some(token) = obj
                    .get("token")
                    .and_then(Value::as_str)
                    .filter(|t| !t.is_empty())
                else {
                    return error_msg(
                        "bad_message",
                        "`auth` needs a non-empty string field `token`",
                        id,
                    );
                };
                **credentials = Credentials::from_token(tokens, token, "the `auth` token");
                match &**credentials {
                    Credentials::Authenticated => {
                        let mut v =
                            json!({"op": "status", "level": "info", "message": "authenticated"});
                        if let Some(id) = id {
                            v["id"] = id.clone();
                        }
                        v
                    }
                    _ => error_msg(
                        "forbidden",
                        "the bearer token is not valid; this connection is not authenticated",
                        id,
                    ),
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
                "internal",
                &format!("op `{other}` is listed but not handled"),
                id,
            ),
        }
    }
}

/// Replays the stored events of `topic` after `after` (once `go` fires: the
/// `subscribed` reply went out), reports `resumed`, then forwards live events
/// without the ones replayed.
async fn resume(
    rx: broadcast::Receiver<Arc<StreamEvent>>,
    out: mpsc::Sender<Message>,
    topic: String,
    hub: StreamHub,
    store: Store,
    after: i64,
    go: oneshot::Receiver<()>,
) {
    let _ = go.await;
    let text = |v: Value| Message::Text(Utf8Bytes::from(v.to_string()));
    let mut last = after;
    let mut replayed = 0usize;
    match store.first_event_seq().await {
        Ok(Some(first)) if first > after + 1 => {
            let v = json!({"op": "status", "level": "warning", "message": "pruned", "topic": topic,
                "first_log_seq": first,
                "detail": format!("the event log no longer holds events before log_seq {first} \
                    (cluster.event_retention_secs): events of this topic between {after} and {first} may be lost")});
            if out.send(text(v)).await.is_err() {
                return;
            }
        }
        _ => {}
    }
    const PAGE: usize = 500;
    loop {
        match store.topic_events_after(&topic, last, PAGE).await {
            Ok(page) => {
                let n = page.len();
                for (ev, written) in page {
                    let msg = hub.replay_message(&ev.topic, &ev.kind, &ev.data, ev.seq, written);
                    if out.send(text(msg)).await.is_err() {
                        return;
                    }
                    hub.count_delivered();
                    last = ev.seq;
                    replayed += 1;
                }
                if n < PAGE {
                    break;
                }
            }
            Err(e) => {
                let v = error_msg(
                    "resume_failed",
                    &format!("reading the event log failed: {e}; live events follow"),
                    None,
                );
                if out.send(text(v)).await.is_err() {
                    return;
                }
                break;
            }
        }
    }
    let v = json!({"op": "status", "level": "info", "message": "resumed", "topic": topic,
                   "replayed": replayed, "log_seq": last});
    if out.send(text(v)).await.is_err() {
        return;
    }
    forward(rx, out, topic, hub, Some(last)).await
}

/// Forwards a subscription's live events to the client's queue (`skip_upto`:
/// drops the logged events at or before this `log_seq`, already replayed).
async fn forward(
    mut rx: broadcast::Receiver<Arc<StreamEvent>>,
    out: mpsc::Sender<Message>,
    topic: String,
    hub: StreamHub,
    skip_upto: Option<i64>,
) {
    loop {
        let msg = match rx.recv().await {
            Ok(ev) if ev.log_seq.zip(skip_upto).is_some_and(|(l, s)| l <= s) => continue,
            Ok(ev) => match Utf8Bytes::try_from(ev.text.clone()) {
                // Always UTF-8: the hub serialises each event from a `String`.
                Ok(text) => {
                    hub.count_delivered();
                    Message::Text(text)
                }
                Err(e) => {
                    tracing::error!(topic = %ev.topic, error = %e, "stream event is not UTF-8; skipped");
                    continue;
                }
            },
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
