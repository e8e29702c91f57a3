//! Group commit for the store's frequent writes (events, new and deleted sessions): what arrives
//! while a commit is under way is written together in the next one, so a burst of events or a
//! slow disk flush costs one commit, not one each. One writer task does these writes, on a
//! connection of its own: a pool's checkout and return cost a round trip (a ping) each and
//! wait behind every other query, and on SQLite a second writer would wait for the lock in the
//! busy handler's sleeps. Each caller waits for the commit that holds its write.

use sqlx::pool::PoolConnection;
use std::collections::HashSet;

use sqlx::{Any, AnyConnection, AnyPool, AssertSqlSafe, Connection, Row};
use tokio::sync::{mpsc, oneshot};

use super::stored::{StoredEvent, stored_reply};
use super::{Appended, LogEntry, SessionRecord, StoreError, json, now_ms, revision_text};

/// The most writes one commit takes.
const BATCH: usize = 256;

/// A write, encoded by the caller (so the writer task only writes).
enum Write {
    Create(SessionRow),
    Append(EventRow),
    Delete(String),
}

struct SessionRow {
    id: String,
    tenant: String,
    map_id: String,
    map_revision: String,
    policy: String,
    model_sha256: Option<String>,
    seed: i64,
    instance: String,
    first_reply: String,
    created_ms: i64,
}

struct EventRow {
    session: String,
    seq: i64,
    event_id: Option<String>,
    event: String,
    map_revision: String,
    reply: String,
    at_ms: i64,
}

enum Written {
    Created,
    Appended(Appended),
    /// Whether the session was stored.
    Deleted(bool),
}

impl Write {
    /// The order writes take in a batch: by session, its creation first, its deletion last.
    /// One order for every replica's batches, so two PostgreSQL transactions that write the
    /// same sessions take their row locks in the same order and cannot deadlock.
    fn key(&self) -> (&str, i64) {
        match self {
            Write::Create(s) => (&s.id, 0),
            Write::Append(e) => (&e.session, e.seq),
            Write::Delete(id) => (id, i64::MAX),
        }
    }
}

struct Pending {
    write: Write,
    done: oneshot::Sender<Result<Written, StoreError>>,
}

/// The handle callers write through; the writer task ends when it is dropped.
pub(super) struct Writer {
    queue: mpsc::UnboundedSender<Pending>,
}

impl Writer {
    /// Starts the writer task on the current tokio runtime.
    pub(super) fn start(pool: AnyPool) -> Self {
        let (queue, waiting) = mpsc::unbounded_channel();
        tokio::spawn(run(pool, waiting));
        Self { queue }
    }

    async fn send(&self, write: Write) -> Result<Written, StoreError> {
        let (done, outcome) = oneshot::channel();
        self.queue.send(Pending { write, done }).map_err(|_| StoreError::Closed)?;
        outcome.await.map_err(|_| StoreError::Closed)?
    }

    pub(super) async fn create(&self, s: &SessionRecord) -> Result<(), StoreError> {
        let row = SessionRow {
            id: s.id.clone(),
            tenant: s.tenant.clone(),
            map_id: s.map_id.clone(),
            map_revision: revision_text(s.map_revision),
            policy: s.policy.clone(),
            model_sha256: s.model_sha256.clone(),
            seed: s.seed as i64,
            instance: json(&s.spec)?,
            first_reply: json(&stored_reply(&s.first))?,
            created_ms: s.created_ms,
        };
        self.send(Write::Create(row)).await.map(|_| ())
    }

    pub(super) async fn append(&self, session: &str, e: &LogEntry) -> Result<Appended, StoreError> {
        let row = EventRow {
            session: session.to_string(),
            seq: e.seq as i64,
            event_id: e.event_id.clone(),
            event: json(&StoredEvent::from(&e.event))?,
            map_revision: revision_text(e.map_revision),
            reply: json(&stored_reply(&e.reply))?,
            at_ms: now_ms(),
        };
        match self.send(Write::Append(row)).await? {
            Written::Appended(outcome) => Ok(outcome),
            _ => unreachable!("an append answers Appended"),
        }
    }

    pub(super) async fn delete(&self, id: &str) -> Result<bool, StoreError> {
        match self.send(Write::Delete(id.to_string())).await? {
            Written::Deleted(stored) => Ok(stored),
            _ => unreachable!("a deletion answers Deleted"),
        }
    }
}

/// The writer task: takes what is waiting, commits it, answers each caller; a connection that
/// failed is given back to the pool (which tests it) and another taken.
async fn run(pool: AnyPool, mut waiting: mpsc::UnboundedReceiver<Pending>) {
    let mut batch = Vec::with_capacity(BATCH);
    let mut held: Option<PoolConnection<Any>> = None;
    while waiting.recv_many(&mut batch, BATCH).await > 0 {
        let conn = match held.take() {
            Some(conn) => conn,
            None => match pool.acquire().await {
                Ok(conn) => conn,
                Err(e) => {
                    for p in batch.drain(..) {
                        let _ = p.done.send(Err(StoreError::Unreachable(e.to_string())));
                    }
                    continue;
                }
            },
        };
        held = write_batch(conn, &mut batch).await;
    }
}

/// Writes and answers `batch` (emptied); the connection back unless it failed.
async fn write_batch(mut conn: PoolConnection<Any>, batch: &mut Vec<Pending>) -> Option<PoolConnection<Any>> {
    if batch.len() > 1 {
        batch.sort_by(|a, b| a.write.key().cmp(&b.write.key()));
        let written = match appends(batch) {
            Some(rows) => append_many(&mut conn, &rows).await,
            None => commit(&mut conn, batch).await,
        };
        if let Ok(outcomes) = written {
            for (p, outcome) in batch.drain(..).zip(outcomes) {
                let _ = p.done.send(Ok(outcome));
            }
            return Some(conn);
        }
        // one write's failure must not fail the others: each alone, below
    }
    // alone, a write needs no transaction around it (but a deletion's own): one round trip
    let mut healthy = true;
    for p in batch.drain(..) {
        let outcome = match p.write {
            Write::Delete(_) => commit(&mut conn, std::slice::from_ref(&p)).await.map(|mut w| w.remove(0)),
            _ => apply(&mut conn, &p.write).await,
        };
        let outcome = outcome.map_err(|e| {
            healthy &= matches!(e, sqlx::Error::Database(_));
            StoreError::Db(e)
        });
        let _ = p.done.send(outcome);
    }
    healthy.then_some(conn)
}

async fn commit(conn: &mut AnyConnection, batch: &[Pending]) -> Result<Vec<Written>, sqlx::Error> {
    let mut tx = conn.begin().await?;
    let mut outcomes = Vec::with_capacity(batch.len());
    for p in batch {
        outcomes.push(apply(&mut tx, &p.write).await?);
    }
    tx.commit().await?;
    Ok(outcomes)
}

async fn apply(conn: &mut AnyConnection, write: &Write) -> Result<Written, sqlx::Error> {
    match write {
        Write::Create(s) => {
            sqlx::query(
                "INSERT INTO sessions (id, map_id, map_revision, policy, model_sha256, seed, \
                 instance, first_reply, created_ms, tenant) \
                 VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10)",
            )
            .bind(&s.id)
            .bind(&s.map_id)
            .bind(&s.map_revision)
            .bind(&s.policy)
            .bind(s.model_sha256.as_deref())
            .bind(s.seed)
            .bind(&s.instance)
            .bind(&s.first_reply)
            .bind(s.created_ms)
            .bind(&s.tenant)
            .execute(&mut *conn)
            .await?;
            Ok(Written::Created)
        }
        Write::Append(e) => Ok(Written::Appended(append(conn, e).await?)),
        Write::Delete(id) => {
            sqlx::query("DELETE FROM events WHERE session_id = $1").bind(id).execute(&mut *conn).await?;
            let gone = sqlx::query("DELETE FROM sessions WHERE id = $1").bind(id).execute(&mut *conn).await?;
            Ok(Written::Deleted(gone.rows_affected() == 1))
        }
    }
}

/// The rows of a batch of appends only, each to a sequence number of its own (what RETURNING
/// tells apart); None if it holds anything else. `batch` is sorted by `Write::key`.
fn appends(batch: &[Pending]) -> Option<Vec<&EventRow>> {
    let rows: Vec<&EventRow> = batch
        .iter()
        .map(|p| match &p.write {
            Write::Append(e) => Some(e),
            _ => None,
        })
        .collect::<Option<_>>()?;
    let distinct = rows.windows(2).all(|w| (&w[0].session, w[0].seq) != (&w[1].session, w[1].seq));
    distinct.then_some(rows)
}

/// Several appends as one statement: atomic without BEGIN/COMMIT, so one round trip where a
/// transaction takes one per row and two more. A row it did not insert (its seq or event id
/// taken, or its session gone) is told apart afterwards, as `append` does; a session deleted
/// meanwhile by another replica fails the statement, and the caller writes each row alone.
async fn append_many(conn: &mut AnyConnection, rows: &[&EventRow]) -> Result<Vec<Written>, sqlx::Error> {
    // VALUES names its columns column1..column7, in SQLite and PostgreSQL alike
    let mut sql = String::from(
        "INSERT INTO events (session_id, seq, event_id, event, map_revision, reply, at_ms) \
         SELECT v.column1, v.column2, v.column3, v.column4, v.column5, v.column6, v.column7 \
         FROM (VALUES ",
    );
    for i in 0..rows.len() {
        let n = i * 7;
        let sep = if i == 0 { "" } else { ", " };
        sql += &format!(
            "{sep}(${}, CAST(${} AS BIGINT), ${}, ${}, ${}, ${}, CAST(${} AS BIGINT))",
            n + 1,
            n + 2,
            n + 3,
            n + 4,
            n + 5,
            n + 6,
            n + 7
        );
    }
    sql += ") AS v WHERE EXISTS (SELECT 1 FROM sessions WHERE id = v.column1) \
             ON CONFLICT DO NOTHING RETURNING session_id, seq";
    // built from placeholders alone: every value is bound
    let mut query = sqlx::query(AssertSqlSafe(sql));
    for e in rows {
        query = query
            .bind(&e.session)
            .bind(e.seq)
            .bind(e.event_id.as_deref())
            .bind(&e.event)
            .bind(&e.map_revision)
            .bind(&e.reply)
            .bind(e.at_ms);
    }
    let inserted: HashSet<(String, i64)> = query
        .fetch_all(&mut *conn)
        .await?
        .iter()
        .map(|row| Ok((row.try_get(0)?, row.try_get(1)?)))
        .collect::<Result<_, sqlx::Error>>()?;
    let mut outcomes = Vec::with_capacity(rows.len());
    for e in rows {
        let outcome = if inserted.contains(&(e.session.clone(), e.seq)) {
            Appended::Done
        } else {
            not_inserted(conn, &e.session).await?
        };
        outcomes.push(Written::Appended(outcome));
    }
    Ok(outcomes)
}

/// Why an append inserted nothing: its session is there (a seq or event id taken) or gone.
async fn not_inserted(conn: &mut AnyConnection, session: &str) -> Result<Appended, sqlx::Error> {
    let stored =
        sqlx::query("SELECT 1 FROM sessions WHERE id = $1").bind(session).fetch_optional(&mut *conn).await?;
    Ok(if stored.is_some() { Appended::Conflict } else { Appended::Gone })
}

/// Inserts `e` unless its seq or event id is taken (Conflict) or its session is gone (Gone);
/// neither aborts the transaction it is part of.
async fn append(conn: &mut AnyConnection, e: &EventRow) -> Result<Appended, sqlx::Error> {
    let inserted = sqlx::query(
        "INSERT INTO events (session_id, seq, event_id, event, map_revision, reply, at_ms) \
         SELECT $1, $2, $3, $4, $5, $6, $7 WHERE EXISTS (SELECT 1 FROM sessions WHERE id = $1) \
         ON CONFLICT DO NOTHING",
    )
    .bind(&e.session)
    .bind(e.seq)
    .bind(e.event_id.as_deref())
    .bind(&e.event)
    .bind(&e.map_revision)
    .bind(&e.reply)
    .bind(e.at_ms)
    .execute(&mut *conn)
    .await;
    match inserted {
        Ok(done) if done.rows_affected() == 1 => return Ok(Appended::Done),
        Ok(_) => {}
        // the session was deleted between the check and the insert (another replica)
        Err(sqlx::Error::Database(d)) if d.is_foreign_key_violation() => return Ok(Appended::Gone),
        Err(e) => return Err(e),
    }
    not_inserted(conn, &e.session).await
}
