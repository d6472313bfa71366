//! The heap database that `heapscan volume --batch` and `heapscan serve` share: one schema for an embedded
//! SQLite file and for PostgreSQL, applied by migrations (`pipelines/migrations/`), reached through sqlx's
//! runtime-chosen driver. Every statement is written once in SQL that both databases accept; the one place
//! they differ (row locking of the job queue) is [`Backend::lock_clause`].
//!
//! - [`Store`]: open by URL (`sqlite://…`, `postgres://…`) or by SQLite file, migrate, the heap rows.
//! - [`queue`]: the service's durable job queue on the same rows (submit, lease, renew, finish).
//! - [`export`]: CSV and GeoJSON of the rows (QGIS, Leaflet and spreadsheets open both).

pub mod export;
pub mod queue;
mod row;

pub(crate) use row::ROW_COLUMNS;
pub use row::{HeapFigures, HeapRow, HeapState, ListFilter, Origin};

use std::borrow::Cow;
use std::path::Path;
use std::time::{SystemTime, UNIX_EPOCH};

use serde::Serialize;
use sqlx::any::AnyPoolOptions;
use sqlx::migrate::{Migration, MigrationType, Migrator};
use sqlx::{AnyPool, Row};

use crate::volume::HeapReport;
use crate::{Error, Result};

/// The schema's migrations, in order; each is applied once and recorded in `_sqlx_migrations`.
const MIGRATIONS: &[(i64, &str, &str)] = &[(1, "heaps", include_str!("../../migrations/0001_heaps.sql"))];

/// Connections a store keeps open (a worker or a server needs few: statements are short).
const MAX_CONNECTIONS: u32 = 8;

/// How long to wait for a connection before a statement fails (the database is down or saturated).
const ACQUIRE_TIMEOUT_S: u64 = 5;

/// Which database a store speaks to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    /// An embedded SQLite file.
    Sqlite,
    /// A PostgreSQL server.
    Postgres,
}

impl Backend {
    /// What the queue's claim appends to its inner `SELECT` so that concurrent workers skip each other's rows:
    /// PostgreSQL's row locks; nothing on SQLite, whose writes are serialised whole.
    pub(crate) fn lock_clause(self) -> &'static str {
        match self {
            Backend::Sqlite => "",
            Backend::Postgres => " FOR UPDATE SKIP LOCKED",
        }
    }
}

/// Milliseconds since the Unix epoch, now.
pub fn now_ms() -> i64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_millis() as i64).unwrap_or(0)
}

/// A connection pool on the heap database.
#[derive(Clone)]
pub struct Store {
    pool: AnyPool,
    backend: Backend,
    location: String,
}

impl std::fmt::Debug for Store {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Store").field("backend", &self.backend).field("location", &self.location).finish()
    }
}

impl Store {
    /// Opens the database at `url` (`sqlite:///path/heaps.sqlite`, `postgres://user:pass@host/db`), creating
    /// an SQLite file that does not exist, and applies the migrations it lacks.
    ///
    /// # Errors
    /// [`Error::InvalidOption`] for a URL of another kind; [`Error::Database`] when it cannot be reached or is
    /// not a heapscan database (a table `heaps` of another shape, migrations newer than this program's).
    pub async fn open(url: &str) -> Result<Self> {
        let backend = if url.starts_with("sqlite:") {
            Backend::Sqlite
        } else if url.starts_with("postgres://") || url.starts_with("postgresql://") {
            Backend::Postgres
        } else {
            return Err(Error::option(
                "--database",
                format!("{url:?} is neither sqlite:PATH nor postgres://…"),
            ));
        };
        let location = redact(url);
        sqlx::any::install_default_drivers();
        let connect = match backend {
            Backend::Sqlite if !url.contains('?') => format!("{url}?mode=rwc"),
            _ => url.to_string(),
        };
        let db_error = |source| Error::Database { location: location.clone(), source };
        let pool = AnyPoolOptions::new()
            .max_connections(MAX_CONNECTIONS)
            .acquire_timeout(std::time::Duration::from_secs(ACQUIRE_TIMEOUT_S))
            .connect(&connect)
            .await
            .map_err(db_error)?;
        let store = Self { pool, backend, location };
        store.migrate().await?;
        Ok(store)
    }

    /// Opens (creating) the SQLite database file at `path`.
    ///
    /// # Errors
    /// As [`Store::open`]; [`Error::BadInput`] for a path that is not UTF-8.
    pub async fn open_sqlite(path: &Path) -> Result<Self> {
        Self::open(&sqlite_url(path)?).await
    }

    async fn migrate(&self) -> Result<()> {
        let legacy = self.legacy_heaps_table().await.map_err(|e| self.error(e))?;
        if legacy {
            return Err(Error::Database {
                location: self.location.clone(),
                source: sqlx::Error::Protocol(
                    "holds a `heaps` table from a heapscan older than its migrations; move the file aside and run \
                     again (finished heaps are skipped by their report.json)"
                        .into(),
                ),
            });
        }
        let migrations: Vec<Migration> = MIGRATIONS
            .iter()
            .map(|&(version, name, sql)| {
                Migration::new(version, Cow::Borrowed(name), MigrationType::Simple, Cow::Borrowed(sql), false)
            })
            .collect();
        let migrator = Migrator { migrations: Cow::Owned(migrations), ..Migrator::DEFAULT };
        migrator.run(&self.pool).await.map_err(|e| self.error(e.into()))
    }

    /// A `heaps` table without the migrations' record: the schema before migrations (batch only, SQLite).
    async fn legacy_heaps_table(&self) -> std::result::Result<bool, sqlx::Error> {
        if self.backend != Backend::Sqlite {
            return Ok(false);
        }
        let tables: Vec<String> = sqlx::query("SELECT name FROM sqlite_master WHERE type = 'table'")
            .fetch_all(&self.pool)
            .await?
            .iter()
            .map(|r| r.try_get::<String, _>(0))
            .collect::<std::result::Result<_, _>>()?;
        Ok(tables.iter().any(|t| t == "heaps") && !tables.iter().any(|t| t == "_sqlx_migrations"))
    }

    /// An [`Error::Database`] of this store.
    pub(crate) fn error(&self, source: sqlx::Error) -> Error {
        Error::Database { location: self.location.clone(), source }
    }

    /// The connection pool.
    pub(crate) fn pool(&self) -> &AnyPool {
        &self.pool
    }

    /// SQLite or PostgreSQL.
    pub fn backend(&self) -> Backend {
        self.backend
    }

    /// The database's URL without its password, for messages.
    pub fn location(&self) -> &str {
        &self.location
    }

    /// One round trip to the database.
    ///
    /// # Errors
    /// [`Error::Database`] when it does not answer.
    pub async fn ping(&self) -> Result<()> {
        sqlx::query("SELECT 1").execute(&self.pool).await.map(|_| ()).map_err(|e| self.error(e))
    }

    /// Closes the pool's connections.
    pub async fn close(&self) {
        self.pool.close().await;
    }

    /// One heap's row.
    ///
    /// # Errors
    /// [`Error::Database`].
    pub async fn get(&self, id: &str) -> Result<Option<HeapRow>> {
        let sql = format!("SELECT {ROW_COLUMNS} FROM heaps WHERE id = $1");
        let row = sqlx::query(&sql).bind(id).fetch_optional(&self.pool).await.map_err(|e| self.error(e))?;
        row.as_ref().map(HeapRow::from_row).transpose().map_err(|e| self.error(e))
    }

    /// The rows `filter` selects, newest first (then by id).
    ///
    /// # Errors
    /// [`Error::Database`].
    pub async fn list(&self, filter: &ListFilter) -> Result<Vec<HeapRow>> {
        let mut clauses = Vec::new();
        let mut n = 0;
        let mut next = || {
            n += 1;
            format!("${n}")
        };
        if filter.bbox.is_some() {
            let (w, s, e, no) = (next(), next(), next(), next());
            clauses.push(format!("lon_deg >= {w} AND lat_deg >= {s} AND lon_deg <= {e} AND lat_deg <= {no}"));
        }
        if filter.since_ms.is_some() {
            clauses.push(format!("created_ms >= {}", next()));
        }
        if filter.until_ms.is_some() {
            clauses.push(format!("created_ms < {}", next()));
        }
        if filter.state.is_some() {
            clauses.push(format!("state = {}", next()));
        }
        let filter_sql =
            if clauses.is_empty() { String::new() } else { format!(" WHERE {}", clauses.join(" AND ")) };
        let (limit, offset) = (next(), next());
        let sql = format!(
            "SELECT {ROW_COLUMNS} FROM heaps{filter_sql} ORDER BY created_ms DESC, id LIMIT {limit} OFFSET {offset}"
        );
        let mut q = sqlx::query(&sql);
        if let Some(b) = filter.bbox {
            q = q.bind(b[0]).bind(b[1]).bind(b[2]).bind(b[3]);
        }
        if let Some(t) = filter.since_ms {
            q = q.bind(t);
        }
        if let Some(t) = filter.until_ms {
            q = q.bind(t);
        }
        if let Some(s) = filter.state {
            q = q.bind(s.name());
        }
        q = q.bind(filter.limit.unwrap_or(i64::MAX)).bind(filter.offset);
        let rows = q.fetch_all(&self.pool).await.map_err(|e| self.error(e))?;
        rows.iter().map(HeapRow::from_row).collect::<std::result::Result<_, _>>().map_err(|e| self.error(e))
    }

    /// Every row, by id.
    ///
    /// # Errors
    /// [`Error::Database`].
    pub async fn all_by_id(&self) -> Result<Vec<HeapRow>> {
        let mut rows = self.list(&ListFilter::default()).await?;
        rows.sort_by(|a, b| a.id.cmp(&b.id));
        Ok(rows)
    }

    /// Records a heap of a batch measured: a row in state `done` with the report's figures.
    ///
    /// # Errors
    /// [`Error::Database`].
    pub async fn record_batch_done(&self, report: &HeapReport) -> Result<()> {
        let now = now_ms();
        self.upsert_batch(&report.id, &report.images.display().to_string(), HeapState::Done, None, now)
            .await?;
        self.set_results(&report.id, &HeapFigures::from(report), None, None).await.map(|_| ())
    }

    /// Records a heap of a batch that failed, with why.
    ///
    /// # Errors
    /// [`Error::Database`].
    pub async fn record_batch_failure(&self, id: &str, images: &str, error: &str) -> Result<()> {
        self.upsert_batch(id, images, HeapState::Failed, Some(error), now_ms()).await
    }

    async fn upsert_batch(
        &self,
        id: &str,
        images: &str,
        state: HeapState,
        error: Option<&str>,
        now: i64,
    ) -> Result<()> {
        sqlx::query(
            "INSERT INTO heaps (id, origin, images, options, photo_count, state, attempts, error, created_ms, updated_ms)
             VALUES ($1, $2, $3, '{}', 0, $4, 1, $5, $6, $6)
             ON CONFLICT (id) DO UPDATE SET images = excluded.images, state = excluded.state,
                 attempts = heaps.attempts + 1, error = excluded.error, advice = NULL, lat_deg = NULL,
                 lon_deg = NULL, volume_m3 = NULL, volume_low_m3 = NULL, volume_high_m3 = NULL,
                 scale_source = NULL, photos = NULL, seconds = NULL, updated_ms = excluded.updated_ms",
        )
        .bind(id)
        .bind(Origin::Batch.name())
        .bind(images)
        .bind(state.name())
        .bind(error)
        .bind(now)
        .execute(&self.pool)
        .await
        .map(|_| ())
        .map_err(|e| self.error(e))
    }

    /// Writes a measured heap's figures into its row, and marks it done; with `lease_owner`, only while that
    /// worker holds its lease. Returns whether the row was changed.
    pub(crate) async fn set_results(
        &self,
        id: &str,
        f: &HeapFigures,
        result: Option<&str>,
        lease_owner: Option<&str>,
    ) -> Result<bool> {
        let guard = if lease_owner.is_some() { " AND state = 'running' AND lease_owner = $13" } else { "" };
        let sql = format!(
            "UPDATE heaps SET state = 'done', stage = NULL, progress = NULL, lease_owner = NULL,
                 lease_until_ms = NULL, error = NULL, result = $2, advice = $3,
                 lat_deg = COALESCE($4, lat_deg), lon_deg = COALESCE($5, lon_deg),
                 volume_m3 = $6, volume_low_m3 = $7, volume_high_m3 = $8, scale_source = $9, photos = $10,
                 seconds = $11, updated_ms = $12
             WHERE id = $1{guard}"
        );
        let mut q = sqlx::query(&sql)
            .bind(id)
            .bind(result)
            .bind(f.advice.clone())
            .bind(f.lat_deg)
            .bind(f.lon_deg)
            .bind(f.volume_m3)
            .bind(f.volume_low_m3)
            .bind(f.volume_high_m3)
            .bind(f.scale_source.clone())
            .bind(f.photos.clone())
            .bind(f.seconds)
            .bind(now_ms());
        if let Some(owner) = lease_owner {
            q = q.bind(owner);
        }
        let done = q.execute(&self.pool).await.map_err(|e| self.error(e))?;
        Ok(done.rows_affected() == 1)
    }

    /// Stores a bearer token's hash with a label.
    ///
    /// # Errors
    /// [`Error::Database`].
    pub async fn add_token(&self, hash: &str, label: &str) -> Result<()> {
        sqlx::query("INSERT INTO tokens (hash, label, created_ms) VALUES ($1, $2, $3)")
            .bind(hash)
            .bind(label)
            .bind(now_ms())
            .execute(&self.pool)
            .await
            .map(|_| ())
            .map_err(|e| self.error(e))
    }

    /// The label of the token with this hash, if one is stored.
    ///
    /// # Errors
    /// [`Error::Database`].
    pub async fn token_label(&self, hash: &str) -> Result<Option<String>> {
        let row = sqlx::query("SELECT label FROM tokens WHERE hash = $1")
            .bind(hash)
            .fetch_optional(&self.pool)
            .await
            .map_err(|e| self.error(e))?;
        row.map(|r| r.try_get::<String, _>(0)).transpose().map_err(|e| self.error(e))
    }
}

/// Makes a new empty PostgreSQL database `name` on the server of `admin_url` (a URL whose user may create
/// databases) and returns its URL: scratch databases for tests and a first set-up.
///
/// # Errors
/// [`Error::InvalidOption`] for a name that is not lower-case letters, digits and `_`; [`Error::Database`].
pub async fn create_postgres_database(admin_url: &str, name: &str) -> Result<String> {
    if name.is_empty() || !name.chars().all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_') {
        return Err(Error::option("database name", format!("{name:?} is not [a-z0-9_]+")));
    }
    sqlx::any::install_default_drivers();
    let location = redact(admin_url);
    let db_error = |source| Error::Database { location: location.clone(), source };
    let mut conn = <sqlx::AnyConnection as sqlx::Connection>::connect(admin_url).await.map_err(db_error)?;
    let create = format!("CREATE DATABASE {name}");
    sqlx::query(&create).execute(&mut conn).await.map_err(db_error)?;
    let (base, _) =
        admin_url.rsplit_once('/').ok_or_else(|| Error::option("--database", "no database in the URL"))?;
    Ok(format!("{base}/{name}"))
}

/// The `sqlite:` URL of a database file: its absolute path, with the characters a URL would misread
/// (`%`, `?`, `#`) percent-encoded.
///
/// # Errors
/// [`Error::BadInput`] for a path that is not UTF-8 or has no absolute form.
pub fn sqlite_url(path: &Path) -> Result<String> {
    let absolute = std::path::absolute(path).map_err(|e| Error::io(path, e))?;
    let text = absolute.to_str().ok_or_else(|| Error::bad_input(path, "a database path must be UTF-8"))?;
    let encoded = text.replace('%', "%25").replace('?', "%3F").replace('#', "%23");
    Ok(format!("sqlite://{encoded}"))
}

/// `url` with the password of its user part replaced by `***`.
fn redact(url: &str) -> String {
    let Some((scheme, rest)) = url.split_once("://") else { return url.to_string() };
    let (authority, path) = rest.split_once('/').map_or((rest, ""), |(a, p)| (a, p));
    match authority.rsplit_once('@') {
        Some((user, host)) if user.contains(':') => {
            let name = user.split(':').next().unwrap_or("");
            let tail = if path.is_empty() { String::new() } else { format!("/{path}") };
            format!("{scheme}://{name}:***@{host}{tail}")
        }
        _ => url.to_string(),
    }
}

#[cfg(test)]
mod tests;
