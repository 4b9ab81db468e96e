//! Trajectories: scenario and outcome as JSON columns, the matrices as the protobuf
//! payload (`Trajectory::payload_bytes`).

use serde::Serialize;

use super::{DbRow, Store, StoreError, StoreResult, new_id, now_micros, rfc3339};
use crate::traj::{Outcome, Scenario, Trajectory};

/// A trajectory without its matrices (for listings).
#[derive(Clone, Debug, Serialize, utoipa::ToSchema)]
pub struct TrajectorySummary {
    /// Store id.
    pub id: String,
    /// V&V run it belongs to, if any.
    pub run_id: Option<String>,
    /// Application id.
    pub app: String,
    /// Policy that produced it.
    pub policy: String,
    /// Scenario seed.
    pub seed: u64,
    /// How it ended.
    pub outcome: Outcome,
    /// When it was stored (RFC 3339).
    pub created_at: String,
}

/// Filters of [`Store::page_trajectories`] (each `None` matches everything).
#[derive(Clone, Copy, Debug, Default)]
pub struct TrajectoryFilter<'a> {
    /// Only this application.
    pub app: Option<&'a str>,
    /// Only this policy.
    pub policy: Option<&'a str>,
    /// Only successful / failed episodes.
    pub success: Option<bool>,
    /// Only the trajectories of this V&V run (its own, or linked from its slots).
    pub run: Option<&'a str>,
    /// Only those stored at or after this instant (µs since the epoch).
    pub since: Option<i64>,
}

/// A position in the newest-first order of trajectories (`created_at`, then `id`,
/// both descending): a page starts after it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TrajectoryCursor {
    /// `created_at` (µs) of the last item of the previous page.
    pub created_at: i64,
    /// Its id.
    pub id: String,
}

impl TrajectoryCursor {
    /// The opaque text form (`<created_at>_<id>`).
    pub fn encode(&self) -> String {
        format!("{}_{}", self.created_at, self.id)
    }

    /// Parses [`TrajectoryCursor::encode`]'s form; `None` for anything else.
    pub fn parse(text: &str) -> Option<TrajectoryCursor> {
        let (ts, id) = text.split_once('_')?;
        // Exactly what `encode` writes (and the listing's documented pattern):
        // 1–18 digits (no sign), `_`, the id.
        if ts.is_empty() || ts.len() > 18 || !ts.bytes().all(|b| b.is_ascii_digit()) {
            return None;
        }
        let created_at = ts.parse::<i64>().ok()?;
        let id_ok = !id.is_empty()
            && id.len() <= 64
            && id.chars().all(|c| c.is_ascii_alphanumeric() || c == '-');
        id_ok.then(|| TrajectoryCursor {
            created_at,
            id: id.to_string(),
        })
    }
}

const FULL_COLUMNS: &str = "id, run_id, app, policy, scenario, outcome, payload";

/// Inserts one trajectory through `$conn` (a pool or a transaction, either
/// backend) and evaluates to its id (`?` on errors).
macro_rules! insert_one {
    ($conn:expr, $t:expr, $run_id:expr) => {{
        let t: &Trajectory = $t;
        let id = t.id.clone().unwrap_or_else(new_id);
        sqlx::query(
            "INSERT INTO trajectories (id, run_id, app, policy, seed, stochastic, success, steps, \
             scenario, outcome, payload, created_at) VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12)",
        )
        .bind(&id)
        .bind($run_id)
        .bind(&t.app)
        .bind(&t.policy)
        .bind(t.scenario.seed as i64)
        .bind(t.scenario.stochastic)
        .bind(t.outcome.success)
        .bind(t.outcome.steps as i64)
        .bind(serde_json::to_string(&t.scenario)?)
        .bind(serde_json::to_string(&t.outcome)?)
        .bind(t.payload_bytes())
        .bind(now_micros())
        .execute($conn)
        .await?;
        id
    }};
}

fn row_to_trajectory(row: &DbRow) -> StoreResult<Trajectory> {
    let id: String = row.try_get("id")?;
    let scenario: Scenario = serde_json::from_str(&row.try_get::<String, _>("scenario")?)?;
    let outcome: Outcome = serde_json::from_str(&row.try_get::<String, _>("outcome")?)?;
    let payload: Vec<u8> = row.try_get("payload")?;
    Ok(Trajectory::from_payload(
        Some(id),
        row.try_get("app")?,
        scenario,
        row.try_get("policy")?,
        outcome,
        &payload,
    )?)
}

impl Store {
    /// Stores one trajectory (its `id`, when set, is kept) and returns its id.
    #[tracing::instrument(skip(self, t), fields(app = %t.app))]
    pub async fn insert_trajectory(
        &self,
        t: &Trajectory,
        run_id: Option<&str>,
    ) -> StoreResult<String> {
        with_pool!(self, p => Ok(insert_one!(p, t, run_id)))
    }

    /// Stores many trajectories in one transaction (all or none); ids in order.
    #[tracing::instrument(skip(self, ts), fields(n = ts.len()))]
    pub async fn insert_trajectories(
        &self,
        ts: &[Trajectory],
        run_id: Option<&str>,
    ) -> StoreResult<Vec<String>> {
        with_pool!(self, p => {
            let mut tx = p.begin().await?;
            let mut ids = Vec::with_capacity(ts.len());
            for t in ts {
                ids.push(insert_one!(&mut *tx, t, run_id));
            }
            tx.commit().await?;
            Ok(ids)
        })
    }

    /// One trajectory, or [`StoreError::NotFound`].
    pub async fn get_trajectory(&self, id: &str) -> StoreResult<Trajectory> {
        let row = with_pool!(self, p => sqlx::query(&format!(
            "SELECT {FULL_COLUMNS} FROM trajectories WHERE id = $1"
        ))
        .bind(id)
        .fetch_optional(p)
        .await?.map(DbRow::from))
        .ok_or_else(|| StoreError::NotFound {
            what: "trajectory",
            id: id.into(),
        })?;
        row_to_trajectory(&row)
    }

    /// The run a trajectory belongs to (`None` when it has none), or NotFound.
    pub async fn trajectory_run_id(&self, id: &str) -> StoreResult<Option<String>> {
        let row =
            with_pool!(self, p => sqlx::query("SELECT run_id FROM trajectories WHERE id = $1")
            .bind(id)
            .fetch_optional(p)
            .await?.map(DbRow::from))
            .ok_or_else(|| StoreError::NotFound {
                what: "trajectory",
                id: id.into(),
            })?;
        Ok(row.try_get("run_id")?)
    }

    /// The `limit` most recent trajectories of an application, oldest first.
    pub async fn list_trajectories(&self, app: &str, limit: usize) -> StoreResult<Vec<Trajectory>> {
        let rows = with_pool!(self, p => sqlx::query(&format!(
            "SELECT {FULL_COLUMNS} FROM (SELECT * FROM trajectories WHERE app = $1 \
             ORDER BY created_at DESC LIMIT $2) AS recent ORDER BY created_at ASC"
        ))
        .bind(app)
        .bind(limit.min(i64::MAX as usize) as i64)
        .fetch_all(p)
        .await?.into_iter().map(DbRow::from).collect::<Vec<_>>());
        rows.iter().map(row_to_trajectory).collect()
    }

    /// All trajectories of a run, in insertion order.
    pub async fn list_run_trajectories(&self, run_id: &str) -> StoreResult<Vec<Trajectory>> {
        let rows = with_pool!(self, p => sqlx::query(&format!(
            "SELECT {FULL_COLUMNS} FROM trajectories WHERE run_id = $1 ORDER BY created_at ASC"
        ))
        .bind(run_id)
        .fetch_all(p)
        .await?.into_iter().map(DbRow::from).collect::<Vec<_>>());
        rows.iter().map(row_to_trajectory).collect()
    }

    /// Summaries (no matrices) of the `limit` most recent trajectories, newest first;
    /// `app`/`run_id` filter when given.
    pub async fn list_trajectory_summaries(
        &self,
        app: Option<&str>,
        run_id: Option<&str>,
        limit: usize,
    ) -> StoreResult<Vec<TrajectorySummary>> {
        let rows = with_pool!(self, p => sqlx::query(
            "SELECT id, run_id, app, policy, seed, outcome, created_at FROM trajectories \
             WHERE ($1 IS NULL OR app = $1) AND ($2 IS NULL OR run_id = $2) \
             ORDER BY created_at DESC LIMIT $3",
        )
        .bind(app)
        .bind(run_id)
        .bind(limit.min(i64::MAX as usize) as i64)
        .fetch_all(p)
        .await?.into_iter().map(DbRow::from).collect::<Vec<_>>());
        rows.iter()
            .map(|r| {
                Ok(TrajectorySummary {
                    id: r.try_get("id")?,
                    run_id: r.try_get("run_id")?,
                    app: r.try_get("app")?,
                    policy: r.try_get("policy")?,
                    seed: r.try_get::<i64, _>("seed")? as u64,
                    outcome: serde_json::from_str(&r.try_get::<String, _>("outcome")?)?,
                    created_at: rfc3339(r.try_get("created_at")?),
                })
            })
            .collect()
    }

    /// One page of summaries, newest first (`created_at`, then `id`, descending),
    /// starting after `after`; with the cursor of the next page when there is one.
    pub async fn page_trajectories(
        &self,
        filter: &TrajectoryFilter<'_>,
        after: Option<&TrajectoryCursor>,
        limit: usize,
    ) -> StoreResult<(Vec<TrajectorySummary>, Option<TrajectoryCursor>)> {
        let limit = limit.clamp(1, 10_000);
        let rows = with_pool!(self, p => sqlx::query(
            "SELECT id, run_id, app, policy, seed, outcome, created_at FROM trajectories \
             WHERE ($1 IS NULL OR app = $1) AND ($2 IS NULL OR policy = $2) \
             AND ($3 IS NULL OR success = $3) \
             AND ($4 IS NULL OR created_at < $4 OR (created_at = $4 AND id < $5)) \
             AND ($7 IS NULL OR run_id = $7 OR id IN \
                  (SELECT trajectory_id FROM run_items WHERE run_id = $7)) \
             AND ($8 IS NULL OR created_at >= $8) \
             ORDER BY created_at DESC, id DESC LIMIT $6",
        )
        .bind(filter.app)
        .bind(filter.policy)
        .bind(filter.success)
        .bind(after.map(|c| c.created_at))
        .bind(after.map(|c| c.id.as_str()))
        .bind((limit + 1) as i64)
        .bind(filter.run)
        .bind(filter.since)
        .fetch_all(p)
        .await?.into_iter().map(DbRow::from).collect::<Vec<_>>());
        let mut items = Vec::with_capacity(rows.len().min(limit));
        let mut last = None;
        for r in rows.iter().take(limit) {
            let created_at: i64 = r.try_get("created_at")?;
            let id: String = r.try_get("id")?;
            last = Some(TrajectoryCursor {
                created_at,
                id: id.clone(),
            });
            items.push(TrajectorySummary {
                id,
                run_id: r.try_get("run_id")?,
                app: r.try_get("app")?,
                policy: r.try_get("policy")?,
                seed: r.try_get::<i64, _>("seed")? as u64,
                outcome: serde_json::from_str(&r.try_get::<String, _>("outcome")?)?,
                created_at: rfc3339(created_at),
            });
        }
        let next = if rows.len() > limit { last } else { None };
        Ok((items, next))
    }

    /// Number of stored trajectories of an application.
    pub async fn count_trajectories(&self, app: &str) -> StoreResult<i64> {
        Ok(
            with_pool!(self, p => sqlx::query_scalar("SELECT COUNT(*) FROM trajectories WHERE app = $1")
                .bind(app)
                .fetch_one(p)
                .await?),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_support::{sample_trajectory as sample, temp_store};
    use super::*;

    #[tokio::test]
    async fn trajectories_round_trip_and_list_in_order() {
        let (store, _dir) = temp_store().await;
        let a = sample("toy", 1);
        let id = store.insert_trajectory(&a, None).await.unwrap();
        let back = store.get_trajectory(&id).await.unwrap();
        assert_eq!(back.id.as_deref(), Some(id.as_str()));
        assert_eq!(Trajectory { id: None, ..back }, a);

        let batch: Vec<_> = (2..6).map(|s| sample("toy", s)).collect();
        let ids = store.insert_trajectories(&batch, None).await.unwrap();
        store
            .insert_trajectory(&sample("other", 9), None)
            .await
            .unwrap();
        let recent = store.list_trajectories("toy", 3).await.unwrap();
        let seeds: Vec<u64> = recent.iter().map(|t| t.scenario.seed).collect();
        assert_eq!(seeds, vec![3, 4, 5]);
        assert_eq!(recent[2].id.as_deref(), Some(ids[3].as_str()));
        assert_eq!(store.count_trajectories("toy").await.unwrap(), 5);
        let sums = store
            .list_trajectory_summaries(Some("other"), None, 10)
            .await
            .unwrap();
        assert_eq!(sums.len(), 1);
        assert_eq!(sums[0].seed, 9);
        assert_eq!(
            store
                .list_trajectory_summaries(None, None, 100)
                .await
                .unwrap()
                .len(),
            6
        );
    }

    #[tokio::test]
    async fn pages_walk_every_match_once_newest_first() {
        let (store, _dir) = temp_store().await;
        let mut batch: Vec<_> = (0..7).map(|s| sample("toy", s)).collect();
        for t in batch.iter_mut().step_by(2) {
            t.policy = "external:x".into();
        }
        // One transaction: equal `created_at` values are ordered by id.
        store.insert_trajectories(&batch, None).await.unwrap();
        store
            .insert_trajectory(&sample("other", 9), None)
            .await
            .unwrap();
        let filter = TrajectoryFilter {
            app: Some("toy"),
            ..Default::default()
        };
        let mut seen = Vec::new();
        let mut cursor = None;
        loop {
            let (items, next) = store
                .page_trajectories(&filter, cursor.as_ref(), 3)
                .await
                .unwrap();
            assert!(items.len() <= 3);
            seen.extend(items.into_iter().map(|s| (s.created_at, s.id)));
            match next {
                Some(c) => {
                    assert_eq!(TrajectoryCursor::parse(&c.encode()), Some(c.clone()));
                    cursor = Some(c);
                }
                None => break,
            }
        }
        assert_eq!(seen.len(), 7);
        let mut sorted = seen.clone();
        sorted.sort_by(|a, b| b.cmp(a));
        sorted.dedup();
        assert_eq!(sorted, seen, "newest first, no repeats");
        let external = TrajectoryFilter {
            policy: Some("external:x"),
            ..filter
        };
        let (items, next) = store.page_trajectories(&external, None, 10).await.unwrap();
        assert_eq!((items.len(), next), (4, None));
        assert!(TrajectoryCursor::parse("nope").is_none());
        assert!(TrajectoryCursor::parse("12_a b").is_none());
    }

    #[tokio::test]
    async fn missing_trajectory_is_not_found_and_bad_run_is_rejected() {
        let (store, _dir) = temp_store().await;
        assert!(matches!(
            store.get_trajectory("nope").await,
            Err(StoreError::NotFound { .. })
        ));
        // Foreign keys are enforced: an unknown run id fails and stores nothing.
        assert!(
            store
                .insert_trajectory(&sample("toy", 1), Some("no-such-run"))
                .await
                .is_err()
        );
        assert_eq!(store.count_trajectories("toy").await.unwrap(), 0);
    }
}
