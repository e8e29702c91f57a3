//! The load test over REST: each worker keeps one session alive, reporting its robots idle in
//! the order their tasks end, one request at a time (paced at the test's rate, or with a clock
//! when their tasks end in scaled real time).

use std::sync::Arc;
use std::time::{Duration, Instant};

use http_body_util::{BodyExt, Full};
use hyper::body::Bytes;
use hyper_util::client::legacy::Client;
use hyper_util::client::legacy::connect::HttpConnector;
use hyper_util::rt::TokioExecutor;
use serde_json::{Value, json};

use super::{LoadSpec, Pacer, Tally, event_id, joined, micros};
use mrta_core::fleet::IdleReplay;

pub(super) type HttpClient = Client<HttpConnector, Full<Bytes>>;

/// A client that keeps up to `connections` idle connections open.
pub(super) fn client(connections: usize) -> HttpClient {
    Client::builder(TokioExecutor::new()).pool_max_idle_per_host(connections).build_http()
}

pub(super) struct Worker {
    client: HttpClient,
    base: String,
    pub(super) tally: Tally,
    /// Events before this instant are the warm-up: not recorded.
    record_after: Instant,
    event_ids: bool,
    api_key: Option<String>,
    /// Wall time per unit of fleet time, when sessions are played in scaled real time.
    clock: Option<Duration>,
}

/// A request with `key` as its bearer token, when there is one.
fn builder(method: &str, url: &str, key: Option<&str>) -> hyper::http::request::Builder {
    let b = hyper::Request::builder().method(method).uri(url);
    match key {
        Some(key) => b.header("authorization", format!("Bearer {key}")),
        None => b,
    }
}

async fn request(
    client: &HttpClient,
    (method, url, key): (&str, &str, Option<&str>),
    body: Option<String>,
) -> Result<(u16, Value), String> {
    let req = builder(method, url, key)
        .header("content-type", "application/json")
        .body(Full::new(Bytes::from(body.unwrap_or_default())))
        .map_err(|e| e.to_string())?;
    let resp = client.request(req).await.map_err(|e| format!("{method} {url}: {e}"))?;
    let status = resp.status().as_u16();
    let bytes = resp.into_body().collect().await.map_err(|e| e.to_string())?.to_bytes();
    let v =
        if bytes.is_empty() { Value::Null } else { serde_json::from_slice(&bytes).unwrap_or(Value::Null) };
    Ok((status, v))
}

impl Worker {
    /// A worker of the load test `spec` that starts at `start`.
    pub(super) fn new(client: &HttpClient, spec: &LoadSpec, start: Instant) -> Self {
        Self {
            client: client.clone(),
            base: spec.http.trim_end_matches('/').to_string(),
            tally: Tally::default(),
            record_after: start + spec.warmup,
            event_ids: spec.event_ids,
            api_key: spec.api_key.clone(),
            clock: spec.clock_ms_per_unit.map(|ms| Duration::from_secs_f64(ms / 1e3)),
        }
    }

    fn key(&self) -> Option<&str> {
        self.api_key.as_deref()
    }

    /// Creates a session of `body`, recording how long it took: its id and the reply.
    async fn create(&mut self, body: &Value) -> Option<(String, Value)> {
        let started = Instant::now();
        let created = request(
            &self.client,
            ("POST", &format!("{}/v1/sessions", self.base), self.key()),
            Some(body.to_string()),
        )
        .await;
        let created = match created {
            Ok((201, v)) => v,
            Ok((s, v)) => {
                self.tally.fail(format!("create: {s} {v}"));
                return None;
            }
            Err(e) => {
                self.tally.fail(e);
                return None;
            }
        };
        self.tally.created += 1;
        if started >= self.record_after {
            let _ = self.tally.creates.record(micros(started));
        }
        self.tally.policy = created["policy"].as_str().unwrap_or("?").to_string();
        let Some(id) = created["id"].as_str().map(str::to_string) else {
            self.tally.fail(format!("create: no id in {created}"));
            return None;
        };
        Some((id, created))
    }

    async fn delete(&mut self, id: &str) {
        let url = format!("{}/v1/sessions/{id}", self.base);
        match request(&self.client, ("DELETE", &url, self.key()), None).await {
            Ok((204 | 404, _)) => {}
            Ok((s, v)) => self.tally.fail(format!("delete: {s} {v}")),
            Err(e) => self.tally.fail(e),
        }
    }

    /// One session (of instance `k`) from creation to its last event, or until `deadline`.
    async fn session(&mut self, (k, body): (usize, &Value), pacer: &mut Pacer, deadline: Instant) {
        let Some((id, created)) = self.create(body).await else { return };
        // the fleet's time 0, with a clock
        let created_at = Instant::now();
        // robots by the simulated time their task ends
        let mut queue = IdleReplay::default();
        let push = |q: &mut IdleReplay, a: &Value| {
            if let (Some(_), Some(r)) = (a["task"].as_str(), a["robot"].as_str()) {
                q.assigned(r, a["finish"].as_f64());
            }
        };
        for a in created["assignments"].as_array().into_iter().flatten() {
            push(&mut queue, a);
        }
        let url = format!("{}/v1/sessions/{id}/events", self.base);
        while let Some((robot, time)) = queue.next_idle() {
            match self.clock {
                Some(unit) => tokio::time::sleep_until((created_at + unit.mul_f64(time)).into()).await,
                None => pacer.tick().await,
            }
            if Instant::now() >= deadline {
                break;
            }
            let mut event = json!({"type": "idle", "robot": robot, "time": time});
            if self.event_ids {
                event["event_id"] = json!(event_id(&robot, time));
            }
            let t0 = Instant::now();
            match request(&self.client, ("POST", &url, self.key()), Some(event.to_string())).await {
                Ok((200, v)) => {
                    if t0 >= self.record_after {
                        self.tally.answered(t0);
                    }
                    for a in v["assignments"].as_array().into_iter().flatten() {
                        push(&mut queue, a);
                    }
                }
                Ok((s, v)) => self.tally.fail(format!("event: {s} {v}")),
                Err(e) => self.tally.fail(e),
            }
        }
        if self.clock.is_some() && Instant::now() < deadline {
            self.outcome(k, &id).await;
        }
        self.delete(&id).await;
    }

    /// Session `id` (of instance `k`) ran to its end: its share of tasks on time.
    async fn outcome(&mut self, k: usize, id: &str) {
        let url = format!("{}/v1/sessions/{id}", self.base);
        match request(&self.client, ("GET", &url, self.key()), None).await {
            Ok((200, v)) => match v["schedule"]["weighted_success_rate"].as_f64() {
                Some(share) => self.tally.finished.push((k, share)),
                None => self.tally.fail(format!("session view: no schedule in {v}")),
            },
            Ok((s, v)) => self.tally.fail(format!("session view: {s} {v}")),
            Err(e) => self.tally.fail(e),
        }
    }

    /// Session creations at `rate` per second until `deadline`, each deleted at once; one
    /// at a time per creator, so a slow server gets fewer (the report says how many).
    pub(super) async fn creations(&mut self, bodies: &[Value], rate: f64, deadline: Instant) {
        let mut pacer = Pacer::new(Instant::now(), Duration::from_secs_f64(1.0 / rate), 0.0);
        for body in bodies.iter().cycle() {
            pacer.tick().await;
            if Instant::now() >= deadline {
                break;
            }
            if let Some((id, _)) = self.create(body).await {
                self.delete(&id).await;
            }
        }
    }
}

/// The event workers over REST.
pub(super) async fn run_http(
    spec: &LoadSpec,
    bodies: &Arc<Vec<Value>>,
    client: &HttpClient,
    start: Instant,
) -> Vec<Result<Tally, String>> {
    let deadline = start + spec.duration;
    let mut handles = Vec::new();
    for w in 0..spec.sessions {
        let mut worker = Worker::new(client, spec, start);
        let mut pacer = Pacer::worker(spec, start, w);
        let bodies = bodies.clone();
        let n = spec.sessions;
        handles.push(tokio::spawn(async move {
            let mut k = w;
            while Instant::now() < deadline {
                let k_of = k % bodies.len();
                worker.session((k_of, &bodies[k_of]), &mut pacer, deadline).await;
                k += n;
            }
            worker.tally
        }));
    }
    joined(handles).await
}

/// A map to register: its MovingAI text, under `id`.
pub struct MapUpload<'a> {
    pub id: &'a str,
    pub text: &'a str,
}

/// Registers `map` on the server (the same content already there under its id is fine).
pub async fn upload_map(base: &str, key: Option<&str>, map: MapUpload<'_>) -> Result<(), String> {
    let MapUpload { id, text: map_text } = map;
    let client = client(1);
    let url = format!("{}/v1/maps?id={id}", base.trim_end_matches('/'));
    let req = builder("POST", &url, key)
        .header("content-type", "text/plain")
        .body(Full::new(Bytes::from(map_text.to_string())))
        .map_err(|e| e.to_string())?;
    let resp =
        client.request(req).await.map_err(|e| format!("{url}: {e} (is `mrta serve` running there?)"))?;
    let status = resp.status().as_u16();
    let body = resp.into_body().collect().await.map_err(|e| e.to_string())?.to_bytes();
    match status {
        200 | 201 => Ok(()),
        _ => Err(format!("registering the map as {id:?}: {status} {}", String::from_utf8_lossy(&body))),
    }
}
