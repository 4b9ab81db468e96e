//! `alpaca worker` (also `alpaca serve --role worker`) and `alpaca bench cluster`.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Args;

use super::{WorkerDeps, WorkerOptions, run_worker, submit_run, wait_run};
use crate::config::Settings;
use crate::hub::StreamHub;
use crate::service::ModelRegistry;
use crate::service::runs::RunRequest;
use crate::store::Store;

/// `alpaca worker`: claim queued chunks from the shared database and run them.
#[derive(Debug, Args, Clone, Default)]
pub struct WorkerArgs {
    /// Chunks at once (default `cluster.concurrency`).
    #[arg(long, value_name = "N")]
    pub concurrency: Option<usize>,
    /// Lease per claim in seconds (default `cluster.lease_secs`).
    #[arg(long, value_name = "SECS")]
    pub lease_secs: Option<u64>,
    /// Lease renewal period in seconds (default `cluster.heartbeat_secs`).
    #[arg(long, value_name = "SECS")]
    pub heartbeat_secs: Option<u64>,
    /// Task kinds to claim, comma-separated (default `cluster.kinds`: vv_run,
    /// episodes, competency_model, strategies, train_world_model).
    #[arg(long, value_name = "KINDS", value_delimiter = ',')]
    pub kinds: Option<Vec<String>>,
    /// Exit once nothing is claimable (benchmarks, tests) instead of polling.
    #[arg(long)]
    pub exit_when_idle: bool,
}

fn options(settings: &Settings, a: &WorkerArgs) -> anyhow::Result<WorkerOptions> {
    let mut o = WorkerOptions::from_settings(&settings.cluster);
    if let Some(n) = a.concurrency {
        anyhow::ensure!(n >= 1, "--concurrency must be at least 1");
        o.concurrency = n;
    }
    if let Some(s) = a.lease_secs {
        anyhow::ensure!(s >= 1, "--lease-secs must be at least 1");
        o.lease = Duration::from_secs(s);
    }
    if let Some(s) = a.heartbeat_secs {
        anyhow::ensure!(s >= 1, "--heartbeat-secs must be at least 1");
        o.heartbeat = Duration::from_secs(s);
    }
    anyhow::ensure!(
        o.heartbeat < o.lease,
        "--heartbeat-secs must be below --lease-secs (the lease would lapse between renewals)"
    );
    if let Some(k) = &a.kinds {
        let k: Vec<String> = k.iter().map(|s| s.trim().to_string()).collect();
        super::jobs::check_kinds(&k).map_err(|e| anyhow::anyhow!("--kinds: {e}"))?;
        o.kinds = k;
    }
    o.exit_when_idle = a.exit_when_idle;
    Ok(o)
}

/// How often a cluster node reads the served model versions (4 idle polls, at
/// least 1 s).
pub fn sync_period(settings: &Settings) -> Duration {
    Duration::from_millis(settings.cluster.poll_ms.max(250) * 4)
}

/// Opens the store (migrating it) and the models a worker needs.
pub async fn worker_deps(settings: &Settings) -> anyhow::Result<WorkerDeps> {
    let store = Store::connect(settings)
        .await
        .with_context(|| format!("opening the database {}", settings.database_url()))?;
    store
        .migrate()
        .await
        .context("applying database migrations")?;
    let models = Arc::new(ModelRegistry::from_settings(settings));
    models.share(store.clone(), true);
    Ok(WorkerDeps {
        store,
        hub: StreamHub::new(settings.stream.topic_buffer),
        models,
        data_dir: settings.data_dir.clone(),
    })
}

/// Runs a worker until SIGINT/SIGTERM (the running chunk finishes first) or,
/// with `--exit-when-idle`, until the queue is empty. Prints what it did.
pub fn run_worker_cmd(config: Option<PathBuf>, args: WorkerArgs) -> anyhow::Result<()> {
    let settings = Settings::load(config.as_deref())?;
    run_worker_with(settings, args)
}

/// [`run_worker_cmd`] with loaded settings (`serve --role worker`).
pub fn run_worker_with(settings: Settings, args: WorkerArgs) -> anyhow::Result<()> {
    crate::telemetry::init(&settings.log);
    tch::set_num_threads(settings.compute.torch_threads);
    let opts = options(&settings, &args)?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(settings.server.worker_threads.max(2))
        .enable_all()
        .build()
        .context("starting the tokio runtime")?;
    rt.block_on(async move {
        let deps = worker_deps(&settings).await?;
        eprintln!(
            "alpaca worker {} on {} (kinds {}, {} at once, lease {:?})",
            opts.owner,
            settings.database_url(),
            opts.kinds.join(","),
            opts.concurrency,
            opts.lease
        );
        let (tx, rx) = tokio::sync::watch::channel(false);
        // The served world-model versions another node installs.
        tokio::spawn(crate::service::models::run_sync(
            deps.models.clone(),
            sync_period(&settings),
            rx.clone(),
        ));
        tokio::spawn(async move {
            shutdown_signal().await;
            let _ = tx.send(true);
        });
        let stats = run_worker(deps.clone(), opts, rx).await?;
        println!("{}", serde_json::to_string(&stats)?);
        deps.store.close().await;
        Ok(())
    })
}

async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! { _ = ctrl_c => {}, _ = term => {} }
}

/// `alpaca bench cluster`: campaign throughput with 1 and 2 worker processes, and
/// the queue's overhead per chunk, on the configured database (Postgres:
/// `--database-url` or `ALPACA__DATABASE__URL`).
#[derive(Debug, Args)]
pub struct BenchClusterArgs {
    /// Database to use (default: `database.url`).
    #[arg(long, value_name = "URL")]
    pub database_url: Option<String>,
    /// Application.
    #[arg(long, default_value = "pusher")]
    pub app: String,
    /// Episodes (trajectory slots) per campaign.
    #[arg(long, default_value_t = 200)]
    pub episodes: i64,
    /// Monte-Carlo samples per trajectory's assessment.
    #[arg(long, default_value_t = 4)]
    pub samples: usize,
    /// Slots per chunk.
    #[arg(long, default_value_t = 10)]
    pub chunk: usize,
    /// Worker process counts to compare (comma-separated).
    #[arg(long, default_value = "1,2", value_delimiter = ',')]
    pub workers: Vec<usize>,
    /// Empty chunks claimed and finished to time the queue's overhead.
    #[arg(long, default_value_t = 300)]
    pub queue_chunks: usize,
}

/// Runs the benchmark and prints its figures.
pub fn run_bench_cluster(config: Option<PathBuf>, a: BenchClusterArgs) -> anyhow::Result<()> {
    let mut settings = Settings::load(config.as_deref())?;
    if let Some(u) = &a.database_url {
        settings.database.url = u.clone();
    }
    anyhow::ensure!(a.episodes >= 1, "--episodes must be at least 1");
    anyhow::ensure!(a.chunk >= 1, "--chunk must be at least 1");
    anyhow::ensure!(
        !a.workers.is_empty() && a.workers.iter().all(|w| *w >= 1),
        "--workers: counts of at least 1"
    );
    let url = settings.database_url();
    let exe = std::env::current_exe().context("locating the alpaca binary")?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    rt.block_on(async move {
        let deps = worker_deps(&settings).await?;
        let store = deps.store.clone();
        println!(
            "bench cluster: {} on {} ({} episodes, {} samples per assessment, chunks of {})",
            a.app,
            if store.is_postgres() {
                "Postgres"
            } else {
                "SQLite"
            },
            a.episodes,
            a.samples,
            a.chunk
        );
        let mut base = None;
        for &w in &a.workers {
            let req: RunRequest = serde_json::from_value(serde_json::json!({
                "app": a.app, "mode": "range", "episodes": a.episodes, "seed": 7,
                "assess": {"samples": a.samples}
            }))?;
            let plan = req.plan_with(&store, &deps.models, &settings.runs).await?;
            let (run_id, _job) = submit_run(&store, &plan, a.chunk).await?;
            let t0 = Instant::now();
            let mut kids = Vec::new();
            for _ in 0..w {
                kids.push(
                    std::process::Command::new(&exe)
                        .args(["worker", "--exit-when-idle"])
                        .env("ALPACA__DATABASE__URL", &url)
                        .env("RAYON_NUM_THREADS", "1")
                        .env("ALPACA__LOG__LEVEL", "warn")
                        .stdout(std::process::Stdio::null())
                        .spawn()
                        .context("starting a worker process")?,
                );
            }
            let st = wait_run(&store, &run_id, Duration::from_secs(3600)).await?;
            let secs = t0.elapsed().as_secs_f64();
            for mut k in kids {
                let _ = k.wait();
            }
            anyhow::ensure!(st == "succeeded", "run {run_id} ended {st}");
            let rate = a.episodes as f64 / secs;
            let speedup = base.map(|b: f64| rate / b);
            base.get_or_insert(rate);
            println!(
                "  {w} worker process{}: {:.2} s, {:.2} assessed episodes/s{}",
                if w == 1 { "" } else { "es" },
                secs,
                rate,
                speedup.map_or(String::new(), |s| format!(" ({s:.2}x the first)"))
            );
        }
        // Queue overhead: claim + finish of empty chunks, one claimer.
        let job = crate::store::new_id();
        let ranges: Vec<(i64, i64)> = (0..a.queue_chunks as i64).map(|i| (i, i + 1)).collect();
        store
            .enqueue_tasks(&job, "bench_noop", None, &ranges)
            .await?;
        let kinds = vec!["bench_noop".to_string()];
        let t0 = Instant::now();
        let mut n = 0;
        while let Some(t) = store.claim_task("bench", &kinds, 60_000_000).await? {
            store.finish_task(&t.id, "bench", None).await?;
            n += 1;
        }
        let per = t0.elapsed().as_secs_f64() / n.max(1) as f64;
        println!(
            "  queue overhead: {:.2} ms per chunk (claim + finish, {n} chunks, one claimer)",
            per * 1e3
        );
        store.close().await;
        Ok(())
    })
}
