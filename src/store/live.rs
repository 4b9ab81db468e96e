//! Durable live sessions (issue 21, item 5): the `live_sessions` row of each ET-GOA
//! live session (mode, status, scenario, resolved monitor settings, its last status
//! document as `summary`, the stored trajectory) and the `live_events` rows of every
//! event it published (`seq` counts from 1 within a session).
//!
//! [`Store::interrupt_live_sessions`] marks the rows a previous process left
//! `starting`/`running` as `interrupted`; [`Store::update_live_session`] only
//! changes rows that are still `starting`/`running`, so a process that outlived its
//! successor cannot resurrect a session the successor marked interrupted.

use serde_json::Value;

use super::backend::Affected;
use super::{DbRow, Store, StoreError, StoreResult, TrajectoryCursor, now_micros, rfc3339};

/// Statuses of a session that is (or was, for a process that is gone) in progress.
const UNFINISHED: &str = "('starting', 'running')";

/// A stored live session.
#[derive(Clone, Debug)]
pub struct LiveSessionRow {
    /// Session id.
    pub id: String,
    /// Application id.
    pub app: String,
    /// `simulated` or `external`.
    pub mode: String,
    /// `starting`, `running`, `ended`, `failed` or `interrupted`.
    pub status: String,
    /// The scenario (JSON).
    pub scenario: Value,
    /// The resolved ET-GOA settings (JSON).
    pub monitor: Value,
    /// The last status document the session wrote.
    pub summary: Value,
    /// Its stored trajectory, once it ended with one.
    pub trajectory_id: Option<String>,
    /// Created (µs since the epoch).
    pub created_at: i64,
    /// Last written (µs since the epoch).
    pub updated_at: i64,
}

impl LiveSessionRow {
    /// Its position in the newest-first listing.
    pub fn cursor(&self) -> TrajectoryCursor {
        TrajectoryCursor {
            created_at: self.created_at,
            id: self.id.clone(),
        }
    }

    /// `created_at` as RFC 3339.
    pub fn created_at_text(&self) -> String {
        rfc3339(self.created_at)
    }

    /// `updated_at` as RFC 3339.
    pub fn updated_at_text(&self) -> String {
        rfc3339(self.updated_at)
    }
}

/// One stored event of a session.
#[derive(Clone, Debug, PartialEq)]
pub struct LiveEventRow {
    /// Position within the session (1, 2, …).
    pub seq: i64,
    /// Control step it belongs to.
    pub t: i64,
    /// `assessment`, `observation`, `si`, `trigger`, `error` or `end`.
    pub kind: String,
    /// The event's data, as published.
    pub data: Value,
    /// Written (µs since the epoch).
    pub created_at: i64,
}

/// A new live session row.
#[derive(Clone, Debug)]
pub struct NewLiveSession<'a> {
    /// Session id.
    pub id: &'a str,
    /// Application id.
    pub app: &'a str,
    /// `simulated` or `external`.
    pub mode: &'a str,
    /// Initial status.
    pub status: &'a str,
    /// The scenario.
    pub scenario: &'a Value,
    /// The resolved ET-GOA settings.
    pub monitor: &'a Value,
    /// The initial status document.
    pub summary: &'a Value,
}

const SESSION_COLUMNS: &str =
    "id, app, mode, status, scenario, monitor, summary, trajectory_id, created_at, updated_at";

fn row_to_session(r: &DbRow) -> StoreResult<LiveSessionRow> {
    Ok(LiveSessionRow {
        id: r.try_get("id")?,
        app: r.try_get("app")?,
        mode: r.try_get("mode")?,
        status: r.try_get("status")?,
        scenario: serde_json::from_str(&r.try_get::<String, _>("scenario")?)?,
        monitor: serde_json::from_str(&r.try_get::<String, _>("monitor")?)?,
        summary: serde_json::from_str(&r.try_get::<String, _>("summary")?)?,
        trajectory_id: r.try_get("trajectory_id")?,
        created_at: r.try_get("created_at")?,
        updated_at: r.try_get("updated_at")?,
    })
}

impl Store {
    /// Stores a new session row.
    pub async fn insert_live_session(&self, s: &NewLiveSession<'_>) -> StoreResult<()> {
        let now = now_micros();
        let scenario = serde_json::to_string(s.scenario)?;
        let monitor = serde_json::to_string(s.monitor)?;
        let summary = serde_json::to_string(s.summary)?;
        with_pool!(self, p => Affected::from(sqlx::query(
            "INSERT INTO live_sessions (id, app, mode, status, scenario, monitor, summary, \
             trajectory_id, created_at, updated_at) VALUES ($1, $2, $3, $4, $5, $6, $7, NULL, $8, $8)",
        )
        .bind(s.id)
        .bind(s.app)
        .bind(s.mode)
        .bind(s.status)
        .bind(&scenario)
        .bind(&monitor)
        .bind(&summary)
        .bind(now)
        .execute(p)
        .await?));
        Ok(())
    }

    /// Appends events and rewrites the session's status and summary (and its
    /// trajectory when given) in one transaction. The row changes only while it is
    /// `starting`/`running`; returns false when it was not (events are kept anyway).
    pub async fn record_live_progress(
        &self,
        id: &str,
        events: &[LiveEventRow],
        status: &str,
        summary: &Value,
        trajectory_id: Option<&str>,
    ) -> StoreResult<bool> {
        let summary = serde_json::to_string(summary)?;
        let data = events
            .iter()
            .map(|e| serde_json::to_string(&e.data))
            .collect::<Result<Vec<_>, _>>()?;
        with_pool!(self, p => {
        let mut tx = p.begin().await?;
        for (e, data) in events.iter().zip(&data) {
            sqlx::query(
                "INSERT INTO live_events (session_id, seq, t, kind, data, created_at) \
                 VALUES ($1, $2, $3, $4, $5, $6)",
            )
            .bind(id)
            .bind(e.seq)
            .bind(e.t)
            .bind(&e.kind)
            .bind(data)
            .bind(e.created_at)
            .execute(&mut *tx)
            .await?;
        }
        let changed = sqlx::query(&format!(
            "UPDATE live_sessions SET status = $2, summary = $3, \
             trajectory_id = COALESCE($4, trajectory_id), updated_at = $5 \
             WHERE id = $1 AND status IN {UNFINISHED}"
        ))
        .bind(id)
        .bind(status)
        .bind(&summary)
        .bind(trajectory_id)
        .bind(now_micros())
        .execute(&mut *tx)
        .await?
        .rows_affected();
        tx.commit().await?;
        Ok(changed > 0)
        })
    }

    /// Marks every `starting`/`running` session `interrupted` (at start-up: the
    /// process that ran them is gone); returns how many.
    pub async fn interrupt_live_sessions(&self) -> StoreResult<u64> {
        let sql = format!(
            "UPDATE live_sessions SET status = 'interrupted', updated_at = $1 \
             WHERE status IN {UNFINISHED}"
        );
        let done = with_pool!(self, p => Affected::from(sqlx::query(&sql)
        .bind(now_micros())
        .execute(p)
        .await?));
        Ok(done.rows_affected())
    }

    /// One session, or [`StoreError::NotFound`].
    pub async fn get_live_session(&self, id: &str) -> StoreResult<LiveSessionRow> {
        let sql = format!("SELECT {SESSION_COLUMNS} FROM live_sessions WHERE id = $1");
        let row = with_pool!(self, p => sqlx::query(&sql)
        .bind(id)
        .fetch_optional(p)
        .await?.map(DbRow::from))
        .ok_or_else(|| StoreError::NotFound {
            what: "live session",
            id: id.into(),
        })?;
        row_to_session(&row)
    }

    /// One page of an application's sessions, newest first (`created_at`, then
    /// `id`, descending), after `after`, optionally of one status; with the cursor of
    /// the next page when there is one.
    pub async fn page_live_sessions(
        &self,
        app: &str,
        status: Option<&str>,
        after: Option<&TrajectoryCursor>,
        limit: usize,
    ) -> StoreResult<(Vec<LiveSessionRow>, Option<TrajectoryCursor>)> {
        let limit = limit.clamp(1, 10_000);
        let sql = format!(
            "SELECT {SESSION_COLUMNS} FROM live_sessions WHERE app = $1 \
             AND ($2 IS NULL OR status = $2) \
             AND ($3 IS NULL OR created_at < $3 OR (created_at = $3 AND id < $4)) \
             ORDER BY created_at DESC, id DESC LIMIT $5"
        );
        let rows = with_pool!(self, p => sqlx::query(&sql)
        .bind(app)
        .bind(status)
        .bind(after.map(|c| c.created_at))
        .bind(after.map(|c| c.id.as_str()))
        .bind((limit + 1) as i64)
        .fetch_all(p)
        .await?.into_iter().map(DbRow::from).collect::<Vec<_>>());
        let items = rows
            .iter()
            .take(limit)
            .map(row_to_session)
            .collect::<StoreResult<Vec<_>>>()?;
        let next = if rows.len() > limit {
            items.last().map(LiveSessionRow::cursor)
        } else {
            None
        };
        Ok((items, next))
    }

    /// One page of a session's events in the order they were published (`seq`
    /// ascending), after `after_seq`, optionally of one kind; with the `seq` to
    /// continue after when there are more.
    pub async fn page_live_events(
        &self,
        id: &str,
        kind: Option<&str>,
        after_seq: i64,
        limit: usize,
    ) -> StoreResult<(Vec<LiveEventRow>, Option<i64>)> {
        let limit = limit.clamp(1, 10_000);
        let rows = with_pool!(self, p => sqlx::query(
            "SELECT seq, t, kind, data, created_at FROM live_events WHERE session_id = $1 \
             AND ($2 IS NULL OR kind = $2) AND seq > $3 ORDER BY seq ASC LIMIT $4",
        )
        .bind(id)
        .bind(kind)
        .bind(after_seq)
        .bind((limit + 1) as i64)
        .fetch_all(p)
        .await?.into_iter().map(DbRow::from).collect::<Vec<_>>());
        let items = rows
            .iter()
            .take(limit)
            .map(|r| {
                Ok(LiveEventRow {
                    seq: r.try_get("seq")?,
                    t: r.try_get("t")?,
                    kind: r.try_get("kind")?,
                    data: serde_json::from_str(&r.try_get::<String, _>("data")?)?,
                    created_at: r.try_get("created_at")?,
                })
            })
            .collect::<StoreResult<Vec<_>>>()?;
        let next = if rows.len() > limit {
            items.last().map(|e| e.seq)
        } else {
            None
        };
        Ok((items, next))
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_support::temp_store;
    use super::*;
    use serde_json::json;

    fn ev(seq: i64, kind: &str) -> LiveEventRow {
        LiveEventRow {
            seq,
            t: seq / 2,
            kind: kind.into(),
            data: json!({"t": seq / 2, "k": kind}),
            created_at: now_micros(),
        }
    }

    async fn session(store: &Store, id: &str) {
        store
            .insert_live_session(&NewLiveSession {
                id,
                app: "pusher",
                mode: "external",
                status: "running",
                scenario: &json!({"seed": 1}),
                monitor: &json!({"samples": 4}),
                summary: &json!({"observations": 0}),
            })
            .await
            .unwrap();
    }

    #[tokio::test]
    async fn events_page_in_order_and_interrupted_rows_stay_interrupted() {
        let (store, _dir) = temp_store().await;
        session(&store, "s1").await;
        let events: Vec<_> = (1..=7)
            .map(|s| ev(s, if s % 2 == 0 { "si" } else { "observation" }))
            .collect();
        assert!(
            store
                .record_live_progress("s1", &events[..4], "running", &json!({"n": 4}), None)
                .await
                .unwrap()
        );
        store
            .record_live_progress("s1", &events[4..], "running", &json!({"n": 7}), None)
            .await
            .unwrap();
        let mut seen = Vec::new();
        let mut after = 0;
        loop {
            let (items, next) = store.page_live_events("s1", None, after, 3).await.unwrap();
            assert!(items.len() <= 3);
            seen.extend(items);
            match next {
                Some(s) => after = s,
                None => break,
            }
        }
        assert_eq!(seen, events, "every event once, in order");
        let (si, next) = store
            .page_live_events("s1", Some("si"), 0, 10)
            .await
            .unwrap();
        assert_eq!((si.len(), next), (3, None));
        assert_eq!(store.get_live_session("s1").await.unwrap().summary["n"], 7);

        // A restart marks it interrupted; the old process cannot change it back.
        assert_eq!(store.interrupt_live_sessions().await.unwrap(), 1);
        assert!(
            !store
                .record_live_progress("s1", &[], "ended", &json!({"n": 8}), None)
                .await
                .unwrap()
        );
        let row = store.get_live_session("s1").await.unwrap();
        assert_eq!(
            (row.status.as_str(), &row.summary["n"]),
            ("interrupted", &json!(7))
        );
        assert!(matches!(
            store.get_live_session("nope").await,
            Err(StoreError::NotFound { .. })
        ));
    }

    #[tokio::test]
    async fn sessions_page_newest_first() {
        let (store, _dir) = temp_store().await;
        for i in 0..5 {
            session(&store, &format!("s{i}")).await;
        }
        let mut ids = Vec::new();
        let mut cursor = None;
        loop {
            let (items, next) = store
                .page_live_sessions("pusher", None, cursor.as_ref(), 2)
                .await
                .unwrap();
            ids.extend(items.into_iter().map(|s| s.id));
            match next {
                Some(c) => cursor = Some(c),
                None => break,
            }
        }
        assert_eq!(ids, ["s4", "s3", "s2", "s1", "s0"]);
        let (none, _) = store
            .page_live_sessions("pusher", Some("ended"), None, 10)
            .await
            .unwrap();
        assert!(none.is_empty());
        let (other, _) = store
            .page_live_sessions("uav", None, None, 10)
            .await
            .unwrap();
        assert!(other.is_empty());
    }
}
