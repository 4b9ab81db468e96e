//! Scale-out on a real Postgres (issue 23): V&V runs split over `alpaca worker`
//! processes. Needs `ALPACA_TEST_POSTGRES_URL` (set by `scripts/pg-test.sh`, which
//! `make test` runs); without it each test says so and passes vacuously.
//!
//! Each test makes its own database, plans a Pusher range run, queues it in
//! chunks of 10 and starts worker processes of the built binary against it.

use std::process::{Child, Command, Stdio};
use std::str::FromStr;
use std::time::{Duration, Instant};

use alpaca::service::ModelRegistry;
use alpaca::service::cluster::submit_run;
use alpaca::service::runs::RunRequest;
use alpaca::store::Store;
use serde_json::json;
use sqlx::postgres::PgConnectOptions;

fn pg_url() -> Option<String> {
    let u = std::env::var("ALPACA_TEST_POSTGRES_URL").ok()?;
    (!u.trim().is_empty()).then_some(u)
}

/// A fresh database on the test server; its URL.
async fn fresh_database(admin_url: &str) -> String {
    let name = format!("c_{}", uuid::Uuid::new_v4().simple());
    let admin = Store::connect_url(admin_url, 1, Duration::from_secs(10))
        .await
        .unwrap();
    let alpaca::store::Pool::Postgres(p) = admin.backend_pool() else {
        panic!("ALPACA_TEST_POSTGRES_URL is not a Postgres URL");
    };
    sqlx::query(&format!("CREATE DATABASE {name}"))
        .execute(p)
        .await
        .unwrap();
    admin.close().await;
    let opts = PgConnectOptions::from_str(admin_url)
        .unwrap()
        .database(&name);
    format!(
        "postgres://{}@{}:{}/{name}",
        opts.get_username(),
        opts.get_host(),
        opts.get_port()
    )
}

fn worker(url: &str, lease_secs: u64) -> Child {
    Command::new(env!("CARGO_BIN_EXE_alpaca"))
        .args([
            "worker",
            "--lease-secs",
            &lease_secs.to_string(),
            "--heartbeat-secs",
            "1",
        ])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .env("ALPACA__DATABASE__URL", url)
        .env("ALPACA__CLUSTER__POLL_MS", "100")
        .env("ALPACA__LOG__LEVEL", "warn")
        .env("RAYON_NUM_THREADS", "1")
        .stdout(Stdio::null())
        .spawn()
        .expect("starting alpaca worker")
}

async fn queued_run(url: &str, episodes: i64) -> (Store, String, String) {
    let store = Store::connect_url(url, 4, Duration::from_secs(10))
        .await
        .unwrap();
    store.migrate().await.unwrap();
    let models = std::sync::Arc::new(ModelRegistry::new(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models"),
    ));
    let req: RunRequest = serde_json::from_value(json!({
        "app": "pusher", "mode": "range", "episodes": episodes, "seed": 23,
        "assess": {"samples": 2, "forecaster": "simulator"}
    }))
    .unwrap();
    let plan = req.plan(&store, &models).await.unwrap();
    let (run, job) = submit_run(&store, &plan, 10).await.unwrap();
    (store, run, job)
}

async fn wait_status(store: &Store, run: &str, limit: Duration) -> String {
    let t0 = Instant::now();
    loop {
        let st = store.get_run(run).await.unwrap().status;
        if (st != "queued" && st != "running") || t0.elapsed() > limit {
            return st;
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

/// Every slot has an actual outcome and exactly one trajectory, its own.
async fn assert_exactly_once(store: &Store, run: &str, n: usize) {
    let items = store.list_run_items(run).await.unwrap();
    assert_eq!(items.len(), n, "one item per slot");
    assert!(items.iter().all(|i| i.actual.is_some()), "every slot done");
    let trajs = store.list_run_trajectories(run).await.unwrap();
    assert_eq!(trajs.len(), n, "exactly {n} trajectories");
    let mut linked: Vec<String> = items
        .iter()
        .filter_map(|i| i.trajectory_id.clone())
        .collect();
    let mut stored: Vec<String> = trajs.iter().filter_map(|t| t.id.clone()).collect();
    linked.sort();
    stored.sort();
    linked.dedup();
    assert_eq!(linked, stored, "each trajectory belongs to one slot");
}

fn stop(mut kids: Vec<Child>) {
    for k in kids.iter_mut() {
        let _ = k.kill();
        let _ = k.wait();
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_worker_processes_share_a_200_episode_run_exactly_once() {
    let Some(admin) = pg_url() else {
        eprintln!("ALPACA_TEST_POSTGRES_URL unset: skipped (scripts/pg-test.sh runs it)");
        return;
    };
    let url = fresh_database(&admin).await;
    let (store, run, job) = queued_run(&url, 200).await;
    let kids = vec![worker(&url, 10), worker(&url, 10)];
    let st = wait_status(&store, &run, Duration::from_secs(300)).await;
    stop(kids);
    assert_eq!(st, "succeeded");
    assert_exactly_once(&store, &run, 200).await;
    let tasks = store.list_tasks(&job).await.unwrap();
    assert_eq!(tasks.len(), 20);
    let mut owners: Vec<String> = tasks.iter().filter_map(|t| t.2.clone()).collect();
    owners.sort();
    owners.dedup();
    assert_eq!(owners.len(), 2, "both workers claimed chunks: {owners:?}");
    assert!(tasks.iter().all(|t| t.1 == "done"));
    assert_eq!(
        store.get_job(&job).await.unwrap().status,
        alpaca::store::JobStatus::Succeeded
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_worker_killed_mid_run_loses_its_chunk_to_the_other() {
    let Some(admin) = pg_url() else {
        eprintln!("ALPACA_TEST_POSTGRES_URL unset: skipped (scripts/pg-test.sh runs it)");
        return;
    };
    let url = fresh_database(&admin).await;
    let (store, run, job) = queued_run(&url, 200).await;
    let mut victim = worker(&url, 3);
    let other = worker(&url, 3);
    let pid = victim.id();
    // Wait until the victim holds a chunk and some slots are done, then kill -9.
    let t0 = Instant::now();
    let held = loop {
        let tasks = store.list_tasks(&job).await.unwrap();
        let mine = tasks.iter().find(|t| {
            t.1 == "claimed"
                && t.2
                    .as_deref()
                    .is_some_and(|o| o.split(':').nth(1) == Some(&pid.to_string()))
        });
        let (_, done) = store.count_run_items(&run).await.unwrap();
        if let Some(t) = mine
            && done >= 15
        {
            break t.0.clone();
        }
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "the victim never held a chunk"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    victim.kill().unwrap(); // SIGKILL
    victim.wait().unwrap();
    let (_, done_at_kill) = store.count_run_items(&run).await.unwrap();
    eprintln!(
        "killed worker pid {pid} holding chunk {}..{} with {done_at_kill}/200 slots done",
        held.lo, held.hi
    );
    let st = wait_status(&store, &run, Duration::from_secs(300)).await;
    stop(vec![other]);
    assert_eq!(st, "succeeded");
    assert_exactly_once(&store, &run, 200).await;
    let tasks = store.list_tasks(&job).await.unwrap();
    let again = tasks.iter().find(|t| t.0.id == held.id).unwrap();
    assert_eq!(again.1, "done");
    assert!(
        again.0.attempts >= 2,
        "the killed worker's chunk was claimed again"
    );
    assert_ne!(
        again.2.as_deref().and_then(|o| o.split(':').nth(1)),
        Some(pid.to_string().as_str()),
        "and finished by the other worker"
    );
    assert!(store.task_counts(&job).await.unwrap().reclaims >= 1);
}
