//! `GET /v1/sessions/{id}/watch`: a session's changes as server-sent events, for viewers (the
//! operator page). Messages, each with its `event:` name and JSON `data:`:
//! - `hello` `{"session", "seq"}` first: the number of the last event the session accepted;
//! - with `?history=N` (at most 200), the session's last N changes from its log, then the live
//!   ones; reconnecting with `Last-Event-ID`, the changes after it;
//! - `change` `{"seq", "event", "assignments"}` (its SSE `id` is `seq`) per accepted event;
//! - `resync` `{"reason"}`: the viewer missed changes (it fell behind the buffer, it reconnected
//!   more than 200 changes behind `Last-Event-ID`, or another replica accepted events): read the
//!   session again;
//! - `gone` when the session is deleted, `closing` when the server shuts down or the stream's
//!   time (limits.watch_lifetime_s) is up; the stream ends.
//!
//! The messages come from [`crate::core::calls::watch`] (the same as gRPC's `Watch`).

use std::convert::Infallible;
use std::sync::Arc;

use std::collections::HashMap;

use axum::extract::{Extension, Path, Query, State};
use axum::http::HeaderMap;
use axum::response::sse::{Event as SseEvent, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use serde_json::json;
use tokio_stream::StreamExt;

use crate::core::calls;
use crate::{App, HISTORY_MAX, Note, ServiceError, Since, Tenant};

pub async fn watch(
    State(app): State<Arc<App>>,
    Extension(tenant): Extension<Tenant>,
    Path(id): Path<String>,
    Query(query): Query<HashMap<String, String>>,
    headers: HeaderMap,
) -> Result<Response, ServiceError> {
    let history = match query.get("history") {
        None => 0,
        Some(n) => n.parse::<u64>().map_err(|_| {
            ServiceError::invalid(
                "history",
                format!("must be a whole number from 0 to {HISTORY_MAX}, not {n:?}"),
            )
        })?,
    };
    let seen = match headers.get("last-event-id") {
        None => None,
        Some(v) => Some(v.to_str().ok().and_then(|v| v.trim().parse::<u64>().ok()).ok_or_else(|| {
            ServiceError::invalid("Last-Event-ID", "must be the seq of a change this stream sent")
        })?),
    };
    let notes = calls::watch(&app, tenant, id.clone(), Since { seen, history }).await?;
    let stream = tokio_stream::wrappers::ReceiverStream::new(notes)
        .map(move |note| Ok::<_, Infallible>(sse_event(&id, note)));
    Ok(Sse::new(stream).keep_alive(KeepAlive::default()).into_response())
}

fn sse_event(id: &str, note: Note) -> SseEvent {
    match note {
        Note::Hello { session, seq } => message("hello", json!({"session": session, "seq": seq})),
        Note::Change(change) => SseEvent::default()
            .event("change")
            .id(change.seq.to_string())
            .json_data(crate::api::v1::Change::from(change.as_ref()))
            .unwrap_or_else(|_| resync("a change could not be written")),
        // no id: Last-Event-ID names changes only
        Note::Plan(p) => message("plan", json!({"session": id, "seq": p.seq, "plan": p.report})),
        Note::Resync(reason) => resync(reason),
        Note::Gone => message("gone", json!({"session": id, "reason": "the session was deleted or expired"})),
        Note::Closing(reason) => message("closing", json!({"reason": reason})),
    }
}

fn message(name: &str, data: serde_json::Value) -> SseEvent {
    SseEvent::default().event(name).data(data.to_string())
}

fn resync(reason: &str) -> SseEvent {
    message("resync", json!({"reason": reason}))
}
