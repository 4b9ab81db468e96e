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
//! relays only what is new. Relayed events carry their log position as
//! `log_seq`; a websocket client that reconnects (to any API node) resumes a
//! subscription after the last `log_seq` it saw (`api::stream`), replayed from
//! the log. The relay also prunes the log: rows older than
//! `cluster.event_retention_secs` go (the newest row always stays).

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
    /// Appends one event (blocking; `rt` runs the insert); answers its `seq`. A
    /// failed append is logged, not fatal (`None`): events are a view of what the
    /// store already holds.
    pub fn emit_blocking(
        &self,
        rt: &tokio::runtime::Handle,
        topic: &str,
        kind: &str,
        data: Value,
    ) -> Option<i64> {
        rt.block_on(self.store.append_event(topic, kind, &data, &self.node))
            .map_err(|e| tracing::warn!(error = %e, topic, "event not written to the cluster log"))
            .ok()
    }
}

/// How often a relay prunes the event log.
pub const PRUNE_EVERY: Duration = Duration::from_secs(60);

/// Republishes new event-log rows on `hub` until `shutdown` turns true, and
/// every [`PRUNE_EVERY`] deletes the rows older than `retention` (`None`: keeps
/// them). Returns the number of events relayed.
pub async fn relay(
    store: Store,
    hub: StreamHub,
    poll: Duration,
    retention: Option<Duration>,
    mut shutdown: watch::Receiver<bool>,
) -> u64 {
    let mut last = store.last_event_seq().await.unwrap_or(0);
    let mut relayed = 0;
    let mut pruned_at: Option<std::time::Instant> = None;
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
        if let Some(keep) = retention
            && pruned_at.is_none_or(|t| t.elapsed() >= PRUNE_EVERY)
        {
            pruned_at = Some(std::time::Instant::now());
            let before = crate::store::now_micros() - keep.as_micros().min(i64::MAX as u128) as i64;
            match store.prune_events(before).await {
                Ok(0) => {}
                Ok(n) => tracing::info!(events = n, "pruned the cluster event log"),
                Err(e) => tracing::warn!(error = %e, "pruning the event log failed"),
            }
        }
        loop {
            match store.events_after(last, 500).await {
                Ok(evs) if !evs.is_empty() => {
                    for ev in &evs {
                        hub.publish_logged(&ev.topic, &ev.kind, ev.data.clone(), ev.seq);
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
