//! `GET /v1/sessions/{id}/watch`: a session's changes as server-sent events, for viewers (the
//! operator page). Messages, each with its `event:` name and JSON `data:`:
//! - `hello` `{"session", "seq"}` first: the number of the last event the session accepted;
//! - `change` `{"seq", "event", "assignments"}` (its SSE `id` is `seq`) per accepted event;
//! - `resync` `{"reason"}`: the viewer missed changes (it fell behind the buffer, it reconnected
//!   with an older `Last-Event-ID`, or another replica accepted events): read the session again;
//! - `gone` when the session is deleted, `closing` when the server shuts down or the stream's
//!   time (limits.watch_lifetime_s) is up; the stream ends.
//!
//! The stream is fed by its own task through a small channel: the fleet never waits on it.

use std::convert::Infallible;
use std::sync::Arc;
use std::time::Duration;

use axum::extract::{Extension, Path, State};
use axum::http::HeaderMap;
use axum::response::sse::{Event as SseEvent, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use serde_json::json;
use tokio::sync::mpsc;

use crate::core::calls;
use crate::{App, Message, ServiceError, Tenant, Viewer};

/// How often a stream checks its session for changes it was not sent (accepted by another
/// replica) and for its deletion.
const CHECK_EVERY: Duration = Duration::from_secs(5);

pub async fn watch(
    State(app): State<Arc<App>>,
    Extension(tenant): Extension<Tenant>,
    Path(id): Path<String>,
    headers: HeaderMap,
) -> Result<Response, ServiceError> {
    let resumed = match headers.get("last-event-id") {
        None => None,
        Some(v) => Some(v.to_str().ok().and_then(|v| v.trim().parse::<u64>().ok()).ok_or_else(|| {
            ServiceError::invalid("Last-Event-ID", "must be the seq of a change this stream sent")
        })?),
    };
    let viewer = calls::watch(&app, tenant.clone(), id.clone()).await?;
    let (tx, rx) = mpsc::channel(8);
    tokio::spawn(feed(app, (tenant, id), viewer, resumed, tx));
    let stream = tokio_stream::wrappers::ReceiverStream::new(rx);
    Ok(Sse::new(stream).keep_alive(KeepAlive::default()).into_response())
}

type Sink = mpsc::Sender<Result<SseEvent, Infallible>>;

/// Sends the viewer's messages until the session or the server goes, or the client leaves.
async fn feed(
    app: Arc<App>,
    (tenant, id): (Tenant, String),
    mut viewer: Viewer,
    resumed: Option<u64>,
    tx: Sink,
) {
    let hello = message("hello", json!({"session": id, "seq": viewer.seen}));
    let mut first = vec![hello];
    if resumed.is_some_and(|seq| seq < viewer.seen) {
        first.push(resync("reconnected: the session changed since Last-Event-ID"));
    }
    for m in first {
        if tx.send(Ok(m)).await.is_err() {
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
        End(Option<SseEvent>),
    }
    loop {
        let next = tokio::select! {
            m = viewer.next() => Next::Message(m),
            _ = check.tick() => Next::Check,
            () = &mut stopped => Next::End(Some(message("closing", json!({"reason": "the server is shutting down"})))),
            () = &mut lifetime => Next::End(Some(message("closing", json!({"reason": "the stream's time is up \
                (limits.watch_lifetime_s): reconnect with Last-Event-ID"})))),
            () = tx.closed() => Next::End(None),
        };
        // the message, and whether the stream ends with it
        let (out, end) = match next {
            Next::Message(Message::Change(change)) => (change_message(&change), false),
            Next::Message(Message::Resync { reason }) => (resync(reason), false),
            Next::Message(Message::Gone) => (gone(&id), true),
            Next::Check => {
                match calls::seq_of(&app, tenant.clone(), id.clone()).await {
                    Ok(seq) if viewer.missed(seq) => {
                        (resync("the session changed on another replica"), false)
                    }
                    Err(ServiceError::NotFound { .. }) => (gone(&id), true),
                    // unchanged, or busy now: checked again next time
                    _ => continue,
                }
            }
            Next::End(None) => break,
            Next::End(Some(last)) => (last, true),
        };
        if tx.send(Ok(out)).await.is_err() || end {
            break;
        }
    }
    drop(viewer);
    app.watchers.unwatched(&id);
}

fn message(name: &str, data: serde_json::Value) -> SseEvent {
    SseEvent::default().event(name).data(data.to_string())
}

fn resync(reason: &str) -> SseEvent {
    message("resync", json!({"reason": reason}))
}

fn change_message(change: &crate::Change) -> SseEvent {
    let event = SseEvent::default().event("change").id(change.seq.to_string());
    event
        .json_data(crate::api::v1::Change::from(change))
        .unwrap_or_else(|_| resync("a change could not be written"))
}

fn gone(id: &str) -> SseEvent {
    message("gone", json!({"session": id, "reason": "the session was deleted or expired"}))
}
