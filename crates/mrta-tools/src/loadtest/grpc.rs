//! The load test over gRPC: each worker creates sessions with `CreateSession`, drives each on
//! its own bidirectional `Stream`, paced like the REST workers, and deletes it with
//! `DeleteSession` when it is done (as the REST workers do: else a long run meets the
//! tenant's session quota).

use std::sync::Arc;
use std::time::Instant;

use super::{LoadSpec, Pacer, Tally, event_id, joined, micros};
use mrta_core::fleet::IdleReplay;
use mrta_service::proto as pb;
use mrta_service::proto::allocator_client::AllocatorClient;

/// How a gRPC worker paces and labels its events.
#[derive(Clone)]
struct Pace {
    deadline: Instant,
    /// Events before this instant are the warm-up: not recorded.
    record_after: Instant,
    event_ids: bool,
    api_key: Option<String>,
}

/// `message` as a call with `key` as its bearer token (`authorization` metadata), if any.
fn keyed<T>(message: T, key: Option<&str>) -> tonic::Request<T> {
    let mut request = tonic::Request::new(message);
    if let Some(value) = key.and_then(|k| format!("Bearer {k}").parse().ok()) {
        request.metadata_mut().insert("authorization", value);
    }
    request
}

/// One gRPC worker: sessions created by `CreateSession`, each driven on its own `Stream`.
async fn grpc_worker(
    url: String,
    requests: Arc<Vec<pb::SolveRequest>>,
    (first, step): (usize, usize),
    mut pacer: Pacer,
    pace: Pace,
) -> Tally {
    let Pace { deadline, record_after, event_ids, ref api_key } = pace;
    let signed = |message| keyed(message, api_key.as_deref());
    let mut t = Tally::default();
    let mut client = match AllocatorClient::connect(url.clone()).await {
        Ok(c) => c,
        Err(e) => {
            t.fail(format!("{url}: {e} (is `mrta serve` running there?)"));
            return t;
        }
    };
    let mut k = first;
    while Instant::now() < deadline {
        let started = Instant::now();
        let created = match client.create_session(signed(requests[k % requests.len()].clone())).await {
            Ok(r) => r.into_inner(),
            Err(e) => {
                t.fail(format!("create: {e}"));
                k += step;
                // refused: tried again on the worker's schedule, not at once
                pacer.tick().await;
                continue;
            }
        };
        k += step;
        t.created += 1;
        if started >= record_after {
            let _ = t.creates.record(micros(started));
        }
        t.policy = created.policy.clone();
        let mut queue = IdleReplay::default();
        let push =
            |q: &mut IdleReplay, a: &pb::Assignment| q.assigned(&a.robot, a.task.as_ref().and(a.finish));
        for a in &created.assignments {
            push(&mut queue, a);
        }
        let (tx, rx) = tokio::sync::mpsc::channel(4);
        let mut replies = match client
            .stream(keyed(tokio_stream::wrappers::ReceiverStream::new(rx), api_key.as_deref()))
            .await
        {
            Ok(r) => r.into_inner(),
            Err(e) => {
                t.fail(format!("stream: {e}"));
                delete(&mut client, &mut t, &created.id, api_key.as_deref()).await;
                continue;
            }
        };
        while let Some((robot, time)) = queue.next_idle() {
            if Instant::now() >= deadline {
                break;
            }
            pacer.tick().await;
            let event = pb::FleetEvent {
                event_id: event_ids.then(|| event_id(&robot, time)),
                ..pb::idle_event(&created.id, &robot, time)
            };
            let t0 = Instant::now();
            if tx.send(event).await.is_err() {
                t.fail("stream closed".into());
                break;
            }
            match replies.message().await {
                Ok(Some(r)) if r.error.is_none() => {
                    if t0 >= record_after {
                        t.answered(t0);
                    }
                    for a in &r.assignments {
                        push(&mut queue, a);
                    }
                }
                Ok(Some(r)) => t.fail(format!("event: {:?}", r.error)),
                Ok(None) => {
                    t.fail("stream ended".into());
                    break;
                }
                Err(e) => {
                    t.fail(format!("event: {e}"));
                    break;
                }
            }
        }
        drop(tx);
        delete(&mut client, &mut t, &created.id, api_key.as_deref()).await;
    }
    t
}

/// Deletes session `id`; a failure is counted.
async fn delete(
    client: &mut AllocatorClient<tonic::transport::Channel>,
    t: &mut Tally,
    id: &str,
    key: Option<&str>,
) {
    let session = pb::SessionRef { session_id: id.to_string() };
    if let Err(e) = client.delete_session(keyed(session, key)).await {
        t.fail(format!("delete: {e}"));
    }
}

/// The event workers over gRPC (`url` like http://127.0.0.1:50051); the map must be
/// registered on the server already.
pub(super) async fn run_grpc(
    spec: &LoadSpec,
    url: &str,
    requests: Arc<Vec<pb::SolveRequest>>,
    start: Instant,
) -> Vec<Result<Tally, String>> {
    let deadline = start + spec.duration;
    let n = spec.sessions;
    let pace = Pace {
        deadline,
        record_after: start + spec.warmup,
        event_ids: spec.event_ids,
        api_key: spec.api_key.clone(),
    };
    let handles: Vec<_> = (0..n)
        .map(|w| {
            let (url, requests, pace) = (url.to_string(), requests.clone(), pace.clone());
            let pacer = Pacer::worker(spec, start, w);
            tokio::spawn(grpc_worker(url, requests, (w, n), pacer, pace))
        })
        .collect();
    joined(handles).await
}
