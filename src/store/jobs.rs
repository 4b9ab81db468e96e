//! Job rows (see [`crate::jobs`] for the runner that owns them).

use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::backend::Affected;
use super::{DbRow, Store, StoreError, StoreResult, now_micros, parse_json_opt, rfc3339};

/// Life cycle of a job.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum JobStatus {
    /// Waiting for a free slot.
    Queued,
    /// Running now.
    Running,
    /// Finished with a result.
    Succeeded,
    /// Finished with an error.
    Failed,
    /// Stopped on request.
    Cancelled,
    /// Was queued or running when the server stopped; it will not resume.
    Interrupted,
}

impl JobStatus {
    /// The stored/wire name.
    pub fn as_str(self) -> &'static str {
        match self {
            JobStatus::Queued => "queued",
            JobStatus::Running => "running",
            JobStatus::Succeeded => "succeeded",
            JobStatus::Failed => "failed",
            JobStatus::Cancelled => "cancelled",
            JobStatus::Interrupted => "interrupted",
        }
    }
    /// Parses the stored name.
    pub fn parse(s: &str) -> Option<JobStatus> {
        Some(match s {
            "queued" => JobStatus::Queued,
            "running" => JobStatus::Running,
            "succeeded" => JobStatus::Succeeded,
            "failed" => JobStatus::Failed,
            "cancelled" => JobStatus::Cancelled,
            "interrupted" => JobStatus::Interrupted,
            _ => return None,
        })
    }
    /// True once the job will not change any more.
    pub fn is_final(self) -> bool {
        !matches!(self, JobStatus::Queued | JobStatus::Running)
    }
    /// Every status, in life-cycle order.
    pub const ALL: [JobStatus; 6] = [
        JobStatus::Queued,
        JobStatus::Running,
        JobStatus::Succeeded,
        JobStatus::Failed,
        JobStatus::Cancelled,
        JobStatus::Interrupted,
    ];
}

impl std::fmt::Display for JobStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// One job as stored (and as `GET /api/v1/jobs/{id}` shows it).
#[derive(Clone, Debug, Serialize, utoipa::ToSchema)]
pub struct JobRecord {
    /// Job id.
    pub id: String,
    /// What it does (`build_model`, `vv_run` …).
    pub kind: String,
    /// Application, when it concerns one.
    pub app: Option<String>,
    /// Status.
    pub status: JobStatus,
    /// Progress in [0, 1].
    pub progress: f64,
    /// Last progress message.
    pub message: String,
    /// Parameters it was started with.
    #[schema(value_type = Object)]
    pub params: Value,
    /// Result document (succeeded jobs).
    #[schema(value_type = Option<Object>)]
    pub result: Option<Value>,
    /// Error message (failed, cancelled or interrupted jobs).
    pub error: Option<String>,
    /// Created (RFC 3339).
    pub created_at: String,
    /// Started running (RFC 3339).
    pub started_at: Option<String>,
    /// Finished (RFC 3339).
    pub finished_at: Option<String>,
}

fn row_to_job(r: &DbRow) -> StoreResult<JobRecord> {
    let status: String = r.try_get("status")?;
    Ok(JobRecord {
        id: r.try_get("id")?,
        kind: r.try_get("kind")?,
        app: r.try_get("app")?,
        status: JobStatus::parse(&status).unwrap_or(JobStatus::Interrupted),
        progress: r.try_get("progress")?,
        message: r.try_get("message")?,
        params: serde_json::from_str(&r.try_get::<String, _>("params")?)?,
        result: parse_json_opt(r.try_get("result")?)?,
        error: r.try_get("error")?,
        created_at: rfc3339(r.try_get("created_at")?),
        started_at: r.try_get::<Option<i64>, _>("started_at")?.map(rfc3339),
        finished_at: r.try_get::<Option<i64>, _>("finished_at")?.map(rfc3339),
    })
}

impl Store {
    /// Inserts a queued job.
    pub async fn insert_job(
        &self,
        id: &str,
        kind: &str,
        app: Option<&str>,
        params: &Value,
    ) -> StoreResult<()> {
        let now = now_micros();
        with_pool!(self, p => Affected::from(sqlx::query(
            "INSERT INTO jobs (id, kind, app, status, progress, message, params, created_at, updated_at) \
             VALUES ($1, $2, $3, 'queued', 0, '', $4, $5, $5)",
        )
        .bind(id)
        .bind(kind)
        .bind(app)
        .bind(serde_json::to_string(params)?)
        .bind(now)
        .execute(p)
        .await?));
        Ok(())
    }

    /// Marks a queued job running.
    pub async fn set_job_running(&self, id: &str) -> StoreResult<()> {
        let now = now_micros();
        with_pool!(self, p => Affected::from(sqlx::query(
            "UPDATE jobs SET status = 'running', started_at = $1, updated_at = $1 WHERE id = $2",
        )
        .bind(now)
        .bind(id)
        .execute(p)
        .await?));
        Ok(())
    }

    /// Records progress of a running job.
    pub async fn set_job_progress(
        &self,
        id: &str,
        progress: f64,
        message: &str,
    ) -> StoreResult<()> {
        with_pool!(self, p => Affected::from(sqlx::query(
            "UPDATE jobs SET progress = $1, message = $2, updated_at = $3 WHERE id = $4 AND status = 'running'",
        )
        .bind(progress)
        .bind(message)
        .bind(now_micros())
        .bind(id)
        .execute(p)
        .await?));
        Ok(())
    }

    /// Records the end of a job (only while it is queued/running: a job another process
    /// already marked `interrupted` stays so).
    pub async fn finish_job(
        &self,
        id: &str,
        status: JobStatus,
        result: Option<&Value>,
        error: Option<&str>,
    ) -> StoreResult<()> {
        let now = now_micros();
        let result = result.map(serde_json::to_string).transpose()?;
        let progress_done = if status == JobStatus::Succeeded {
            Some(1.0_f64)
        } else {
            None
        };
        with_pool!(self, p => Affected::from(sqlx::query(
            "UPDATE jobs SET status = $1, result = $2, error = $3, finished_at = $4, updated_at = $4, \
             progress = COALESCE($5, progress) WHERE id = $6 AND status IN ('queued', 'running')",
        )
        .bind(status.as_str())
        .bind(result)
        .bind(error)
        .bind(now)
        .bind(progress_done)
        .bind(id)
        .execute(p)
        .await?));
        Ok(())
    }

    /// One job, or NotFound.
    pub async fn get_job(&self, id: &str) -> StoreResult<JobRecord> {
        let row = with_pool!(self, p => sqlx::query("SELECT * FROM jobs WHERE id = $1")
            .bind(id)
            .fetch_optional(p)
            .await?.map(DbRow::from))
        .ok_or_else(|| StoreError::NotFound {
            what: "job",
            id: id.into(),
        })?;
        row_to_job(&row)
    }

    /// The `limit` most recent jobs, newest first (filters optional).
    pub async fn list_jobs(
        &self,
        status: Option<JobStatus>,
        app: Option<&str>,
        limit: usize,
    ) -> StoreResult<Vec<JobRecord>> {
        let rows = with_pool!(self, p => sqlx::query(
            "SELECT * FROM jobs WHERE ($1 IS NULL OR status = $1) AND ($2 IS NULL OR app = $2) \
             ORDER BY created_at DESC LIMIT $3",
        )
        .bind(status.map(JobStatus::as_str))
        .bind(app)
        .bind(limit.min(i64::MAX as usize) as i64)
        .fetch_all(p)
        .await?.into_iter().map(DbRow::from).collect::<Vec<_>>());
        rows.iter().map(row_to_job).collect()
    }

    /// Marks every queued or running job `interrupted` (start-up after a crash, or
    /// shutdown with jobs still running); returns how many. Jobs queued for the
    /// cluster's workers (rows in `cluster_tasks`) are left alone: no single node
    /// owns them, so an API node's restart does not disturb them.
    pub async fn interrupt_unfinished_jobs(&self, reason: &str) -> StoreResult<u64> {
        let now = now_micros();
        let done = with_pool!(self, p => Affected::from(sqlx::query(
            "UPDATE jobs SET status = 'interrupted', error = $1, finished_at = $2, updated_at = $2 \
             WHERE status IN ('queued', 'running') \
             AND id NOT IN (SELECT job_id FROM cluster_tasks)",
        )
        .bind(reason)
        .bind(now)
        .execute(p)
        .await?));
        Ok(done.rows_affected())
    }

    /// Number of jobs per status (every status listed, zeros included).
    pub async fn job_counts(&self) -> StoreResult<Vec<(JobStatus, i64)>> {
        let rows = with_pool!(self, p => sqlx::query("SELECT status, COUNT(*) AS n FROM jobs GROUP BY status")
            .fetch_all(p)
            .await?.into_iter().map(DbRow::from).collect::<Vec<_>>());
        let mut counts: Vec<(JobStatus, i64)> = JobStatus::ALL.iter().map(|s| (*s, 0)).collect();
        for r in rows {
            let s: String = r.try_get("status")?;
            let n: i64 = r.try_get("n")?;
            if let Some(st) = JobStatus::parse(&s)
                && let Some(slot) = counts.iter_mut().find(|(k, _)| *k == st)
            {
                slot.1 = n;
            }
        }
        Ok(counts)
    }
}

#[cfg(test)]
mod tests {
    use serde_json::json;

    use super::super::test_support::temp_store;
    use super::*;

    #[tokio::test]
    async fn job_life_cycle_and_interruption() {
        let (store, _dir) = temp_store().await;
        store
            .insert_job("a", "build_model", Some("toy"), &json!({"n": 1}))
            .await
            .unwrap();
        store
            .insert_job("b", "vv_run", None, &json!({}))
            .await
            .unwrap();
        store
            .insert_job("c", "vv_run", None, &json!({}))
            .await
            .unwrap();
        store.set_job_running("a").await.unwrap();
        store.set_job_progress("a", 0.5, "half").await.unwrap();
        let a = store.get_job("a").await.unwrap();
        assert_eq!(
            (a.status, a.progress, a.message.as_str()),
            (JobStatus::Running, 0.5, "half")
        );
        assert!(a.started_at.is_some());
        store.set_job_running("c").await.unwrap();
        store
            .finish_job("c", JobStatus::Succeeded, Some(&json!({"ok": true})), None)
            .await
            .unwrap();
        let c = store.get_job("c").await.unwrap();
        assert_eq!((c.status, c.progress), (JobStatus::Succeeded, 1.0));
        assert_eq!(c.result.unwrap()["ok"], true);

        assert_eq!(
            store
                .interrupt_unfinished_jobs("server restarted")
                .await
                .unwrap(),
            2
        );
        for id in ["a", "b"] {
            let j = store.get_job(id).await.unwrap();
            assert_eq!(j.status, JobStatus::Interrupted);
            assert_eq!(j.error.as_deref(), Some("server restarted"));
        }
        assert_eq!(
            store.get_job("c").await.unwrap().status,
            JobStatus::Succeeded
        );
        let counts = store.job_counts().await.unwrap();
        assert!(
            counts.contains(&(JobStatus::Interrupted, 2))
                && counts.contains(&(JobStatus::Running, 0))
        );
        assert_eq!(
            store
                .list_jobs(Some(JobStatus::Interrupted), None, 10)
                .await
                .unwrap()
                .len(),
            2
        );
        assert_eq!(
            store.list_jobs(None, Some("toy"), 10).await.unwrap().len(),
            1
        );
        assert!(matches!(
            store.get_job("zzz").await,
            Err(StoreError::NotFound { .. })
        ));
    }
}
