//! V&V run items: one row per trajectory slot of a run (`run_items`), holding the
//! prediction made before the episode ran (`made_at`) and, once it ran, the stored
//! trajectory's id and the actual outcome; plus the job link of a run (`runs.job_id`).

use serde::Serialize;
use serde_json::Value;

use super::backend::Affected;
use super::{DbRow, Store, StoreError, StoreResult, now_micros, parse_json_opt, rfc3339};

/// One stored run item.
#[derive(Clone, Debug, Serialize)]
pub struct RunItem {
    /// Run id.
    pub run_id: String,
    /// Position in the run (0-based).
    pub idx: i64,
    /// Named condition it was drawn from (condition mode), if any.
    pub condition: Option<String>,
    /// The scenario.
    pub scenario: Value,
    /// The prediction document.
    pub prediction: Value,
    /// When the prediction was stored (µs since the epoch).
    pub made_at: i64,
    /// The stored trajectory, once simulated.
    pub trajectory_id: Option<String>,
    /// The actual outcome document, once simulated.
    pub actual: Option<Value>,
    /// When the actual outcome was stored (µs).
    pub completed_at: Option<i64>,
}

impl RunItem {
    /// `made_at` as RFC 3339.
    pub fn made_at_text(&self) -> String {
        rfc3339(self.made_at)
    }
}

fn row_to_item(r: &DbRow) -> StoreResult<RunItem> {
    Ok(RunItem {
        run_id: r.try_get("run_id")?,
        idx: r.try_get("idx")?,
        condition: r.try_get("condition")?,
        scenario: serde_json::from_str(&r.try_get::<String, _>("scenario")?)?,
        prediction: serde_json::from_str(&r.try_get::<String, _>("prediction")?)?,
        made_at: r.try_get("made_at")?,
        trajectory_id: r.try_get("trajectory_id")?,
        actual: parse_json_opt(r.try_get("actual")?)?,
        completed_at: r.try_get("completed_at")?,
    })
}

impl Store {
    /// Stores the prediction of item `idx` of a run (before its episode runs);
    /// returns `made_at` (µs). An item stored twice is a conflict error.
    pub async fn insert_run_prediction(
        &self,
        run_id: &str,
        idx: i64,
        condition: Option<&str>,
        scenario: &Value,
        prediction: &Value,
    ) -> StoreResult<i64> {
        let now = now_micros();
        with_pool!(self, p => Affected::from(sqlx::query(
            "INSERT INTO run_items (run_id, idx, condition, scenario, prediction, made_at) \
             VALUES ($1, $2, $3, $4, $5, $6)",
        )
        .bind(run_id)
        .bind(idx)
        .bind(condition)
        .bind(serde_json::to_string(scenario)?)
        .bind(serde_json::to_string(prediction)?)
        .bind(now)
        .execute(p)
        .await?));
        Ok(now)
    }

    /// Stores the actual outcome of item `idx` and its trajectory link.
    pub async fn complete_run_item(
        &self,
        run_id: &str,
        idx: i64,
        trajectory_id: Option<&str>,
        actual: &Value,
    ) -> StoreResult<i64> {
        let now = now_micros();
        let done = with_pool!(self, p => Affected::from(sqlx::query(
            "UPDATE run_items SET trajectory_id = $1, actual = $2, completed_at = $3 \
             WHERE run_id = $4 AND idx = $5",
        )
        .bind(trajectory_id)
        .bind(serde_json::to_string(actual)?)
        .bind(now)
        .bind(run_id)
        .bind(idx)
        .execute(p)
        .await?));
        if done.rows_affected() == 0 {
            return Err(StoreError::NotFound {
                what: "run item",
                id: format!("{run_id}#{idx}"),
            });
        }
        Ok(now)
    }

    /// Every item of a run, in order.
    pub async fn list_run_items(&self, run_id: &str) -> StoreResult<Vec<RunItem>> {
        let rows = with_pool!(self, p => sqlx::query("SELECT * FROM run_items WHERE run_id = $1 ORDER BY idx")
            .bind(run_id)
            .fetch_all(p)
            .await?.into_iter().map(DbRow::from).collect::<Vec<_>>());
        rows.iter().map(row_to_item).collect()
    }

    /// Up to `limit` items of a run with `idx > after` (all when `after` is None),
    /// in order, and whether more follow.
    pub async fn page_run_items(
        &self,
        run_id: &str,
        after: Option<i64>,
        limit: usize,
    ) -> StoreResult<(Vec<RunItem>, bool)> {
        let limit = limit.clamp(1, 10_000);
        let rows = with_pool!(self, p => sqlx::query(
            "SELECT * FROM run_items WHERE run_id = $1 AND ($2 IS NULL OR idx > $2) \
             ORDER BY idx LIMIT $3",
        )
        .bind(run_id)
        .bind(after)
        .bind((limit + 1) as i64)
        .fetch_all(p)
        .await?.into_iter().map(DbRow::from).collect::<Vec<_>>());
        let more = rows.len() > limit;
        let items = rows
            .iter()
            .take(limit)
            .map(row_to_item)
            .collect::<StoreResult<Vec<_>>>()?;
        Ok((items, more))
    }

    /// Counts of a run's items: (predicted, completed).
    pub async fn count_run_items(&self, run_id: &str) -> StoreResult<(i64, i64)> {
        let r = with_pool!(self, p => DbRow::from(sqlx::query(
            "SELECT COUNT(*) AS n, COUNT(actual) AS done FROM run_items WHERE run_id = $1",
        )
        .bind(run_id)
        .fetch_one(p)
        .await?));
        Ok((r.try_get("n")?, r.try_get("done")?))
    }

    /// Records the job that works on a run.
    pub async fn set_run_job(&self, run_id: &str, job_id: &str) -> StoreResult<()> {
        with_pool!(self, p => Affected::from(sqlx::query("UPDATE runs SET job_id = $1 WHERE id = $2")
            .bind(job_id)
            .bind(run_id)
            .execute(p)
            .await?));
        Ok(())
    }

    /// The job that last worked on a run, if any.
    pub async fn run_job(&self, run_id: &str) -> StoreResult<Option<String>> {
        let r = with_pool!(self, p => sqlx::query("SELECT job_id FROM runs WHERE id = $1")
            .bind(run_id)
            .fetch_optional(p)
            .await?.map(DbRow::from))
        .ok_or_else(|| StoreError::NotFound {
            what: "run",
            id: run_id.into(),
        })?;
        Ok(r.try_get("job_id")?)
    }

    /// Deletes a run (and, by cascade, its items and trajectories): used when a run
    /// could not start, so none is left half-started.
    pub async fn delete_run(&self, run_id: &str) -> StoreResult<()> {
        with_pool!(self, p => Affected::from(sqlx::query("DELETE FROM runs WHERE id = $1")
            .bind(run_id)
            .execute(p)
            .await?));
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_support::temp_store;
    use serde_json::json;

    #[tokio::test]
    async fn items_store_the_prediction_first_then_the_actual() {
        let (store, _dir) = temp_store().await;
        let run = store
            .create_run("toy", "range", "running", &json!({}))
            .await
            .unwrap();
        for i in 0..3 {
            store
                .insert_run_prediction(&run, i, None, &json!({"i": i}), &json!({"p_success": 0.5}))
                .await
                .unwrap();
        }
        assert!(
            store
                .insert_run_prediction(&run, 1, None, &json!({}), &json!({}))
                .await
                .is_err(),
            "an item is predicted once"
        );
        let done = store
            .complete_run_item(&run, 1, None, &json!({"success": true}))
            .await
            .unwrap();
        let items = store.list_run_items(&run).await.unwrap();
        assert_eq!(items.len(), 3);
        assert!(items[1].made_at < done);
        assert_eq!(items[1].actual.as_ref().unwrap()["success"], true);
        assert!(items[0].actual.is_none());
        assert_eq!(store.count_run_items(&run).await.unwrap(), (3, 1));
        let (page, more) = store.page_run_items(&run, Some(0), 1).await.unwrap();
        assert_eq!((page[0].idx, more), (1, true));
        let (page, more) = store.page_run_items(&run, Some(1), 5).await.unwrap();
        assert_eq!((page.len(), more), (1, false));
        store.set_run_job(&run, "j1").await.unwrap();
        assert_eq!(store.run_job(&run).await.unwrap().as_deref(), Some("j1"));
        assert!(
            store
                .complete_run_item(&run, 9, None, &json!({}))
                .await
                .is_err()
        );
        store.delete_run(&run).await.unwrap();
        assert!(store.list_run_items(&run).await.unwrap().is_empty());
    }
}
