//! The queued path against the in-process one, and a dead worker's chunk taken
//! over — on the test store (SQLite, or Postgres under `scripts/pg-test.sh`).

use std::sync::Arc;
use std::time::Duration;

use serde_json::{Value, json};

use super::*;
use crate::service::runs::{Offline, RunRequest, RunSink};
use crate::store::test_support::temp_store;

struct Quiet;
impl RunSink for Quiet {
    fn progress(&self, _: f64, _: &str) {}
    fn cancelled(&self) -> bool {
        false
    }
}

fn opts(owner: &str) -> WorkerOptions {
    WorkerOptions {
        owner: owner.into(),
        kinds: vec![KIND_VV_RUN.into()],
        concurrency: 2,
        lease: Duration::from_secs(30),
        heartbeat: Duration::from_secs(1),
        poll: Duration::from_millis(20),
        exit_when_idle: true,
    }
}

fn request(episodes: i64) -> RunRequest {
    serde_json::from_value(json!({
        "app": "pusher", "mode": "range", "episodes": episodes, "seed": 11,
        "assess": {"samples": 2, "forecaster": "simulator"}, "baseline": true,
        // A baseline is compared against expectations (a run without any is refused).
        "expectations": {"min_speed": 0.5}
    }))
    .unwrap()
}

/// Items without their timestamps, by index.
fn comparable(items: &[RunItem]) -> Vec<(i64, Value, Value)> {
    items
        .iter()
        .map(|i| {
            let mut p = i.prediction.clone();
            p.as_object_mut().map(|o| o.remove("made_at"));
            (i.idx, p, i.actual.clone().unwrap_or(Value::Null))
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_queued_run_equals_the_in_process_run_slot_for_slot() {
    let (store, _dir) = temp_store().await;
    let models = Arc::new(ModelRegistry::new("models"));
    let hub = StreamHub::new(64);
    let plan = request(7).plan(&store, &models).await.unwrap();

    let (s2, h2, m2, p2) = (store.clone(), hub.clone(), models.clone(), plan.clone());
    let (inline_id, _) = tokio::task::spawn_blocking(move || {
        let rt = tokio::runtime::Handle::current();
        runs::run_inline(
            &Offline {
                store: &s2,
                hub: &h2,
                models: &m2,
            },
            &rt,
            p2,
            &Quiet,
        )
    })
    .await
    .unwrap()
    .unwrap();

    // Chunks of 3: 3 + 3 + 1 slots, two chunks at once.
    let (run_id, job) = submit_run(&store, &plan, 3).await.unwrap();
    let deps = WorkerDeps {
        store: store.clone(),
        hub,
        models,
        data_dir: std::env::temp_dir(),
    };
    let (_tx, rx) = watch::channel(false);
    let stats = run_worker(deps, opts("w1"), rx).await.unwrap();
    assert_eq!((stats.chunks, stats.slots, stats.lost), (3, 7, 0));
    assert_eq!(store.get_run(&run_id).await.unwrap().status, "succeeded");
    assert_eq!(
        store.get_job(&job).await.unwrap().status,
        JobStatus::Succeeded
    );

    let a = store.list_run_items(&inline_id).await.unwrap();
    let b = store.list_run_items(&run_id).await.unwrap();
    assert_eq!(b.len(), 7);
    let (mut ca, mut cb) = (comparable(&a), comparable(&b));
    // Trajectory ids differ by design (deterministic ones on the queued path).
    for c in ca.iter_mut().chain(cb.iter_mut()) {
        c.2.as_object_mut()
            .and_then(|o| o.get_mut("baseline"))
            .and_then(|bl| bl.as_object_mut())
            .map(|bl| bl.remove("trajectory_id"));
    }
    assert_eq!(ca, cb);
    // Seven agent and seven baseline trajectories, under their slot ids.
    let trajs = store.list_run_trajectories(&run_id).await.unwrap();
    assert_eq!(trajs.len(), 14);
    assert_eq!(
        b[4].trajectory_id.as_deref(),
        Some(slot_trajectory_id(&run_id, 4, false).as_str())
    );
    let report = store.get_run(&run_id).await.unwrap().result.unwrap();
    assert_eq!(report["done"], 7);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_dead_workers_chunk_is_claimed_again_and_nothing_is_written_twice() {
    let (store, _dir) = temp_store().await;
    let models = Arc::new(ModelRegistry::new("models"));
    let hub = StreamHub::new(64);
    let mut req = request(6);
    req.baseline = false;
    let plan = request_plan(&store, &models, req).await;
    let (run_id, job) = submit_run(&store, &plan, 3).await.unwrap();
    let deps = WorkerDeps {
        store: store.clone(),
        hub,
        models: models.clone(),
        data_dir: std::env::temp_dir(),
    };
    // A "dead" worker: claims the first chunk, writes one slot of it and stops
    // (no heartbeat) with a lease that has run out.
    let ghost = store
        .claim_task("ghost", &[KIND_VV_RUN.to_string()], 30_000_000)
        .await
        .unwrap()
        .unwrap();
    let one = ClusterTask {
        hi: ghost.lo + 1,
        ..ghost.clone()
    };
    let (d2, p2) = (deps.clone(), plan.clone());
    let n = tokio::task::spawn_blocking(move || {
        let rt = tokio::runtime::Handle::current();
        execute_chunk(
            &d2.store,
            &d2.models,
            &rt,
            &p2,
            &one,
            "ghost",
            1,
            &AtomicBool::new(false),
            &|_, _, _| {},
        )
    })
    .await
    .unwrap();
    assert!(matches!(n, Ok(1)), "{n:?}");
    // Its lease (renewed for 1 µs by the write) is over: the next worker takes over.
    tokio::time::sleep(Duration::from_millis(5)).await;
    let (_tx, rx) = watch::channel(false);
    let stats = run_worker(deps, opts("w2"), rx).await.unwrap();
    assert_eq!((stats.chunks, stats.slots), (2, 5), "{stats:?}");
    assert_eq!(store.task_counts(&job).await.unwrap().reclaims, 1);
    assert_eq!(store.get_run(&run_id).await.unwrap().status, "succeeded");
    let items = store.list_run_items(&run_id).await.unwrap();
    assert_eq!(items.len(), 6);
    assert!(items.iter().all(|i| i.actual.is_some()));
    assert_eq!(store.list_run_trajectories(&run_id).await.unwrap().len(), 6);
    // The ghost, lease lost, can write nothing more.
    let late = store
        .complete_run_slot_fenced(&ghost.id, "ghost", 1, &run_id, 1, &[], None, &json!({}))
        .await
        .unwrap();
    assert!(late.is_none());
}

async fn request_plan(store: &Store, models: &Arc<ModelRegistry>, req: RunRequest) -> RunPlan {
    req.plan(store, models).await.unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_workers_events_reach_the_api_nodes_hub_through_the_log() {
    let (store, _dir) = temp_store().await;
    let api_hub = StreamHub::new(16);
    let mut rx = api_hub.subscribe("runs/r1");
    let (tx, shutdown) = watch::channel(false);
    let relay = tokio::spawn(events::relay(
        store.clone(),
        api_hub.clone(),
        Duration::from_millis(20),
        None,
        shutdown,
    ));
    // Give the relay its starting point (and LISTEN) before the worker writes.
    tokio::time::sleep(Duration::from_millis(200)).await;
    // The "worker": its own hub, nobody subscribed there.
    let worker = WorkerDeps {
        store: store.clone(),
        hub: StreamHub::new(16),
        models: Arc::new(ModelRegistry::new("models")),
        data_dir: std::env::temp_dir(),
    };
    worker
        .publish("w9", "runs/r1", "trajectory", json!({"idx": 3}))
        .await;
    let ev = tokio::time::timeout(Duration::from_secs(5), rx.recv())
        .await
        .expect("relayed within 5 s")
        .unwrap();
    assert_eq!(ev.kind, "trajectory");
    let msg: Value = serde_json::from_slice(&ev.text).unwrap();
    assert_eq!(
        (msg["topic"].as_str(), msg["data"]["idx"].as_i64()),
        (Some("runs/r1"), Some(3))
    );
    // It carries its position in the log (what a client resumes after).
    assert_eq!(
        msg["log_seq"].as_i64(),
        Some(store.last_event_seq().await.unwrap())
    );
    tx.send(true).unwrap();
    assert_eq!(relay.await.unwrap(), 1);
}

/// A queued 4-slot Pusher run without baselines in chunks of 2, and the deps
/// of a worker on its store.
async fn queued_four_slot_run() -> (tempfile::TempDir, WorkerDeps, RunPlan, String, String) {
    let (store, dir) = temp_store().await;
    let models = Arc::new(ModelRegistry::new("models"));
    let mut req = request(4);
    req.baseline = false;
    let plan = request_plan(&store, &models, req).await;
    let (run_id, job) = submit_run(&store, &plan, 2).await.unwrap();
    let deps = WorkerDeps {
        store,
        hub: StreamHub::new(16),
        models,
        data_dir: std::env::temp_dir(),
    };
    (dir, deps, plan, run_id, job)
}

/// Claims and runs every chunk of the queued run as worker "ghost" (chunks of
/// 2 slots), finishing each chunk but never finalizing: what a worker killed
/// right after its last chunk leaves.
async fn run_every_chunk_without_finalizing(deps: &WorkerDeps, plan: &RunPlan) {
    let store = &deps.store;
    while let Some(t) = store
        .claim_task("ghost", &[KIND_VV_RUN.to_string()], 30_000_000)
        .await
        .unwrap()
    {
        let (d2, p2, t2) = (deps.clone(), plan.clone(), t.clone());
        let n = tokio::task::spawn_blocking(move || {
            let rt = tokio::runtime::Handle::current();
            execute_chunk(
                &d2.store,
                &d2.models,
                &rt,
                &p2,
                &t2,
                "ghost",
                30_000_000,
                &AtomicBool::new(false),
                &|_, _, _| {},
            )
        })
        .await
        .unwrap();
        assert!(matches!(n, Ok(2)), "{n:?}");
        assert!(store.finish_task(&t.id, "ghost", None).await.unwrap());
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_finalizers_of_one_complete_run_write_its_report_once() {
    let (_dir, deps, plan, run_id, job) = queued_four_slot_run().await;
    let store = deps.store.clone();
    store.set_job_running(&job).await.unwrap();
    run_every_chunk_without_finalizing(&deps, &plan).await;
    // Two chunks of one worker process (same node name) and another worker all
    // see the run complete at once.
    let plan = Arc::new(plan);
    let lease = 30_000_000;
    let (a, b, c) = tokio::join!(
        finalize(&deps, "w1", lease, &job, &run_id, Some(&plan)),
        finalize(&deps, "w1", lease, &job, &run_id, Some(&plan)),
        finalize(&deps, "w2", lease, &job, &run_id, Some(&plan)),
    );
    a.unwrap();
    b.unwrap();
    c.unwrap();
    assert_eq!(store.get_run(&run_id).await.unwrap().status, "succeeded");
    let topic = format!("runs/{run_id}");
    let logged = store.events_after(0, 100).await.unwrap();
    let of = |kind: &str| {
        logged
            .iter()
            .filter(|e| e.topic == topic && e.kind == kind)
            .count()
    };
    assert_eq!((of("metrics"), of("status")), (1, 1), "{logged:?}");
    // Finished: a late finalizer changes nothing.
    finalize(&deps, "w3", lease, &job, &run_id, Some(&plan))
        .await
        .unwrap();
    assert_eq!(
        store.events_after(0, 100).await.unwrap().len(),
        logged.len()
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_run_whose_last_worker_died_before_finalizing_is_finalized_by_another() {
    let (_dir, deps, plan, run_id, job) = queued_four_slot_run().await;
    let store = deps.store.clone();
    // A worker runs and finishes every chunk, then dies (kill -9) before
    // `finalize`: all chunks done, the run and its job still open (running, as
    // `process` left them).
    store.set_job_running(&job).await.unwrap();
    store
        .update_run(&run_id, status::RUNNING, None)
        .await
        .unwrap();
    run_every_chunk_without_finalizing(&deps, &plan).await;
    assert_eq!(store.get_run(&run_id).await.unwrap().status, "running");
    let kinds = [KIND_VV_RUN.to_string()];
    // Not while a finalizer could still be at work (a lease's time since the
    // last chunk changed) ...
    let (_tx, rx) = watch::channel(false);
    let stats = run_worker(deps.clone(), opts("w2"), rx).await.unwrap();
    assert_eq!((stats.chunks, stats.slots), (0, 0));
    assert_eq!(store.get_run(&run_id).await.unwrap().status, "running");
    assert!(
        store
            .unfinalized_jobs(&kinds, 30_000_000, 16)
            .await
            .unwrap()
            .is_empty()
    );
    // ... but once that has passed, an idle worker finalizes it.
    tokio::time::sleep(Duration::from_millis(60)).await;
    assert_eq!(
        store.unfinalized_jobs(&kinds, 50_000, 16).await.unwrap(),
        vec![(job.clone(), Some(run_id.clone()))]
    );
    let mut quick = opts("w3");
    quick.lease = Duration::from_millis(50);
    let (_tx, rx) = watch::channel(false);
    run_worker(deps, quick, rx).await.unwrap();
    assert_eq!(store.get_run(&run_id).await.unwrap().status, "succeeded");
    assert_eq!(
        store.get_job(&job).await.unwrap().status,
        JobStatus::Succeeded
    );
    assert_eq!(
        store.get_run(&run_id).await.unwrap().result.unwrap()["done"],
        4
    );
    assert_eq!(store.list_run_trajectories(&run_id).await.unwrap().len(), 4);
    assert!(
        store
            .unfinalized_jobs(&kinds, 0, 16)
            .await
            .unwrap()
            .is_empty()
    );
}

// ---------------------------------------------------------------------------
// Jobs other than V&V runs (`jobs.rs`)
// ---------------------------------------------------------------------------

fn job_opts(owner: &str, kinds: &[&str]) -> WorkerOptions {
    WorkerOptions {
        kinds: kinds.iter().map(|k| k.to_string()).collect(),
        ..opts(owner)
    }
}

async fn wait_job(store: &Store, id: &str) -> crate::store::JobRecord {
    for _ in 0..3000 {
        let r = store.get_job(id).await.unwrap();
        if r.status.is_final() {
            return r;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    panic!("job {id} did not finish");
}

/// The episodes job body in-process (`JobPart::Whole`), as `POST …/episodes` runs it.
async fn in_process_episodes(
    store: &Store,
    hub: &StreamHub,
    req: &Value,
) -> crate::store::JobRecord {
    let runner = crate::jobs::JobRunner::new(store.clone(), hub.clone(), 1)
        .await
        .unwrap();
    let r: crate::service::episodes::EpisodesRequest = serde_json::from_value(req.clone()).unwrap();
    let plan = tokio::task::spawn_blocking(move || r.plan(crate::app::get("pusher").unwrap()))
        .await
        .unwrap()
        .unwrap();
    let (s, rt) = (store.clone(), tokio::runtime::Handle::current());
    let id = runner
        .spawn("episodes", Some("pusher"), json!({}), move |ctx| {
            plan.run_job(&ctx, &s, &rt, &crate::service::episodes::JobPart::Whole)
        })
        .await
        .unwrap();
    wait_job(store, &id).await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_queued_episodes_job_ends_like_the_in_process_one_and_a_dead_chunk_is_redone_once() {
    let (store, _dir) = temp_store().await;
    let hub = StreamHub::new(64);
    let models = Arc::new(ModelRegistry::new("models"));
    let req = json!({"policy": "random", "episodes": 9, "seed": 5});
    let local = in_process_episodes(&store, &hub, &req).await;
    assert_eq!(local.status, JobStatus::Succeeded, "{local:?}");
    let local_result = local.result.unwrap();

    let params = json!({"episodes": 9, "policy": "random", "store": true});
    let job = run_queue::queue_job(
        &store,
        "episodes",
        Some("pusher"),
        params,
        &req,
        &run_queue::chunks(9, 4),
    )
    .await
    .unwrap();
    // A worker that died holding the first chunk after storing its first episode.
    let dead = store
        .claim_task("dead", &["episodes".to_string()], 1)
        .await
        .unwrap()
        .unwrap();
    assert_eq!((dead.lo, dead.hi), (0, 4));
    let first_id = local_result["ids"][0].as_str().unwrap();
    let mut first = store.get_trajectory(first_id).await.unwrap();
    first.id = Some(crate::service::episodes::job_trajectory_id(&job, 0));
    store.insert_trajectories_once(&[first]).await.unwrap();
    tokio::time::sleep(Duration::from_millis(5)).await;

    let deps = WorkerDeps {
        store: store.clone(),
        hub,
        models,
        data_dir: std::env::temp_dir(),
    };
    let (_tx, rx) = watch::channel(false);
    let stats = run_worker(deps, job_opts("w", &["episodes"]), rx)
        .await
        .unwrap();
    assert_eq!(
        (stats.chunks, stats.slots, stats.failed),
        (3, 9, 0),
        "{stats:?}"
    );
    let rec = store.get_job(&job).await.unwrap();
    assert_eq!(rec.status, JobStatus::Succeeded, "{rec:?}");
    assert_eq!(rec.progress, 1.0);
    let result = rec.result.unwrap();
    // The same document as in-process, but for the (deterministic) ids.
    for k in ["episodes", "successes", "success_rate"] {
        assert_eq!(
            result[k], local_result[k],
            "{k}: {result} vs {local_result}"
        );
    }
    let ids: Vec<String> = (0..9)
        .map(|i| crate::service::episodes::job_trajectory_id(&job, i))
        .collect();
    assert_eq!(result["ids"], json!(ids));
    assert_eq!(store.trajectory_successes(&ids).await.unwrap().len(), 9);
    // 9 in-process + 9 queued trajectories, nothing twice.
    assert_eq!(
        store.list_trajectories("pusher", 100).await.unwrap().len(),
        18
    );
    assert_eq!(store.task_counts(&job).await.unwrap().reclaims, 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_queued_competency_build_starts_over_and_a_cancel_reaches_a_queued_job() {
    let (store, _dir) = temp_store().await;
    let hub = StreamHub::new(64);
    let models = Arc::new(ModelRegistry::new("models"));
    let seeded = in_process_episodes(
        &store,
        &hub,
        &json!({"policy": "random", "episodes": 40, "seed": 3}),
    )
    .await;
    assert_eq!(seeded.status, JobStatus::Succeeded);
    let req = json!({"strategies": false, "max_depth": 2, "min_leaf": 10, "min_n": 30});
    let job = run_queue::queue_job(
        &store,
        crate::service::competency_models::JOB_KIND,
        Some("pusher"),
        json!({}),
        &req,
        &[(0, 1)],
    )
    .await
    .unwrap();
    // A dead attempt's partial model row: discarded before the build starts over.
    store
        .insert_record(
            crate::store::RecordKind::Model,
            crate::store::NewRecord::new("pusher", &json!({"id": job}))
                .status("building")
                .with_id(&job),
        )
        .await
        .unwrap();
    // A second job, cancelled (through the runner, as `POST /jobs/{id}/cancel`
    // does) before any worker claims it.
    let other = run_queue::queue_job(
        &store,
        "episodes",
        Some("pusher"),
        json!({"episodes": 40, "store": true}),
        &json!({"policy": "random", "episodes": 40}),
        &run_queue::chunks(40, 10),
    )
    .await
    .unwrap();
    let runner = crate::jobs::JobRunner::new(store.clone(), hub.clone(), 1)
        .await
        .unwrap();
    assert_eq!(
        runner.cancel(&other).await.unwrap().status,
        JobStatus::Queued
    );
    assert!(store.job_cancel_requested(&other).await.unwrap());

    let deps = WorkerDeps {
        store: store.clone(),
        hub,
        models,
        data_dir: std::env::temp_dir(),
    };
    let (_tx, rx) = watch::channel(false);
    let kinds = ["episodes", crate::service::competency_models::JOB_KIND];
    run_worker(deps, job_opts("w", &kinds), rx).await.unwrap();
    let rec = store.get_job(&job).await.unwrap();
    assert_eq!(rec.status, JobStatus::Succeeded, "{rec:?}");
    let result = rec.result.unwrap();
    assert_eq!(result["model_id"], json!(job));
    let model = store
        .get_record(crate::store::RecordKind::Model, &job)
        .await
        .unwrap();
    assert_eq!(model.status, "ready");
    let cancelled = store.get_job(&other).await.unwrap();
    assert_eq!(
        (cancelled.status, cancelled.error.as_deref()),
        (JobStatus::Cancelled, Some("cancelled"))
    );
    // No episode of the cancelled job ran.
    assert_eq!(
        store.list_trajectories("pusher", 1000).await.unwrap().len(),
        40
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_queued_training_is_trained_by_a_worker_and_becomes_the_served_version() {
    let (store, _dir) = temp_store().await;
    let models_dir = tempfile::tempdir().unwrap();
    let data_dir = tempfile::tempdir().unwrap();
    let request = json!({"episodes": 24, "epochs": 2, "members": 2, "hidden": 8, "batch": 8,
                         "agent_fraction": 0.5, "stochastic": true, "seed": 3});
    let job = run_queue::queue_job(
        &store,
        crate::service::world_models::JOB_KIND,
        Some("lingauss"),
        json!({"stochastic": true}),
        &request,
        &[(0, 1)],
    )
    .await
    .unwrap();
    let models = Arc::new(ModelRegistry::new(models_dir.path()));
    models.share(store.clone(), true);
    let deps = WorkerDeps {
        store: store.clone(),
        hub: StreamHub::new(16),
        models: models.clone(),
        data_dir: data_dir.path().to_path_buf(),
    };
    let (_tx, rx) = watch::channel(false);
    let stats = run_worker(
        deps,
        job_opts("w", &[crate::service::world_models::JOB_KIND]),
        rx,
    )
    .await
    .unwrap();
    assert_eq!(stats.failed, 0, "{stats:?}");
    let rec = store.get_job(&job).await.unwrap();
    assert_eq!(rec.status, JobStatus::Succeeded, "{rec:?}");
    let version = rec.result.unwrap()["version"].as_str().unwrap().to_string();
    assert!(version.starts_with("lingauss-stochastic-"), "{version}");
    // Installed in the shared models directory, recorded as the served version
    // (what every node then pins), announced on the event log.
    let vdir = models_dir.path().join("lingauss/versions").join(&version);
    assert!(vdir.join("pwm-stochastic.safetensors").exists());
    let served = store.served_models().await.unwrap();
    assert_eq!(
        served
            .iter()
            .map(|s| (s.app.as_str(), s.artefact.as_str(), s.version.as_str()))
            .collect::<Vec<_>>(),
        vec![("lingauss", "pwm-stochastic", version.as_str())]
    );
    assert_eq!(
        models.pinned_version("lingauss", true).as_deref(),
        Some(version.as_str())
    );
    let logged = store.events_after(0, 1000).await.unwrap();
    assert!(
        logged
            .iter()
            .any(|e| e.topic == "apps/lingauss/world-models" && e.kind == "installed"),
        "{logged:?}"
    );
    let topic = format!("jobs/{job}");
    assert!(
        logged
            .iter()
            .any(|e| e.topic == topic && e.kind == "train_progress")
    );
    // A second worker sees the version once it syncs.
    let other = ModelRegistry::new(models_dir.path());
    other.share(store.clone(), true);
    assert_eq!(other.sync_served().await.unwrap(), 1);
    assert_eq!(
        other.served_meta("lingauss", true).unwrap()["version"],
        json!(version)
    );
}
