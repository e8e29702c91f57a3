//! A viewer's stream of one session, the same for both transports (REST's server-sent events,
//! gRPC's `Watch`): hello first, then each change the session accepts, a resync when the viewer
//! missed some, and gone or closing last. A task of its own feeds it through a small channel,
//! so the fleet never waits on a viewer.

use std::sync::Arc;
use std::time::Duration;

use tokio::sync::mpsc;

use super::calls;
use super::watch::{Change, Message, Viewer};
use crate::{App, ServiceError, Tenant};

/// How often a stream checks its session for changes it was not sent (accepted by another
/// replica) and for its deletion.
const CHECK_EVERY: Duration = Duration::from_secs(5);

/// What a viewer is sent.
#[derive(Debug, Clone)]
pub enum Note {
    /// First: the number of the last event the session accepted.
    Hello {
        session: String,
        seq: u64,
    },
    Change(Arc<Change>),
    /// The viewer missed changes (`reason` says why): it should read the session again.
    Resync(&'static str),
    /// The session was deleted or expired: the last note.
    Gone,
    /// The server shuts down or the stream's time is up: the last note.
    Closing(&'static str),
}

/// Follows session `id` for a viewer that last saw change `resumed` (if it saw any): the
/// notes until the session or the server goes, or the receiver is dropped.
pub(super) fn start(
    app: Arc<App>,
    (tenant, id): (Tenant, String),
    viewer: Viewer,
    resumed: Option<u64>,
) -> mpsc::Receiver<Note> {
    let (tx, rx) = mpsc::channel(8);
    tokio::spawn(feed(app, (tenant, id), viewer, resumed, tx));
    rx
}

async fn feed(
    app: Arc<App>,
    (tenant, id): (Tenant, String),
    mut viewer: Viewer,
    resumed: Option<u64>,
    tx: mpsc::Sender<Note>,
) {
    let mut first = vec![Note::Hello { session: id.clone(), seq: viewer.seen }];
    if resumed.is_some_and(|seq| seq < viewer.seen) {
        first.push(Note::Resync("reconnected: the session changed since Last-Event-ID (gRPC: last_seq)"));
    }
    for note in first {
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
