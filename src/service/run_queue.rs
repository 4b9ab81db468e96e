//! Queueing a V&V run for worker nodes (issue 23): on a node whose
//! `cluster.role` is `api`, [`dispatch`] turns a run into a job row (kind
//! `vv_run`, `params.cluster = true`) plus one queued chunk of `cluster.chunk`
//! slots per `cluster_tasks` row; worker nodes ([`super::cluster`]) claim and run
//! them. Kept apart from `runs.rs` so the run code names only this small file.
//!
//! Boundary runs are not split (each adaptive batch depends on the outcomes of
//! the earlier ones): they keep running as an in-process job on the node that
//! started them.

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
