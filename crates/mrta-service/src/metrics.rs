//! Prometheus text metrics: decision latency, requests, load shedding; cache and session
//! gauges are read when scraped.

use std::fmt::Write;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use mrta_core::histogram::Histogram;

/// Decision latency, in seconds.
static DECISIONS: Histogram<12> =
    Histogram::new([0.0005, 0.001, 0.002, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5]);
/// From a job's cancellation (its request due, or shutdown) to its end, in seconds.
static CANCELLED: Histogram<8> = Histogram::new([0.001, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 1.0]);
static REQUESTS: AtomicU64 = AtomicU64::new(0);
static CLIENT_ERRORS: AtomicU64 = AtomicU64::new(0);
static SERVER_ERRORS: AtomicU64 = AtomicU64::new(0);
static SHED: AtomicU64 = AtomicU64::new(0);

/// One policy decision took `d`.
pub fn observe_decision(d: Duration) {
    DECISIONS.observe(d.as_secs_f64());
}

/// A job was cancelled, and stopped `d` later.
pub fn observe_cancelled(d: Duration) {
    CANCELLED.observe(d.as_secs_f64());
}

/// A request finished with `status`.
pub fn observe_request(status: u16) {
    REQUESTS.fetch_add(1, Ordering::Relaxed);
    match status {
        400..=499 => CLIENT_ERRORS.fetch_add(1, Ordering::Relaxed),
        500..=599 => SERVER_ERRORS.fetch_add(1, Ordering::Relaxed),
        _ => 0,
    };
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
    DECISIONS.render(&mut out, "mrta_decision_seconds", "Time a policy took to choose one task.");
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
    ];
    for (name, help, v) in counters {
        let _ = writeln!(
            out,
            "# HELP {name} {help}\n# TYPE {name} counter\n{name} {}",
            v.load(Ordering::Relaxed)
        );
    }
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
    out
}
