//! Queueing a V&V run for worker nodes (issue 23): on a node whose
//! `cluster.role` is `api`, [`dispatch`] turns a run into a job row (kind
//! `vv_run`, `params.cluster = true`) plus one queued chunk of `cluster.chunk`
//! slots per `cluster_tasks` row; worker nodes ([`super::cluster`]) claim and run
//! them. Kept apart from `runs.rs` so the run code names only this small file.
//!
//! Boundary runs are not split (each adaptive batch depends on the outcomes of
//! the earlier ones): they keep running as an in-process job on the node that
//! started them.
//!
//! The other background jobs are queued the same way by [`dispatch_job`]: the
//! job row (`queued`, its parameters carrying `cluster: true` and the validated
//! `request` a worker rebuilds the work from) plus its tasks — an episodes batch
//! ([`dispatch_episodes`]) as chunks of `cluster.chunk` episodes, a build (competency model, strategy model, world model,
//! conditions analysis) as one task. Worker nodes run them in
//! `cluster::jobs`.

use serde_json::json;

use super::{ServiceError, Services};
use crate::store::Store;

/// The task kind of V&V run chunks.
pub const KIND_VV_RUN: &str = "vv_run";

/// The `[lo, hi)` chunks of `total` slots, `chunk` each.
pub fn chunks(total: usize, chunk: usize) -> Vec<(i64, i64)> {
    let chunk = chunk.max(1);
    (0..total)
        .step_by(chunk)
        .map(|lo| (lo as i64, (lo + chunk).min(total) as i64))
        .collect()
}

/// Queues run `run_id` (`total` slots of application `app`) as chunks of
/// `chunk` slots under a new job; answers the job id. The run's job link is set.
pub async fn enqueue_run(
    store: &Store,
    chunk: usize,
    run_id: &str,
    app: &str,
    total: usize,
) -> Result<String, ServiceError> {
    let job_id = crate::store::new_id();
    let ranges = chunks(total, chunk);
    store
        .insert_job(
            &job_id,
            KIND_VV_RUN,
            Some(app),
            &json!({"run_id": run_id, "cluster": true, "chunks": ranges.len()}),
        )
        .await?;
    store
        .enqueue_tasks(&job_id, KIND_VV_RUN, Some(run_id), &ranges)
        .await?;
    store.set_run_job(run_id, &job_id).await?;
    Ok(job_id)
}

/// On an `api` node, queues the run for the workers and answers its job id;
/// `None` elsewhere (and for boundary runs), where the caller runs it in-process.
pub async fn dispatch(
    services: &Services,
    run_id: &str,
    app: &str,
    total: usize,
    is_boundary: bool,
) -> Result<Option<String>, ServiceError> {
    if services.settings.cluster.role != "api" || is_boundary {
        return Ok(None);
    }
    enqueue_run(
        &services.store,
        services.settings.cluster.chunk,
        run_id,
        app,
        total,
    )
    .await
    .map(Some)
}

/// True when this node queues background jobs for worker nodes (`cluster.role = api`).
pub fn queues_jobs(services: &Services) -> bool {
    services.settings.cluster.role == "api"
}

/// On an `api` node, [`queue_job`]; answers the job id. `None` elsewhere: the
/// caller runs the job in-process, as before.
pub async fn dispatch_job(
    services: &Services,
    kind: &str,
    app: Option<&str>,
    params: serde_json::Value,
    request: &serde_json::Value,
    ranges: &[(i64, i64)],
) -> Result<Option<String>, ServiceError> {
    if !queues_jobs(services) {
        return Ok(None);
    }
    queue_job(&services.store, kind, app, params, request, ranges)
        .await
        .map(Some)
}

/// Stores job `kind` (status `queued`; `params` plus `cluster: true` and
/// `request`, what a worker rebuilds the work from) and queues its tasks
/// `ranges` for worker nodes; answers the job id.
pub async fn queue_job(
    store: &Store,
    kind: &str,
    app: Option<&str>,
    mut params: serde_json::Value,
    request: &serde_json::Value,
    ranges: &[(i64, i64)],
) -> Result<String, ServiceError> {
    if let Some(p) = params.as_object_mut() {
        p.insert("cluster".into(), json!(true));
        p.insert("request".into(), request.clone());
    } else {
        params = json!({"params": params, "cluster": true, "request": request});
    }
    let job_id = crate::store::new_id();
    store.insert_job(&job_id, kind, app, &params).await?;
    store.enqueue_tasks(&job_id, kind, None, ranges).await?;
    Ok(job_id)
}

/// Queues a world-model training of `app` (`stochastic` variant) for the
/// workers (one task), or a conflict when one of the same application and
/// variant is already queued or running on the cluster (what the in-process
/// path's per-node claim checks on one node).
pub async fn dispatch_training(
    services: &Services,
    app: &str,
    stochastic: bool,
    params: serde_json::Value,
    request: &serde_json::Value,
) -> Result<String, ServiceError> {
    let kind = super::world_models::JOB_KIND;
    for status in [
        crate::store::JobStatus::Queued,
        crate::store::JobStatus::Running,
    ] {
        let open = services
            .store
            .list_jobs(Some(status), Some(app), 1000)
            .await?;
        if open.iter().any(|j| {
            j.kind == kind
                && j.params
                    .get("stochastic")
                    .and_then(serde_json::Value::as_bool)
                    == Some(stochastic)
        }) {
            return Err(ServiceError::Conflict(format!(
                "a training job for `{app}` ({}) is already queued or running",
                if stochastic {
                    "stochastic"
                } else {
                    "deterministic"
                }
            )));
        }
    }
    queue_job(&services.store, kind, Some(app), params, request, &[(0, 1)]).await
}

/// [`dispatch_job`] for an episodes batch of `n` episodes (`request`: the
/// `POST …/episodes` body), in chunks of `cluster.chunk` episodes.
pub async fn dispatch_episodes(
    services: &Services,
    app: &str,
    params: serde_json::Value,
    request: &serde_json::Value,
    n: usize,
) -> Result<Option<String>, ServiceError> {
    let ranges = chunks(n, services.settings.cluster.chunk);
    dispatch_job(
        services,
        super::episodes::JOB_KIND,
        Some(app),
        params,
        request,
        &ranges,
    )
    .await
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chunks_cover_every_slot_once() {
        assert_eq!(chunks(25, 10), vec![(0, 10), (10, 20), (20, 25)]);
        assert_eq!(chunks(3, 0), vec![(0, 1), (1, 2), (2, 3)]);
        assert!(chunks(0, 4).is_empty());
    }
}
