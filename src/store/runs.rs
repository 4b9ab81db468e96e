//! V&V runs: one row per run (mode, status, parameters and result as JSON); its
//! trajectories and assessments point at it.

use serde::Serialize;
use serde_json::Value;

use super::backend::Affected;
use super::{DbRow, Store, StoreError, StoreResult, new_id, now_micros, parse_json_opt, rfc3339};

/// One stored run.
#[derive(Clone, Debug, Serialize, utoipa::ToSchema)]
pub struct RunRecord {
    /// Store id.
    pub id: String,
    /// Application id.
    pub app: String,
    /// Harness mode (`condition`, `replication`, `range` …).
    pub mode: String,
    /// Free-form status chosen by the owner (`running`, `done`, `failed` …).
    pub status: String,
    /// Request parameters.
    #[schema(value_type = Object)]
    pub params: Value,
    /// Result document, once there is one.
    #[schema(value_type = Option<Object>)]
    pub result: Option<Value>,
    /// Created (RFC 3339).
    pub created_at: String,
    /// Last updated (RFC 3339).
    pub updated_at: String,
}

fn row_to_run(r: &DbRow) -> StoreResult<RunRecord> {
    Ok(RunRecord {
        id: r.try_get("id")?,
        app: r.try_get("app")?,
        mode: r.try_get("mode")?,
        status: r.try_get("status")?,
        params: serde_json::from_str(&r.try_get::<String, _>("params")?)?,
        result: parse_json_opt(r.try_get("result")?)?,
        created_at: rfc3339(r.try_get("created_at")?),
        updated_at: rfc3339(r.try_get("updated_at")?),
    })
}

impl Store {
    /// Creates a run and returns its id.
    pub async fn create_run(
        &self,
        app: &str,
        mode: &str,
        status: &str,
        params: &Value,
    ) -> StoreResult<String> {
        let id = new_id();
        let now = now_micros();
        with_pool!(self, p => Affected::from(sqlx::query(
            "INSERT INTO runs (id, app, mode, status, params, result, created_at, updated_at) \
             VALUES ($1, $2, $3, $4, $5, NULL, $6, $6)",
        )
        .bind(&id)
        .bind(app)
        .bind(mode)
        .bind(status)
        .bind(serde_json::to_string(params)?)
        .bind(now)
        .execute(p)
        .await?));
        Ok(id)
    }

    /// Sets a run's status and (when given) its result.
    pub async fn update_run(
        &self,
        id: &str,
        status: &str,
        result: Option<&Value>,
    ) -> StoreResult<()> {
        let result = result.map(serde_json::to_string).transpose()?;
        let done = with_pool!(self, p => Affected::from(sqlx::query(
            "UPDATE runs SET status = $1, result = COALESCE($2, result), updated_at = $3 WHERE id = $4",
        )
        .bind(status)
        .bind(result)
        .bind(now_micros())
        .bind(id)
        .execute(p)
        .await?));
        if done.rows_affected() == 0 {
            return Err(StoreError::NotFound {
                what: "run",
                id: id.into(),
            });
        }
        Ok(())
    }

    /// One run, or NotFound.
    pub async fn get_run(&self, id: &str) -> StoreResult<RunRecord> {
        let row = with_pool!(self, p => sqlx::query("SELECT * FROM runs WHERE id = $1")
            .bind(id)
            .fetch_optional(p)
            .await?.map(DbRow::from))
        .ok_or_else(|| StoreError::NotFound {
            what: "run",
            id: id.into(),
        })?;
        row_to_run(&row)
    }

    /// The `limit` most recent runs, newest first (`app` filters when given).
    pub async fn list_runs(&self, app: Option<&str>, limit: usize) -> StoreResult<Vec<RunRecord>> {
        let rows = with_pool!(self, p => sqlx::query(
            "SELECT * FROM runs WHERE ($1 IS NULL OR app = $1) ORDER BY created_at DESC LIMIT $2",
        )
        .bind(app)
        .bind(limit.min(i64::MAX as usize) as i64)
        .fetch_all(p)
        .await?.into_iter().map(DbRow::from).collect::<Vec<_>>());
        rows.iter().map(row_to_run).collect()
    }

    /// One page of runs, newest first (ties broken by id, descending): `limit`
    /// runs after the cursor `after` (`(created_at µs, id)` of the previous
    /// page's last run), and whether more follow.
    pub async fn page_runs(
        &self,
        app: Option<&str>,
        after: Option<(i64, &str)>,
        limit: usize,
    ) -> StoreResult<(Vec<RunRecord>, bool)> {
        let (t, id) = after.unwrap_or((i64::MAX, ""));
        let rows = with_pool!(self, p => sqlx::query(
            "SELECT * FROM runs WHERE ($1 IS NULL OR app = $1) \
             AND ($2 IS NULL OR created_at < $3 OR (created_at = $3 AND id < $4)) \
             ORDER BY created_at DESC, id DESC LIMIT $5",
        )
        .bind(app)
        .bind(after.map(|_| 1i64))
        .bind(t)
        .bind(id)
        .bind((limit.min(i64::MAX as usize - 1) + 1) as i64)
        .fetch_all(p)
        .await?.into_iter().map(DbRow::from).collect::<Vec<_>>());
        let more = rows.len() > limit;
        let out: StoreResult<Vec<RunRecord>> = rows.iter().take(limit).map(row_to_run).collect();
        Ok((out?, more))
    }

    /// The `created_at` (µs) of a run, for [`Store::page_runs`] cursors.
    pub async fn run_created_micros(&self, id: &str) -> StoreResult<Option<i64>> {
        Ok(
            with_pool!(self, p => sqlx::query_scalar("SELECT created_at FROM runs WHERE id = $1")
                .bind(id)
                .fetch_optional(p)
                .await?),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_support::temp_store;
    use super::*;

    #[tokio::test]
    async fn runs_round_trip_and_own_their_trajectories() {
        let (store, _dir) = temp_store().await;
        let id = store
            .create_run("toy", "range", "running", &serde_json::json!({"n": 3}))
            .await
            .unwrap();
        let t = super::super::test_support::sample_trajectory("toy", 1);
        store.insert_trajectory(&t, Some(&id)).await.unwrap();
        store
            .update_run(&id, "done", Some(&serde_json::json!({"coverage": 0.5})))
            .await
            .unwrap();
        let run = store.get_run(&id).await.unwrap();
        assert_eq!(run.status, "done");
        assert_eq!(run.params["n"], 3);
        assert_eq!(run.result.unwrap()["coverage"], 0.5);
        assert_eq!(store.list_run_trajectories(&id).await.unwrap().len(), 1);
        assert_eq!(store.list_runs(Some("toy"), 10).await.unwrap().len(), 1);
        assert!(store.list_runs(Some("other"), 10).await.unwrap().is_empty());
        // Cursor paging: three more runs, pages of two, newest first, no repeats.
        for _ in 0..3 {
            store
                .create_run("toy", "range", "running", &serde_json::json!({}))
                .await
                .unwrap();
        }
        let (p1, more) = store.page_runs(Some("toy"), None, 2).await.unwrap();
        assert!(more && p1.len() == 2);
        let last = &p1[1];
        let t = store.run_created_micros(&last.id).await.unwrap().unwrap();
        let (p2, more) = store
            .page_runs(Some("toy"), Some((t, &last.id)), 2)
            .await
            .unwrap();
        assert!(!more && p2.len() == 2, "{} {more}", p2.len());
        let mut ids: Vec<&str> = p1.iter().chain(&p2).map(|r| r.id.as_str()).collect();
        assert!(p1[0].created_at >= p1[1].created_at && p1[1].created_at >= p2[0].created_at);
        ids.sort();
        ids.dedup();
        assert_eq!(ids.len(), 4);
        assert!(matches!(
            store.update_run("nope", "x", None).await,
            Err(StoreError::NotFound { .. })
        ));
        // Deleting the run cascades to its trajectories.
        with_pool!(store, p => sqlx::query("DELETE FROM runs WHERE id = $1")
            .bind(&id)
            .execute(p)
            .await
            .unwrap()
            .rows_affected());
        assert_eq!(store.count_trajectories("toy").await.unwrap(), 0);
    }
}
