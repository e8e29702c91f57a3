//! `mrta loadtest`: live sessions against a running server, the way fleets drive it.
//!
//! Each of N workers keeps one session alive: it creates it (every robot gets its first task),
//! then reports robots idle in the order their tasks end (the simulated clock, not the wall
//! clock), one request at a time, and starts a new session when one ends. Workers pace their
//! events so that all together send about `rate` per second. Every event's round trip goes
//! into a histogram.

use std::sync::Arc;
use std::time::{Duration, Instant};

use http_body_util::{BodyExt, Full};
use hyper::body::Bytes;
use hyper_util::client::legacy::Client;
use hyper_util::client::legacy::connect::HttpConnector;
use hyper_util::rt::TokioExecutor;
use serde::Serialize;
use serde_json::{Value, json};

use crate::fleet::IdleReplay;
use crate::map::Grid;
use crate::problem::{InstanceSpec, Preset, generate_instance, instance_seed};

mod grpc;

pub use grpc::run_grpc;

/// What to run.
#[derive(Debug, Clone)]
pub struct LoadSpec {
    /// Base URL, e.g. http://127.0.0.1:8080
    pub http: String,
    pub sessions: usize,
    /// Idle events per second, all sessions together.
    pub rate: f64,
    pub duration: Duration,
    pub policy: Option<String>,
    pub map_id: String,
    pub robots: usize,
    pub tasks: usize,
    pub seed: u64,
    /// Events in the first `warmup` are not recorded (sessions being created all at once).
    pub warmup: Duration,
    /// Give every event an id, as a client that retries safely does (the server records each
    /// reply).
    pub event_ids: bool,
    /// The API key of a server with keys (`Authorization: Bearer KEY`).
    pub api_key: Option<String>,
}

/// The id of `robot`'s idle report at `time`: unique in a session.
fn event_id(robot: &str, time: f64) -> String {
    format!("{robot}@{time}")
}

/// What came back.
#[derive(Debug, Clone, Serialize)]
pub struct LoadReport {
    pub transport: &'static str,
    pub sessions: usize,
    pub policy: String,
    pub duration_s: f64,
    pub warmup_s: f64,
    /// Events recorded (after the warm-up).
    pub events: u64,
    pub sessions_created: u64,
    pub errors: u64,
    pub throughput_per_s: f64,
    pub p50_ms: f64,
    pub p95_ms: f64,
    pub p99_ms: f64,
    pub max_ms: f64,
    pub create_p50_ms: f64,
    pub create_p99_ms: f64,
    /// The first few errors, verbatim.
    pub error_samples: Vec<String>,
}

type HttpClient = Client<HttpConnector, Full<Bytes>>;

struct Worker {
    client: HttpClient,
    base: String,
    tally: Tally,
    /// Events before this instant are the warm-up: not recorded.
    record_after: Instant,
    event_ids: bool,
    api_key: Option<String>,
}

fn histogram() -> hdrhistogram::Histogram<u64> {
    // microseconds, 1 us to 60 s, 3 significant digits: constant, valid bounds
    hdrhistogram::Histogram::new_with_bounds(1, 60_000_000, 3).expect("valid histogram bounds")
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
    fn key(&self) -> Option<&str> {
        self.api_key.as_deref()
    }

    /// One session from creation to its last event, or until `deadline`.
    async fn session(&mut self, body: &Value, interval: Duration, deadline: Instant) {
        let started = Instant::now();
        let created = request(
            &self.client,
            ("POST", &format!("{}/v1/sessions", self.base), self.key()),
            Some(body.to_string()),
        )
        .await;
        let created = match created {
            Ok((201, v)) => v,
            Ok((s, v)) => return self.tally.fail(format!("create: {s} {v}")),
            Err(e) => return self.tally.fail(e),
        };
        self.tally.created += 1;
        let _ = self.tally.creates.record(micros(started));
        self.tally.policy = created["policy"].as_str().unwrap_or("?").to_string();
        let Some(id) = created["id"].as_str().map(str::to_string) else {
            return self.tally.fail(format!("create: no id in {created}"));
        };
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
        let mut next = Instant::now();
        while let Some((robot, time)) = queue.next_idle() {
            if Instant::now() >= deadline {
                break;
            }
            tokio::time::sleep_until(next.into()).await;
            next += interval;
            let mut event = json!({"type": "idle", "robot": robot, "time": time});
            if self.event_ids {
                event["event_id"] = json!(event_id(&robot, time));
            }
            let t0 = Instant::now();
            match request(&self.client, ("POST", &url, self.key()), Some(event.to_string())).await {
                Ok((200, v)) => {
                    if t0 >= self.record_after {
                        let _ = self.tally.events.record(micros(t0));
                    }
                    for a in v["assignments"].as_array().into_iter().flatten() {
                        push(&mut queue, a);
                    }
                }
                Ok((s, v)) => self.tally.fail(format!("event: {s} {v}")),
                Err(e) => self.tally.fail(e),
            }
        }
        if let Err(e) =
            request(&self.client, ("DELETE", &format!("{}/v1/sessions/{id}", self.base), self.key()), None)
                .await
        {
            self.tally.fail(e);
        }
    }
}

/// The instances the workers cycle through (one per session they start); `map` is the map id.
pub fn instances(spec: &LoadSpec, grid: &Grid, count: usize) -> Result<Vec<InstanceSpec>, String> {
    let mut p = Preset::Basic.params();
    (p.robots, p.tasks) = (spec.robots, spec.tasks);
    (0..count)
        .map(|i| {
            generate_instance(Preset::Basic, &p, grid, &spec.map_id, instance_seed(spec.seed, i as u64))
                .map_err(|e| e.to_string())
        })
        .collect()
}

/// The REST bodies of `instances`.
pub fn bodies(spec: &LoadSpec, instances: &[InstanceSpec]) -> Result<Vec<Value>, String> {
    instances
        .iter()
        .map(|inst| {
            let mut v = serde_json::to_value(inst).map_err(|e| e.to_string())?;
            let obj = v.as_object_mut().ok_or("instance is not an object")?;
            obj.remove("map");
            obj.insert("map_id".into(), json!(spec.map_id));
            if let Some(p) = &spec.policy {
                obj.insert("policy".into(), json!(p));
            }
            Ok(v)
        })
        .collect()
}

/// Registers `map_text` on the server under `id` (the same content already there is fine).
pub async fn upload_map(base: &str, key: Option<&str>, (id, map_text): (&str, &str)) -> Result<(), String> {
    let client: HttpClient = Client::builder(TokioExecutor::new()).build_http();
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

/// Runs the load test over REST; `bodies` are instance requests (see [`bodies`]).
pub async fn run_http(spec: &LoadSpec, bodies: Arc<Vec<Value>>) -> LoadReport {
    let client: HttpClient =
        Client::builder(TokioExecutor::new()).pool_max_idle_per_host(spec.sessions).build_http();
    let interval = Duration::from_secs_f64(spec.sessions as f64 / spec.rate.max(1e-3));
    let start = Instant::now();
    let deadline = start + spec.duration;
    let mut handles = Vec::new();
    for w in 0..spec.sessions {
        let mut worker = Worker {
            client: client.clone(),
            base: spec.http.trim_end_matches('/').to_string(),
            tally: Tally::default(),
            record_after: start + spec.warmup,
            event_ids: spec.event_ids,
            api_key: spec.api_key.clone(),
        };
        let bodies = bodies.clone();
        let n = spec.sessions;
        handles.push(tokio::spawn(async move {
            // spread the workers' first events over one interval
            tokio::time::sleep(interval.mul_f64(w as f64 / n as f64)).await;
            let mut k = w;
            while Instant::now() < deadline {
                worker.session(&bodies[k % bodies.len()], interval, deadline).await;
                k += n;
            }
            worker.tally
        }));
    }
    let mut done = Vec::new();
    for h in handles {
        done.push(h.await.map_err(|e| format!("worker failed: {e}")));
    }
    report("http", spec, start, done)
}

/// What a worker hands back: its histograms, errors, sessions started, the policy it got.
struct Tally {
    events: hdrhistogram::Histogram<u64>,
    creates: hdrhistogram::Histogram<u64>,
    errors: u64,
    samples: Vec<String>,
    created: u64,
    policy: String,
}

impl Default for Tally {
    fn default() -> Self {
        Self {
            events: histogram(),
            creates: histogram(),
            errors: 0,
            samples: Vec::new(),
            created: 0,
            policy: String::new(),
        }
    }
}

impl Tally {
    /// Counts an error, keeping the first few verbatim.
    fn fail(&mut self, e: String) {
        self.errors += 1;
        if self.samples.len() < 5 {
            self.samples.push(e);
        }
    }
}

/// Microseconds since `t0`, at least 1 (the histogram's lowest value).
fn micros(t0: Instant) -> u64 {
    (t0.elapsed().as_micros().max(1)).try_into().unwrap_or(u64::MAX)
}

fn report(
    transport: &'static str,
    spec: &LoadSpec,
    start: Instant,
    done: Vec<Result<Tally, String>>,
) -> LoadReport {
    let (mut events, mut creates) = (histogram(), histogram());
    let (mut errors, mut samples, mut created, mut policy) = (0, Vec::new(), 0, String::new());
    for t in done {
        match t {
            Ok(t) => {
                let _ = events.add(&t.events);
                let _ = creates.add(&t.creates);
                errors += t.errors;
                samples.extend(t.samples);
                created += t.created;
                if policy.is_empty() {
                    policy = t.policy;
                }
            }
            Err(e) => {
                errors += 1;
                samples.push(e);
            }
        }
    }
    samples.truncate(5);
    let secs = start.elapsed().as_secs_f64();
    let ms = |h: &hdrhistogram::Histogram<u64>, q: f64| h.value_at_quantile(q) as f64 / 1e3;
    LoadReport {
        transport,
        sessions: spec.sessions,
        policy,
        duration_s: secs,
        warmup_s: spec.warmup.as_secs_f64(),
        events: events.len(),
        sessions_created: created,
        errors,
        throughput_per_s: events.len() as f64 / (secs - spec.warmup.as_secs_f64()).max(1e-9),
        p50_ms: ms(&events, 0.5),
        p95_ms: ms(&events, 0.95),
        p99_ms: ms(&events, 0.99),
        max_ms: events.max() as f64 / 1e3,
        create_p50_ms: ms(&creates, 0.5),
        create_p99_ms: ms(&creates, 0.99),
        error_samples: samples,
    }
}
