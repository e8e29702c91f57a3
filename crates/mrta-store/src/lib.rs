//! The session store: maps with every revision, how each session started, and each session's
//! log of accepted events with their replies. SQLite (embedded, one server) or PostgreSQL (any
//! number of replicas), through sqlx's one API over both; the schema is `migrations/`, run at
//! start. The service writes an event here before it replies (write-ahead), and a session is
//! rebuilt from its log with [`mrta_core::fleet::Fleet::restore`].

mod records;
pub mod stored;
mod writer;

use std::borrow::Cow;

use sqlx::Row;
use sqlx::any::{AnyPoolOptions, AnyRow};
use sqlx::migrate::{Migration, MigrationType, Migrator};
use sqlx::{AnyPool, SqlSafeStr};

use mrta_core::session::LogEntry;
pub use records::{MapRecord, SessionRecord, now_ms, parse_revision, revision_text};
use stored::{StoredEvent, reply};

/// The schema's versions, oldest first, built into the binary.
const MIGRATIONS: [(i64, &str, &str); 2] = [
    (1, "sessions", include_str!("../migrations/0001_sessions.sql")),
    (2, "tenants", include_str!("../migrations/0002_tenants.sql")),
];

/// Why the store failed.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("--store {url}: {message}")]
    Open { url: String, message: String },
    #[error("the store: {0}")]
    Db(#[from] sqlx::Error),
    #[error("the store holds a malformed record: {0}")]
    Corrupt(String),
    #[error("the store is shut down")]
    Closed,
    #[error("the store: {0}")]
    Unreachable(String),
}

/// What appending an event came to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Appended {
    Done,
    /// The sequence number or the event id is taken: another replica appended first.
    Conflict,
    /// The session is no longer stored (deleted or expired meanwhile).
    Gone,
}

/// Which database is behind the store.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    Sqlite,
    Postgres,
}

pub struct Store {
    pool: AnyPool,
    backend: Backend,
    writer: writer::Writer,
}

impl Store {
    /// Connects to `url` (`sqlite://PATH`, created with its folder when missing, or
    /// `postgres://...`) and brings the schema up to date.
    pub async fn open(url: &str) -> Result<Self, StoreError> {
        sqlx::any::install_default_drivers();
        let open_err = |message: String| StoreError::Open { url: redact(url), message };
        let mut synchronous = "PRAGMA synchronous = FULL";
        let (backend, url, max) = if let Some(path) = url.strip_prefix("sqlite://") {
            let (file, query) = path.split_once('?').unwrap_or((path, ""));
            if let Some(dir) = std::path::Path::new(file).parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir).map_err(|e| open_err(format!("{}: {e}", dir.display())))?;
            }
            let mut params: Vec<&str> = query.split('&').filter(|p| !p.is_empty()).collect();
            // ours, not sqlx's: how far a commit goes before the reply
            if let Some(at) = params.iter().position(|p| p.starts_with("synchronous=")) {
                synchronous = match params.remove(at) {
                    "synchronous=full" => "PRAGMA synchronous = FULL",
                    "synchronous=normal" => "PRAGMA synchronous = NORMAL",
                    other => {
                        return Err(open_err(format!("{other}: use synchronous=full or synchronous=normal")));
                    }
                };
            }
            if !params.iter().any(|p| p.starts_with("mode=")) {
                params.push("mode=rwc");
            }
            // one writer at a time in SQLite: the writer task's connection (sessions and
            // events) and one for reads and the rare map writes; more would only wait for the
            // lock, in the busy handler's sleeps of a millisecond and more
            (Backend::Sqlite, format!("sqlite://{file}?{}", params.join("&")), 2)
        } else if url.starts_with("postgres://") || url.starts_with("postgresql://") {
            (Backend::Postgres, url.to_string(), 17)
        } else {
            return Err(open_err("use sqlite://PATH, postgres://USER@HOST/DB or memory".into()));
        };
        let pool = AnyPoolOptions::new()
            .max_connections(max)
            .after_connect(move |conn, _| {
                Box::pin(async move {
                    if backend == Backend::Sqlite {
                        // WAL: readers never wait for the writer. FULL (the default): a commit
                        // is on disk before the reply, so not even a power cut loses an
                        // acknowledged event; NORMAL: a crash of the process (kill -9) loses
                        // nothing, a power cut may lose the last commits
                        for pragma in ["PRAGMA journal_mode = WAL", synchronous] {
                            sqlx::query(pragma).execute(&mut *conn).await?;
                        }
                    }
                    Ok(())
                })
            })
            .connect(&url)
            .await
            .map_err(|e| open_err(e.to_string()))?;
        let migrations = MIGRATIONS
            .iter()
            .map(|&(v, name, sql)| {
                Migration::new(v, Cow::Borrowed(name), MigrationType::Simple, sql.into_sql_str(), false)
            })
            .collect();
        Migrator::with_migrations(migrations)
            .run(&pool)
            .await
            .map_err(|e| open_err(format!("schema migration: {e}")))?;
        let writer = writer::Writer::start(pool.clone());
        Ok(Self { pool, backend, writer })
    }

    pub fn backend(&self) -> Backend {
        self.backend
    }

    /// Keeps a revision of a map (nothing happens when it is kept already).
    pub async fn put_map(&self, map: &MapRecord) -> Result<(), StoreError> {
        sqlx::query(
            "INSERT INTO map_revisions (map_id, revision, source, grid, created_ms) \
             VALUES ($1, $2, $3, $4, $5) ON CONFLICT DO NOTHING",
        )
        .bind(&map.id)
        .bind(revision_text(map.revision))
        .bind(&map.source)
        .bind(&map.grid)
        .bind(now_ms())
        .execute(&self.pool)
        .await?;
        Ok(())
    }

    /// Makes `revision` (kept by [`Store::put_map`]) the head of map `id` when the head is
    /// `from` (`None`: the map has no head yet). False when the head is another: someone
    /// changed it meanwhile.
    pub async fn move_head(&self, id: &str, from: Option<u64>, revision: u64) -> Result<bool, StoreError> {
        let done = match from {
            None => {
                sqlx::query(
                    "INSERT INTO map_heads (map_id, revision, version) VALUES ($1, $2, 0) \
                     ON CONFLICT DO NOTHING",
                )
                .bind(id)
                .bind(revision_text(revision))
                .execute(&self.pool)
                .await?
            }
            Some(from) => {
                sqlx::query(
                    "UPDATE map_heads SET revision = $3, version = version + 1 \
                     WHERE map_id = $1 AND revision = $2",
                )
                .bind(id)
                .bind(revision_text(from))
                .bind(revision_text(revision))
                .execute(&self.pool)
                .await?
            }
        };
        Ok(done.rows_affected() == 1)
    }

    /// Takes map `id`'s name away: it has no head, so no new request finds it; its revisions
    /// stay, for the logs of the sessions that ran on them. False when it had no head.
    pub async fn delete_head(&self, id: &str) -> Result<bool, StoreError> {
        let done =
            sqlx::query("DELETE FROM map_heads WHERE map_id = $1").bind(id).execute(&self.pool).await?;
        Ok(done.rows_affected() == 1)
    }

    /// Every map's head revision.
    pub async fn map_heads(&self) -> Result<Vec<MapRecord>, StoreError> {
        let rows = sqlx::query(
            "SELECT r.map_id, r.revision, r.source, r.grid FROM map_heads h \
             JOIN map_revisions r ON r.map_id = h.map_id AND r.revision = h.revision ORDER BY r.map_id",
        )
        .fetch_all(&self.pool)
        .await?;
        rows.iter().map(map_record).collect()
    }

    /// The head revision of map `id`, if it has one.
    pub async fn map_head(&self, id: &str) -> Result<Option<u64>, StoreError> {
        let row = sqlx::query("SELECT revision FROM map_heads WHERE map_id = $1")
            .bind(id)
            .fetch_optional(&self.pool)
            .await?;
        row.map(|r| parse_revision(&r.try_get::<String, _>(0)?).map_err(StoreError::Corrupt)).transpose()
    }

    /// One revision of map `id`.
    pub async fn map(&self, id: &str, revision: u64) -> Result<Option<MapRecord>, StoreError> {
        let row = sqlx::query(
            "SELECT map_id, revision, source, grid FROM map_revisions WHERE map_id = $1 AND revision = $2",
        )
        .bind(id)
        .bind(revision_text(revision))
        .fetch_optional(&self.pool)
        .await?;
        row.as_ref().map(map_record).transpose()
    }

    /// Whether `revision` of map `id` is kept.
    pub async fn has_map(&self, id: &str, revision: u64) -> Result<bool, StoreError> {
        Ok(self.map(id, revision).await?.is_some())
    }

    /// Keeps a new session.
    pub async fn create_session(&self, s: &SessionRecord) -> Result<(), StoreError> {
        self.writer.create(s).await
    }

    /// Session `id`'s start and its whole log, in order.
    pub async fn session(&self, id: &str) -> Result<Option<(SessionRecord, Vec<LogEntry>)>, StoreError> {
        let Some(row) = sqlx::query(
            "SELECT id, map_id, map_revision, policy, model_sha256, seed, instance, first_reply, \
             created_ms, tenant FROM sessions WHERE id = $1",
        )
        .bind(id)
        .fetch_optional(&self.pool)
        .await?
        else {
            return Ok(None);
        };
        let start = SessionRecord {
            id: row.try_get(0)?,
            map_id: row.try_get(1)?,
            map_revision: parse_revision(&row.try_get::<String, _>(2)?).map_err(StoreError::Corrupt)?,
            policy: row.try_get(3)?,
            model_sha256: row.try_get(4)?,
            seed: row.try_get::<i64, _>(5)? as u64,
            spec: parse(&row.try_get::<String, _>(6)?, "instance")?,
            first: reply(parse(&row.try_get::<String, _>(7)?, "first_reply")?),
            created_ms: row.try_get(8)?,
            tenant: row.try_get(9)?,
        };
        let rows = sqlx::query(
            "SELECT seq, event_id, event, map_revision, reply FROM events WHERE session_id = $1 ORDER BY seq",
        )
        .bind(id)
        .fetch_all(&self.pool)
        .await?;
        // in order, as written: restoring checks the numbering (`Session::restore`)
        Ok(Some((start, rows.iter().map(log_entry).collect::<Result<_, _>>()?)))
    }

    /// Session `id`'s events numbered `after + 1` to `upto`, in order: what a viewer missed, or
    /// the history it asked for.
    pub async fn events_between(&self, id: &str, after: u64, upto: u64) -> Result<Vec<LogEntry>, StoreError> {
        let rows = sqlx::query(
            "SELECT seq, event_id, event, map_revision, reply FROM events \
             WHERE session_id = $1 AND seq > $2 AND seq <= $3 ORDER BY seq",
        )
        .bind(id)
        .bind(after as i64)
        .bind(upto as i64)
        .fetch_all(&self.pool)
        .await?;
        rows.iter().map(log_entry).collect()
    }

    /// Appends `e` to session `id`'s log, if `e.seq` and its event id are still free; on disk
    /// when this returns. Concurrent writes share a commit ([`writer`]).
    pub async fn append(&self, id: &str, e: &LogEntry) -> Result<Appended, StoreError> {
        self.writer.append(id, e).await
    }

    /// Forgets session `id` and its log; false when it was not stored.
    pub async fn delete_session(&self, id: &str) -> Result<bool, StoreError> {
        self.writer.delete(id).await
    }

    /// The sessions whose last event (or creation) is older than `cutoff_ms`.
    pub async fn idle_since(&self, cutoff_ms: i64) -> Result<Vec<String>, StoreError> {
        let rows = sqlx::query(
            "SELECT s.id FROM sessions s WHERE COALESCE((SELECT e.at_ms FROM events e \
             WHERE e.session_id = s.id ORDER BY e.seq DESC LIMIT 1), s.created_ms) < $1",
        )
        .bind(cutoff_ms)
        .fetch_all(&self.pool)
        .await?;
        Ok(rows.iter().map(|r| r.try_get(0)).collect::<Result<_, _>>()?)
    }

    /// The number of session `id`'s last event (0 before any) and the head revision of map
    /// `map_id`, in one round trip: what a replica checks its copy against.
    pub async fn latest(&self, id: &str, map_id: &str) -> Result<(u64, Option<u64>), StoreError> {
        let row = sqlx::query(
            "SELECT (SELECT MAX(seq) FROM events WHERE session_id = $1),              (SELECT revision FROM map_heads WHERE map_id = $2)",
        )
        .bind(id)
        .bind(map_id)
        .fetch_one(&self.pool)
        .await?;
        let seq = row.try_get::<Option<i64>, _>(0)?.unwrap_or(0) as u64;
        let head = row.try_get::<Option<String>, _>(1)?;
        Ok((seq, head.map(|h| parse_revision(&h)).transpose().map_err(StoreError::Corrupt)?))
    }

    /// Tenant `tenant`'s sessions, oldest first.
    pub async fn session_ids(&self, tenant: &str) -> Result<Vec<String>, StoreError> {
        let q = sqlx::query("SELECT id FROM sessions WHERE tenant = $1 ORDER BY created_ms, id").bind(tenant);
        let rows = q.fetch_all(&self.pool).await?;
        Ok(rows.iter().map(|r| r.try_get(0)).collect::<Result<_, _>>()?)
    }

    /// Stored sessions: all of them, or one tenant's.
    pub async fn session_count(&self, tenant: Option<&str>) -> Result<u64, StoreError> {
        let row = match tenant {
            None => sqlx::query("SELECT COUNT(*) FROM sessions").fetch_one(&self.pool).await?,
            Some(t) => {
                let q = sqlx::query("SELECT COUNT(*) FROM sessions WHERE tenant = $1").bind(t);
                q.fetch_one(&self.pool).await?
            }
        };
        Ok(row.try_get::<i64, _>(0)? as u64)
    }
}

fn map_record(row: &AnyRow) -> Result<MapRecord, StoreError> {
    Ok(MapRecord {
        id: row.try_get(0)?,
        revision: parse_revision(&row.try_get::<String, _>(1)?).map_err(StoreError::Corrupt)?,
        source: row.try_get(2)?,
        grid: row.try_get(3)?,
    })
}

/// A row of `seq, event_id, event, map_revision, reply` from `events`.
fn log_entry(row: &AnyRow) -> Result<LogEntry, StoreError> {
    Ok(LogEntry {
        seq: row.try_get::<i64, _>(0)? as u64,
        event_id: row.try_get(1)?,
        event: parse::<StoredEvent>(&row.try_get::<String, _>(2)?, "event")?.into(),
        map_revision: parse_revision(&row.try_get::<String, _>(3)?).map_err(StoreError::Corrupt)?,
        reply: reply(parse(&row.try_get::<String, _>(4)?, "reply")?),
    })
}

fn parse<T: serde::de::DeserializeOwned>(text: &str, column: &str) -> Result<T, StoreError> {
    serde_json::from_str(text).map_err(|e| StoreError::Corrupt(format!("{column}: {e}")))
}

fn json<T: serde::Serialize + ?Sized>(value: &T) -> Result<String, StoreError> {
    serde_json::to_string(value).map_err(|e| StoreError::Corrupt(e.to_string()))
}

/// `url` without its password, for messages and logs.
pub fn redact(url: &str) -> String {
    match (url.find("://"), url.rfind('@')) {
        (Some(scheme), Some(at)) if at > scheme => {
            let user = &url[scheme + 3..at];
            match user.split_once(':') {
                Some((name, _)) => format!("{}{name}:***{}", &url[..scheme + 3], &url[at..]),
                None => url.to_string(),
            }
        }
        _ => url.to_string(),
    }
}
