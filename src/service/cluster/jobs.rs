//! Worker side of the background jobs other than V&V runs (issue 23): an `api`
//! node queues them (`run_queue::dispatch_job`: the job row `queued`, its
//! parameters carrying the validated `request`, plus its tasks); a worker
//! claims a task, rebuilds the work from the stored request and runs **the same
//! body the in-process path runs** (`EpisodePlan::run_job`,
//! `PreparedBuild::run`, `PreparedStrategies::run`) through
//! [`crate::jobs::run_detached`]: progress persisted and sent to the cluster
//! event log (topic `jobs/{id}`, relayed to the API nodes' websocket clients),
//! `publish` to the log, cancellation read from the store.
//!
//! **Idempotence.** An episodes batch is split into chunks whose trajectories
//! are stored under deterministic ids `<job>-<i>` (`ON CONFLICT DO NOTHING`); a
//! chunk re-claimed after its worker died (kill -9) runs only the episodes not
//! stored yet, so the job ends with exactly its N trajectories. A build is one
//! task, re-run from scratch when re-claimed: its partial records (the model
//! row `id = job id`, with its statements by cascade) are deleted first.
//!
//! The job's end is written by [`crate::jobs::finish_job`], as in-process: once
//! no task is queued or claimed, `succeeded` with the combined result (an
//! episodes batch: [`episodes::job_result`]; a build: its task's result),
//! `cancelled` when a cancel was requested, else `failed` with the first error.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use serde_json::{Value, json};

use super::{Counters, WorkerDeps, WorkerOptions};
use crate::jobs::{JobCtx, JobOutcome};
use crate::service::ServiceError;
use crate::service::competency_models::{self, BuildRequest, PreparedBuild};
use crate::service::episodes::{self, EpisodesRequest, JobPart};
use crate::service::run_queue::KIND_VV_RUN;
use crate::service::strategies::{self, PreparedStrategies, StrategiesRequest};
use crate::service::world_models::{self, TrainRequest};
use crate::store::{ClusterTask, JobRecord, JobStatus, RecordKind, StoreError};

/// The task kinds a worker can run (`cluster.kinds`, `alpaca worker --kinds`;
/// the settings name them, a test checks they are the job kinds).
pub const KINDS: [&str; 5] = crate::config::WORKER_KINDS;

/// Checks a list of task kinds against [`KINDS`] (non-empty, each known).
pub fn check_kinds(kinds: &[String]) -> Result<(), String> {
    if kinds.is_empty() {
        return Err(format!("name at least one of {}", KINDS.join(", ")));
    }
    for k in kinds {
        if !KINDS.contains(&k.as_str()) {
            return Err(format!("`{k}` is not one of {}", KINDS.join(", ")));
        }
    }
    Ok(())
}

type Body = Box<dyn FnOnce(JobCtx) -> anyhow::Result<Value> + Send>;

fn request<T: serde::de::DeserializeOwned>(job: &JobRecord) -> Result<T, ServiceError> {
    serde_json::from_value(job.params.get("request").cloned().unwrap_or(Value::Null)).map_err(|e| {
        ServiceError::Internal(format!(
            "job {}: its stored request is unreadable: {e}",
            job.id
        ))
    })
}

/// Rebuilds the work of `task` from its job's stored request.
async fn body_for(
    deps: &WorkerDeps,
    job: &JobRecord,
    task: &ClusterTask,
) -> Result<Body, ServiceError> {
    let app = job.app.clone().unwrap_or_default();
    let store = deps.store.clone();
    let rt = tokio::runtime::Handle::current();
    match job.kind.as_str() {
        episodes::JOB_KIND => {
            let req: EpisodesRequest = request(job)?;
            let a = crate::service::resolve_app(&app)?;
            let plan = crate::telemetry::spawn_blocking_with_span(move || req.plan(a))
                .await
                .map_err(|e| ServiceError::Internal(e.to_string()))??;
            let part = JobPart::Chunk {
                lo: task.lo.max(0) as usize,
                hi: task.hi.max(0) as usize,
            };
            Ok(Box::new(move |ctx| plan.run_job(&ctx, &store, &rt, &part)))
        }
        competency_models::JOB_KIND => {
            let req: BuildRequest = request(job)?;
            discard(deps, RecordKind::Model, &job.id).await?;
            let build = PreparedBuild::prepare(&deps.store, &deps.models, &app, req).await?;
            let models = deps.models.clone();
            Ok(Box::new(move |ctx| build.run(&ctx, &store, &models, &rt)))
        }
        strategies::JOB_KIND => {
            let req: StrategiesRequest = request(job)?;
            discard(deps, RecordKind::StrategyModel, &job.id).await?;
            let build = PreparedStrategies::prepare(&deps.store, &app, req).await?;
            Ok(Box::new(move |ctx| build.run(&ctx, &store, &rt)))
        }
        world_models::JOB_KIND => {
            // Re-claimed after its worker died: trains again (from this node's
            // checkpoint when it has one), installs and records the version.
            let req: TrainRequest = request(job)?;
            let a = crate::service::resolve_app(&app)?;
            let plan = world_models::plan(req, a.as_ref())?;
            let claim = deps.models.training.claim(&app, plan.stochastic)?;
            let (models, data_dir) = (deps.models.clone(), deps.data_dir.clone());
            Ok(Box::new(move |ctx| {
                let _claim = claim;
                world_models::run_training_job(&ctx, a.as_ref(), &plan, &models, &data_dir)
            }))
        }
        other => Err(ServiceError::Internal(format!(
            "task kind `{other}` is not run by workers"
        ))),
    }
}

/// A build re-claimed after its worker died starts over: the dead attempt's
/// record (and, by cascade, its statements) goes first.
async fn discard(deps: &WorkerDeps, kind: RecordKind, id: &str) -> Result<(), ServiceError> {
    match deps.store.delete_record(kind, id).await {
        Ok(()) => {
            tracing::warn!(job = %id, "discarded the partial records of an earlier attempt");
            Ok(())
        }
        Err(StoreError::NotFound { .. }) => Ok(()),
        Err(e) => Err(e.into()),
    }
}

/// Runs one claimed task of a job other than a V&V run, finishes it, and ends
/// the job when it was its last.
pub(super) async fn process(
    deps: &WorkerDeps,
    opts: &WorkerOptions,
    counters: &Counters,
    task: ClusterTask,
) -> Result<(), ServiceError> {
    let store = &deps.store;
    let job = match store.get_job(&task.job_id).await {
        Ok(j) => j,
        Err(StoreError::NotFound { .. }) => {
            store
                .finish_task(&task.id, &opts.owner, Some("task without a job"))
                .await?;
            return Ok(());
        }
        Err(e) => return Err(e.into()),
    };
    if job.status.is_final() {
        let why = format!("the job is {}", job.status);
        store.finish_task(&task.id, &opts.owner, Some(&why)).await?;
        return Ok(());
    }
    if store.job_cancel_requested(&job.id).await? {
        store
            .finish_task(&task.id, &opts.owner, Some("cancelled"))
            .await?;
        return finalize_job(deps, &opts.owner, opts.lease_us(), &job.id).await;
    }
    let topic = format!("jobs/{}", job.id);
    if job.status == JobStatus::Queued {
        store.set_job_running(&job.id).await?;
        deps.publish(&opts.owner, &topic, "status", json!({"status": "running"}))
            .await;
    }
    let lost = Arc::new(AtomicBool::new(false));
    let hb = super::heartbeat(deps, opts, &task, lost.clone());
    let outcome: JobOutcome = match body_for(deps, &job, &task).await {
        Ok(body) => {
            crate::jobs::run_detached(store, &deps.hub, &opts.owner, &job.id, opts.poll, body).await
        }
        Err(e) => (JobStatus::Failed, None, Some(e.to_string())),
    };
    hb.abort();
    let (status, result, error) = outcome;
    let error = match status {
        JobStatus::Succeeded => None,
        JobStatus::Cancelled => Some("cancelled".to_string()),
        _ => Some(error.unwrap_or_else(|| "failed".into())),
    };
    if !store
        .finish_task_with(&task.id, &opts.owner, error.as_deref(), result.as_ref())
        .await?
    {
        counters.lost.fetch_add(1, Ordering::Relaxed);
        tracing::warn!(task = %task.id, "lease lost; the task is someone else's now");
        return Ok(());
    }
    if error.is_some() {
        counters.failed.fetch_add(1, Ordering::Relaxed);
    } else {
        counters.chunks.fetch_add(1, Ordering::Relaxed);
        counters
            .slots
            .fetch_add((task.hi - task.lo).max(0) as usize, Ordering::Relaxed);
    }
    finalize_job(deps, &opts.owner, opts.lease_us(), &job.id).await
}

/// After a task: the job's progress while tasks are left, else its end. Ending
/// is leased as a V&V run's finalization is (`Store::claim_finalization`, one
/// claimant per call): of the workers that see the last task done at once, one
/// writes the job's end and its final event; the store also keeps the first
/// final status should a claim have expired meanwhile.
pub async fn finalize_job(
    deps: &WorkerDeps,
    node: &str,
    lease_us: i64,
    job_id: &str,
) -> Result<(), ServiceError> {
    let store = &deps.store;
    let job = store.get_job(job_id).await?;
    if job.status.is_final() {
        return Ok(());
    }
    let tasks = store.task_outcomes(job_id).await?;
    let total: i64 = tasks.iter().map(|t| t.hi - t.lo).sum();
    let pending = tasks
        .iter()
        .filter(|t| t.status == "queued" || t.status == "claimed")
        .count();
    if pending > 0 {
        if tasks.len() > 1 && total > 0 {
            let done: i64 = tasks
                .iter()
                .filter(|t| t.status == "done")
                .map(|t| t.hi - t.lo)
                .sum();
            let fraction = done as f64 / total as f64;
            let message = format!("{done} of {total} episodes");
            deps.job_progress(node, job_id, fraction, message).await?;
        }
        return Ok(());
    }
    if !deps.claim_end(node, job_id, lease_us).await? {
        return Ok(());
    }
    let failed = tasks.iter().find(|t| t.status != "done");
    let outcome: JobOutcome = if store.job_cancel_requested(job_id).await?
        || failed.is_some_and(|t| t.error.as_deref() == Some("cancelled"))
    {
        (JobStatus::Cancelled, None, Some("cancelled".into()))
    } else if let Some(t) = failed {
        (JobStatus::Failed, None, t.error.clone())
    } else {
        (JobStatus::Succeeded, Some(combine(&job, &tasks)), None)
    };
    crate::jobs::finish_job(store, &deps.hub, Some(node), job_id, outcome).await;
    Ok(())
}

/// The job's result from its tasks' results.
fn combine(job: &JobRecord, tasks: &[crate::store::TaskOutcome]) -> Value {
    if job.kind == episodes::JOB_KIND {
        let n: i64 = tasks.iter().map(|t| t.hi - t.lo).sum();
        let n = n.max(0) as usize;
        let successes: u64 = tasks
            .iter()
            .filter_map(|t| t.result.as_ref()?.get("successes")?.as_u64())
            .sum();
        let stored = job
            .params
            .get("store")
            .and_then(Value::as_bool)
            .unwrap_or(true);
        let ids = if stored {
            (0..n)
                .map(|i| episodes::job_trajectory_id(&job.id, i))
                .collect()
        } else {
            Vec::new()
        };
        return episodes::job_result(n, successes as usize, ids);
    }
    tasks
        .first()
        .and_then(|t| t.result.clone())
        .unwrap_or(Value::Null)
}

/// Ends the jobs whose last worker died between finishing their last task and
/// ending the job (nothing queued or claimed, the job still open, quiet for one
/// lease). Errors are logged: an idle worker keeps polling.
pub(super) async fn finalize_orphan_jobs(deps: &WorkerDeps, opts: &WorkerOptions) {
    let kinds: Vec<String> = opts
        .kinds
        .iter()
        .filter(|k| k.as_str() != KIND_VV_RUN)
        .cloned()
        .collect();
    if kinds.is_empty() {
        return;
    }
    let found = match deps
        .store
        .unfinalized_jobs(&kinds, opts.lease_us(), 16)
        .await
    {
        Ok(f) => f,
        Err(e) => {
            tracing::warn!(error = %e, "looking for unfinished jobs failed");
            return;
        }
    };
    for (job_id, _) in found {
        tracing::warn!(job = %job_id, "ending a job whose last worker stopped before ending it");
        if let Err(e) = finalize_job(deps, &opts.owner, opts.lease_us(), &job_id).await {
            tracing::warn!(error = %e, job = %job_id, "ending an unfinished job failed");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_worker_kinds_are_the_job_kinds() {
        assert_eq!(
            KINDS,
            [
                KIND_VV_RUN,
                episodes::JOB_KIND,
                competency_models::JOB_KIND,
                strategies::JOB_KIND,
                world_models::JOB_KIND
            ]
        );
        assert!(check_kinds(&["episodes".into()]).is_ok());
        assert!(check_kinds(&[]).is_err());
        assert!(check_kinds(&["nope".into()]).is_err());
    }
}
