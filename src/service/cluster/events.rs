//! Events across nodes (issue 23): a worker's run events go to the shared event
//! log ([`StoreEvents`], `Store::append_event`: a row with a `seq`, plus `NOTIFY`
//! on Postgres), and every API node runs [`relay`], which republishes each new
//! row on its own stream hub, so a websocket client subscribed to `runs/<id>` on
//! any API node sees the events of the workers. The stream protocol does not
//! change (the hub numbers the relayed events like its own).
//!
//! The relay wakes on `LISTEN alpaca_events` notifications (Postgres) and also
//! polls every `poll` (the SQLite fallback, and a catch-up after a lost listener
//! connection); it starts after the last stored `seq`, so a restarted API node
//! relays only what is new.

use std::time::Duration;

use serde_json::Value;
use tokio::sync::watch;

use crate::hub::StreamHub;
use crate::store::{EVENTS_CHANNEL, Pool, Store};

/// Where a worker's events go: the shared log.
#[derive(Clone)]
pub struct StoreEvents {
    /// The shared store.
    pub store: Store,
    /// This node's name (rows are tagged with it).
    pub node: String,
}

impl StoreEvents {
    /// Appends one event (blocking; `rt` runs the insert). A failed append is
    /// logged, not fatal: events are a view of what the store already holds.
    pub fn emit_blocking(&self, rt: &tokio::runtime::Handle, topic: &str, kind: &str, data: Value) {
        if let Err(e) = rt.block_on(self.store.append_event(topic, kind, &data, &self.node)) {
            tracing::warn!(error = %e, topic, "event not written to the cluster log");
        }
    }
}

/// Republishes new event-log rows on `hub` until `shutdown` turns true. Returns
/// the number of events relayed.
pub async fn relay(
    store: Store,
    hub: StreamHub,
    poll: Duration,
    mut shutdown: watch::Receiver<bool>,
) -> u64 {
    let mut last = store.last_event_seq().await.unwrap_or(0);
    let mut relayed = 0;
    let mut listener = match store.backend_pool() {
        Pool::Postgres(p) => match sqlx::postgres::PgListener::connect_with(p).await {
            Ok(mut l) => match l.listen(EVENTS_CHANNEL).await {
                Ok(()) => Some(l),
                Err(e) => {
                    tracing::warn!(error = %e, "LISTEN failed; polling the event log");
                    None
                }
            },
            Err(e) => {
                tracing::warn!(error = %e, "no listener connection; polling the event log");
                None
            }
        },
        Pool::Sqlite(_) => None,
    };
    loop {
        if *shutdown.borrow() {
            return relayed;
        }
        loop {
            match store.events_after(last, 500).await {
                Ok(evs) if !evs.is_empty() => {
                    for ev in &evs {
                        hub.publish(&ev.topic, &ev.kind, ev.data.clone());
                        last = ev.seq;
                        relayed += 1;
                    }
                }
                Ok(_) => break,
                Err(e) => {
                    tracing::warn!(error = %e, "reading the event log failed");
                    break;
                }
            }
        }
        match listener.as_mut() {
            Some(l) => {
                tokio::select! {
                    r = l.recv() => {
                        if let Err(e) = r {
                            tracing::warn!(error = %e, "event listener dropped; polling");
                        }
                    }
                    _ = tokio::time::sleep(poll) => {}
                    _ = shutdown.changed() => {}
                }
            }
            None => {
                tokio::select! {
                    _ = tokio::time::sleep(poll) => {}
                    _ = shutdown.changed() => {}
                }
            }
        }
    }
}
