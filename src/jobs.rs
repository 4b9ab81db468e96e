//! Background jobs: bounded concurrency, progress events on the stream,
//! cancellation, status persisted in SQLite.
//!
//! Start one from a handler (it returns at once with the job id; answer `202` with it):
//!
//! ```ignore
//! let id = state.jobs.spawn("build_model", Some("pusher"), json!({"episodes": 200}), move |ctx: JobCtx| {
//!     for i in 0..n {
//!         ctx.check_cancelled()?;                 // or: if ctx.is_cancelled() { … }
//!         heavy_step(i);                          // runs on a blocking thread: libtorch/physics OK
//!         ctx.progress((i + 1) as f64 / n as f64, format!("episode {}", i + 1));
//!     }
//!     ctx.publish("apps/pusher/assessments", "assessment", json!({...}));
//!     Ok(json!({"model_id": id}))                 // stored as the job's result
//! }).await?;
//! ```
//!
//! - `f` runs on tokio's blocking pool (inside the caller's tracing span), at most
//!   `jobs.max_concurrent` at a time; others wait as `queued`.
//! - Events on topic `jobs/{id}`: kind `status` (`{"status":"running"}`, then the final
//!   `{"status":"succeeded","result":…}` / `failed` / `cancelled` with `error`) and
//!   kind `progress` (`{"fraction":0.5,"message":"…"}`).
//! - [`JobRunner::cancel`] sets a flag the job polls ([`JobCtx::is_cancelled`]); a
//!   queued job is cancelled before it starts. A job that returns `Err` after a cancel
//!   request ends `cancelled`; one that returns `Ok` anyway ends `succeeded`.
//! - On start-up ([`JobRunner::new`]) every job the store still shows `queued` or
//!   `running` becomes `interrupted` (the process that ran it is gone). On shutdown
//!   ([`JobRunner::shutdown`]) running jobs are asked to cancel, given the grace period,
//!   and whatever is left is marked `interrupted`.
//! - A job a worker node runs (issue 23: queued by an `api` node in the cluster
//!   queue) gets the same [`JobCtx`] from [`run_detached`]: its progress is also
//!   persisted and appended to the cluster event log, its [`JobCtx::publish`]
//!   goes to the log (the API nodes relay it to their websocket clients), and its
//!   cancellation is read from the store, where [`JobRunner::cancel`] on any node
//!   records it. Its end is written by [`finish_job`], as an in-process job's.

use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use parking_lot::Mutex;
use serde_json::{Value, json};
use tokio::sync::{Notify, Semaphore, watch};
use tracing::Instrument;

use crate::hub::StreamHub;
use crate::store::{JobRecord, JobStatus, Store, StoreError};

/// Errors of the job API.
#[derive(Debug, thiserror::Error)]
pub enum JobError {
    /// No job with this id.
    #[error("no job `{0}`")]
    NotFound(String),
    /// The job already reached a final status.
    #[error("job `{id}` already finished ({status})")]
    AlreadyFinished {
        /// Job id.
        id: String,
        /// Its final status.
        status: JobStatus,
    },
    /// The runner is shutting down and accepts no new jobs.
    #[error("the server is shutting down")]
    ShuttingDown,
    /// Store failure.
    #[error(transparent)]
    Store(#[from] StoreError),
}

/// The error a job returns when it stopped because it was cancelled
/// (see [`JobCtx::check_cancelled`]).
#[derive(Debug, thiserror::Error)]
#[error("cancelled")]
pub struct Cancelled;

struct JobShared {
    cancel: AtomicBool,
    cancel_notify: Notify,
    progress: Mutex<(f64, String)>,
}

/// Where a job's published events go besides this node's hub: the cluster
/// event log, on a worker node (called on the job's blocking thread).
type EventSink = Arc<dyn Fn(&str, &str, &Value) + Send + Sync>;

/// What a running job gets: progress reporting, cancellation flag, publishing.
/// `Send`, owned by the job's blocking thread.
pub struct JobCtx {
    id: String,
    shared: Arc<JobShared>,
    hub: StreamHub,
    progress_tx: watch::Sender<(f64, String)>,
    log: Option<EventSink>,
}

impl JobCtx {
    /// The job id.
    pub fn id(&self) -> &str {
        &self.id
    }

    /// The job's topic, `jobs/{id}`.
    pub fn topic(&self) -> String {
        format!("jobs/{}", self.id)
    }

    /// Reports progress (`fraction` clamped to [0, 1]): published at once on
    /// `jobs/{id}` (kind `progress`) and persisted shortly after.
    pub fn progress(&self, fraction: f64, message: impl Into<String>) {
        let fraction = if fraction.is_finite() {
            fraction.clamp(0.0, 1.0)
        } else {
            0.0
        };
        let message = message.into();
        *self.shared.progress.lock() = (fraction, message.clone());
        self.hub.publish(
            &self.topic(),
            "progress",
            json!({"fraction": fraction, "message": message}),
        );
        let _ = self.progress_tx.send((fraction, message));
    }

    /// True once cancellation was requested.
    pub fn is_cancelled(&self) -> bool {
        self.shared.cancel.load(Ordering::Relaxed)
    }

    /// `Err(Cancelled)` once cancellation was requested (use with `?`).
    pub fn check_cancelled(&self) -> anyhow::Result<()> {
        if self.is_cancelled() {
            Err(Cancelled.into())
        } else {
            Ok(())
        }
    }

    /// Publishes an event on any topic (on a worker node, also to the cluster
    /// event log).
    pub fn publish(&self, topic: &str, kind: &str, data: Value) {
        if let Some(log) = &self.log {
            log(topic, kind, &data);
        }
        self.hub.publish(topic, kind, data);
    }

    /// The stream hub (to hand to code that publishes itself).
    pub fn hub(&self) -> &StreamHub {
        &self.hub
    }
}

/// The job runner. Cheap to clone.
#[derive(Clone)]
pub struct JobRunner {
    inner: Arc<Inner>,
}

struct Inner {
    store: Store,
    hub: StreamHub,
    slots: Arc<Semaphore>,
    active: Mutex<HashMap<String, Arc<JobShared>>>,
    idle: Notify,
    shutting_down: AtomicBool,
}

impl JobRunner {
    /// A runner with `max_concurrent` slots. Marks jobs left `queued`/`running` by a
    /// previous process as `interrupted` first.
    pub async fn new(
        store: Store,
        hub: StreamHub,
        max_concurrent: usize,
    ) -> Result<JobRunner, StoreError> {
        let n = store
            .interrupt_unfinished_jobs("interrupted: the server stopped while the job was running")
            .await?;
        if n > 0 {
            tracing::warn!(
                jobs = n,
                "marked jobs left running by a previous process as interrupted"
            );
        }
        Ok(JobRunner {
            inner: Arc::new(Inner {
                store,
                hub,
                slots: Arc::new(Semaphore::new(max_concurrent.max(1))),
                active: Mutex::new(HashMap::new()),
                idle: Notify::new(),
                shutting_down: AtomicBool::new(false),
            }),
        })
    }

    /// Starts a job (see the module docs); returns its id once it is stored as `queued`.
    pub async fn spawn<F>(
        &self,
        kind: &str,
        app: Option<&str>,
        params: Value,
        f: F,
    ) -> Result<String, JobError>
    where
        F: FnOnce(JobCtx) -> anyhow::Result<Value> + Send + 'static,
    {
        if self.inner.shutting_down.load(Ordering::SeqCst) {
            return Err(JobError::ShuttingDown);
        }
        let id = crate::store::new_id();
        self.inner.store.insert_job(&id, kind, app, &params).await?;
        let shared = Arc::new(JobShared {
            cancel: AtomicBool::new(false),
            cancel_notify: Notify::new(),
            progress: Mutex::new((0.0, String::new())),
        });
        self.inner.active.lock().insert(id.clone(), shared.clone());
        let span = tracing::info_span!("job", job_id = %id, kind = %kind);
        let runner = self.clone();
        let job_id = id.clone();
        tokio::spawn(async move { runner.supervise(job_id, shared, f).await }.instrument(span));
        Ok(id)
    }

    async fn supervise<F>(self, id: String, shared: Arc<JobShared>, f: F)
    where
        F: FnOnce(JobCtx) -> anyhow::Result<Value> + Send + 'static,
    {
        let topic = format!("jobs/{id}");
        let store = self.inner.store.clone();
        let hub = self.inner.hub.clone();
        let permit = tokio::select! {
            p = self.inner.slots.clone().acquire_owned() => p.ok(),
            _ = shared.cancel_notify.notified() => None,
        };
        let outcome: (JobStatus, Option<Value>, Option<String>) =
            if permit.is_none() || shared.cancel.load(Ordering::SeqCst) {
                (
                    JobStatus::Cancelled,
                    None,
                    Some("cancelled before it started".into()),
                )
            } else if let Err(e) = store.set_job_running(&id).await {
                (JobStatus::Failed, None, Some(format!("store: {e}")))
            } else {
                hub.publish(&topic, "status", json!({"status": "running"}));
                tracing::info!("job running");
                drive(&store, &hub, &id, shared.clone(), None, f).await
            };
        drop(permit);
        finish_job(&store, &hub, None, &id, outcome).await;
        let mut active = self.inner.active.lock();
        active.remove(&id);
        if active.is_empty() {
            self.inner.idle.notify_waiters();
        }
    }

    /// A job's current record (live progress for running jobs).
    pub async fn get(&self, id: &str) -> Result<JobRecord, JobError> {
        let mut rec = self.inner.store.get_job(id).await.map_err(|e| match e {
            StoreError::NotFound { .. } => JobError::NotFound(id.into()),
            other => JobError::Store(other),
        })?;
        if rec.status == JobStatus::Running
            && let Some(shared) = self.inner.active.lock().get(id)
        {
            let (p, m) = shared.progress.lock().clone();
            if p >= rec.progress {
                rec.progress = p;
                rec.message = m;
            }
        }
        Ok(rec)
    }

    /// Asks a job to stop. Returns the record as it is now (the final `cancelled`
    /// status follows on `jobs/{id}` once the job has stopped).
    pub async fn cancel(&self, id: &str) -> Result<JobRecord, JobError> {
        let shared = self.inner.active.lock().get(id).cloned();
        match shared {
            Some(s) => {
                s.cancel.store(true, Ordering::SeqCst);
                s.cancel_notify.notify_one();
                self.get(id).await
            }
            None => {
                let rec = self.get(id).await?;
                // A job a worker node runs: record the request, the worker polls it.
                if !rec.status.is_final()
                    && rec.kind != CLUSTER_VV_RUN
                    && self.inner.store.is_cluster_job(id).await?
                    && self.inner.store.request_job_cancel(id).await?
                {
                    return Ok(rec);
                }
                Err(JobError::AlreadyFinished {
                    id: id.into(),
                    status: rec.status,
                })
            }
        }
    }

    /// Number of jobs queued or running in this process.
    pub fn active_count(&self) -> usize {
        self.inner.active.lock().len()
    }

    /// Stops accepting jobs, asks running ones to cancel, waits up to `grace` for them,
    /// then marks what is left `interrupted`.
    pub async fn shutdown(&self, grace: Duration) {
        self.inner.shutting_down.store(true, Ordering::SeqCst);
        let all: Vec<Arc<JobShared>> = self.inner.active.lock().values().cloned().collect();
        for s in &all {
            s.cancel.store(true, Ordering::SeqCst);
            s.cancel_notify.notify_one();
        }
        let deadline = tokio::time::Instant::now() + grace;
        loop {
            let idle = self.inner.idle.notified();
            if self.active_count() == 0 {
                break;
            }
            if tokio::time::timeout_at(deadline, idle).await.is_err() {
                break;
            }
        }
        let left = self.active_count();
        if left > 0 {
            tracing::warn!(
                jobs = left,
                "jobs still running at shutdown; marking them interrupted"
            );
            if let Err(e) = self
                .inner
                .store
                .interrupt_unfinished_jobs(
                    "interrupted: the server shut down before the job finished",
                )
                .await
            {
                tracing::error!(error = %e, "could not mark jobs interrupted");
            }
        }
    }
}

/// The kind of V&V run jobs queued for workers: cancelled through the run
/// (`POST /runs/{id}/cancel`), which its chunks read, not through the job.
const CLUSTER_VV_RUN: &str = "vv_run";

/// How a job ended: status, result, error (what [`Store::finish_job`] stores).
pub type JobOutcome = (JobStatus, Option<Value>, Option<String>);

/// Where a job's events go besides the hub: the cluster log, tagged `node`.
struct ClusterLog {
    store: Store,
    node: String,
}

impl ClusterLog {
    async fn append(&self, topic: &str, kind: &str, data: &Value) {
        if let Err(e) = self.store.append_event(topic, kind, data, &self.node).await {
            tracing::warn!(error = %e, topic, "event not written to the cluster log");
        }
    }
}

/// Runs `f` on the blocking pool with a [`JobCtx`], persisting its progress
/// (and appending it to `log`) until it returns; with `cancel_poll`, the store's
/// cancellation request is read that often. Answers how the job ended.
async fn drive<F>(
    store: &Store,
    hub: &StreamHub,
    id: &str,
    shared: Arc<JobShared>,
    log: Option<(Arc<ClusterLog>, Duration)>,
    f: F,
) -> JobOutcome
where
    F: FnOnce(JobCtx) -> anyhow::Result<Value> + Send + 'static,
{
    let topic = format!("jobs/{id}");
    let (progress_tx, mut progress_rx) = watch::channel((0.0, String::new()));
    let sink: Option<EventSink> = log.as_ref().map(|(l, _)| {
        let (l, rt) = (l.clone(), tokio::runtime::Handle::current());
        Arc::new(move |t: &str, k: &str, d: &Value| rt.block_on(l.append(t, k, d))) as EventSink
    });
    let ctx = JobCtx {
        id: id.to_string(),
        shared: shared.clone(),
        hub: hub.clone(),
        progress_tx,
        log: sink,
    };
    let mut handle = crate::telemetry::spawn_blocking_with_span(move || f(ctx));
    let poll = log.as_ref().map_or(Duration::from_secs(3600), |(_, p)| *p);
    let mut ticks = tokio::time::interval(poll);
    let joined = loop {
        tokio::select! {
            r = &mut handle => break r,
            changed = progress_rx.changed() => {
                if changed.is_err() {
                    // The job dropped its context; wait for it to return.
                    break (&mut handle).await;
                }
                let (p, m) = progress_rx.borrow_and_update().clone();
                if let Err(e) = store.set_job_progress(id, p, &m).await {
                    tracing::warn!(error = %e, "could not persist job progress");
                }
                if let Some((l, _)) = &log {
                    l.append(&topic, "progress", &json!({"fraction": p, "message": m})).await;
                }
            }
            _ = ticks.tick(), if log.is_some() => {
                if let Ok(true) = store.job_cancel_requested(id).await {
                    shared.cancel.store(true, Ordering::SeqCst);
                }
            }
        }
    };
    let cancelled = shared.cancel.load(Ordering::SeqCst);
    match joined {
        Ok(Ok(v)) => (JobStatus::Succeeded, Some(v), None),
        Ok(Err(e)) if cancelled || e.is::<Cancelled>() => {
            (JobStatus::Cancelled, None, Some("cancelled".into()))
        }
        Ok(Err(e)) => (JobStatus::Failed, None, Some(format!("{e:#}"))),
        Err(e) => (JobStatus::Failed, None, Some(format!("job panicked: {e}"))),
    }
}

/// Runs job `id`'s body `f` on this node for a worker (issue 23): the same
/// [`JobCtx`] an in-process job gets, whose progress is persisted and appended
/// to the cluster event log (tagged `node`) as well as published on `hub`, whose
/// [`JobCtx::publish`] also goes to the log, and whose cancellation is the
/// store's request ([`Store::request_job_cancel`]), read every `cancel_poll`.
/// Answers how the body ended; the caller writes it with [`finish_job`] (or
/// combines the outcomes of a job's chunks first).
pub async fn run_detached<F>(
    store: &Store,
    hub: &StreamHub,
    node: &str,
    id: &str,
    cancel_poll: Duration,
    f: F,
) -> JobOutcome
where
    F: FnOnce(JobCtx) -> anyhow::Result<Value> + Send + 'static,
{
    let shared = Arc::new(JobShared {
        cancel: AtomicBool::new(store.job_cancel_requested(id).await.unwrap_or(false)),
        cancel_notify: Notify::new(),
        progress: Mutex::new((0.0, String::new())),
    });
    let log = Arc::new(ClusterLog {
        store: store.clone(),
        node: node.to_string(),
    });
    drive(
        store,
        hub,
        id,
        shared,
        Some((log, cancel_poll.max(Duration::from_millis(10)))),
        f,
    )
    .await
}

/// Writes a job's end (status, result, error) and publishes it on `jobs/{id}`
/// (kind `status`): on `hub`, and with `node` (a worker) also to the cluster
/// event log. The in-process runner and the workers both end jobs through this.
pub async fn finish_job(
    store: &Store,
    hub: &StreamHub,
    node: Option<&str>,
    id: &str,
    outcome: JobOutcome,
) {
    let (status, result, error) = outcome;
    if let Err(e) = store
        .finish_job(id, status, result.as_ref(), error.as_deref())
        .await
    {
        tracing::error!(error = %e, "could not persist the job's final status");
    }
    tracing::info!(job_id = %id, status = %status, error = error.as_deref().unwrap_or(""), "job finished");
    let topic = format!("jobs/{id}");
    let data = json!({"status": status, "result": result, "error": error});
    if let Some(node) = node {
        let log = ClusterLog {
            store: store.clone(),
            node: node.to_string(),
        };
        log.append(&topic, "status", &data).await;
    }
    hub.publish(&topic, "status", data);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::test_support::temp_store;

    async fn wait_final(runner: &JobRunner, id: &str) -> JobRecord {
        for _ in 0..500 {
            let r = runner.get(id).await.unwrap();
            if r.status.is_final() {
                return r;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        panic!("job {id} did not finish");
    }

    #[tokio::test]
    async fn jobs_succeed_fail_and_cancel_with_events() {
        let (store, _dir) = temp_store().await;
        let hub = StreamHub::new(64);
        let runner = JobRunner::new(store.clone(), hub.clone(), 1).await.unwrap();

        let ok = runner
            .spawn("demo", Some("toy"), json!({"n": 3}), |ctx| {
                for i in 0..3 {
                    ctx.progress((i + 1) as f64 / 3.0, format!("step {}", i + 1));
                }
                Ok(json!({"sum": 6}))
            })
            .await
            .unwrap();
        let mut rx = hub.subscribe(&format!("jobs/{ok}"));
        let rec = wait_final(&runner, &ok).await;
        assert_eq!(rec.status, JobStatus::Succeeded);
        assert_eq!(rec.result.unwrap()["sum"], 6);
        assert_eq!(rec.progress, 1.0);
        // The subscription may have started after some events; whatever arrived is in order.
        let mut kinds = Vec::new();
        while let Ok(ev) = rx.try_recv() {
            kinds.push(ev.kind.clone());
        }
        assert_eq!(kinds.last().map(String::as_str), Some("status"));

        let bad = runner
            .spawn("demo", None, json!({}), |_| anyhow::bail!("boom"))
            .await
            .unwrap();
        let rec = wait_final(&runner, &bad).await;
        assert_eq!(
            (rec.status, rec.error.as_deref()),
            (JobStatus::Failed, Some("boom"))
        );

        let slow = runner
            .spawn("demo", None, json!({}), |ctx| {
                loop {
                    ctx.check_cancelled()?;
                    std::thread::sleep(Duration::from_millis(5));
                }
            })
            .await
            .unwrap();
        // Queued behind `slow` (1 slot): cancelled before it ever runs.
        let queued = runner
            .spawn("demo", None, json!({}), |_| Ok(json!(1)))
            .await
            .unwrap();
        runner.cancel(&queued).await.unwrap();
        runner.cancel(&slow).await.unwrap();
        assert_eq!(
            wait_final(&runner, &slow).await.status,
            JobStatus::Cancelled
        );
        let q = wait_final(&runner, &queued).await;
        assert_eq!(q.status, JobStatus::Cancelled);
        assert!(q.started_at.is_none());
        assert!(matches!(
            runner.cancel(&slow).await,
            Err(JobError::AlreadyFinished { .. })
        ));
        assert!(matches!(
            runner.cancel("nope").await,
            Err(JobError::NotFound(_))
        ));
    }

    #[tokio::test]
    async fn shutdown_interrupts_jobs_that_ignore_cancel_and_restart_marks_leftovers() {
        let (store, _dir) = temp_store().await;
        let hub = StreamHub::new(8);
        let runner = JobRunner::new(store.clone(), hub.clone(), 2).await.unwrap();
        let stubborn = runner
            .spawn("demo", None, json!({}), |_| {
                std::thread::sleep(Duration::from_millis(800));
                Ok(json!(null))
            })
            .await
            .unwrap();
        tokio::time::sleep(Duration::from_millis(100)).await;
        runner.shutdown(Duration::from_millis(100)).await;
        assert_eq!(
            store.get_job(&stubborn).await.unwrap().status,
            JobStatus::Interrupted
        );
        assert!(matches!(
            runner
                .spawn("demo", None, json!({}), |_| Ok(json!(1)))
                .await,
            Err(JobError::ShuttingDown)
        ));

        // A row left `running` by a crashed process becomes `interrupted` at start-up.
        store
            .insert_job("crashed", "demo", None, &json!({}))
            .await
            .unwrap();
        store.set_job_running("crashed").await.unwrap();
        let _again = JobRunner::new(store.clone(), hub, 1).await.unwrap();
        assert_eq!(
            store.get_job("crashed").await.unwrap().status,
            JobStatus::Interrupted
        );
    }
}
