//! The stream hub ([`StreamHub`]): named topics, each a bounded broadcast ring of
//! events, that any part of the server publishes to (jobs, assessments, live
//! sessions, runs) and that subscribers (the websocket endpoint `api::stream`,
//! in-process consumers, tests) read from. No HTTP here: the websocket protocol
//! lives in `api::stream`, which turns events into text frames.
//!
//! **Publishing** (from anywhere, sync, never blocks): `hub.publish("runs/42",
//! "trajectory", json!({...}))`. A topic nobody listens to costs nothing (events are
//! dropped, not retained). **Bounded fan-out**: each topic buffers
//! `stream.topic_buffer` events; a slow subscriber falls behind in the ring and is
//! told how many events it missed (`lagged`), memory never grows.
//!
//! Modules that accept client writes on a topic prefix (e.g. `live/` observations)
//! register a [`PublishHandler`] with [`StreamHub::on_publish`]. The hub does not
//! authenticate: the websocket front end (`api::stream`) calls a handler only for a
//! connection that presented a valid bearer token, as HTTP writes must.

use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use bytes::Bytes;
use parking_lot::Mutex;
use serde_json::{Value, json};
use tokio::sync::broadcast;

use crate::store::{now_micros, rfc3339};

/// One published event, serialised once and shared by every subscriber.
#[derive(Clone, Debug)]
pub struct StreamEvent {
    /// Topic it was published on.
    pub topic: String,
    /// Event kind (`progress`, `status`, `trajectory` …).
    pub kind: String,
    /// Hub-wide sequence number.
    pub seq: u64,
    /// The event's position in the cluster's event log (`cluster_events.seq`),
    /// for events that went through it (a worker's run and job events): the
    /// message carries it as `log_seq`, and a client resumes after it.
    pub log_seq: Option<i64>,
    /// The complete `{"op":"event",…}` message as UTF-8 JSON text (shared, not copied,
    /// per subscriber).
    pub text: Bytes,
}

/// Topic → bounded broadcast ring. Cheap to clone.
#[derive(Clone)]
pub struct StreamHub {
    inner: Arc<HubInner>,
}

struct HubInner {
    topics: Mutex<HashMap<String, broadcast::Sender<Arc<StreamEvent>>>>,
    topic_buffer: usize,
    seq: AtomicU64,
    published: AtomicU64,
    delivered: AtomicU64,
    lagged: AtomicU64,
    clients: AtomicU64,
    closing: tokio::sync::watch::Sender<bool>,
    handlers: Mutex<Vec<(String, PublishHandler)>>,
}

/// Handles a client's `publish` message on a topic (called on the async executor:
/// it must be quick and must not block — validate and hand the work on). `Ok(ack)`
/// fields are merged into the `accepted` status reply; `Err((code, message))`
/// becomes an `error` reply. The socket stays open either way.
pub type PublishHandler = Arc<dyn Fn(&str, Value) -> Result<Value, (String, String)> + Send + Sync>;

/// `{"op":"event","topic","kind","seq","ts","data"}`, plus `log_seq` for a
/// logged event and `"replay": true` for a replayed one.
fn event_message(
    topic: &str,
    kind: &str,
    seq: u64,
    ts_us: i64,
    data: Value,
    log_seq: Option<i64>,
    replay: bool,
) -> Value {
    let mut msg = json!({
        "op": "event", "topic": topic, "kind": kind, "seq": seq,
        "ts": rfc3339(ts_us), "data": data,
    });
    if let Some(l) = log_seq {
        msg["log_seq"] = json!(l);
    }
    if replay {
        msg["replay"] = json!(true);
    }
    msg
}

/// Counters for `/metrics`.
#[derive(Clone, Copy, Debug, Default)]
pub struct HubStats {
    /// Events published (on any topic).
    pub published: u64,
    /// Events handed to a client's queue.
    pub delivered: u64,
    /// Events skipped by slow clients (sum of `lagged` counts).
    pub lagged: u64,
    /// Connected websocket clients.
    pub clients: u64,
    /// Topics with at least one subscriber.
    pub topics: u64,
}

impl StreamHub {
    /// A hub whose topics buffer `topic_buffer` events each.
    pub fn new(topic_buffer: usize) -> Self {
        StreamHub {
            inner: Arc::new(HubInner {
                topics: Mutex::new(HashMap::new()),
                topic_buffer: topic_buffer.max(1),
                seq: AtomicU64::new(0),
                published: AtomicU64::new(0),
                delivered: AtomicU64::new(0),
                lagged: AtomicU64::new(0),
                clients: AtomicU64::new(0),
                closing: tokio::sync::watch::Sender::new(false),
                handlers: Mutex::new(Vec::new()),
            }),
        }
    }

    /// Publishes an event; returns how many subscribers it reached (0 when nobody
    /// listens: the event is dropped). Never blocks; callable from any thread.
    pub fn publish(&self, topic: &str, kind: &str, data: Value) -> usize {
        self.publish_inner(topic, kind, data, None)
    }

    /// [`StreamHub::publish`] for an event stored in the cluster's event log at
    /// `log_seq` (the message carries `"log_seq"`).
    pub fn publish_logged(&self, topic: &str, kind: &str, data: Value, log_seq: i64) -> usize {
        self.publish_inner(topic, kind, data, Some(log_seq))
    }

    fn publish_inner(&self, topic: &str, kind: &str, data: Value, log_seq: Option<i64>) -> usize {
        let seq = self.inner.seq.fetch_add(1, Ordering::Relaxed) + 1;
        self.inner.published.fetch_add(1, Ordering::Relaxed);
        let mut topics = self.inner.topics.lock();
        let Some(tx) = topics.get(topic) else {
            return 0;
        };
        let ev = Arc::new(StreamEvent {
            topic: topic.into(),
            kind: kind.into(),
            seq,
            log_seq,
            text: Bytes::from(
                event_message(topic, kind, seq, now_micros(), data, log_seq, false).to_string(),
            ),
        });
        match tx.send(ev) {
            Ok(n) => n,
            Err(_) => {
                topics.remove(topic);
                0
            }
        }
    }

    /// The message of a stored event replayed to one client that resumed a
    /// subscription (`"replay": true`, numbered by this hub like a live event,
    /// `ts` the time it was written).
    pub fn replay_message(
        &self,
        topic: &str,
        kind: &str,
        data: &Value,
        log_seq: i64,
        written_us: i64,
    ) -> Value {
        let seq = self.inner.seq.fetch_add(1, Ordering::Relaxed) + 1;
        event_message(
            topic,
            kind,
            seq,
            written_us,
            data.clone(),
            Some(log_seq),
            true,
        )
    }

    /// A receiver of a topic's future events (for in-process consumers and tests).
    pub fn subscribe(&self, topic: &str) -> broadcast::Receiver<Arc<StreamEvent>> {
        let mut topics = self.inner.topics.lock();
        if let Some(tx) = topics.get(topic) {
            return tx.subscribe();
        }
        let (tx, rx) = broadcast::channel(self.inner.topic_buffer);
        topics.insert(topic.to_string(), tx);
        rx
    }

    /// Topics with subscribers, sorted, with their subscriber counts.
    pub fn topics(&self) -> Vec<(String, usize)> {
        let mut v: Vec<(String, usize)> = self
            .inner
            .topics
            .lock()
            .iter()
            .map(|(k, tx)| (k.clone(), tx.receiver_count()))
            .filter(|(_, n)| *n > 0)
            .collect();
        v.sort();
        v
    }

    /// Lets clients `publish` on topics starting with `prefix` (e.g. `live/`): their
    /// messages go to `handler`. Registering the same prefix again replaces it.
    pub fn on_publish(&self, prefix: &str, handler: PublishHandler) {
        let mut hs = self.inner.handlers.lock();
        hs.retain(|(p, _)| p != prefix);
        hs.push((prefix.to_string(), handler));
    }

    /// The handler registered for the longest prefix of `topic`, if any.
    pub fn publish_handler(&self, topic: &str) -> Option<PublishHandler> {
        self.inner
            .handlers
            .lock()
            .iter()
            .filter(|(p, _)| topic.starts_with(p.as_str()))
            .max_by_key(|(p, _)| p.len())
            .map(|(_, h)| h.clone())
    }

    /// Closes every websocket client (code 1001, "server shutting down"); used at shutdown.
    pub fn close_all(&self) {
        self.inner.closing.send_replace(true);
    }

    /// A receiver that turns `true` when [`StreamHub::close_all`] was called.
    pub fn closing(&self) -> tokio::sync::watch::Receiver<bool> {
        self.inner.closing.subscribe()
    }

    /// Counts a connected client (`+1`) or a disconnected one (`-1`) for the stats.
    pub fn client_connected(&self, connected: bool) {
        if connected {
            self.inner.clients.fetch_add(1, Ordering::Relaxed);
        } else {
            self.inner.clients.fetch_sub(1, Ordering::Relaxed);
        }
    }

    /// Counts an event handed to a subscriber's queue.
    pub fn count_delivered(&self) {
        self.inner.delivered.fetch_add(1, Ordering::Relaxed);
    }

    /// Counts events a slow subscriber skipped.
    pub fn count_lagged(&self, missed: u64) {
        self.inner.lagged.fetch_add(missed, Ordering::Relaxed);
    }

    /// Counters for `/metrics`.
    pub fn stats(&self) -> HubStats {
        HubStats {
            published: self.inner.published.load(Ordering::Relaxed),
            delivered: self.inner.delivered.load(Ordering::Relaxed),
            lagged: self.inner.lagged.load(Ordering::Relaxed),
            clients: self.inner.clients.load(Ordering::Relaxed),
            topics: self.topics().len() as u64,
        }
    }
}

/// Checks a topic name: 1–200 characters of `A-Z a-z 0-9 _ - . / :`.
pub fn validate_topic(topic: &str) -> Result<(), String> {
    if topic.is_empty() || topic.len() > 200 {
        return Err("topic must be 1 to 200 characters".into());
    }
    if let Some(c) = topic
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || "_-./:".contains(*c)))
    {
        return Err(format!(
            "topic contains `{c}`; allowed: letters, digits and _ - . / :"
        ));
    }
    Ok(())
}
