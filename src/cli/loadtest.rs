//! `mrta loadtest`: live sessions against a running server, the decision latency reported.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use clap::Args;
use mrta_tools::loadtest::{LoadReport, LoadSpec, Probe, Search, Workload};

use super::{InstanceSize, Result, bad, internal, print_json};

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
    /// Idle events per second, all sessions together (with --find-max: the first probe's).
    #[arg(long, default_value_t = 500.0)]
    rate: f64,
    /// Seconds to run [default: 30; with --find-max, 10 per probe].
    #[arg(long)]
    duration: Option<f64>,
    /// Seconds at the start whose events are not recorded (every session is created then).
    #[arg(long, default_value_t = 3.0)]
    warmup: f64,
    /// Policy the sessions use (default: the server's default).
    #[arg(long)]
    policy: Option<String>,
    /// Map to generate instances on; registered on the server under its file stem.
    #[arg(long, default_value = "maps/maze-100-c10.map")]
    map: PathBuf,
    #[command(flatten)]
    size: InstanceSize,
    /// Send events without ids (by default each carries one, as a client that retries safely
    /// does, and the server records each reply).
    #[arg(long)]
    without_event_ids: bool,
    /// The API key of a server with keys (`mrta keys new`), sent as a bearer token.
    #[arg(long, env = "MRTA_API_KEY", hide_env_values = true)]
    api_key: Option<String>,
    /// Session creations per second beside the events, over REST (each session is created,
    /// timed, and deleted at once).
    #[arg(long, default_value_t = 0.0)]
    create_rate: f64,
    /// Find the highest event rate whose p99 stays within --slo-p99-ms with no errors: probes
    /// of --duration each, doubling the rate from --rate until one fails, then bisecting.
    #[arg(long)]
    find_max: bool,
    /// The p99 latency a probe of --find-max must stay within, in ms.
    #[arg(long, default_value_t = 25.0, requires = "find_max")]
    slo_p99_ms: f64,
    /// The most probes --find-max runs.
    #[arg(long, default_value_t = 12, requires = "find_max")]
    max_probes: usize,
    /// Seconds --find-max may take in all: no probe starts that would end past it.
    #[arg(long, default_value_t = 300.0, requires = "find_max")]
    search_s: f64,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

pub fn run(a: &LoadtestArgs) -> Result {
    let duration = a.duration.unwrap_or(if a.find_max { 10.0 } else { 30.0 });
    let positive = |x: f64| x > 0.0 && x.is_finite();
    if a.sessions == 0 || !positive(a.rate) || !positive(duration) || a.size.robots == 0 || a.size.tasks == 0
    {
        return Err(bad("--sessions, --rate, --duration, --robots and --tasks must be positive"));
    }
    if !(a.warmup >= 0.0 && a.warmup < duration) {
        return Err(bad(format!(
            "--warmup {}: must be at least 0 and shorter than --duration {duration}",
            a.warmup
        )));
    }
    if !(a.create_rate >= 0.0 && a.create_rate.is_finite()) {
        return Err(bad(format!(
            "--create-rate {}: must be a number of creations per second, 0 or more",
            a.create_rate
        )));
    }
    if a.find_max && !(positive(a.slo_p99_ms) && positive(a.search_s) && a.max_probes > 0) {
        return Err(bad("--slo-p99-ms, --search-s and --max-probes must be positive"));
    }
    let text =
        std::fs::read_to_string(&a.map).map_err(|e| bad(format!("{}: cannot read: {e}", a.map.display())))?;
    let grid = mrta_core::map::parse_map(&text, &a.map, mrta_core::map::MapLimits::default()).map_err(bad)?;
    let map_id = a.map.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let spec = LoadSpec {
        http: a.http.clone(),
        sessions: a.sessions,
        rate: a.rate,
        duration: Duration::from_secs_f64(duration),
        policy: a.policy.clone(),
        map_id: map_id.clone(),
        robots: a.size.robots,
        tasks: a.size.tasks,
        seed: a.size.seed,
        warmup: Duration::from_secs_f64(a.warmup),
        event_ids: !a.without_event_ids,
        api_key: a.api_key.clone(),
        create_rate: a.create_rate,
    };
    let instances = mrta_tools::loadtest::instances(&spec, &grid, 4 * a.sessions).map_err(bad)?;
    let load = Workload {
        bodies: Arc::new(mrta_tools::loadtest::bodies(&spec, &instances).map_err(bad)?),
        grpc: a.grpc.as_ref().map(|url| {
            let requests =
                instances.iter().map(|i| mrta_service::proto::solve_request(i, a.policy.as_deref()));
            (url.clone(), Arc::new(requests.collect()))
        }),
    };
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build().map_err(internal)?;
    runtime
        .block_on(mrta_tools::loadtest::upload_map(
            &spec.http,
            spec.api_key.as_deref(),
            mrta_tools::loadtest::MapUpload { id: &map_id, text: &text },
        ))
        .map_err(bad)?;
    if a.find_max {
        return find_max(a, &runtime, &spec, &load);
    }
    let report = runtime.block_on(mrta_tools::loadtest::run(&spec, &load));
    if a.json {
        return print_json(&report);
    }
    print_report(&report);
    Ok(())
}

fn print_report(report: &LoadReport) {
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
}

/// `--find-max`: the search, a line on stderr per probe, and the capacity found.
fn find_max(a: &LoadtestArgs, runtime: &tokio::runtime::Runtime, spec: &LoadSpec, load: &Workload) -> Result {
    let search = Search {
        slo_p99_ms: a.slo_p99_ms,
        start_rate: a.rate,
        max_probes: a.max_probes,
        budget: Duration::from_secs_f64(a.search_s),
        probe: spec.duration,
    };
    let probe = |rate: f64| {
        let spec = LoadSpec { rate, ..spec.clone() };
        async move { mrta_tools::loadtest::run(&spec, load).await }
    };
    let seen = |p: &Probe| {
        let r = &p.report;
        eprintln!(
            "probe at {:.0}/s: answered {:.0}/s, p50 {:.2} ms, p99 {:.2} ms, {} errors: {}",
            p.rate,
            r.throughput_per_s,
            r.p50_ms,
            r.p99_ms,
            r.errors,
            p.why.as_deref().unwrap_or("pass")
        );
    };
    let c = runtime.block_on(mrta_tools::loadtest::find_max(search, probe, seen));
    if a.json {
        return print_json(&c);
    }
    let failed = match (c.failed_at, c.probes.iter().find(|p| Some(p.rate) == c.failed_at)) {
        (Some(rate), Some(p)) => format!("; {rate:.0}/s failed: {}", p.why.as_deref().unwrap_or("?")),
        _ => String::new(),
    };
    if c.max_rate > 0.0 {
        println!(
            "max_rate {:.0} events/s within p99 {} ms: p50 {:.2} ms, p99 {:.2} ms at it ({} probes{failed})",
            c.max_rate,
            c.slo_p99_ms,
            c.p50_ms,
            c.p99_ms,
            c.probes.len()
        );
    } else {
        println!(
            "max_rate 0: no probe met p99 {} ms with no errors ({} probes{failed})",
            c.slo_p99_ms,
            c.probes.len()
        );
    }
    Ok(())
}
