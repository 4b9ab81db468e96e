//! The cluster's event log (`cluster_events`, issue 23): stream events written by
//! the node that produced them (a worker), read in `seq` order by the nodes that
//! serve websocket clients. On Postgres each append also sends
//! `NOTIFY alpaca_events, '<seq>'` in its transaction (delivered at commit), so
//! listeners wake at once; the rows stay, so a node that missed a notification
//! (or reconnected) catches up from the last `seq` it relayed.

use serde_json::Value;

use super::{DbRow, Store, StoreResult, now_micros};

/// The Postgres notification channel of [`Store::append_event`].
pub const EVENTS_CHANNEL: &str = "alpaca_events";

/// The Postgres advisory lock key that orders appends (`pg_advisory_xact_lock`).
const EVENTS_LOCK: i64 = 0x616c_7061_6361_0023;

/// One stored event.
#[derive(Clone, Debug, PartialEq)]
pub struct ClusterEvent {
    /// Log position (increasing).
    pub seq: i64,
    /// Stream topic (`runs/<id>` …).
    pub topic: String,
    /// Event kind.
    pub kind: String,
    /// Event data.
    pub data: Value,
    /// The node that wrote it.
    pub node: String,
}

fn row_to_event(r: &DbRow) -> StoreResult<ClusterEvent> {
    Ok(ClusterEvent {
        seq: r.try_get("seq")?,
        topic: r.try_get("topic")?,
        kind: r.try_get("kind")?,
        data: serde_json::from_str(&r.try_get::<String, _>("data")?)?,
        node: r.try_get("node")?,
    })
}

impl Store {
    /// Appends an event (and notifies listeners on Postgres); returns its `seq`.
    pub async fn append_event(
        &self,
        topic: &str,
        kind: &str,
        data: &Value,
        node: &str,
    ) -> StoreResult<i64> {
        let data = serde_json::to_string(data)?;
        with_pool!(self, p => {
            let mut tx = p.begin().await?;
            if self.is_postgres() {
                // One appender at a time (the lock ends with the transaction): a
                // `seq` is taken and committed before the next is taken, so a reader
                // that has seen `seq` n never later finds a smaller one committing.
                sqlx::query("SELECT pg_advisory_xact_lock($1)")
                    .bind(EVENTS_LOCK)
                    .execute(&mut *tx)
                    .await?;
            }
            let seq: i64 = sqlx::query_scalar(
                "INSERT INTO cluster_events (topic, kind, data, node, created_at) \
                 VALUES ($1, $2, $3, $4, $5) RETURNING seq",
            )
            .bind(topic)
            .bind(kind)
            .bind(&data)
            .bind(node)
            .bind(now_micros())
            .fetch_one(&mut *tx)
            .await?;
            if self.is_postgres() {
                sqlx::query("SELECT pg_notify($1, $2)")
                    .bind(EVENTS_CHANNEL)
                    .bind(seq.to_string())
                    .execute(&mut *tx)
                    .await?;
            }
            tx.commit().await?;
            Ok(seq)
        })
    }

    /// Up to `limit` events with `seq > after`, in order.
    pub async fn events_after(&self, after: i64, limit: usize) -> StoreResult<Vec<ClusterEvent>> {
        let rows = with_pool!(self, p => sqlx::query(
            "SELECT * FROM cluster_events WHERE seq > $1 ORDER BY seq LIMIT $2",
        )
        .bind(after)
        .bind(limit.clamp(1, 10_000) as i64)
        .fetch_all(p)
        .await?
        .into_iter()
        .map(DbRow::from)
        .collect::<Vec<_>>());
        rows.iter().map(row_to_event).collect()
    }

    /// Up to `limit` events of `topic` with `seq > after`, in order (what a
    /// websocket client that resumes a subscription is sent first).
    pub async fn topic_events_after(
        &self,
        topic: &str,
        after: i64,
        limit: usize,
    ) -> StoreResult<Vec<(ClusterEvent, i64)>> {
        let rows = with_pool!(self, p => sqlx::query(
            "SELECT * FROM cluster_events WHERE topic = $1 AND seq > $2 ORDER BY seq LIMIT $3",
        )
        .bind(topic)
        .bind(after)
        .bind(limit.clamp(1, 10_000) as i64)
        .fetch_all(p)
        .await?
        .into_iter()
        .map(DbRow::from)
        .collect::<Vec<_>>());
        rows.iter()
            .map(|r| Ok((row_to_event(r)?, r.try_get::<i64, _>("created_at")?)))
            .collect()
    }

    /// The first `seq` still stored (`None` when the log is empty): a resume
    /// point before it has lost events to pruning.
    pub async fn first_event_seq(&self) -> StoreResult<Option<i64>> {
        let v: Option<i64> = with_pool!(self, p => sqlx::query_scalar(
            "SELECT MIN(seq) FROM cluster_events",
        )
        .fetch_one(p)
        .await?);
        Ok(v)
    }

    /// Deletes the events written before `before_us` (µs since the epoch), but
    /// always keeps the newest one (its `seq` is where a restarted relay starts);
    /// answers how many went.
    pub async fn prune_events(&self, before_us: i64) -> StoreResult<u64> {
        let done = with_pool!(self, p => super::backend::Affected::from(sqlx::query(
            "DELETE FROM cluster_events WHERE created_at < $1 \
             AND seq < (SELECT MAX(seq) FROM cluster_events)",
        )
        .bind(before_us)
        .execute(p)
        .await?));
        Ok(done.rows_affected())
    }

    /// The last `seq` written (0 when none).
    pub async fn last_event_seq(&self) -> StoreResult<i64> {
        let v: Option<i64> = with_pool!(self, p => sqlx::query_scalar(
            "SELECT MAX(seq) FROM cluster_events",
        )
        .fetch_one(p)
        .await?);
        Ok(v.unwrap_or(0))
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_support::temp_store;
    use serde_json::json;

    #[tokio::test]
    async fn events_come_back_in_order_after_a_seq() {
        let (store, _dir) = temp_store().await;
        assert_eq!(store.last_event_seq().await.unwrap(), 0);
        let a = store
            .append_event("runs/1", "trajectory", &json!({"idx": 0}), "w1")
            .await
            .unwrap();
        let b = store
            .append_event("runs/1", "status", &json!({"status": "succeeded"}), "w2")
            .await
            .unwrap();
        assert!(b > a);
        assert_eq!(store.last_event_seq().await.unwrap(), b);
        let all = store.events_after(0, 10).await.unwrap();
        assert_eq!(all.len(), 2);
        assert_eq!(
            (all[0].kind.as_str(), all[0].data["idx"].as_i64()),
            ("trajectory", Some(0))
        );
        let rest = store.events_after(a, 10).await.unwrap();
        assert_eq!((rest.len(), rest[0].node.as_str()), (1, "w2"));
        let c = store
            .append_event("runs/2", "trajectory", &json!({"idx": 0}), "w1")
            .await
            .unwrap();
        let of1 = store.topic_events_after("runs/1", 0, 10).await.unwrap();
        assert_eq!(
            of1.iter().map(|(e, _)| e.seq).collect::<Vec<_>>(),
            vec![a, b]
        );
        assert!(
            store
                .topic_events_after("runs/1", b, 10)
                .await
                .unwrap()
                .is_empty()
        );
        assert_eq!(store.first_event_seq().await.unwrap(), Some(a));
        // Pruning everything older than now keeps the newest row only.
        let gone = store
            .prune_events(crate::store::now_micros() + 1)
            .await
            .unwrap();
        assert_eq!(gone, 2);
        assert_eq!(store.first_event_seq().await.unwrap(), Some(c));
        assert_eq!(store.last_event_seq().await.unwrap(), c);
        assert_eq!(store.prune_events(0).await.unwrap(), 0);
    }
}
