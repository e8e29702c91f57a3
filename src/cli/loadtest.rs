//! `mrta loadtest`: live sessions against a running server, the decision latency reported.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use clap::Args;
use mrta::loadtest::LoadSpec;

use super::{Failure, Result, bad, internal, print_json};

/// Drive live sessions against a running server and report the decision latency.
#[derive(Args)]
pub struct LoadtestArgs {
    /// Base URL of the server's REST API (also used to register the map).
    #[arg(long, default_value = "http://127.0.0.1:8080")]
    http: String,
    /// Drive the sessions over gRPC at this URL (e.g. http://127.0.0.1:50051) instead of REST.
    #[arg(long)]
    grpc: Option<String>,
    /// Concurrent live sessions.
    #[arg(long, default_value_t = 50)]
    sessions: usize,
    /// Idle events per second, all sessions together.
    #[arg(long, default_value_t = 500.0)]
    rate: f64,
    /// Seconds to run.
    #[arg(long, default_value_t = 30.0)]
    duration: f64,
    /// Seconds at the start whose events are not recorded (every session is created then).
    #[arg(long, default_value_t = 3.0)]
    warmup: f64,
    /// Policy the sessions use (default: the server's default).
    #[arg(long)]
    policy: Option<String>,
    /// Map to generate instances on; registered on the server under its file stem.
    #[arg(long, default_value = "maps/maze-100-c10.map")]
    map: PathBuf,
    #[arg(long, default_value_t = 7)]
    robots: usize,
    #[arg(long, default_value_t = 100)]
    tasks: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Send events without ids (by default each carries one, as a client that retries safely
    /// does, and the server records each reply).
    #[arg(long)]
    without_event_ids: bool,
    /// The API key of a server with keys (`mrta keys new`), sent as a bearer token.
    #[arg(long, env = "MRTA_API_KEY", hide_env_values = true)]
    api_key: Option<String>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

pub fn run(a: &LoadtestArgs) -> Result {
    if a.sessions == 0 || a.rate <= 0.0 || a.duration <= 0.0 || a.robots == 0 || a.tasks == 0 {
        return Err(bad("--sessions, --rate, --duration, --robots and --tasks must be positive"));
    }
    let text =
        std::fs::read_to_string(&a.map).map_err(|e| bad(format!("{}: cannot read: {e}", a.map.display())))?;
    let grid = mrta::map::parse_map(&text, &a.map, mrta::map::MapLimits::default()).map_err(bad)?;
    let map_id = a.map.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let spec = LoadSpec {
        http: a.http.clone(),
        sessions: a.sessions,
        rate: a.rate,
        duration: Duration::from_secs_f64(a.duration),
        policy: a.policy.clone(),
        map_id: map_id.clone(),
        robots: a.robots,
        tasks: a.tasks,
        seed: a.seed,
        warmup: Duration::from_secs_f64(a.warmup.clamp(0.0, a.duration)),
        event_ids: !a.without_event_ids,
        api_key: a.api_key.clone(),
    };
    let instances = mrta::loadtest::instances(&spec, &grid, 4 * a.sessions).map_err(bad)?;
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build().map_err(internal)?;
    let report = runtime.block_on(async {
        mrta::loadtest::upload_map(&spec.http, spec.api_key.as_deref(), (&map_id, &text))
            .await
            .map_err(bad)?;
        Ok::<_, Failure>(match &a.grpc {
            Some(url) => {
                let requests =
                    instances.iter().map(|i| mrta::proto::solve_request(i, a.policy.as_deref())).collect();
                mrta::loadtest::run_grpc(&spec, url, Arc::new(requests)).await
            }
            None => {
                let bodies = mrta::loadtest::bodies(&spec, &instances).map_err(bad)?;
                mrta::loadtest::run_http(&spec, Arc::new(bodies)).await
            }
        })
    })?;
    if a.json {
        return print_json(&report);
    }
    println!(
        "{} sessions over {} ({}), {:.1} s ({:.0} s warm-up): {} idle events ({:.0}/s), {} sessions started, {} errors",
        report.sessions,
        report.transport,
        report.policy,
        report.duration_s,
        report.warmup_s,
        report.events,
        report.throughput_per_s,
        report.sessions_created,
        report.errors
    );
    println!(
        "  decision round trip: p50 {:.2} ms   p95 {:.2} ms   p99 {:.2} ms   max {:.2} ms",
        report.p50_ms, report.p95_ms, report.p99_ms, report.max_ms
    );
    println!(
        "  session creation:    p50 {:.2} ms   p99 {:.2} ms",
        report.create_p50_ms, report.create_p99_ms
    );
    for e in &report.error_samples {
        println!("  error: {e}");
    }
    Ok(())
}
