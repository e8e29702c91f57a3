//! `mrta loadtest`: live sessions against a running server, the way fleets drive it.
//!
//! Each of N workers keeps one session alive: it creates it (every robot gets its first task),
//! then reports robots idle in the order their tasks end (the simulated clock, not the wall
//! clock), one request at a time, and starts a new session when one ends. Workers pace their
//! events so that all together send about `rate` per second. Every event's round trip goes
//! into a histogram. Beside them, session creations may run at a rate of their own (the mix a
//! warehouse system that opens a session per wave adds), and `search` finds the highest event
//! rate within a latency SLO.
//!
//! With a clock (`clock_ms_per_unit`), sessions are played in scaled real time instead: a
//! robot reports idle when its task ends by the fleet's clock, so the server has the time
//! between events a real fleet gives it (to improve a plan), and each session that runs to its
//! end reports its share of tasks on time: the live quality, beside `mrta eval`'s offline one.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use serde::Serialize;
use serde_json::{Value, json};

use mrta_core::map::Grid;
use mrta_core::problem::{InstanceSpec, Preset, generate_instance, instance_seed};

mod grpc;
mod http;
mod search;

pub use http::{MapUpload, upload_map};
pub use search::{Capacity, Probe, Search, find_max};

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
    /// Session creations per second beside the events (0: none), over REST: each session is
    /// created and deleted at once.
    pub create_rate: f64,
    /// Play sessions in scaled real time, this many ms of wall clock per unit of fleet time,
    /// instead of pacing events at `rate` (REST only).
    pub clock_ms_per_unit: Option<f64>,
}

/// The requests a load test sends: REST instance bodies (see [`bodies`]), and for events over
/// gRPC, its URL and the same instances as gRPC requests.
pub struct Workload {
    pub bodies: Arc<Vec<Value>>,
    pub grpc: Option<(String, Arc<Vec<mrta_service::proto::SolveRequest>>)>,
}

/// What the progress line reads while a load test runs: events answered and errors so far, in
/// this process (the command runs one load test at a time).
pub static PROGRESS: Progress = Progress { events: AtomicU64::new(0), errors: AtomicU64::new(0) };

pub struct Progress {
    pub events: AtomicU64,
    pub errors: AtomicU64,
}

impl Progress {
    /// Events answered and errors so far.
    pub fn now(&self) -> (u64, u64) {
        (self.events.load(Ordering::Relaxed), self.errors.load(Ordering::Relaxed))
    }
}

/// The bundled maps (`maps/`), by id, for `--map ID`: the same files a server serves by default.
const BUNDLED_MAPS: [(&str, &str); 5] = [
    ("city-100-b12", include_str!("../../../../maps/city-100-b12.map")),
    ("maze-100-c10", include_str!("../../../../maps/maze-100-c10.map")),
    ("random-100-d20", include_str!("../../../../maps/random-100-d20.map")),
    ("rooms-100-r8", include_str!("../../../../maps/rooms-100-r8.map")),
    ("warehouse-100-s10", include_str!("../../../../maps/warehouse-100-s10.map")),
];

/// The text of the bundled map `id`.
pub fn bundled_map(id: &str) -> Option<&'static str> {
    BUNDLED_MAPS.iter().find(|(m, _)| *m == id).map(|(_, text)| *text)
}

/// The ids [`bundled_map`] knows.
pub fn bundled_map_ids() -> impl Iterator<Item = &'static str> {
    BUNDLED_MAPS.iter().map(|(id, _)| *id)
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
    /// Session creations timed (those of `create_rate`, after the warm-up).
    pub creations_timed: u64,
    pub errors: u64,
    pub throughput_per_s: f64,
    pub p50_ms: f64,
    pub p95_ms: f64,
    pub p99_ms: f64,
    pub max_ms: f64,
    pub create_p50_ms: f64,
    pub create_p99_ms: f64,
    /// With a clock: the sessions that ran to their end, and their share of tasks on time.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub on_time: Option<OnTime>,
    /// The first few errors, verbatim.
    pub error_samples: Vec<String>,
}

/// What sessions played in scaled real time did.
#[derive(Debug, Clone, Serialize)]
pub struct OnTime {
    /// Sessions that ran to their end.
    pub sessions: usize,
    /// Their mean share of tasks (by priority) done on time.
    pub mean: f64,
    /// Per session, by instance number (instance k is `mrta scenario gen`'s instance-k with the
    /// same map, size and seed), in instance order.
    pub instances: Vec<InstanceOnTime>,
}

#[derive(Debug, Clone, Serialize)]
pub struct InstanceOnTime {
    pub instance: usize,
    pub on_time: f64,
}

/// Sends `interval` apart, on one schedule for all of a worker's sessions. A worker that fell
/// behind (a session being created, a slow reply) sends at once until it is back on
/// schedule, so the rate offered is the rate asked for and a shortfall is the server's. The
/// schedule starts at the first send: the first session's creation owes no events.
struct Pacer {
    next: Instant,
    interval: Duration,
    started: bool,
}

impl Pacer {
    /// A worker sending every `interval`, first at `offset` (a fraction of one interval) after
    /// `start`: the workers' first sends spread over one interval.
    fn new(start: Instant, interval: Duration, offset: f64) -> Self {
        Self { next: start + interval.mul_f64(offset), interval, started: false }
    }

    /// Event worker `w` of load test `spec` started at `start`: each of the spec's sessions
    /// sends its share of the rate.
    fn worker(spec: &LoadSpec, start: Instant, w: usize) -> Self {
        let interval = Duration::from_secs_f64(spec.sessions as f64 / spec.rate.max(1e-3));
        Self::new(start, interval, w as f64 / spec.sessions.max(1) as f64)
    }

    /// Waits for the next send's moment.
    async fn tick(&mut self) {
        if !self.started {
            self.started = true;
            self.next = self.next.max(Instant::now());
        }
        tokio::time::sleep_until(self.next.into()).await;
        self.next += self.interval;
    }
}

fn histogram() -> hdrhistogram::Histogram<u64> {
    // microseconds, 1 us to 60 s, 3 significant digits: constant, valid bounds
    hdrhistogram::Histogram::new_with_bounds(1, 60_000_000, 3).expect("valid histogram bounds")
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

/// Runs the load test: events over REST, or over gRPC when `load` says so, and the session
/// creations of `spec.create_rate` over REST beside them.
pub async fn run(spec: &LoadSpec, load: &Workload) -> LoadReport {
    let start = Instant::now();
    let client = http::client(spec.sessions + 1);
    let creator = (spec.create_rate > 0.0).then(|| {
        let mut creator = http::Worker::new(&client, spec, start);
        let (bodies, rate) = (load.bodies.clone(), spec.create_rate);
        let deadline = start + spec.duration;
        tokio::spawn(async move {
            creator.creations(&bodies, rate, deadline).await;
            creator.tally
        })
    });
    let (transport, mut done) = match &load.grpc {
        Some((url, requests)) => ("grpc", grpc::run_grpc(spec, url, requests.clone(), start).await),
        None => ("http", http::run_http(spec, &load.bodies, &client, start).await),
    };
    if let Some(creator) = creator {
        done.push(creator.await.map_err(|e| format!("session creator failed: {e}")));
    }
    report(transport, spec, start, done)
}

/// What the workers handed back.
async fn joined(handles: Vec<tokio::task::JoinHandle<Tally>>) -> Vec<Result<Tally, String>> {
    let mut done = Vec::new();
    for h in handles {
        done.push(h.await.map_err(|e| format!("worker failed: {e}")));
    }
    done
}

/// What a worker hands back: its histograms, errors, sessions started, the policy it got.
struct Tally {
    events: hdrhistogram::Histogram<u64>,
    creates: hdrhistogram::Histogram<u64>,
    errors: u64,
    samples: Vec<String>,
    created: u64,
    policy: String,
    /// Sessions run to their end: (instance number, share on time).
    finished: Vec<(usize, f64)>,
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
            finished: Vec::new(),
        }
    }
}

impl Tally {
    /// An event answered, `t0` after it was sent.
    fn answered(&mut self, t0: Instant) {
        let _ = self.events.record(micros(t0));
        PROGRESS.events.fetch_add(1, Ordering::Relaxed);
    }

    /// Counts an error, keeping the first few verbatim.
    fn fail(&mut self, e: String) {
        self.errors += 1;
        PROGRESS.errors.fetch_add(1, Ordering::Relaxed);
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
    let mut finished = Vec::new();
    for t in done {
        match t {
            Ok(t) => {
                finished.extend(t.finished);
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
        creations_timed: creates.len(),
        errors,
        // events are sent (and recorded) from the warm-up's end to the deadline
        throughput_per_s: events.len() as f64 / (spec.duration - spec.warmup).as_secs_f64().max(1e-9),
        p50_ms: ms(&events, 0.5),
        p95_ms: ms(&events, 0.95),
        p99_ms: ms(&events, 0.99),
        max_ms: events.max() as f64 / 1e3,
        create_p50_ms: ms(&creates, 0.5),
        create_p99_ms: ms(&creates, 0.99),
        on_time: spec.clock_ms_per_unit.map(|_| on_time(finished)),
        error_samples: samples,
    }
}

fn on_time(mut finished: Vec<(usize, f64)>) -> OnTime {
    finished.sort_by_key(|&(k, _)| k);
    let mean = finished.iter().map(|&(_, x)| x).sum::<f64>() / finished.len().max(1) as f64;
    let instances = finished.into_iter().map(|(instance, on_time)| InstanceOnTime { instance, on_time });
    OnTime { sessions: instances.len(), mean, instances: instances.collect() }
}
