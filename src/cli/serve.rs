//! `mrta serve`: the allocation service until Ctrl-C or SIGTERM, then it drains the requests
//! in flight. Flags and `MRTA_*` variables override the `--config` file, which overrides the
//! defaults.

use std::path::PathBuf;

use clap::Args;
use mrta_service::{App, MAX_BATCH, MAX_BATCH_DELAY_US, MetricsAccess, ServiceConfig};

use super::{DeviceArg, Result, bad, internal};

/// Run the allocation service: REST on --http and gRPC on --grpc, with the maps and models folders.
#[derive(Args)]
pub struct ServeArgs {
    /// REST listen address [default: 127.0.0.1:8080].
    #[arg(long, env = "MRTA_HTTP")]
    http: Option<std::net::SocketAddr>,
    /// gRPC listen address [default: 127.0.0.1:50051].
    #[arg(long, env = "MRTA_GRPC")]
    grpc: Option<std::net::SocketAddr>,
    /// A port of its own for /metrics, /healthz and /readyz, plain HTTP and open to whoever
    /// reaches it, for a cluster's scraper and probes (keep it off the public network)
    /// [default: none].
    #[arg(long, env = "MRTA_METRICS_HTTP")]
    metrics_http: Option<std::net::SocketAddr>,
    /// Maps registered at start: every *.map, id = file stem [default: maps].
    #[arg(long, env = "MRTA_MAPS_DIR")]
    maps_dir: Option<PathBuf>,
    /// Models offered as policies: every NAME.onnx with its card NAME.json [default: models].
    #[arg(long, env = "MRTA_MODELS_DIR")]
    models_dir: Option<PathBuf>,
    /// TOML file with any of: http, grpc, maps_dir, models_dir, session_ttl_s, cache_mb,
    /// json_logs, shutdown_grace_s, device, store, keys_file, insecure_no_auth, metrics_access,
    /// metrics_http,
    /// tls_cert, tls_key, [batch] max, max_delay_us, [limits] body_bytes, map_side, robots, tasks, sessions, event_ids,
    /// concurrency, request_timeout_ms, body_timeout_ms, header_timeout_ms, connections, viewers,
    /// watch_buffer, watch_lifetime_s,
    /// [memory] request_mb, in_flight_mb, sessions_mb, [quotas] sessions, maps, map_mb,
    /// events_per_s, events_burst, [quotas.tenant.NAME] (the same keys, for one tenant).
    #[arg(long, env = "MRTA_CONFIG")]
    config: Option<PathBuf>,
    /// Seconds without events before a session expires [default: 3600].
    #[arg(long, env = "MRTA_SESSION_TTL_S")]
    session_ttl_s: Option<u64>,
    /// Live sessions at most [default: 1000].
    #[arg(long, env = "MRTA_MAX_SESSIONS")]
    max_sessions: Option<u64>,
    /// Requests in flight at most; past it, 503 with Retry-After [default: 64].
    #[arg(long, env = "MRTA_CONCURRENCY")]
    concurrency: Option<usize>,
    /// Memory for cached distance fields, MiB [default: 256].
    #[arg(long, env = "MRTA_CACHE_MB")]
    cache_mb: Option<u64>,
    /// Where sessions and maps are kept, so a restart loses none: sqlite://PATH (one server;
    /// the folder is created), postgres://USER:PASSWORD@HOST/DB (any number of replicas on one
    /// database), or memory (nothing survives the process) [default: sqlite://data/mrta.db].
    #[arg(long, env = "MRTA_STORE")]
    store: Option<String>,
    /// API keys (TOML; `mrta keys new` adds one): each request's `Authorization: Bearer KEY`
    /// names its tenant, and a tenant sees only its own sessions. Re-read when it changes and
    /// on SIGHUP. Without it the server has one anonymous tenant and listens only on loopback.
    /// (MRTA_KEYS_FILE, its older name, is read too.)
    #[arg(long = "keys", env = "MRTA_KEYS")]
    keys_file: Option<PathBuf>,
    /// Serve without API keys on a non-loopback address: whoever reaches the port can read,
    /// change and delete every session.
    #[arg(long, env = "MRTA_INSECURE_NO_AUTH")]
    insecure_no_auth: bool,
    /// Who may read /metrics on a server with keys: loopback clients without a key and others
    /// with one, anyone, or only clients with a key [default: loopback].
    #[arg(long, env = "MRTA_METRICS_ACCESS", value_enum)]
    metrics_access: Option<MetricsAccess>,
    /// TLS for REST and gRPC: a PEM certificate chain (leaf first); needs --tls-key.
    #[arg(long, env = "MRTA_TLS_CERT")]
    tls_cert: Option<PathBuf>,
    /// The PEM private key of --tls-cert.
    #[arg(long, env = "MRTA_TLS_KEY")]
    tls_key: Option<PathBuf>,
    /// Seconds a shutdown (SIGTERM, Ctrl-C) waits for requests in flight; open gRPC streams end
    /// with UNAVAILABLE at once (after the event in hand) [default: 30].
    #[arg(long, env = "MRTA_SHUTDOWN_GRACE_S")]
    shutdown_grace_s: Option<u64>,
    /// Log JSON lines instead of text.
    #[arg(long, env = "MRTA_JSON_LOGS")]
    json_logs: bool,
    /// Where models run inference [default: cpu]; cuda needs a build with `--features cuda`
    /// and falls back to the CPU with a warning (the log and /metrics say which runs).
    #[arg(long, env = "MRTA_DEVICE", value_enum)]
    device: Option<DeviceArg>,
    /// Most decisions of different sessions run as one call of their model (dynamic
    /// batching, e.g. 8: worth it where a model's call costs more than its arithmetic, as on a
    /// GPU); 1 runs each alone [default: 1].
    #[arg(long, env = "MRTA_BATCH_MAX", value_parser = clap::value_parser!(u64).range(1..=MAX_BATCH as u64))]
    batch_max: Option<u64>,
    /// Longest a batch short of --batch-max waits for decisions still building their inputs,
    /// in microseconds; 0 batches only what is already waiting, and a lone decision never
    /// waits [default: 0].
    #[arg(long, env = "MRTA_BATCH_DELAY_US", value_parser = clap::value_parser!(u64).range(0..=MAX_BATCH_DELAY_US))]
    batch_delay_us: Option<u64>,
    /// Spare cores on which plan sessions' plans are improved between events (never taken
    /// from a request: the search stops at once when one needs the core); 0 turns it off
    /// [default: half the cores, at least one].
    #[arg(long, env = "MRTA_IMPROVE_CORES")]
    improve_cores: Option<usize>,
    /// The policy of a new session whose request names none, as /v1/policies names them
    /// (e2an-basic: the greedy model, whose decisions replay exactly) [default: plan, a plan
    /// searched at creation (200 ms) and improved between events].
    #[arg(long, env = "MRTA_SESSION_POLICY")]
    session_policy: Option<String>,
}

impl ServeArgs {
    fn config(&self) -> Result<ServiceConfig> {
        let mut c = ServiceConfig::load(self.config.as_deref()).map_err(bad)?;
        if let Some(v) = self.http {
            c.http = v;
        }
        if let Some(v) = self.grpc {
            c.grpc = Some(v);
        }
        if let Some(v) = self.metrics_http {
            c.metrics_http = Some(v);
        }
        if let Some(v) = &self.maps_dir {
            c.maps_dir = v.clone();
        }
        if let Some(v) = &self.models_dir {
            c.models_dir = v.clone();
        }
        if let Some(v) = self.session_ttl_s {
            c.session_ttl_s = v;
        }
        if let Some(v) = self.max_sessions {
            c.limits.sessions = v;
        }
        if let Some(v) = self.concurrency {
            c.limits.concurrency = v;
        }
        if let Some(v) = &self.store {
            c.store = v.clone();
        }
        if let Some(v) = self.cache_mb {
            c.cache_mb = v;
        }
        c.json_logs |= self.json_logs;
        if let Some(v) = self.shutdown_grace_s {
            c.shutdown_grace_s = v;
        }
        let older = || std::env::var_os("MRTA_KEYS_FILE").map(PathBuf::from);
        if let Some(v) = self.keys_file.clone().or_else(older) {
            c.keys_file = Some(v);
        }
        c.insecure_no_auth |= self.insecure_no_auth;
        if let Some(v) = self.metrics_access {
            c.metrics_access = v;
        }
        if let Some(v) = &self.tls_cert {
            c.tls_cert = Some(v.clone());
        }
        if let Some(v) = &self.tls_key {
            c.tls_key = Some(v.clone());
        }
        if let Some(d) = self.device {
            c.device = d.into();
        }
        if let Some(v) = self.batch_max {
            c.batch.max = v as usize;
        }
        if let Some(v) = self.batch_delay_us {
            c.batch.max_delay_us = v;
        }
        if let Some(v) = self.improve_cores {
            c.improve.cores = v;
        }
        if let Some(v) = &self.session_policy {
            c.session_policy = Some(v.clone());
        }
        Ok(c)
    }
}

/// Serves until Ctrl-C or SIGTERM, logging at `info` (RUST_LOG overrides it).
pub fn run(args: &ServeArgs) -> Result {
    let config = args.config()?;
    let telemetry = mrta_service::telemetry::init("info", config.json_logs, true);
    let served = serve(config);
    telemetry.shutdown();
    served
}

fn serve(config: ServiceConfig) -> Result {
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build().map_err(internal)?;
    let served = runtime.block_on(async move {
        let app = App::open(config).await.map_err(bad)?;
        let listeners = mrta_service::Listeners::bind(&app.config).await.map_err(bad)?;
        let [http, grpc, metrics] = listeners.addresses();
        tracing::info!(%http, %grpc, %metrics, "listening");
        mrta_service::serve(listeners, app, shutdown_signal()).await.map_err(internal)?;
        tracing::info!("shut down");
        Ok(())
    });
    // the drain cancelled every job: one still running past a second is not waited for
    runtime.shutdown_timeout(std::time::Duration::from_secs(1));
    served
}

async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        () = ctrl_c => {},
        () = term => {},
    }
}
