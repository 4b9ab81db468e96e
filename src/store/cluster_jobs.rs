//! Store support for background jobs run by worker nodes (issue 23; the queue
//! itself is `queue.rs`): cancellation requests recorded in `jobs`
//! (`cancel_requested_at`, polled by the worker running the job), a finished
//! task's result (`cluster_tasks.result`), and trajectories written
//! idempotently under deterministic ids (an episodes chunk redone after its
//! worker died writes nothing twice).

use std::collections::HashMap;

use serde::Serialize;
use serde_json::Value;

use super::backend::Affected;
use super::{DbRow, Store, StoreResult, now_micros, parse_json_opt};
use crate::traj::Trajectory;

/// A task of a job as it ended (or is now).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TaskOutcome {
    /// First slot (inclusive).
    pub lo: i64,
    /// Last slot (exclusive).
    pub hi: i64,
    /// `queued`, `claimed`, `done` or `failed`.
    pub status: String,
    /// Why it failed.
    pub error: Option<String>,
    /// What it produced (done tasks).
    pub result: Option<Value>,
}

impl Store {
    /// Records a cancellation request for job `id` while it is queued or
    /// running; false when it is not (finished or unknown).
    pub async fn request_job_cancel(&self, id: &str) -> StoreResult<bool> {
        let now = now_micros();
        let done = with_pool!(self, p => Affected::from(sqlx::query(
            "UPDATE jobs SET cancel_requested_at = COALESCE(cancel_requested_at, $1), updated_at = $1 \
             WHERE id = $2 AND status IN ('queued', 'running')",
        )
        .bind(now)
        .bind(id)
        .execute(p)
        .await?));
        Ok(done.rows_affected() == 1)
    }

    /// True once a cancellation of job `id` was requested
    /// ([`Store::request_job_cancel`]); false for unknown jobs.
    pub async fn job_cancel_requested(&self, id: &str) -> StoreResult<bool> {
        let at: Option<Option<i64>> = with_pool!(self, p => sqlx::query_scalar(
            "SELECT cancel_requested_at FROM jobs WHERE id = $1",
        )
        .bind(id)
        .fetch_optional(p)
        .await?);
        Ok(at.flatten().is_some())
    }

    /// True when job `id` has tasks in the cluster queue (a worker node runs it).
    pub async fn is_cluster_job(&self, id: &str) -> StoreResult<bool> {
        let n: i64 = with_pool!(self, p => sqlx::query_scalar(
            "SELECT COUNT(*) FROM cluster_tasks WHERE job_id = $1",
        )
        .bind(id)
        .fetch_one(p)
        .await?);
        Ok(n > 0)
    }

    /// [`Store::finish_task`] recording what the task produced.
    pub async fn finish_task_with(
        &self,
        task_id: &str,
        owner: &str,
        error: Option<&str>,
        result: Option<&Value>,
    ) -> StoreResult<bool> {
        let status = if error.is_some() { "failed" } else { "done" };
        let result = result.map(serde_json::to_string).transpose()?;
        let done = with_pool!(self, p => Affected::from(sqlx::query(
            "UPDATE cluster_tasks SET status = $1, error = $2, result = $3, updated_at = $4, \
             lease_until = NULL WHERE id = $5 AND owner = $6 AND status = 'claimed'",
        )
        .bind(status)
        .bind(error)
        .bind(result)
        .bind(now_micros())
        .bind(task_id)
        .bind(owner)
        .execute(p)
        .await?));
        Ok(done.rows_affected() == 1)
    }

    /// The tasks of job `job_id` with their results, in slot order.
    pub async fn task_outcomes(&self, job_id: &str) -> StoreResult<Vec<TaskOutcome>> {
        let rows = with_pool!(self, p => sqlx::query(
            "SELECT lo, hi, status, error, result FROM cluster_tasks WHERE job_id = $1 ORDER BY lo",
        )
        .bind(job_id)
        .fetch_all(p)
        .await?
        .into_iter()
        .map(DbRow::from)
        .collect::<Vec<_>>());
        rows.iter()
            .map(|r| {
                Ok(TaskOutcome {
                    lo: r.try_get("lo")?,
                    hi: r.try_get("hi")?,
                    status: r.try_get("status")?,
                    error: r.try_get("error")?,
                    result: parse_json_opt(r.try_get("result")?)?,
                })
            })
            .collect()
    }

    /// Stores trajectories under the ids they carry, in one transaction; one
    /// already stored under its id is left as it is (`ON CONFLICT DO NOTHING`).
    /// Answers how many were new.
    pub async fn insert_trajectories_once(&self, ts: &[Trajectory]) -> StoreResult<u64> {
        with_pool!(self, p => {
            let mut tx = p.begin().await?;
            let now = now_micros();
            let mut new = 0;
            for t in ts {
                new += sqlx::query(
                    "INSERT INTO trajectories (id, run_id, app, policy, seed, stochastic, success, steps, \
                     scenario, outcome, payload, created_at) VALUES ($1, NULL, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11) \
                     ON CONFLICT (id) DO NOTHING",
                )
                .bind(t.id.as_deref().unwrap_or_default())
                .bind(&t.app)
                .bind(&t.policy)
                .bind(t.scenario.seed as i64)
                .bind(t.scenario.stochastic)
                .bind(t.outcome.success)
                .bind(t.outcome.steps as i64)
                .bind(serde_json::to_string(&t.scenario)?)
                .bind(serde_json::to_string(&t.outcome)?)
                .bind(t.payload_bytes())
                .bind(now)
                .execute(&mut *tx)
                .await?
                .rows_affected();
            }
            tx.commit().await?;
            Ok(new)
        })
    }

    /// Which of `ids` are stored, with their success flags.
    pub async fn trajectory_successes(&self, ids: &[String]) -> StoreResult<HashMap<String, bool>> {
        let mut out = HashMap::new();
        for part in ids.chunks(200) {
            let marks: Vec<String> = (1..=part.len()).map(|i| format!("${i}")).collect();
            let sql = format!(
                "SELECT id, success FROM trajectories WHERE id IN ({})",
                marks.join(", ")
            );
            let rows = with_pool!(self, p => {
                let mut q = sqlx::query(&sql);
                for id in part {
                    q = q.bind(id);
                }
                q.fetch_all(p).await?.into_iter().map(DbRow::from).collect::<Vec<_>>()
            });
            for r in rows {
                out.insert(r.try_get("id")?, r.try_get("success")?);
            }
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_support::{sample_trajectory, temp_store};
    use serde_json::json;

    #[tokio::test]
    async fn cancel_requests_task_results_and_idempotent_trajectories() {
        let (store, _dir) = temp_store().await;
        store
            .insert_job("j", "episodes", None, &json!({}))
            .await
            .unwrap();
        assert!(!store.job_cancel_requested("j").await.unwrap());
        assert!(!store.is_cluster_job("j").await.unwrap());
        store
            .enqueue_tasks("j", "episodes", None, &[(0, 2), (2, 3)])
            .await
            .unwrap();
        assert!(store.is_cluster_job("j").await.unwrap());
        let t = store
            .claim_task("w", &["episodes".into()], 60_000_000)
            .await
            .unwrap()
            .unwrap();
        let r = json!({"episodes": 2, "successes": 1});
        assert!(
            store
                .finish_task_with(&t.id, "w", None, Some(&r))
                .await
                .unwrap()
        );
        let outs = store.task_outcomes("j").await.unwrap();
        assert_eq!(
            (outs[0].status.as_str(), outs[0].result.as_ref()),
            ("done", Some(&r))
        );
        assert_eq!(
            (outs[1].status.as_str(), outs[1].result.as_ref()),
            ("queued", None)
        );
        assert!(store.request_job_cancel("j").await.unwrap());
        assert!(store.job_cancel_requested("j").await.unwrap());
        assert!(!store.request_job_cancel("nope").await.unwrap());

        let mut a = sample_trajectory("toy", 3);
        a.id = Some("j-0".into());
        let mut b = sample_trajectory("toy", 4);
        b.id = Some("j-1".into());
        assert_eq!(
            store.insert_trajectories_once(&[a.clone()]).await.unwrap(),
            1
        );
        assert_eq!(store.insert_trajectories_once(&[a, b]).await.unwrap(), 1);
        let got = store
            .trajectory_successes(&["j-0".into(), "j-1".into(), "j-2".into()])
            .await
            .unwrap();
        assert_eq!(got.len(), 2);
    }
}
