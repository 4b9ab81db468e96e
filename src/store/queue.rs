//! The cluster's work queue (issue 23): `cluster_tasks`, one row per chunk of a
//! job, claimed by worker nodes with **`SELECT … FOR UPDATE SKIP LOCKED` plus
//! leases and heartbeats** (on Postgres; on SQLite, whose writers are serialised,
//! the same single `UPDATE … WHERE id = (SELECT …)` statement is atomic without
//! it, so the queue also works, and is tested, on one machine).
//!
//! Why this and not `apalis-postgres`: the queue needs exactly three statements
//! (claim, renew, finish) over the tables the store already migrates, and the
//! exactly-once guarantee comes from *fencing* a chunk's writes with its lease in
//! the same transaction ([`Store::complete_run_slot_fenced`]) — something a job
//! framework's opaque job rows do not offer; it would add a second schema and
//! migration runner, and a dependency tree, for less control.
//!
//! Life cycle: `queued` → `claimed` (owner, `lease_until`, `attempts + 1`) →
//! `done` | `failed`. A claimed task whose lease expired (its worker was killed)
//! is claimable again; its new owner redoes only the slots not completed yet.

use serde::Serialize;
use serde_json::Value;

use super::backend::Affected;
use super::{DbRow, Store, StoreResult, new_id, now_micros};
use crate::traj::Trajectory;

/// One claimed chunk.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct ClusterTask {
    /// Task id.
    pub id: String,
    /// The job it belongs to.
    pub job_id: String,
    /// What it does (`vv_run` …).
    pub kind: String,
    /// The V&V run, for run chunks.
    pub run_id: Option<String>,
    /// First slot (inclusive).
    pub lo: i64,
    /// Last slot (exclusive).
    pub hi: i64,
    /// Claims so far (including this one).
    pub attempts: i64,
    /// The lease's end (µs since the epoch).
    pub lease_until: i64,
}

/// Tasks of one job per status.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct TaskCounts {
    /// Waiting.
    pub queued: i64,
    /// Held by a worker (lease possibly expired).
    pub claimed: i64,
    /// Finished.
    pub done: i64,
    /// Given up.
    pub failed: i64,
    /// Claims beyond the first, summed (re-claims after a lost lease).
    pub reclaims: i64,
}

fn row_to_task(r: &DbRow) -> StoreResult<ClusterTask> {
    Ok(ClusterTask {
        id: r.try_get("id")?,
        job_id: r.try_get("job_id")?,
        kind: r.try_get("kind")?,
        run_id: r.try_get("run_id")?,
        lo: r.try_get("lo")?,
        hi: r.try_get("hi")?,
        attempts: r.try_get("attempts")?,
        lease_until: r.try_get::<Option<i64>, _>("lease_until")?.unwrap_or(0),
    })
}

impl Store {
    /// Enqueues the chunks `ranges` of job `job_id` (one transaction; a chunk
    /// already enqueued — same job and `lo` — is left as it is).
    pub async fn enqueue_tasks(
        &self,
        job_id: &str,
        kind: &str,
        run_id: Option<&str>,
        ranges: &[(i64, i64)],
    ) -> StoreResult<()> {
        with_pool!(self, p => {
            let mut tx = p.begin().await?;
            for &(lo, hi) in ranges {
                let now = now_micros();
                sqlx::query(
                    "INSERT INTO cluster_tasks (id, job_id, kind, run_id, lo, hi, status, attempts, \
                     created_at, updated_at) VALUES ($1, $2, $3, $4, $5, $6, 'queued', 0, $7, $7) \
                     ON CONFLICT (job_id, lo) DO NOTHING",
                )
                .bind(new_id())
                .bind(job_id)
                .bind(kind)
                .bind(run_id)
                .bind(lo)
                .bind(hi)
                .bind(now)
                .execute(&mut *tx)
                .await?;
            }
            tx.commit().await?;
        });
        Ok(())
    }

    /// Claims the oldest claimable task of one of `kinds` for `owner` for
    /// `lease_us` µs: a queued one, or a claimed one whose lease expired. `None`
    /// when there is nothing to do. Concurrent claimers never get the same task
    /// (Postgres: the row lock, `SKIP LOCKED` so they do not wait on each other).
    pub async fn claim_task(
        &self,
        owner: &str,
        kinds: &[String],
        lease_us: i64,
    ) -> StoreResult<Option<ClusterTask>> {
        let now = now_micros();
        let kinds = serde_json::to_string(kinds)?;
        // Kinds are matched as `"kind"` inside the JSON array text: portable, no
        // array binds.
        let pick = "SELECT id FROM cluster_tasks WHERE (status = 'queued' OR \
                    (status = 'claimed' AND lease_until < $3)) \
                    AND $4 LIKE '%\"' || kind || '\"%' ORDER BY created_at, lo LIMIT 1";
        let sql_pg = format!(
            "UPDATE cluster_tasks SET status = 'claimed', owner = $1, lease_until = $2, \
             attempts = attempts + 1, updated_at = $3 WHERE id = ({pick} FOR UPDATE SKIP LOCKED) \
             RETURNING *"
        );
        let sql_lite = format!(
            "UPDATE cluster_tasks SET status = 'claimed', owner = $1, lease_until = $2, \
             attempts = attempts + 1, updated_at = $3 WHERE id = ({pick}) RETURNING *"
        );
        let sql = if self.is_postgres() { sql_pg } else { sql_lite };
        let row = with_pool!(self, p => sqlx::query(&sql)
            .bind(owner)
            .bind(now + lease_us)
            .bind(now)
            .bind(&kinds)
            .fetch_optional(p)
            .await?
            .map(DbRow::from));
        row.as_ref().map(row_to_task).transpose()
    }

    /// Renews `owner`'s lease on a task; false when the task is no longer its
    /// (the lease expired and another worker claimed it, or it finished).
    pub async fn renew_lease(
        &self,
        task_id: &str,
        owner: &str,
        lease_us: i64,
    ) -> StoreResult<bool> {
        let now = now_micros();
        let done = with_pool!(self, p => Affected::from(sqlx::query(
            "UPDATE cluster_tasks SET lease_until = $1, updated_at = $2 \
             WHERE id = $3 AND owner = $4 AND status = 'claimed'",
        )
        .bind(now + lease_us)
        .bind(now)
        .bind(task_id)
        .bind(owner)
        .execute(p)
        .await?));
        Ok(done.rows_affected() == 1)
    }

    /// Marks `owner`'s task `done` (or `failed` with `error`); false when it was
    /// no longer `owner`'s.
    pub async fn finish_task(
        &self,
        task_id: &str,
        owner: &str,
        error: Option<&str>,
    ) -> StoreResult<bool> {
        let status = if error.is_some() { "failed" } else { "done" };
        let done = with_pool!(self, p => Affected::from(sqlx::query(
            "UPDATE cluster_tasks SET status = $1, error = $2, updated_at = $3, lease_until = NULL \
             WHERE id = $4 AND owner = $5 AND status = 'claimed'",
        )
        .bind(status)
        .bind(error)
        .bind(now_micros())
        .bind(task_id)
        .bind(owner)
        .execute(p)
        .await?));
        Ok(done.rows_affected() == 1)
    }

    /// Claims the finalization of job `job_id` (its report and final status) for
    /// `owner` for `lease_us`: true when the job is still open and nobody else
    /// holds an unexpired claim (a claim of `owner`'s own is renewed). The worker
    /// that finishes a job's last chunk finalizes it; any other worker that sees
    /// the job complete at the same time (or an idle one looking for orphans)
    /// leaves it alone until the claim expired — the finalizer died.
    pub async fn claim_finalization(
        &self,
        job_id: &str,
        owner: &str,
        lease_us: i64,
    ) -> StoreResult<bool> {
        let now = now_micros();
        let done = with_pool!(self, p => Affected::from(sqlx::query(
            "UPDATE jobs SET finalizer = $1, finalize_until = $2 \
             WHERE id = $3 AND status IN ('queued', 'running') \
             AND (finalizer IS NULL OR finalizer = $1 OR finalize_until IS NULL OR finalize_until < $4)",
        )
        .bind(owner)
        .bind(now + lease_us)
        .bind(job_id)
        .bind(now)
        .execute(p)
        .await?));
        Ok(done.rows_affected() == 1)
    }

    /// Counts of a job's tasks.
    pub async fn task_counts(&self, job_id: &str) -> StoreResult<TaskCounts> {
        let rows = with_pool!(self, p => sqlx::query(
            "SELECT status, COUNT(*) AS n, \
             CAST(SUM(CASE WHEN attempts > 1 THEN attempts - 1 ELSE 0 END) AS BIGINT) AS re \
             FROM cluster_tasks WHERE job_id = $1 GROUP BY status",
        )
        .bind(job_id)
        .fetch_all(p)
        .await?
        .into_iter()
        .map(DbRow::from)
        .collect::<Vec<_>>());
        let mut c = TaskCounts::default();
        for r in rows {
            let s: String = r.try_get("status")?;
            let n: i64 = r.try_get("n")?;
            // (SUM of BIGINT is NUMERIC on Postgres: cast back in the query.)
            let re: i64 = r.try_get::<Option<i64>, _>("re")?.unwrap_or(0);
            c.reclaims += re;
            match s.as_str() {
                "queued" => c.queued = n,
                "claimed" => c.claimed = n,
                "done" => c.done = n,
                _ => c.failed += n,
            }
        }
        Ok(c)
    }

    /// Jobs left unfinished with none of their tasks left to do: every task of
    /// the job (of one of `kinds`) is `done` or `failed`, the job itself is still
    /// `queued` or `running`, and no task changed in the last `quiet_us` µs. That
    /// is a job whose last worker died (kill -9) between finishing its last chunk
    /// and finalizing the run; answers `(job id, run id)` pairs, oldest first, at
    /// most `limit`.
    pub async fn unfinalized_jobs(
        &self,
        kinds: &[String],
        quiet_us: i64,
        limit: i64,
    ) -> StoreResult<Vec<(String, Option<String>)>> {
        let kinds = serde_json::to_string(kinds)?;
        let before = now_micros() - quiet_us;
        let rows = with_pool!(self, p => sqlx::query(
            "SELECT t.job_id, MAX(t.run_id) AS run_id FROM cluster_tasks t \
             JOIN jobs j ON j.id = t.job_id \
             WHERE j.status IN ('queued', 'running') AND $1 LIKE '%\"' || t.kind || '\"%' \
             GROUP BY t.job_id \
             HAVING SUM(CASE WHEN t.status IN ('queued', 'claimed') THEN 1 ELSE 0 END) = 0 \
             AND MAX(t.updated_at) < $2 \
             ORDER BY MAX(t.updated_at) LIMIT $3",
        )
        .bind(&kinds)
        .bind(before)
        .bind(limit)
        .fetch_all(p)
        .await?
        .into_iter()
        .map(DbRow::from)
        .collect::<Vec<_>>());
        rows.iter()
            .map(|r| Ok((r.try_get("job_id")?, r.try_get("run_id")?)))
            .collect()
    }

    /// The tasks of a job, in slot order (for tests and the bench).
    pub async fn list_tasks(
        &self,
        job_id: &str,
    ) -> StoreResult<Vec<(ClusterTask, String, Option<String>)>> {
        let rows = with_pool!(self, p => sqlx::query(
            "SELECT * FROM cluster_tasks WHERE job_id = $1 ORDER BY lo",
        )
        .bind(job_id)
        .fetch_all(p)
        .await?
        .into_iter()
        .map(DbRow::from)
        .collect::<Vec<_>>());
        rows.iter()
            .map(|r| Ok((row_to_task(r)?, r.try_get("status")?, r.try_get("owner")?)))
            .collect()
    }

    /// Stores slot `idx` of run `run_id` **exactly once**, fenced by `owner`'s
    /// lease on `task_id`, in one transaction: the lease is checked (and renewed
    /// by `lease_us`), the trajectories are inserted under their deterministic ids
    /// (`ON CONFLICT (id) DO NOTHING`: a slot redone after a crash writes nothing
    /// twice) and the item's actual outcome is recorded. Returns `Some(completed_at)`,
    /// or `None` (nothing written) when the lease is no longer `owner`'s — a worker
    /// that lost its lease can never write over its successor.
    #[allow(clippy::too_many_arguments)]
    pub async fn complete_run_slot_fenced(
        &self,
        task_id: &str,
        owner: &str,
        lease_us: i64,
        run_id: &str,
        idx: i64,
        trajectories: &[&Trajectory],
        trajectory_id: Option<&str>,
        actual: &Value,
    ) -> StoreResult<Option<i64>> {
        let actual = serde_json::to_string(actual)?;
        with_pool!(self, p => {
            let mut tx = p.begin().await?;
            let now = now_micros();
            let fenced = sqlx::query(
                "UPDATE cluster_tasks SET lease_until = $1, updated_at = $2 \
                 WHERE id = $3 AND owner = $4 AND status = 'claimed' AND lease_until >= $2",
            )
            .bind(now + lease_us)
            .bind(now)
            .bind(task_id)
            .bind(owner)
            .execute(&mut *tx)
            .await?
            .rows_affected();
            if fenced != 1 {
                tx.rollback().await?;
                return Ok(None);
            }
            for t in trajectories {
                let id = t.id.as_deref().unwrap_or_default();
                sqlx::query(
                    "INSERT INTO trajectories (id, run_id, app, policy, seed, stochastic, success, steps, \
                     scenario, outcome, payload, created_at) VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12) \
                     ON CONFLICT (id) DO NOTHING",
                )
                .bind(id)
                .bind(run_id)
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
                .await?;
            }
            let done = sqlx::query(
                "UPDATE run_items SET trajectory_id = $1, actual = $2, completed_at = $3 \
                 WHERE run_id = $4 AND idx = $5",
            )
            .bind(trajectory_id)
            .bind(&actual)
            .bind(now)
            .bind(run_id)
            .bind(idx)
            .execute(&mut *tx)
            .await?
            .rows_affected();
            if done != 1 {
                tx.rollback().await?;
                return Err(super::StoreError::NotFound {
                    what: "run item",
                    id: format!("{run_id}#{idx}"),
                });
            }
            tx.commit().await?;
            Ok(Some(now))
        })
    }

    /// Stores the prediction of slot `idx` unless one is stored (a re-claimed
    /// chunk keeps the prediction made before its episode ran); returns the stored
    /// item's `made_at` and whether this call wrote it.
    pub async fn insert_run_prediction_once(
        &self,
        run_id: &str,
        idx: i64,
        condition: Option<&str>,
        scenario: &Value,
        prediction: &Value,
    ) -> StoreResult<(i64, bool)> {
        let now = now_micros();
        let wrote = with_pool!(self, p => Affected::from(sqlx::query(
            "INSERT INTO run_items (run_id, idx, condition, scenario, prediction, made_at) \
             VALUES ($1, $2, $3, $4, $5, $6) ON CONFLICT (run_id, idx) DO NOTHING",
        )
        .bind(run_id)
        .bind(idx)
        .bind(condition)
        .bind(serde_json::to_string(scenario)?)
        .bind(serde_json::to_string(prediction)?)
        .bind(now)
        .execute(p)
        .await?))
        .rows_affected()
            == 1;
        let made: i64 = with_pool!(self, p => sqlx::query_scalar(
            "SELECT made_at FROM run_items WHERE run_id = $1 AND idx = $2",
        )
        .bind(run_id)
        .bind(idx)
        .fetch_one(p)
        .await?);
        Ok((made, wrote))
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_support::{sample_trajectory, temp_store};
    use super::*;

    fn kinds() -> Vec<String> {
        vec!["vv_run".to_string()]
    }

    #[tokio::test]
    async fn claims_are_exclusive_and_an_expired_lease_is_claimed_again() {
        let (store, _dir) = temp_store().await;
        store
            .enqueue_tasks("j1", "vv_run", None, &[(0, 4), (4, 8)])
            .await
            .unwrap();
        // Enqueued twice: still two tasks.
        store
            .enqueue_tasks("j1", "vv_run", None, &[(0, 4)])
            .await
            .unwrap();
        assert!(
            store
                .claim_task("w", &["other".into()], 1_000_000)
                .await
                .unwrap()
                .is_none()
        );
        let a = store
            .claim_task("wa", &kinds(), 60_000_000)
            .await
            .unwrap()
            .unwrap();
        let b = store.claim_task("wb", &kinds(), 1).await.unwrap().unwrap();
        assert_ne!(a.id, b.id);
        assert_eq!((a.lo, b.lo, a.attempts), (0, 4, 1));
        // b's 1-µs lease has expired: a third worker takes its chunk over.
        tokio::time::sleep(std::time::Duration::from_millis(5)).await;
        let c = store
            .claim_task("wc", &kinds(), 60_000_000)
            .await
            .unwrap()
            .unwrap();
        assert_eq!((c.id.as_str(), c.attempts), (b.id.as_str(), 2));
        assert!(store.claim_task("wd", &kinds(), 1).await.unwrap().is_none());
        // The old owner is fenced out of renewing and finishing.
        assert!(!store.renew_lease(&b.id, "wb", 1_000_000).await.unwrap());
        assert!(!store.finish_task(&b.id, "wb", None).await.unwrap());
        assert!(store.renew_lease(&c.id, "wc", 1_000_000).await.unwrap());
        assert!(store.finish_task(&c.id, "wc", None).await.unwrap());
        assert!(store.finish_task(&a.id, "wa", Some("boom")).await.unwrap());
        let n = store.task_counts("j1").await.unwrap();
        assert_eq!(
            n,
            TaskCounts {
                queued: 0,
                claimed: 0,
                done: 1,
                failed: 1,
                reclaims: 1
            }
        );
    }

    #[tokio::test]
    async fn one_worker_finalizes_a_job_until_its_claim_expires() {
        let (store, _dir) = temp_store().await;
        let v = serde_json::json!({});
        store.insert_job("j", "vv_run", None, &v).await.unwrap();
        assert!(
            store
                .claim_finalization("j", "wa", 60_000_000)
                .await
                .unwrap()
        );
        // Held: another worker leaves it alone; the holder may renew its claim.
        assert!(
            !store
                .claim_finalization("j", "wb", 60_000_000)
                .await
                .unwrap()
        );
        // (renewed with a lease that runs out at once)
        assert!(store.claim_finalization("j", "wa", 1).await.unwrap());
        // The holder died: once its claim expired the job is someone else's.
        tokio::time::sleep(std::time::Duration::from_millis(5)).await;
        assert!(
            store
                .claim_finalization("j", "wb", 60_000_000)
                .await
                .unwrap()
        );
        assert!(!store.claim_finalization("j", "wa", 1_000).await.unwrap());
        store
            .finish_job("j", crate::store::JobStatus::Succeeded, None, None)
            .await
            .unwrap();
        // A finished job is never finalized again.
        tokio::time::sleep(std::time::Duration::from_millis(5)).await;
        assert!(!store.claim_finalization("j", "wb", 1_000).await.unwrap());
        assert!(
            !store
                .claim_finalization("missing", "wb", 1_000)
                .await
                .unwrap()
        );
    }

    #[tokio::test]
    async fn a_restarting_node_does_not_interrupt_the_clusters_jobs() {
        let (store, _dir) = temp_store().await;
        let v = serde_json::json!({});
        store.insert_job("local", "vv_run", None, &v).await.unwrap();
        store
            .insert_job("queued", "vv_run", None, &v)
            .await
            .unwrap();
        store
            .enqueue_tasks("queued", "vv_run", None, &[(0, 1)])
            .await
            .unwrap();
        assert_eq!(store.interrupt_unfinished_jobs("restart").await.unwrap(), 1);
        let st = |id: &'static str| {
            let s = store.clone();
            async move { s.get_job(id).await.unwrap().status }
        };
        assert_eq!(st("local").await, crate::store::JobStatus::Interrupted);
        assert_eq!(st("queued").await, crate::store::JobStatus::Queued);
    }

    #[tokio::test]
    async fn fenced_slot_writes_happen_once_and_never_after_the_lease_is_lost() {
        let (store, _dir) = temp_store().await;
        let run = store
            .create_run("toy", "range", "running", &serde_json::json!({}))
            .await
            .unwrap();
        store
            .enqueue_tasks("j2", "vv_run", Some(&run), &[(0, 1)])
            .await
            .unwrap();
        let t = store
            .claim_task("wa", &kinds(), 60_000_000)
            .await
            .unwrap()
            .unwrap();
        let (m1, w1) = store
            .insert_run_prediction_once(
                &run,
                0,
                None,
                &serde_json::json!({}),
                &serde_json::json!({"p": 1}),
            )
            .await
            .unwrap();
        let (m2, w2) = store
            .insert_run_prediction_once(
                &run,
                0,
                None,
                &serde_json::json!({}),
                &serde_json::json!({"p": 2}),
            )
            .await
            .unwrap();
        assert_eq!((m1, w1, w2), (m2, true, false));
        assert_eq!(
            store.list_run_items(&run).await.unwrap()[0].prediction["p"],
            1
        );
        let mut traj = sample_trajectory("toy", 3);
        traj.id = Some(format!("{run}-0"));
        let actual = serde_json::json!({"success": true});
        for _ in 0..2 {
            let at = store
                .complete_run_slot_fenced(
                    &t.id,
                    "wa",
                    60_000_000,
                    &run,
                    0,
                    &[&traj],
                    traj.id.as_deref(),
                    &actual,
                )
                .await
                .unwrap();
            assert!(at.is_some());
        }
        assert_eq!(store.list_run_trajectories(&run).await.unwrap().len(), 1);
        // Another owner (or this one after losing the lease) writes nothing.
        let mut other = sample_trajectory("toy", 4);
        other.id = Some(format!("{run}-0b"));
        assert!(
            store
                .complete_run_slot_fenced(
                    &t.id,
                    "wb",
                    60_000_000,
                    &run,
                    0,
                    &[&other],
                    None,
                    &actual
                )
                .await
                .unwrap()
                .is_none()
        );
        assert_eq!(store.list_run_trajectories(&run).await.unwrap().len(), 1);
        assert_eq!(
            store.list_run_items(&run).await.unwrap()[0]
                .trajectory_id
                .as_deref(),
            traj.id.as_deref()
        );
    }
}
