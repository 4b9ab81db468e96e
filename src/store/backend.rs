//! The two backends behind one [`Store`] API: the embedded SQLite default and
//! Postgres, the shared store of a cluster (issue 23), chosen by the URL
//! (`database.url = "postgres://…"`).
//!
//! **Why an enum over the two pools and not sqlx `Any`.** `Any` maps every value
//! to a lowest common type at run time: SQLite's dynamic typing then hands back an
//! integer where the schema says `BOOLEAN`, and the Postgres-only parts of the
//! cluster (`FOR UPDATE SKIP LOCKED`, `LISTEN/NOTIFY` through `PgListener`) need a
//! typed `PgPool` anyway. With [`with_pool!`] every query is written once and
//! compiled once per backend (the binds and decodes are type-checked against each
//! driver), and [`DbRow`] reads a column the same way from either row type.
//!
//! The SQL itself is the portable subset the migrations were written in (`$N`
//! placeholders, BIGINT microsecond timestamps, JSON as TEXT); the schemas differ
//! only where types do (`BLOB` → `BYTEA`), in `migrations/postgres/`.

use std::time::Duration;

use sqlx::postgres::{PgConnectOptions, PgPoolOptions, PgRow};
use sqlx::sqlite::SqliteRow;
use sqlx::{Decode, Postgres, Sqlite, Type};

use super::{Pool, Store, StoreResult};

/// Runs `$body` with `$p` bound to the store's pool, compiled once per backend
/// (`&SqlitePool` in one arm, `&PgPool` in the other). Both arms must produce the
/// same type, so convert rows (through [`DbRow`]) or results inside the body.
macro_rules! with_pool {
    ($store:expr, $p:ident => $body:expr) => {
        match $store.backend_pool() {
            $crate::store::Pool::Sqlite($p) => $body,
            $crate::store::Pool::Postgres($p) => $body,
        }
    };
}

/// True for `postgres://` and `postgresql://` URLs.
pub fn is_postgres_url(url: &str) -> bool {
    let u = url.trim_start().to_ascii_lowercase();
    u.starts_with("postgres://") || u.starts_with("postgresql://")
}

/// A Postgres pool with the `[database]` sizes (the busy timeout is the acquire
/// timeout, at least 5 s).
pub async fn connect_postgres(
    opts: PgConnectOptions,
    max_connections: u32,
    busy_timeout: Duration,
) -> StoreResult<Store> {
    let pool = PgPoolOptions::new()
        .max_connections(max_connections.max(1))
        .acquire_timeout(busy_timeout.max(Duration::from_secs(5)))
        .connect_with(opts)
        .await?;
    Ok(Store {
        pool: Pool::Postgres(pool),
    })
}

/// A row of either backend; [`DbRow::try_get`] reads a column like
/// `sqlx::Row::try_get` does.
pub enum DbRow {
    /// A SQLite row.
    Sqlite(SqliteRow),
    /// A Postgres row.
    Postgres(PgRow),
}

impl From<SqliteRow> for DbRow {
    fn from(r: SqliteRow) -> Self {
        DbRow::Sqlite(r)
    }
}

impl From<PgRow> for DbRow {
    fn from(r: PgRow) -> Self {
        DbRow::Postgres(r)
    }
}

/// What an `execute` did, on either backend.
#[derive(Clone, Copy, Debug)]
pub struct Affected(pub u64);

impl Affected {
    /// Rows inserted, updated or deleted.
    pub fn rows_affected(&self) -> u64 {
        self.0
    }
}

impl From<sqlx::sqlite::SqliteQueryResult> for Affected {
    fn from(r: sqlx::sqlite::SqliteQueryResult) -> Self {
        Affected(r.rows_affected())
    }
}

impl From<sqlx::postgres::PgQueryResult> for Affected {
    fn from(r: sqlx::postgres::PgQueryResult) -> Self {
        Affected(r.rows_affected())
    }
}

/// A column type both drivers decode (String, i64, f64, bool, `Vec<u8>`, their
/// `Option`s …).
pub trait Col: Sized {
    /// From a SQLite row.
    fn from_sqlite(r: &SqliteRow, col: &str) -> Result<Self, sqlx::Error>;
    /// From a Postgres row.
    fn from_pg(r: &PgRow, col: &str) -> Result<Self, sqlx::Error>;
}

impl<T> Col for T
where
    T: for<'r> Decode<'r, Sqlite> + Type<Sqlite> + for<'r> Decode<'r, Postgres> + Type<Postgres>,
{
    fn from_sqlite(r: &SqliteRow, col: &str) -> Result<Self, sqlx::Error> {
        sqlx::Row::try_get(r, col)
    }
    fn from_pg(r: &PgRow, col: &str) -> Result<Self, sqlx::Error> {
        sqlx::Row::try_get(r, col)
    }
}

impl DbRow {
    /// Column `col` decoded as `T` (the second type parameter keeps the
    /// `try_get::<T, _>(…)` spelling of `sqlx::Row`).
    pub fn try_get<T: Col, I: AsRef<str>>(&self, col: I) -> Result<T, sqlx::Error> {
        match self {
            DbRow::Sqlite(r) => T::from_sqlite(r, col.as_ref()),
            DbRow::Postgres(r) => T::from_pg(r, col.as_ref()),
        }
    }
}

/// The Postgres database the tests use (`ALPACA_TEST_POSTGRES_URL`), if any.
#[cfg(test)]
pub fn test_postgres_url() -> Option<String> {
    std::env::var("ALPACA_TEST_POSTGRES_URL")
        .ok()
        .filter(|u| !u.trim().is_empty())
}

/// A store on a fresh schema of the test database (its own `search_path`), so
/// tests running at once never see each other's rows. Not migrated yet.
#[cfg(test)]
pub async fn temp_postgres_store(url: &str) -> Store {
    use std::str::FromStr;
    let schema = format!("t_{}", uuid::Uuid::new_v4().simple());
    let admin = connect_postgres(
        PgConnectOptions::from_str(url).unwrap(),
        1,
        Duration::from_secs(10),
    )
    .await
    .unwrap();
    with_pool!(admin, p => sqlx::query(&format!("CREATE SCHEMA {schema}"))
        .execute(p)
        .await
        .unwrap()
        .rows_affected());
    admin.close().await;
    let opts = PgConnectOptions::from_str(url)
        .unwrap()
        .options([("search_path", schema.as_str())]);
    connect_postgres(opts, 3, Duration::from_secs(10))
        .await
        .unwrap()
}
