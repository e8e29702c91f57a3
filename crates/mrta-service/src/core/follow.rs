//! A viewer's stream of one session, the same for both transports (REST's server-sent events,
//! gRPC's `Watch`): hello first, then each change the session accepts (and each plan landed
//! between events, for a policy that keeps one), a resync when the viewer
//! missed some, and gone or closing last. A viewer that asks for history, or reconnects after
//! missing a few changes, is sent them from the store's log first. A task of its own feeds it
//! through a small channel, so the fleet never waits on a viewer.

use std::sync::Arc;
use std::time::Duration;

use tokio::sync::mpsc;

use super::calls;
use super::watch::{Change, Message, PlanChange, Viewer};
use crate::{App, ServiceError, Tenant};

/// How often a stream checks its session for changes it was not sent (accepted by another
/// replica) and for its deletion.
const CHECK_EVERY: Duration = Duration::from_secs(5);

/// The most changes a stream sends from the log before the live ones: the history a viewer
/// may ask for, and the most a reconnecting one is sent (further behind, it is told to resync).
pub const HISTORY_MAX: u64 = 200;

/// Where a viewer's stream starts.
#[derive(Debug, Clone, Copy, Default)]
pub struct Since {
    /// The last change a stream before this one was sent (SSE's Last-Event-ID, gRPC's
    /// last_seq): the stream goes on from there.
    pub seen: Option<u64>,
    /// Without `seen`: how many of the session's latest changes to send first (at most
    /// [`HISTORY_MAX`]).
    pub history: u64,
}

impl Since {
    /// The changes to send from the log, after the number and up to `now`; `None` when the
    /// viewer is too far behind and should read the session again.
    fn replay(self, now: u64) -> Option<(u64, u64)> {
        let after = match self.seen {
            Some(seen) if now.saturating_sub(seen) > HISTORY_MAX => return None,
            Some(seen) => seen.min(now),
            None => now.saturating_sub(self.history.min(HISTORY_MAX)),
        };
        Some((after, now))
    }
}

/// What a viewer is sent.
#[derive(Debug, Clone)]
pub enum Note {
    /// First: the number of the last event the session accepted.
    Hello {
        session: String,
        seq: u64,
    },
    Change(Arc<Change>),
    /// A search between events landed a new plan (the session's policy keeps one).
    Plan(PlanChange),
    /// The viewer missed changes (`reason` says why): it should read the session again.
    Resync(&'static str),
    /// The session was deleted or expired: the last note.
    Gone,
    /// The server shuts down or the stream's time is up: the last note.
    Closing(&'static str),
}

/// Follows session `id` for a viewer starting from `since`: the notes until the session or the
/// server goes, or the receiver is dropped.
pub(super) fn start(
    app: Arc<App>,
    (tenant, id): (Tenant, String),
    viewer: Viewer,
    since: Since,
) -> mpsc::Receiver<Note> {
    let (tx, rx) = mpsc::channel(8);
    tokio::spawn(feed(app, (tenant, id), viewer, since, tx));
    rx
}

/// The notes a stream starts with: the hello, then the changes `since` asks for from the log
/// (or a resync when they cannot be had).
async fn opening(app: &App, id: &str, now: u64, since: Since) -> Vec<Note> {
    let mut notes = vec![Note::Hello { session: id.to_string(), seq: now }];
    const MISSED: &str = "reconnected: the session changed since Last-Event-ID (gRPC: last_seq)";
    match (since.replay(now), &app.durable.store) {
        (Some((after, upto)), _) if after == upto => {}
        (Some((after, upto)), Some(store)) => match store.events_between(id, after, upto).await {
            Ok(log) => notes.extend(log.into_iter().map(|e| {
                Note::Change(Arc::new(Change { seq: e.seq, event: e.event, assignments: e.reply }))
            })),
            Err(e) => {
                tracing::warn!(session = id, error = %e, "reading a viewer's history");
                notes.push(Note::Resync("the session's history could not be read: read the session"));
            }
        },
        // without a store no log is kept: history is what the viewer sees from now on
        (Some(_), None) if since.seen.is_none() => {}
        _ => notes.push(Note::Resync(MISSED)),
    }
    notes
}

async fn feed(
    app: Arc<App>,
    (tenant, id): (Tenant, String),
    mut viewer: Viewer,
    since: Since,
    tx: mpsc::Sender<Note>,
) {
    for note in opening(&app, &id, viewer.seen, since).await {
        if tx.send(note).await.is_err() {
            return app.watchers.unwatched(&id);
        }
    }
    let mut check = tokio::time::interval(CHECK_EVERY);
    check.tick().await;
    let stopped = app.watchers.stopped();
    let lifetime = tokio::time::sleep(Duration::from_secs(app.config.limits.watch_lifetime_s.max(1)));
    tokio::pin!(stopped, lifetime);
    enum Next {
        Message(Message),
        Check,
        End(Option<Note>),
    }
    loop {
        let next = tokio::select! {
            m = viewer.next() => Next::Message(m),
            _ = check.tick() => Next::Check,
            () = &mut stopped => Next::End(Some(Note::Closing("the server is shutting down"))),
            () = &mut lifetime => Next::End(Some(Note::Closing("the stream's time is up \
                (limits.watch_lifetime_s): reconnect with Last-Event-ID (gRPC: last_seq)"))),
            () = tx.closed() => Next::End(None),
        };
        let note = match next {
            Next::Message(Message::Change(change)) => Note::Change(change),
            Next::Message(Message::Plan(plan)) => Note::Plan(plan),
            Next::Message(Message::Resync { reason }) => Note::Resync(reason),
            Next::Message(Message::Gone) => Note::Gone,
            Next::Check => match calls::seq_of(&app, tenant.clone(), id.clone()).await {
                Ok(seq) if viewer.missed(seq) => Note::Resync("the session changed on another replica"),
                Err(ServiceError::NotFound { .. }) => Note::Gone,
                // unchanged, or busy now: checked again next time
                _ => continue,
            },
            Next::End(None) => break,
            Next::End(Some(last)) => last,
        };
        let end = matches!(note, Note::Gone | Note::Closing(_));
        if tx.send(note).await.is_err() || end {
            break;
        }
    }
    drop(viewer);
    app.watchers.unwatched(&id);
}
