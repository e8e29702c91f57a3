//! Prometheus text metrics, named and labelled by the OpenTelemetry semantic conventions where
//! they have a name: request durations by route template and status (REST) and by method and
//! code (gRPC), decisions by policy, the process's CPU, memory and files, the build; the
//! service's own counters and gauges (cache, sessions, memory) are read when scraped. No label
//! takes a client's value: routes are templates, policies their family, and a family of series
//! keeps at most [`MAX_SERIES`] label sets.

use std::collections::BTreeMap;
use std::fmt::Write;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, RwLock};
use std::time::Duration;

use mrta_core::histogram::Histogram;

/// Seconds, from half a millisecond (a decision, a read) to ten (a long solve).
const SECONDS: [f64; 14] =
    [0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0];

/// Label sets one family keeps at most; the rest are counted under `other="true"`.
const MAX_SERIES: usize = 256;

/// A histogram per label set, each made at its first observation.
struct Family {
    series: RwLock<BTreeMap<String, Arc<Histogram<14>>>>,
}

impl Family {
    const fn new() -> Self {
        Self { series: RwLock::new(BTreeMap::new()) }
    }

    fn observe(&self, labels: String, v: f64) {
        let known = self.series.read().unwrap_or_else(|e| e.into_inner()).get(&labels).cloned();
        let h = known.unwrap_or_else(|| {
            let mut series = self.series.write().unwrap_or_else(|e| e.into_inner());
            let labels = if series.len() < MAX_SERIES || series.contains_key(&labels) {
                labels
            } else {
                "other=\"true\"".to_string()
            };
            series.entry(labels).or_insert_with(|| Arc::new(Histogram::new(SECONDS))).clone()
        });
        h.observe(v);
    }

    fn render(&self, out: &mut String, name: &str, help: &str) {
        let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} histogram");
        for (labels, h) in self.series.read().unwrap_or_else(|e| e.into_inner()).iter() {
            h.render_series(out, name, labels);
        }
    }
}

/// Decision latency by policy family.
static DECISIONS: Family = Family::new();
/// REST requests by method, route template and status.
static HTTP: Family = Family::new();
/// gRPC calls (a stream's events, one each) by method and status code.
static RPC: Family = Family::new();
/// From a job's cancellation (its request due, or shutdown) to its end, in seconds.
static CANCELLED: Histogram<8> = Histogram::new([0.001, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 1.0]);
static REQUESTS: AtomicU64 = AtomicU64::new(0);
static CLIENT_ERRORS: AtomicU64 = AtomicU64::new(0);
static SERVER_ERRORS: AtomicU64 = AtomicU64::new(0);
static SHED: AtomicU64 = AtomicU64::new(0);
/// Plans searched between events: microseconds spent, slices, slices that found better,
/// those installed (no event came meanwhile), and those stopped for a request.
static PLAN_SEARCH_US: AtomicU64 = AtomicU64::new(0);
static PLAN_SLICES: AtomicU64 = AtomicU64::new(0);
static PLAN_FOUND: AtomicU64 = AtomicU64::new(0);
static PLAN_INSTALLED: AtomicU64 = AtomicU64::new(0);
static PLAN_PREEMPTED: AtomicU64 = AtomicU64::new(0);

/// One decision of policy `policy` took `d` (a name with options counts as its family:
/// `rollout:k=6` as `rollout`).
pub fn observe_decision(policy: &str, d: Duration) {
    let family = policy.split(':').next().unwrap_or_default();
    DECISIONS.observe(format!("policy=\"{}\"", escaped(family)), d.as_secs_f64());
}

/// A job was cancelled, and stopped `d` later.
pub fn observe_cancelled(d: Duration) {
    CANCELLED.observe(d.as_secs_f64());
}

/// A slice of search on a session's plan between events took `spent`; it found a better plan
/// (`found`), which replaced the session's (`installed`); it was stopped for a request
/// (`preempted`).
pub fn observe_plan_search(spent: Duration, found: bool, installed: bool, preempted: bool) {
    PLAN_SEARCH_US.fetch_add(spent.as_micros() as u64, Ordering::Relaxed);
    for (counter, counts) in [
        (&PLAN_SLICES, true),
        (&PLAN_FOUND, found),
        (&PLAN_INSTALLED, installed),
        (&PLAN_PREEMPTED, preempted),
    ] {
        if counts {
            counter.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// A request (or a streamed event) finished with `status`, REST's or its equivalent.
pub fn observe_request(status: u16) {
    REQUESTS.fetch_add(1, Ordering::Relaxed);
    match status {
        400..=499 => CLIENT_ERRORS.fetch_add(1, Ordering::Relaxed),
        500..=599 => SERVER_ERRORS.fetch_add(1, Ordering::Relaxed),
        _ => 0,
    };
}

/// A REST request `method` on the route template `route` ("" when no route matched) was
/// answered with `status` after `d`.
pub fn observe_http(method: &str, route: &str, status: u16, d: Duration) {
    // the methods of RFC 9110, and PATCH: any other is "_OTHER", as the conventions say
    const KNOWN: [&str; 9] = ["GET", "HEAD", "POST", "PUT", "DELETE", "CONNECT", "OPTIONS", "TRACE", "PATCH"];
    let method = if KNOWN.contains(&method) { method } else { "_OTHER" };
    let labels = format!(
        "http_request_method=\"{method}\",http_route=\"{}\",http_response_status_code=\"{status}\"",
        escaped(route)
    );
    HTTP.observe(labels, d.as_secs_f64());
}

/// A gRPC call of `method` (of the Allocator) ended with `code` after `d`.
pub fn observe_rpc(method: &str, code: tonic::Code, d: Duration) {
    let labels = format!(
        "rpc_system=\"grpc\",rpc_service=\"mrta.v1.Allocator\",rpc_method=\"{}\",rpc_grpc_status_code=\"{}\"",
        escaped(method),
        code as i32
    );
    RPC.observe(labels, d.as_secs_f64());
}

/// A label value as the text format quotes it.
fn escaped(v: &str) -> String {
    v.replace('\\', "\\\\").replace('"', "\\\"").replace('\n', "\\n")
}

/// A request was refused because too many were in flight.
pub fn observe_shed() {
    SHED.fetch_add(1, Ordering::Relaxed);
}

/// Gauges the caller reads at scrape time.
pub struct Gauges {
    pub sessions: u64,
    /// Requests admitted and not yet answered, both protocols.
    pub in_flight: usize,
    pub maps: usize,
    /// Bytes reserved by work in flight, and kept by the sessions and the maps held in memory.
    pub memory_in_flight: u64,
    pub memory_sessions: u64,
    pub memory_maps: u64,
    pub cache: mrta_core::map::CacheStats,
    /// Connections open now, REST's and gRPC's (each at most limits.connections).
    pub connections: (usize, usize),
    /// Connections closed at accept because their peer had its share open, REST's and gRPC's.
    pub refused: (u64, u64),
    pub provider: &'static str,
    pub default_policy: String,
}

/// The Prometheus text exposition of everything above.
pub fn render(g: &Gauges) -> String {
    let mut out = String::new();
    DECISIONS.render(&mut out, "mrta_decision_seconds", "Time a policy took to choose one task, by policy.");
    HTTP.render(
        &mut out,
        "http_server_request_duration_seconds",
        "Duration of REST requests, by method, route template and status.",
    );
    RPC.render(
        &mut out,
        "rpc_server_call_duration_seconds",
        "Duration of gRPC calls, by method and status code (Stream: each event).",
    );
    mrta_core::policy::onnx::BATCH_SIZES.render(
        &mut out,
        "mrta_inference_batch_size",
        "Decisions in each run of a model's node graph (dynamic batching across sessions).",
    );
    mrta_core::policy::onnx::BATCH_QUEUE.render(
        &mut out,
        "mrta_inference_queue_seconds",
        "Time a decision's inputs waited for a run of the node graph.",
    );
    CANCELLED.render(
        &mut out,
        "mrta_cancelled_job_stop_seconds",
        "Time a cancelled job (its request due, or shutdown) took to stop and free its core.",
    );
    let counters = [
        ("mrta_requests_total", "Requests answered.", &REQUESTS),
        ("mrta_client_errors_total", "Requests answered with a 4xx status.", &CLIENT_ERRORS),
        ("mrta_server_errors_total", "Requests answered with a 5xx status.", &SERVER_ERRORS),
        ("mrta_shed_total", "Requests refused because the concurrency limit was reached.", &SHED),
        (
            "mrta_plan_search_slices_total",
            "Slices of search on sessions' plans between events.",
            &PLAN_SLICES,
        ),
        ("mrta_plan_search_found_total", "Slices that found a better plan.", &PLAN_FOUND),
        (
            "mrta_plan_search_installed_total",
            "Better plans that replaced their session's (no event came during the slice).",
            &PLAN_INSTALLED,
        ),
        (
            "mrta_plan_search_preempted_total",
            "Slices stopped early because a request needed the core.",
            &PLAN_PREEMPTED,
        ),
    ];
    for (name, help, v) in counters {
        let _ = writeln!(
            out,
            "# HELP {name} {help}\n# TYPE {name} counter\n{name} {}",
            v.load(Ordering::Relaxed)
        );
    }
    let _ = writeln!(
        out,
        "# HELP mrta_plan_search_seconds_total Time spent improving sessions' plans between events, on spare cores.\n\
         # TYPE mrta_plan_search_seconds_total counter\n\
         mrta_plan_search_seconds_total {}",
        PLAN_SEARCH_US.load(Ordering::Relaxed) as f64 / 1e6
    );
    let gauges = [
        ("mrta_sessions", "Live sessions.", g.sessions as f64),
        ("mrta_requests_in_flight", "Requests (and streamed events) being answered.", g.in_flight as f64),
        ("mrta_maps", "Registered maps.", g.maps as f64),
        (
            "mrta_memory_in_flight_bytes",
            "Memory reserved by work in flight (memory.in_flight_mb).",
            g.memory_in_flight as f64,
        ),
        (
            "mrta_memory_sessions_bytes",
            "Memory the sessions held keep (memory.sessions_mb).",
            g.memory_sessions as f64,
        ),
        (
            "mrta_memory_maps_bytes",
            "Memory the maps held keep, bundled and uploaded (memory.maps_mb).",
            g.memory_maps as f64,
        ),
        ("mrta_distance_cache_entries", "Distance fields cached.", g.cache.entries as f64),
        ("mrta_distance_cache_bytes", "Bytes of distance fields cached.", g.cache.bytes as f64),
    ];
    for (name, help, v) in gauges {
        let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} gauge\n{name} {v}");
    }
    for (name, help, v) in [
        ("mrta_distance_cache_hits_total", "Distance-field lookups served from the cache.", g.cache.hits),
        ("mrta_distance_cache_misses_total", "Distance fields computed.", g.cache.misses),
    ] {
        let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} counter\n{name} {v}");
    }
    let (http, grpc) = g.connections;
    let _ = writeln!(
        out,
        "# HELP mrta_connections_open Connections open now, per transport (limits.connections each).\n\
         # TYPE mrta_connections_open gauge\n\
         mrta_connections_open{{transport=\"http\"}} {http}\n\
         mrta_connections_open{{transport=\"grpc\"}} {grpc}"
    );
    let (http, grpc) = g.refused;
    let _ = writeln!(
        out,
        "# HELP mrta_connections_refused_total Connections closed at accept because their peer had \
         limits.connections_per_peer open.\n\
         # TYPE mrta_connections_refused_total counter\n\
         mrta_connections_refused_total{{transport=\"http\"}} {http}\n\
         mrta_connections_refused_total{{transport=\"grpc\"}} {grpc}"
    );
    let _ = writeln!(
        out,
        "# HELP mrta_inference_info The default policy and the execution provider its model runs on."
    );
    let _ = writeln!(out, "# TYPE mrta_inference_info gauge");
    let _ = writeln!(
        out,
        "mrta_inference_info{{provider=\"{}\",default_policy=\"{}\"}} 1",
        g.provider, g.default_policy
    );
    let _ = writeln!(
        out,
        "# HELP mrta_build_info The running build: its version and the commit it was built from.\n\
         # TYPE mrta_build_info gauge\n\
         mrta_build_info{{version=\"{}\",commit=\"{}\"}} 1",
        env!("CARGO_PKG_VERSION"),
        escaped(option_env!("MRTA_COMMIT").unwrap_or("unknown"))
    );
    crate::process_metrics::render(&mut out);
    out
}
