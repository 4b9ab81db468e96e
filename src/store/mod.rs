//! The sqlx repository: one [`Store`] (a cloneable SQLite pool) with one file per
//! aggregate.
//!
//! - `trajectories.rs` — [`Store::insert_trajectory`], [`Store::insert_trajectories`]
//!   (one transaction), [`Store::get_trajectory`], [`Store::list_trajectories`],
//!   [`Store::list_run_trajectories`], [`Store::list_trajectory_summaries`]. The
//!   payload column holds [`crate::traj::Trajectory::payload_bytes`] (protobuf);
//!   scenario and outcome are JSON columns.
//! - `runs.rs` — V&V runs: [`Store::create_run`], [`Store::get_run`],
//!   [`Store::update_run`], [`Store::list_runs`].
//! - `run_items.rs` — one row per trajectory slot of a V&V run ([`RunItem`]: the
//!   prediction stored before the episode, then the actual outcome).
//! - `records.rs` — generic JSON documents for competency models, statements and
//!   assessments ([`RecordKind`], [`NewRecord`], [`JsonRecord`], [`RecordFilter`]:
//!   [`Store::insert_record`], [`Store::update_record`], [`Store::get_record`],
//!   [`Store::list_records`], [`Store::delete_record`]).
//! - `competency.rs` — atomic visibility of competency models:
//!   [`Store::publish_competency_model`], [`Store::discard_competency_model`].
//! - `jobs.rs` — background job rows ([`JobRecord`]), used by [`crate::jobs`].
//! - `queue.rs` — the cluster's work queue ([`ClusterTask`]: claim with leases,
//!   heartbeats, fenced exactly-once slot writes; issue 23).
//! - `events.rs` — the cluster's event log ([`ClusterEvent`], `NOTIFY` on Postgres).
//! - `backend.rs` — SQLite or Postgres behind the same API ([`Pool`], `with_pool!`).
//! - `live.rs` — durable ET-GOA live sessions ([`LiveSessionRow`], [`LiveEventRow`]):
//!   [`Store::insert_live_session`], [`Store::record_live_progress`],
//!   [`Store::interrupt_live_sessions`], [`Store::page_live_sessions`],
//!   [`Store::page_live_events`].
//!
//! Connection: WAL journal, foreign keys on, a busy timeout, the database file and
//! its directory created when missing; [`Store::migrate`] applies the migrations
//! embedded from `migrations/` with `sqlx::migrate!`. Queries use `$N` placeholders
//! and portable SQL so a Postgres backend can follow. Missing rows are
//! [`StoreError::NotFound`], which the API turns into a 404.

#[macro_use]
mod backend;
mod cluster_jobs;
mod competency;
mod events;
mod jobs;
mod live;
mod queue;
mod records;
mod run_items;
mod runs;
mod served;
mod trajectories;

use std::str::FromStr;
use std::sync::atomic::{AtomicI64, Ordering};
use std::time::Duration;

use sqlx::postgres::{PgConnectOptions, PgPool};
use sqlx::sqlite::{
    SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteSynchronous,
};

pub(crate) use backend::DbRow;
pub use cluster_jobs::TaskOutcome;
pub use events::{ClusterEvent, EVENTS_CHANNEL};
pub use jobs::{JobRecord, JobStatus};
pub use live::{LiveEventRow, LiveSessionRow, NewLiveSession};
pub use queue::{ClusterTask, TaskCounts};
pub use records::{JsonRecord, NewRecord, RecordFilter, RecordKind};
pub use run_items::RunItem;
pub use runs::RunRecord;
pub use served::ServedModel;
pub use trajectories::{TrajectoryCursor, TrajectoryFilter, TrajectorySummary};

/// Errors of the store.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// No row with this id.
    #[error("no {what} `{id}`")]
    NotFound {
        /// Kind of row (`trajectory`, `job` …).
        what: &'static str,
        /// The id asked for.
        id: String,
    },
    /// A database error.
    #[error("database: {0}")]
    Db(#[from] sqlx::Error),
    /// Applying migrations failed.
    #[error("migrations: {0}")]
    Migrate(#[from] sqlx::migrate::MigrateError),
    /// A stored JSON column does not parse (or a value does not serialise).
    #[error("stored JSON: {0}")]
    Json(#[from] serde_json::Error),
    /// A stored trajectory payload does not decode.
    #[error("stored trajectory payload: {0}")]
    Payload(#[from] prost::DecodeError),
    /// Creating the database directory failed.
    #[error("database directory: {0}")]
    Io(#[from] std::io::Error),
}

/// Result of store operations.
pub type StoreResult<T> = Result<T, StoreError>;

/// The repository: a SQLite or a Postgres connection pool. Cheap to clone.
#[derive(Clone, Debug)]
pub struct Store {
    pool: Pool,
}

/// The two backends' pools (see `backend.rs` for why an enum rather than sqlx `Any`).
#[derive(Clone, Debug)]
pub enum Pool {
    /// The embedded default (`sqlite://…`).
    Sqlite(SqlitePool),
    /// The shared store of a cluster (`postgres://…`).
    Postgres(PgPool),
}

impl Store {
    /// Connects with the `[database]` settings (creating the file and directory).
    pub async fn connect(settings: &crate::config::Settings) -> StoreResult<Store> {
        Store::connect_url(
            &settings.database_url(),
            settings.database.max_connections,
            Duration::from_millis(settings.database.busy_timeout_ms),
        )
        .await
    }

    /// Connects to a SQLite URL (`sqlite://path/to/file.db`) or, for a URL starting
    /// with `postgres://` / `postgresql://`, to Postgres (see `backend.rs`).
    pub async fn connect_url(
        url: &str,
        max_connections: u32,
        busy_timeout: Duration,
    ) -> StoreResult<Store> {
        if backend::is_postgres_url(url) {
            return backend::connect_postgres(
                PgConnectOptions::from_str(url)?,
                max_connections,
                busy_timeout,
            )
            .await;
        }
        let opts = SqliteConnectOptions::from_str(url)?
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            .synchronous(SqliteSynchronous::Normal)
            .foreign_keys(true)
            .busy_timeout(busy_timeout);
        if let Some(dir) = opts.get_filename().parent()
            && !dir.as_os_str().is_empty()
        {
            std::fs::create_dir_all(dir)?;
        }
        let pool = SqlitePoolOptions::new()
            .max_connections(max_connections.max(1))
            .acquire_timeout(busy_timeout.max(Duration::from_secs(5)))
            .connect_with(opts)
            .await?;
        Ok(Store {
            pool: Pool::Sqlite(pool),
        })
    }

    /// Applies the embedded migrations (idempotent): `migrations/` on SQLite,
    /// `migrations/postgres/` on Postgres (sqlx takes an advisory lock there, so
    /// nodes starting together migrate once).
    pub async fn migrate(&self) -> StoreResult<()> {
        match &self.pool {
            Pool::Sqlite(p) => sqlx::migrate!("./migrations").run(p).await?,
            Pool::Postgres(p) => sqlx::migrate!("./migrations/postgres").run(p).await?,
        }
        Ok(())
    }

    /// The SQLite pool, for queries this module does not offer yet (tests). Panics
    /// on a Postgres store: use [`Store::backend_pool`] where both can occur.
    pub fn pool(&self) -> &SqlitePool {
        match &self.pool {
            Pool::Sqlite(p) => p,
            Pool::Postgres(_) => panic!("Store::pool() is SQLite-only; this store is Postgres"),
        }
    }

    /// The backend's pool.
    pub fn backend_pool(&self) -> &Pool {
        &self.pool
    }

    /// True on the Postgres backend.
    pub fn is_postgres(&self) -> bool {
        matches!(self.pool, Pool::Postgres(_))
    }

    /// Checks the database answers (readiness).
    pub async fn ping(&self) -> StoreResult<()> {
        with_pool!(self, p => sqlx::query("SELECT 1").execute(p).await.map(|_| ())?);
        Ok(())
    }

    /// Closes the pool (waits for connections in use to be returned).
    pub async fn close(&self) {
        with_pool!(self, p => p.close().await);
    }
}

static LAST_TS: AtomicI64 = AtomicI64::new(0);

/// Microseconds since the Unix epoch, strictly increasing within the process (so
/// `ORDER BY created_at` is insertion order).
pub fn now_micros() -> i64 {
    let real = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_micros() as i64)
        .unwrap_or(0);
    let mut last = LAST_TS.load(Ordering::Relaxed);
    loop {
        let next = real.max(last + 1);
        match LAST_TS.compare_exchange_weak(last, next, Ordering::Relaxed, Ordering::Relaxed) {
            Ok(_) => return next,
            Err(actual) => last = actual,
        }
    }
}

/// Formats microseconds since the epoch as RFC 3339 UTC (`2026-12-14T16:28:16.123456Z`).
pub fn rfc3339(micros: i64) -> String {
    let secs = micros.div_euclid(1_000_000);
    let frac = micros.rem_euclid(1_000_000);
    let days = secs.div_euclid(86_400);
    let sod = secs.rem_euclid(86_400);
    // Civil-from-days (Howard Hinnant).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}.{frac:06}Z",
        sod / 3600,
        (sod % 3600) / 60,
        sod % 60
    )
}

/// A fresh id (UUID v4 text).
pub fn new_id() -> String {
    uuid::Uuid::new_v4().to_string()
}

/// A name for this process in the shared store (`<host>:<pid>:<8 random hex>`):
/// a worker's queue owner, the node column of the event log and of recorded
/// installs.
pub fn node_name() -> String {
    let host = std::env::var("HOSTNAME")
        .ok()
        .filter(|h| !h.is_empty())
        .or_else(|| {
            std::fs::read_to_string("/etc/hostname")
                .ok()
                .map(|h| h.trim().to_string())
        })
        .unwrap_or_else(|| "node".into());
    let rnd = uuid::Uuid::new_v4().simple().to_string();
    format!("{host}:{}:{}", std::process::id(), &rnd[..8])
}

fn parse_json_opt(s: Option<String>) -> StoreResult<Option<serde_json::Value>> {
    s.map(|s| serde_json::from_str(&s))
        .transpose()
        .map_err(StoreError::from)
}

#[cfg(test)]
pub(crate) mod test_support {
    use super::*;

    /// A migrated store in a fresh temp directory (kept alive by the returned guard);
    /// with `ALPACA_TEST_POSTGRES_URL` set (`scripts/pg-test.sh`), a fresh schema of
    /// that Postgres database instead, so the same store tests run on both backends.
    pub async fn temp_store() -> (Store, tempfile::TempDir) {
        let dir = tempfile::tempdir().unwrap();
        if let Some(url) = backend::test_postgres_url() {
            let store = backend::temp_postgres_store(&url).await;
            store.migrate().await.unwrap();
            return (store, dir);
        }
        let url = format!("sqlite://{}", dir.path().join("t.db").display());
        let store = Store::connect_url(&url, 2, Duration::from_secs(5))
            .await
            .unwrap();
        store.migrate().await.unwrap();
        (store, dir)
    }

    /// A small trajectory of `app` with `seed`.
    pub fn sample_trajectory(app: &str, seed: u64) -> crate::traj::Trajectory {
        crate::traj::Trajectory {
            id: None,
            app: app.into(),
            scenario: crate::traj::Scenario {
                app: app.into(),
                seed,
                stochastic: seed.is_multiple_of(2),
                params: [("ball_radius".to_string(), 0.05 + seed as f64 * 0.01)]
                    .into_iter()
                    .collect(),
                hidden: vec!["friction".into()],
            },
            policy: "agent".into(),
            states: vec![vec![0.0, 1.0], vec![0.5, 1.5], vec![0.75, 1.25]],
            tasks: vec![vec![3.0], vec![3.0], vec![3.0]],
            actions: vec![vec![0.25], vec![-0.5]],
            rewards: vec![-1.0, 2.0],
            events: vec![crate::traj::Event {
                step: 1,
                kind: "contact".into(),
                subject: "ball".into(),
                object: "link2".into(),
                phase: crate::traj::Phase::Start,
                value: None,
            }],
            outcome: crate::traj::Outcome {
                success: true,
                steps: 2,
                terminated: true,
                truncated: false,
                reason: "success".into(),
                metrics: std::collections::BTreeMap::from([("time".to_string(), 0.4)]),
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rfc3339_formats_known_instants() {
        assert_eq!(rfc3339(0), "1970-01-01T00:00:00.000000Z");
        assert_eq!(
            rfc3339(1_765_729_696_123_456),
            "2025-12-14T16:28:16.123456Z"
        );
        assert_eq!(rfc3339(951_782_400_000_000), "2000-02-29T00:00:00.000000Z");
    }

    #[test]
    fn every_migration_has_a_postgres_copy() {
        let names = |dir: &str| {
            let mut v: Vec<String> =
                std::fs::read_dir(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(dir))
                    .unwrap()
                    .filter_map(|e| e.ok())
                    .filter(|e| e.path().is_file())
                    .map(|e| e.file_name().to_string_lossy().into_owned())
                    .filter(|n| n.ends_with(".sql"))
                    .collect();
            v.sort();
            v
        };
        assert_eq!(
            names("migrations"),
            names("migrations/postgres"),
            "each migrations/*.sql needs its Postgres copy in migrations/postgres/ (BLOB -> BYTEA …)"
        );
    }

    #[test]
    fn timestamps_strictly_increase() {
        let a = now_micros();
        let b = now_micros();
        assert!(b > a);
    }

    #[tokio::test]
    async fn connection_has_wal_and_foreign_keys_and_migrations_are_idempotent() {
        let (store, _dir) = test_support::temp_store().await;
        store.migrate().await.unwrap();
        store.ping().await.unwrap();
        if store.is_postgres() {
            // The pragmas below are SQLite's; Postgres enforces foreign keys always.
            return;
        }
        let mode: String = sqlx::query_scalar("PRAGMA journal_mode")
            .fetch_one(store.pool())
            .await
            .unwrap();
        assert_eq!(mode.to_lowercase(), "wal");
        let fk: i64 = sqlx::query_scalar("PRAGMA foreign_keys")
            .fetch_one(store.pool())
            .await
            .unwrap();
        assert_eq!(fk, 1);
        let timeout: i64 = sqlx::query_scalar("PRAGMA busy_timeout")
            .fetch_one(store.pool())
            .await
            .unwrap();
        assert_eq!(timeout, 5000);
        store.ping().await.unwrap();
    }
}
