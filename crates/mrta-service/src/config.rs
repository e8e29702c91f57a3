//! Service configuration: defaults, then a TOML file, then `MRTA_*` environment variables and
//! flags (clap reads both), each overriding the one before.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::Deserialize;

use super::ServiceError;
use crate::core::ImproveConfig;
use crate::core::budget::{MemoryBytes, MemoryConfig, footprint, machine_bytes};
use crate::core::maps::map_bytes;
use crate::core::quota::QuotaConfig;
use mrta_core::policy::Budget;
use mrta_core::policy::{Batching, Device, search_time};

/// The store `mrta serve` keeps its sessions in unless told otherwise.
pub const DEFAULT_STORE: &str = "sqlite://data/mrta.db";

/// The largest batch of decisions, and the longest a batch may wait to fill, in microseconds.
pub const MAX_BATCH: usize = 1024;
pub const MAX_BATCH_DELAY_US: u64 = 100_000;

/// Everything `mrta serve` can be told.
#[derive(Debug, Clone, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServiceConfig {
    /// REST listen address.
    pub http: SocketAddr,
    /// gRPC listen address (none: no gRPC).
    pub grpc: Option<SocketAddr>,
    /// Maps registered at start (every `*.map` file, id = file stem).
    pub maps_dir: PathBuf,
    /// Models offered as policies (every `NAME.onnx` with a valid card `NAME.json`).
    pub models_dir: PathBuf,
    /// Seconds a session may stay without events before it expires.
    pub session_ttl_s: u64,
    /// Memory for cached distance fields, in MiB.
    pub cache_mb: u64,
    /// Log as JSON lines instead of text.
    pub json_logs: bool,
    /// Seconds a shutdown (SIGTERM) waits for requests and streams in flight before exiting.
    pub shutdown_grace_s: u64,
    /// Where models run inference: "cpu" or "cuda" (falls back to the CPU with a warning).
    pub device: Device,
    /// How decisions of different sessions share a run of their model (`[batch]`).
    pub batch: Batching,
    /// Where sessions and maps are kept: `sqlite://PATH` (one server), `postgres://...` (any
    /// number of replicas) or `memory` (nothing survives the process).
    pub store: String,
    /// The API keys (TOML, `mrta keys new`); none: one anonymous tenant, loopback only.
    pub keys_file: Option<PathBuf>,
    /// Serve without keys on addresses other than loopback (anyone who reaches the port can
    /// read and change every session).
    pub insecure_no_auth: bool,
    /// Who may read `/metrics` on the REST port when there are keys.
    pub metrics_access: MetricsAccess,
    /// A port of its own for `/metrics`, `/healthz` and `/readyz`, open to whoever reaches it
    /// (plain HTTP, no key: for a cluster's scraper and probes; none: no such port).
    pub metrics_http: Option<SocketAddr>,
    /// TLS for both transports: a PEM certificate chain and its PEM private key (both or none).
    pub tls_cert: Option<PathBuf>,
    pub tls_key: Option<PathBuf>,
    pub limits: Limits,
    /// What the server's data may take (`[memory]`).
    pub memory: MemoryConfig,
    /// What each tenant may have and send (`[quotas]`, `[quotas.tenant.NAME]`).
    pub quotas: QuotaConfig,
    /// Plans improved between events on spare cores (`[improve]`).
    pub improve: ImproveConfig,
    /// The policy of a new session whose request names none (none: the plan with its default
    /// options; `e2an-basic`, say, for the greedy model's decisions, which replay exactly).
    pub session_policy: Option<String>,
}

/// Who may read `/metrics` on a server with keys (without keys it is as open as the rest).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum MetricsAccess {
    /// Clients on a loopback address without a key, others with one.
    #[default]
    Loopback,
    /// Anyone (a scraper on another host, say).
    Open,
    /// Only clients with a key.
    Key,
}

/// Limits checked up front; past them a request is refused with a clear error.
#[derive(Debug, Clone, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Limits {
    /// Largest request body, in bytes.
    pub body_bytes: usize,
    /// Largest map side, in cells.
    pub map_side: u32,
    pub robots: usize,
    pub tasks: usize,
    /// Live sessions at once.
    pub sessions: u64,
    /// Event ids (and their replies) a session keeps for retries, for its whole life.
    pub event_ids: usize,
    /// Requests in flight at once; past it the server answers 503 with Retry-After.
    pub concurrency: usize,
    /// Longest a request may take, in milliseconds.
    pub request_timeout_ms: u64,
    /// Longest a request's body may take to arrive, in milliseconds (read before the request
    /// counts against `concurrency`).
    pub body_timeout_ms: u64,
    /// Longest a new connection may take to begin its first request (its TLS handshake, HTTP/2
    /// preface and first frame, or HTTP/1 headers), and an HTTP/1 request its headers, in
    /// milliseconds; past it the connection is closed.
    pub header_timeout_ms: u64,
    /// Longest a connection may stay open with no request in flight, in milliseconds (an open
    /// stream is a request in flight).
    pub idle_timeout_ms: u64,
    /// Connections open at once, per transport; past it, new ones wait to be accepted.
    pub connections: usize,
    /// Connections open at once from one peer address, per transport; past it, a new one is
    /// closed at once, so that one client cannot take every connection.
    pub connections_per_peer: usize,
    /// Viewers of sessions' changes at once (`/watch` streams, over every session).
    pub viewers: usize,
    /// Changes buffered per watched session; a viewer further behind is told to resync.
    pub watch_buffer: usize,
    /// Longest a watch stream stays open, in seconds; then it ends with `closing` and the
    /// client reconnects (with Last-Event-ID), perhaps to another replica.
    pub watch_lifetime_s: u64,
}

impl Default for ServiceConfig {
    fn default() -> Self {
        Self {
            http: SocketAddr::from(([127, 0, 0, 1], 8080)),
            grpc: Some(SocketAddr::from(([127, 0, 0, 1], 50051))),
            maps_dir: PathBuf::from("maps"),
            models_dir: PathBuf::from("models"),
            session_ttl_s: 3600,
            cache_mb: 256,
            json_logs: false,
            shutdown_grace_s: 30,
            device: Device::Cpu,
            batch: Batching::default(),
            store: DEFAULT_STORE.into(),
            keys_file: None,
            insecure_no_auth: false,
            metrics_access: MetricsAccess::default(),
            metrics_http: None,
            tls_cert: None,
            tls_key: None,
            limits: Limits::default(),
            memory: MemoryConfig::default(),
            quotas: QuotaConfig::default(),
            improve: ImproveConfig::default(),
            session_policy: None,
        }
    }
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            body_bytes: 8 << 20,
            map_side: 1024,
            robots: 200,
            tasks: 2000,
            sessions: 1000,
            event_ids: 100_000,
            concurrency: 64,
            request_timeout_ms: 30_000,
            body_timeout_ms: 10_000,
            header_timeout_ms: 10_000,
            idle_timeout_ms: 60_000,
            connections: 1024,
            connections_per_peer: 128,
            viewers: 256,
            watch_buffer: 64,
            watch_lifetime_s: 3600,
        }
    }
}

impl Limits {
    pub fn request_timeout(&self) -> Duration {
        Duration::from_millis(self.request_timeout_ms)
    }

    /// A solve's `budget_ms`, checked, counting from `arrived` (the request's arrival: the
    /// client measures from there); it must end before the request times out, or the client
    /// would get the timeout instead of the best schedule found.
    pub fn search_budget(
        &self,
        budget_ms: Option<f64>,
        arrived: std::time::Instant,
    ) -> Result<Option<Budget>, ServiceError> {
        let invalid = |m: String| ServiceError::invalid("budget_ms", m);
        let Some(budget) = budget_ms.map(search_time).transpose().map_err(invalid)? else { return Ok(None) };
        if budget >= self.request_timeout() {
            let ms = self.request_timeout_ms;
            return Err(invalid(format!(
                "must end before the request times out (limits.request_timeout_ms = {ms})"
            )));
        }
        Ok(Some(Budget { started: arrived, budget }))
    }

    pub fn body_timeout(&self) -> Duration {
        Duration::from_millis(self.body_timeout_ms)
    }

    pub fn header_timeout(&self) -> Duration {
        Duration::from_millis(self.header_timeout_ms.max(1))
    }

    pub fn idle_timeout(&self) -> Duration {
        Duration::from_millis(self.idle_timeout_ms.max(1))
    }
}

impl ServiceConfig {
    /// The defaults overridden by `file` (TOML with these field names), when given.
    pub fn load(file: Option<&Path>) -> Result<Self, String> {
        let Some(file) = file else { return Ok(Self::default()) };
        let text =
            std::fs::read_to_string(file).map_err(|e| format!("{}: cannot read: {e}", file.display()))?;
        let config: Self = toml::from_str(&text).map_err(|e| format!("{}: {e}", file.display()))?;
        config.check_batch().map_err(|e| format!("{}: {e}", file.display()))?;
        Ok(config)
    }

    /// Batching within the bounds the flags allow.
    fn check_batch(&self) -> Result<(), String> {
        let b = self.batch;
        if !(1..=MAX_BATCH).contains(&b.max) {
            return Err(format!(
                "batch.max {} is not within 1..={MAX_BATCH} (1 runs each decision alone)",
                b.max
            ));
        }
        if b.max_delay_us > MAX_BATCH_DELAY_US {
            return Err(format!(
                "batch.max_delay_us {} is more than {MAX_BATCH_DELAY_US} (a batch would hold decisions longer than any latency SLO allows)",
                b.max_delay_us
            ));
        }
        Ok(())
    }
}

impl ServiceConfig {
    /// The TLS certificate and key, when both are given; one without the other is refused.
    pub fn tls(&self) -> Result<Option<super::tls::Tls>, String> {
        match (&self.tls_cert, &self.tls_key) {
            (None, None) => Ok(None),
            (Some(cert), Some(key)) => super::tls::Tls::load(cert, key).map(Some),
            (Some(_), None) => Err("--tls-cert needs --tls-key".into()),
            (None, Some(_)) => Err("--tls-key needs --tls-cert".into()),
        }
    }

    /// Refuses to serve without keys where others can reach the server, unless told to.
    pub fn check_exposure(&self) -> Result<(), String> {
        if self.keys_file.is_some() || self.insecure_no_auth {
            return Ok(());
        }
        let exposed = std::iter::once(("--http", self.http))
            .chain(self.grpc.map(|g| ("--grpc", g)))
            .find(|(_, addr)| !addr.ip().is_loopback());
        match exposed {
            Some((flag, addr)) => Err(format!(
                "{flag} {addr}: without API keys the server listens only on loopback addresses; \
                 give --keys FILE (`mrta keys new --tenant NAME --file FILE` makes one) or \
                 --insecure-no-auth"
            )),
            None => Ok(()),
        }
    }
}

impl ServiceConfig {
    /// The memory budget, refused when its parts cannot fit the machine, or when a session
    /// the limits allow cannot fit what sessions may keep. Requests larger than one may take
    /// are refused one by one (413); the log says from what size.
    pub fn check_fit(&self) -> Result<MemoryBytes, String> {
        let machine = machine_bytes();
        let m = self.memory.bytes(machine);
        let mib = |b: u64| b >> 20;
        if m.request > m.in_flight {
            return Err(format!(
                "memory.request_mb {} is more than memory.in_flight_mb {}: one request could never run",
                mib(m.request),
                mib(m.in_flight)
            ));
        }
        let total = (self.cache_mb << 20) + m.in_flight + m.sessions + m.maps;
        if total > machine {
            return Err(format!(
                "cache_mb {} + memory.in_flight_mb {} + memory.sessions_mb {} + memory.maps_mb {} = {} MiB, \
                 more than this machine's {} MiB",
                self.cache_mb,
                mib(m.in_flight),
                mib(m.sessions),
                mib(m.maps),
                mib(total),
                mib(machine)
            ));
        }
        let (robots, tasks, side) = (self.limits.robots, self.limits.tasks, self.limits.map_side as usize);
        let largest_map = map_bytes(side * side);
        if largest_map > m.maps {
            return Err(format!(
                "a map of limits.map_side {side} keeps {} MiB, more than memory.maps_mb {}",
                largest_map.div_ceil(1 << 20),
                mib(m.maps)
            ));
        }
        let largest = footprint(robots, tasks, side * side, true);
        if largest.resident > m.sessions {
            return Err(format!(
                "a session of limits.robots {robots} and limits.tasks {tasks} keeps about {} MiB, \
                 more than memory.sessions_mb {}: lower the limits or raise the budget",
                mib(largest.resident),
                mib(m.sessions)
            ));
        }
        if largest.build > m.request {
            tracing::warn!(
                request_mb = mib(m.request),
                largest_mb = mib(largest.build),
                "the largest instance the limits allow needs more than memory.request_mb: such requests get 413"
            );
        }
        tracing::info!(
            request_mb = mib(m.request),
            in_flight_mb = mib(m.in_flight),
            sessions_mb = mib(m.sessions),
            maps_mb = mib(m.maps),
            largest_sessions = m.sessions / largest.resident.max(1),
            "memory budget"
        );
        Ok(m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_config_whose_memory_cannot_fit_is_refused_saying_why() {
        let with = |memory: MemoryConfig| ServiceConfig { memory, ..ServiceConfig::default() };
        assert!(with(MemoryConfig::default()).check_fit().is_ok(), "the defaults fit this machine");
        // a session the limits allow (200 robots, 2,000 tasks) keeps about 170 MiB
        let small = with(MemoryConfig { sessions_mb: Some(64), ..MemoryConfig::default() });
        let e = small.check_fit().unwrap_err();
        assert!(e.contains("memory.sessions_mb 64") && e.contains("limits.tasks 2000"), "{e}");
        let huge = with(MemoryConfig { in_flight_mb: Some(u64::MAX >> 21), ..MemoryConfig::default() });
        assert!(huge.check_fit().unwrap_err().contains("more than this machine's"));
        let odd =
            with(MemoryConfig { request_mb: Some(512), in_flight_mb: Some(256), ..MemoryConfig::default() });
        assert!(odd.check_fit().unwrap_err().contains("memory.request_mb 512"));
        // a 1024 x 1024 map (limits.map_side) keeps 3 MiB
        let no_maps = with(MemoryConfig { maps_mb: Some(2), ..MemoryConfig::default() });
        let e = no_maps.check_fit().unwrap_err();
        assert!(e.contains("limits.map_side 1024") && e.contains("memory.maps_mb 2"), "{e}");
    }
}
