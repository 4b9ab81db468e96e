//! Worker nodes (issue 23): [`run_worker`] claims queued chunks of V&V runs from
//! the shared store's queue (`store::queue`: `FOR UPDATE SKIP LOCKED`, leases,
//! heartbeats), runs them ([`execute_chunk`]) and, when a run's last chunk is
//! done, writes its report and finishes its job ([`finalize`]).
//!
//! **Exactly once.** A chunk's slots are written one by one, each in one
//! transaction fenced by the worker's lease (`Store::complete_run_slot_fenced`):
//! the trajectory under a deterministic id (`<run>-<idx>`, baseline
//! `<run>-<idx>-b`; `ON CONFLICT DO NOTHING`) and the item's actual outcome. A
//! worker killed mid-chunk (kill -9) stops renewing its lease; once it expires the
//! chunk is claimed again and its new owner redoes only the slots without an
//! actual outcome, keeping any prediction already stored (made before the episode,
//! so it still never saw the outcome). A worker that lost its lease (paused past
//! it) writes nothing more: its next fenced write is refused.
//!
//! [`execute_chunk`] follows `runs::execute` slot for slot (same predictions,
//! agent expectations, episodes, labels and comparisons: a test checks a queued
//! run's items equal an in-process run's), for the non-boundary modes; boundary
//! runs stay in-process (`run_queue`).
//!
//! The other background jobs (episodes batches, competency- and strategy-model
//! builds) are claimed from the same queue and run by [`jobs`].
//!
//! `cli.rs` holds `alpaca worker` and `alpaca bench cluster`.

pub mod cli;
pub mod events;
pub mod jobs;

use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use parking_lot::Mutex;
use serde_json::{Value, json};
use tokio::sync::watch;

use super::episodes::EpisodePlan;
use super::run_queue::{self, KIND_VV_RUN};
use super::runs::{self, RunPlan, status};
use super::{ModelRegistry, ServiceError};
use crate::app::{EpisodeRequest, Expectations, Scenario, Trajectory};
use crate::config::ClusterSettings;
use crate::hub::StreamHub;
use crate::store::{ClusterTask, JobStatus, RunItem, Store};
use crate::vv::{Actual, Baseline, Prediction};

/// How a worker behaves (from `[cluster]`, overridable by `alpaca worker` flags).
#[derive(Clone, Debug)]
pub struct WorkerOptions {
    /// This worker's name in the queue (`<host>:<pid>:<random>`).
    pub owner: String,
    /// Task kinds it claims.
    pub kinds: Vec<String>,
    /// Chunks at once.
    pub concurrency: usize,
    /// Lease per claim / renewal.
    pub lease: Duration,
    /// Renewal period.
    pub heartbeat: Duration,
    /// Idle poll period.
    pub poll: Duration,
    /// Return once the queue has nothing claimable (benchmarks, tests).
    pub exit_when_idle: bool,
}

impl WorkerOptions {
    /// Options from the `[cluster]` settings.
    pub fn from_settings(s: &ClusterSettings) -> WorkerOptions {
        WorkerOptions {
            owner: default_owner(),
            kinds: if s.kinds.is_empty() {
                vec![KIND_VV_RUN.to_string()]
            } else {
                s.kinds.clone()
            },
            concurrency: s.concurrency.max(1),
            lease: Duration::from_secs(s.lease_secs.max(1)),
            heartbeat: Duration::from_secs(s.heartbeat_secs.max(1)),
            poll: Duration::from_millis(s.poll_ms.max(10)),
            exit_when_idle: false,
        }
    }

    fn lease_us(&self) -> i64 {
        self.lease.as_micros().min(i64::MAX as u128) as i64
    }
}

/// `<host>:<pid>:<8 random hex>` ([`crate::store::node_name`]).
pub fn default_owner() -> String {
    crate::store::node_name()
}

/// What a worker needs: the shared store, a hub for events, the models.
#[derive(Clone)]
pub struct WorkerDeps {
    /// The shared store.
    pub store: Store,
    /// This node's hub (events are also written to the shared log for the API
    /// nodes: [`events`]).
    pub hub: StreamHub,
    /// The models (world models, calibration) this node serves.
    pub models: Arc<ModelRegistry>,
    /// This node's data directory (world-model training checkpoints).
    pub data_dir: std::path::PathBuf,
}

impl WorkerDeps {
    /// Stores a job's progress and publishes it on `jobs/<id>` (log and hub).
    async fn job_progress(
        &self,
        node: &str,
        job_id: &str,
        fraction: f64,
        message: String,
    ) -> Result<(), ServiceError> {
        self.store
            .set_job_progress(job_id, fraction, &message)
            .await?;
        self.publish(
            node,
            &format!("jobs/{job_id}"),
            "progress",
            json!({"fraction": fraction, "message": message}),
        )
        .await;
        Ok(())
    }

    /// Claims the end of job `job_id` (`Store::claim_finalization`) under a name
    /// of its own per call: two chunks of one worker process (same `node`)
    /// finishing at once must not both finalize. False: finished already, or
    /// another worker is finalizing it.
    async fn claim_end(
        &self,
        node: &str,
        job_id: &str,
        lease_us: i64,
    ) -> Result<bool, ServiceError> {
        let claimant = format!("{node}/{}", crate::store::new_id());
        Ok(self
            .store
            .claim_finalization(job_id, &claimant, lease_us)
            .await?)
    }

    /// Publishes on this node's hub and appends to the shared event log.
    async fn publish(&self, node: &str, topic: &str, kind: &str, data: Value) {
        match self.store.append_event(topic, kind, &data, node).await {
            Ok(seq) => {
                self.hub.publish_logged(topic, kind, data, seq);
            }
            Err(e) => {
                tracing::warn!(error = %e, topic, "event not written to the cluster log");
                self.hub.publish(topic, kind, data);
            }
        }
    }
}

/// What a worker did.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct WorkerStats {
    /// Chunks finished.
    pub chunks: usize,
    /// Slots (trajectories) written.
    pub slots: usize,
    /// Chunks given up because the lease was lost.
    pub lost: usize,
    /// Chunks that failed.
    pub failed: usize,
}

#[derive(Default)]
struct Counters {
    chunks: AtomicUsize,
    slots: AtomicUsize,
    lost: AtomicUsize,
    failed: AtomicUsize,
}

/// Why a chunk stopped early.
#[derive(Debug)]
pub enum ChunkError {
    /// The lease is no longer this worker's: stop, write nothing more.
    LeaseLost,
    /// Anything else: the chunk fails.
    Failed(ServiceError),
}

impl From<ServiceError> for ChunkError {
    fn from(e: ServiceError) -> Self {
        ChunkError::Failed(e)
    }
}

impl From<crate::store::StoreError> for ChunkError {
    fn from(e: crate::store::StoreError) -> Self {
        ChunkError::Failed(e.into())
    }
}

/// Claims and runs chunks until `shutdown` turns true (a running chunk is
/// finished first) or, with `exit_when_idle`, until nothing is claimable.
pub async fn run_worker(
    deps: WorkerDeps,
    opts: WorkerOptions,
    shutdown: watch::Receiver<bool>,
) -> Result<WorkerStats, ServiceError> {
    let counters = Arc::new(Counters::default());
    let plans: Arc<Mutex<HashMap<String, Arc<RunPlan>>>> = Arc::default();
    let mut set = tokio::task::JoinSet::new();
    for _ in 0..opts.concurrency.max(1) {
        let (deps, opts, counters, plans) =
            (deps.clone(), opts.clone(), counters.clone(), plans.clone());
        let mut shutdown = shutdown.clone();
        set.spawn(async move {
            loop {
                if *shutdown.borrow() {
                    return Ok::<(), ServiceError>(());
                }
                let task = deps
                    .store
                    .claim_task(&opts.owner, &opts.kinds, opts.lease_us())
                    .await?;
                match task {
                    Some(task) => {
                        process(&deps, &opts, &plans, &counters, task).await?;
                    }
                    None => {
                        finalize_orphans(&deps, &opts, &plans).await;
                        jobs::finalize_orphan_jobs(&deps, &opts).await;
                        if opts.exit_when_idle {
                            return Ok(());
                        }
                        tokio::select! {
                            _ = tokio::time::sleep(opts.poll) => {}
                            _ = shutdown.changed() => {}
                        }
                    }
                }
            }
        });
    }
    let mut first_err = None;
    while let Some(r) = set.join_next().await {
        match r {
            Ok(Ok(())) => {}
            Ok(Err(e)) => {
                first_err.get_or_insert(e);
            }
            Err(e) => {
                first_err.get_or_insert(ServiceError::Internal(e.to_string()));
            }
        }
    }
    if let Some(e) = first_err {
        return Err(e);
    }
    Ok(WorkerStats {
        chunks: counters.chunks.load(Ordering::Relaxed),
        slots: counters.slots.load(Ordering::Relaxed),
        lost: counters.lost.load(Ordering::Relaxed),
        failed: counters.failed.load(Ordering::Relaxed),
    })
}

async fn plan_of(
    deps: &WorkerDeps,
    plans: &Mutex<HashMap<String, Arc<RunPlan>>>,
    run: &crate::store::RunRecord,
) -> Result<Arc<RunPlan>, ServiceError> {
    if let Some(p) = plans.lock().get(&run.id) {
        return Ok(p.clone());
    }
    let plan = Arc::new(runs::replan(&deps.store, &deps.models, run).await?);
    plans.lock().insert(run.id.clone(), plan.clone());
    Ok(plan)
}

/// Finalizes the runs whose last worker died between finishing their last chunk
/// and finalizing ([`Store::unfinalized_jobs`]: every chunk done or failed, the
/// job still open, no chunk touched for one lease). [`finalize`] is idempotent, so
/// a slow finalizer still at work is harmless. Errors are logged: an idle worker
/// keeps polling.
async fn finalize_orphans(
    deps: &WorkerDeps,
    opts: &WorkerOptions,
    plans: &Mutex<HashMap<String, Arc<RunPlan>>>,
) {
    let found = match deps
        .store
        .unfinalized_jobs(&opts.kinds, opts.lease_us(), 16)
        .await
    {
        Ok(f) => f,
        Err(e) => {
            tracing::warn!(error = %e, "looking for unfinalized runs failed");
            return;
        }
    };
    for (job_id, run_id) in found {
        let Some(run_id) = run_id else { continue };
        tracing::warn!(job = %job_id, run = %run_id, "finalizing a run whose last worker stopped before finalizing it");
        let run = match deps.store.get_run(&run_id).await {
            Ok(run) => run,
            Err(e) => {
                tracing::warn!(error = %e, run = %run_id, "reading an unfinalized run failed");
                continue;
            }
        };
        // A cancelled run needs no plan; any other is judged against its plan
        // (not rebuilt now: try again at the next idle poll).
        let plan = if run.status == status::CANCELLED {
            None
        } else {
            match plan_of(deps, plans, &run).await {
                Ok(p) => Some(p),
                Err(e) => {
                    tracing::warn!(error = %e, run = %run_id, "replanning an unfinalized run failed");
                    continue;
                }
            }
        };
        if let Err(e) = finalize(
            deps,
            &opts.owner,
            opts.lease_us(),
            &job_id,
            &run_id,
            plan.as_ref(),
        )
        .await
        {
            tracing::warn!(error = %e, run = %run_id, "finalizing an unfinalized run failed");
        }
    }
}

/// Runs one claimed task with a heartbeat, finishes it, and finalizes its run when
/// it was the last.
async fn process(
    deps: &WorkerDeps,
    opts: &WorkerOptions,
    plans: &Mutex<HashMap<String, Arc<RunPlan>>>,
    counters: &Counters,
    task: ClusterTask,
) -> Result<(), ServiceError> {
    if task.kind != KIND_VV_RUN {
        return jobs::process(deps, opts, counters, task).await;
    }
    let store = &deps.store;
    let Some(run_id) = task.run_id.clone() else {
        store
            .finish_task(&task.id, &opts.owner, Some("task without a run"))
            .await?;
        return Ok(());
    };
    let run = store.get_run(&run_id).await?;
    if run.status == status::CANCELLED {
        store
            .finish_task(&task.id, &opts.owner, Some("cancelled"))
            .await?;
        return finalize(
            deps,
            &opts.owner,
            opts.lease_us(),
            &task.job_id,
            &run_id,
            None,
        )
        .await;
    }
    if let Ok(j) = store.get_job(&task.job_id).await
        && j.status == JobStatus::Queued
    {
        store.set_job_running(&task.job_id).await?;
    }
    if run.status == status::QUEUED {
        store.update_run(&run_id, status::RUNNING, None).await?;
        deps.publish(
            &opts.owner,
            &format!("runs/{run_id}"),
            "status",
            json!({"status": status::RUNNING}),
        )
        .await;
    }
    let plan = match plan_of(deps, plans, &run).await {
        Ok(p) => p,
        Err(e) => {
            counters.failed.fetch_add(1, Ordering::Relaxed);
            store
                .finish_task(&task.id, &opts.owner, Some(&e.to_string()))
                .await?;
            return finalize(
                deps,
                &opts.owner,
                opts.lease_us(),
                &task.job_id,
                &run_id,
                None,
            )
            .await;
        }
    };
    let lost = Arc::new(AtomicBool::new(false));
    let hb = heartbeat(deps, opts, &task, lost.clone());
    let r = {
        let (deps, task, owner, lost, plan) = (
            deps.clone(),
            task.clone(),
            opts.owner.clone(),
            lost.clone(),
            plan.clone(),
        );
        let lease = opts.lease_us();
        crate::telemetry::spawn_blocking_with_span(move || {
            let rt = tokio::runtime::Handle::current();
            let log = events::StoreEvents {
                store: deps.store.clone(),
                node: owner.clone(),
            };
            let hub = deps.hub.clone();
            let rt2 = rt.clone();
            let emit = move |topic: &str, kind: &str, data: Value| {
                match log.emit_blocking(&rt2, topic, kind, data.clone()) {
                    Some(seq) => hub.publish_logged(topic, kind, data, seq),
                    None => hub.publish(topic, kind, data),
                };
            };
            execute_chunk(
                &deps.store,
                &deps.models,
                &rt,
                &plan,
                &task,
                &owner,
                lease,
                &lost,
                &emit,
            )
        })
        .await
    };
    hb.abort();
    match r {
        Ok(Ok(n)) => {
            if store.finish_task(&task.id, &opts.owner, None).await? {
                counters.chunks.fetch_add(1, Ordering::Relaxed);
                counters.slots.fetch_add(n, Ordering::Relaxed);
            } else {
                counters.lost.fetch_add(1, Ordering::Relaxed);
            }
        }
        Ok(Err(ChunkError::LeaseLost)) => {
            counters.lost.fetch_add(1, Ordering::Relaxed);
            tracing::warn!(task = %task.id, "lease lost; the chunk is someone else's now");
            return Ok(());
        }
        Ok(Err(ChunkError::Failed(e))) => {
            counters.failed.fetch_add(1, Ordering::Relaxed);
            tracing::error!(task = %task.id, error = %e, "chunk failed");
            store
                .finish_task(&task.id, &opts.owner, Some(&e.to_string()))
                .await?;
        }
        Err(e) => {
            counters.failed.fetch_add(1, Ordering::Relaxed);
            store
                .finish_task(&task.id, &opts.owner, Some(&e.to_string()))
                .await?;
        }
    }
    finalize(
        deps,
        &opts.owner,
        opts.lease_us(),
        &task.job_id,
        &run_id,
        Some(&plan),
    )
    .await
}

/// Renews `owner`'s lease on `task` every heartbeat until aborted; sets `lost`
/// (and stops) once the lease is no longer this worker's.
fn heartbeat(
    deps: &WorkerDeps,
    opts: &WorkerOptions,
    task: &ClusterTask,
    lost: Arc<AtomicBool>,
) -> tokio::task::JoinHandle<()> {
    let (store, id, owner) = (deps.store.clone(), task.id.clone(), opts.owner.clone());
    let (every, lease) = (opts.heartbeat, opts.lease_us());
    tokio::spawn(async move {
        loop {
            tokio::time::sleep(every).await;
            match store.renew_lease(&id, &owner, lease).await {
                Ok(true) => {}
                Ok(false) => {
                    lost.store(true, Ordering::SeqCst);
                    return;
                }
                Err(e) => tracing::warn!(error = %e, "lease renewal failed"),
            }
        }
    })
}

/// After a chunk: the job's progress, and once no chunk is queued or claimed,
/// the run's final status and report and the job's end. Finalizing is leased
/// (`Store::claim_finalization`, `lease_us`): of two workers finishing the last
/// chunks at once, or a worker and an idle one that found the run complete, one
/// writes the report and the final events; the other returns. A finalizer that
/// dies holding the claim leaves the job to the next idle worker once the claim
/// expired ([`finalize_orphans`]); the writes are idempotent, so a finalizer
/// slower than its lease at worst writes the same report twice.
pub async fn finalize(
    deps: &WorkerDeps,
    node: &str,
    lease_us: i64,
    job_id: &str,
    run_id: &str,
    plan: Option<&Arc<RunPlan>>,
) -> Result<(), ServiceError> {
    let store = &deps.store;
    let counts = store.task_counts(job_id).await?;
    let (_, done) = store.count_run_items(run_id).await?;
    let total = plan.map_or(0, |p| p.total());
    if counts.queued + counts.claimed > 0 {
        if total > 0 {
            let (fraction, message) = (
                done as f64 / total as f64,
                format!("{done}/{total} trajectories"),
            );
            deps.job_progress(node, job_id, fraction, message).await?;
        }
        return Ok(());
    }
    if !deps.claim_end(node, job_id, lease_us).await? {
        return Ok(());
    }
    let run = store.get_run(run_id).await?;
    let topic = format!("runs/{run_id}");
    if run.status == status::CANCELLED {
        store
            .finish_job(job_id, JobStatus::Cancelled, None, Some("cancelled"))
            .await?;
        return Ok(());
    }
    match plan {
        Some(plan) if counts.failed == 0 && done as usize == plan.total() => {
            let items = store.list_run_items(run_id).await?;
            let p = plan.clone();
            let report =
                crate::telemetry::spawn_blocking_with_span(move || runs::report_of(&p, &items))
                    .await
                    .map_err(|e| ServiceError::Internal(e.to_string()))?;
            let doc = json!({"done": done, "total": plan.total(), "metrics": report});
            store
                .update_run(run_id, status::SUCCEEDED, Some(&doc))
                .await?;
            deps.publish(node, &topic, "metrics", doc.clone()).await;
            deps.publish(node, &topic, "status", json!({"status": status::SUCCEEDED}))
                .await;
            let result = json!({"run_id": run_id, "metrics": doc["metrics"]});
            store
                .finish_job(job_id, JobStatus::Succeeded, Some(&result), None)
                .await?;
            deps.publish(
                node,
                &format!("jobs/{job_id}"),
                "status",
                json!({"status": "succeeded", "result": result, "error": null}),
            )
            .await;
        }
        _ => {
            let msg = format!(
                "{} of the run's chunks failed ({done} slots finished)",
                counts.failed
            );
            store.update_run(run_id, status::FAILED, None).await?;
            deps.publish(node, &topic, "status", json!({"status": status::FAILED}))
                .await;
            store
                .finish_job(job_id, JobStatus::Failed, None, Some(&msg))
                .await?;
        }
    }
    Ok(())
}

/// The deterministic id of slot `idx`'s trajectory (`baseline`: its baseline's).
pub fn slot_trajectory_id(run_id: &str, idx: usize, baseline: bool) -> String {
    if baseline {
        format!("{run_id}-{idx}-b")
    } else {
        format!("{run_id}-{idx}")
    }
}

/// Runs slots `task.lo..task.hi` of a run (blocking; `rt` runs the store calls):
/// as `runs::execute` does for each slot — the prediction (kept when stored),
/// the episode with the agent's expectations (and the baseline), labels and
/// comparison — with each slot written exactly once under the lease
/// (`Store::complete_run_slot_fenced`). Answers the slots written.
#[allow(clippy::too_many_arguments)]
pub fn execute_chunk(
    store: &Store,
    models: &ModelRegistry,
    rt: &tokio::runtime::Handle,
    plan: &RunPlan,
    task: &ClusterTask,
    owner: &str,
    lease_us: i64,
    lost: &AtomicBool,
    emit: &(dyn Fn(&str, &str, Value) + Sync),
) -> Result<usize, ChunkError> {
    let run_id = task.run_id.as_deref().unwrap_or_default();
    if plan.boundary.is_some() {
        return Err(ChunkError::Failed(ServiceError::Internal(
            "boundary runs are not split into chunks".into(),
        )));
    }
    let topic = format!("runs/{run_id}");
    let items: HashMap<i64, RunItem> = rt
        .block_on(store.list_run_items(run_id))?
        .into_iter()
        .filter(|i| (task.lo..task.hi).contains(&i.idx))
        .map(|i| (i.idx, i))
        .collect();
    let internal = |e: serde_json::Error| ChunkError::Failed(ServiceError::Internal(e.to_string()));
    let mut todo: Vec<(usize, Option<String>, Scenario, Prediction, i64)> = Vec::new();
    for idx in task.lo.max(0) as usize..task.hi.max(0) as usize {
        if lost.load(Ordering::SeqCst) {
            return Err(ChunkError::LeaseLost);
        }
        let slot = plan.slots.get(idx).ok_or_else(|| {
            ChunkError::Failed(ServiceError::Internal(format!(
                "slot {idx} is outside the run's {} slots",
                plan.slots.len()
            )))
        })?;
        match items.get(&(idx as i64)) {
            Some(it) if it.actual.is_some() => continue,
            Some(it) => {
                let p: Prediction =
                    serde_json::from_value(it.prediction.clone()).map_err(internal)?;
                let s: Scenario = serde_json::from_value(it.scenario.clone()).map_err(internal)?;
                todo.push((idx, it.condition.clone(), s, p, it.made_at));
            }
            None => {
                let sc = slot.scenario.clone();
                let p = runs::predict(models, plan, idx, &sc)?;
                let (made_at, wrote) = rt.block_on(store.insert_run_prediction_once(
                    run_id,
                    idx as i64,
                    slot.condition.as_deref(),
                    &serde_json::to_value(&sc).map_err(internal)?,
                    &serde_json::to_value(&p).map_err(internal)?,
                ))?;
                let p = if wrote {
                    p
                } else {
                    // Another owner stored one first: that one stands.
                    let stored = rt
                        .block_on(store.list_run_items(run_id))?
                        .into_iter()
                        .find(|i| i.idx == idx as i64)
                        .map(|i| i.prediction)
                        .unwrap_or(Value::Null);
                    serde_json::from_value(stored).map_err(internal)?
                };
                todo.push((idx, slot.condition.clone(), sc, p, made_at));
            }
        }
    }
    if todo.is_empty() {
        return Ok(0);
    }
    let mut reqs = Vec::new();
    let mut expects = Vec::new();
    for (_, _, sc, p, _) in &todo {
        let e = runs::episode_expectations(plan, sc, p)?;
        reqs.push(EpisodeRequest {
            scenario: sc.clone(),
            policy: plan.request.policy.clone(),
            expectations: e.clone(),
        });
        expects.push(e);
    }
    let run_eps = |requests: Vec<EpisodeRequest>| -> Result<Vec<Trajectory>, ChunkError> {
        let n = requests.len();
        let ep = EpisodePlan {
            app: plan.app.clone(),
            requests,
            store: false,
        };
        let mut out = Vec::new();
        ep.run_stored_in(None, store, rt, n, &mut |c, _| {
            out.extend(c);
            Ok(())
        })?;
        Ok(out)
    };
    let mut trajs = run_eps(reqs.clone())?;
    let mut base = if plan.request.baseline {
        run_eps(
            reqs.iter()
                .map(|r| EpisodeRequest {
                    scenario: r.scenario.clone(),
                    policy: r.policy.clone(),
                    expectations: Expectations::default(),
                })
                .collect(),
        )?
    } else {
        Vec::new()
    };
    let model = plan.models.strategy.as_deref();
    let mut written = 0;
    for (j, (idx, cond, sc, p, made_at)) in todo.into_iter().enumerate() {
        let t = &mut trajs[j];
        t.id = Some(slot_trajectory_id(run_id, idx, false));
        let labels = runs::labels_of(plan, t);
        let met = runs::expectation_met(plan.app.as_ref(), &expects[j], t, &labels, model);
        if let Some(b) = base.get_mut(j) {
            b.id = Some(slot_trajectory_id(run_id, idx, true));
        }
        let b = base.get(j);
        let baseline = b.map(|b| {
            let bl = runs::labels_of(plan, b);
            Baseline {
                success: b.outcome.success,
                expectation_met: runs::expectation_met(
                    plan.app.as_ref(),
                    &expects[j],
                    b,
                    &bl,
                    model,
                ),
                trajectory_id: b.id.clone(),
            }
        });
        let actual = Actual {
            success: t.outcome.success,
            strategies: labels,
            metrics: t.outcome.metrics.clone(),
            expectation_met: met,
            baseline,
            reason: t.outcome.reason.clone(),
        };
        let av = serde_json::to_value(&actual).map_err(internal)?;
        let mut rows: Vec<&Trajectory> = vec![&*t];
        if let Some(b) = b {
            rows.push(b);
        }
        let stored = rt.block_on(store.complete_run_slot_fenced(
            &task.id,
            owner,
            lease_us,
            run_id,
            idx as i64,
            &rows,
            t.id.as_deref(),
            &av,
        ))?;
        if stored.is_none() {
            return Err(ChunkError::LeaseLost);
        }
        written += 1;
        let mut pv = serde_json::to_value(&p).map_err(internal)?;
        pv["made_at"] = json!(crate::store::rfc3339(made_at));
        emit(
            &topic,
            "trajectory",
            json!({"idx": idx, "trajectory_id": t.id, "condition": cond, "scenario": sc,
                   "prediction": pv, "actual": av}),
        );
    }
    Ok(written)
}

/// Stores a planned run (status `queued`, the same stored parameters as
/// `runs::start`) and queues its chunks of `chunk` slots for the workers; answers
/// the run id and the job id. Boundary runs are refused (they are not split).
pub async fn submit_run(
    store: &Store,
    plan: &RunPlan,
    chunk: usize,
) -> Result<(String, String), ServiceError> {
    if plan.boundary.is_some() {
        return Err(ServiceError::field(
            "mode",
            "boundary runs are sequential (each batch depends on the earlier outcomes) and are not queued for workers",
        ));
    }
    let params = json!({"request": plan.request, "strategy_source": plan.models.source,
                        "competency_model": plan.models.competency_model,
                        "competency_model_file": plan.models.shipped_file, "total": plan.total()});
    let run_id = store
        .create_run(
            &plan.request.app,
            &plan.request.mode,
            status::QUEUED,
            &params,
        )
        .await?;
    let job =
        run_queue::enqueue_run(store, chunk, &run_id, &plan.request.app, plan.total()).await?;
    Ok((run_id, job))
}

/// Waits until run `run_id` is no longer queued or running (or `timeout`
/// passes); answers its status.
pub async fn wait_run(
    store: &Store,
    run_id: &str,
    timeout: Duration,
) -> Result<String, ServiceError> {
    let t0 = Instant::now();
    loop {
        let r = store.get_run(run_id).await?;
        if r.status != status::QUEUED && r.status != status::RUNNING {
            return Ok(r.status);
        }
        if t0.elapsed() > timeout {
            return Ok(r.status);
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

#[cfg(test)]
mod tests;
