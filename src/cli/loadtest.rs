//! `mrta loadtest`: live sessions against a running server, the decision latency reported.

use std::io::IsTerminal;
use std::path::Path;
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
    /// Map to generate instances on: a bundled map's id (city-100-b12, maze-100-c10,
    /// random-100-d20, rooms-100-r8, warehouse-100-s10) or a MovingAI map file; registered on
    /// the server under its id (a file's stem), so the server plans on the same grid.
    #[arg(long, default_value = "maze-100-c10")]
    map: String,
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
    /// Play each session in scaled real time instead of at --rate: a robot reports idle when its
    /// task ends by the fleet's clock, one unit of fleet time being this many ms of wall clock
    /// from the session's creation, so the server has the time between events a fleet gives it.
    /// The report adds each session's share of tasks on time (--json: per instance, instance k
    /// being `mrta scenario gen`'s instance-k for the same map, size and seed, to compare with
    /// `mrta eval`). REST only.
    #[arg(long, value_name = "MS", conflicts_with_all = ["find_max", "grpc", "create_rate"])]
    clock_ms_per_unit: Option<f64>,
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
    /// Load tests per probe of --find-max: a rate is judged by its runs' median p99 (and fails
    /// on any error), and the spread is reported.
    #[arg(long, default_value_t = 3, requires = "find_max")]
    runs: usize,
    /// With --find-max: exit 1 unless the rate found is at least this (events/s), to gate CI.
    /// The search finding no rate at all exits 1 anyway.
    #[arg(long, requires = "find_max")]
    expect_min_rate: Option<f64>,
    /// A check the run must pass, or the command exits 1 (as k6's thresholds): METRIC<=VALUE
    /// or METRIC>=VALUE, METRIC one of p50_ms, p95_ms, p99_ms, max_ms, error_rate (errors per
    /// event sent), throughput_per_s. Repeatable, e.g. --threshold p99_ms<=25 --threshold
    /// error_rate<=0.001.
    #[arg(long, conflicts_with = "find_max", value_parser = Threshold::parse)]
    threshold: Vec<Threshold>,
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
    if a.clock_ms_per_unit.is_some_and(|ms| !positive(ms)) {
        return Err(bad("--clock-ms-per-unit must be a positive number of milliseconds"));
    }
    if a.find_max && !(positive(a.slo_p99_ms) && positive(a.search_s) && a.max_probes > 0) {
        return Err(bad("--slo-p99-ms, --search-s and --max-probes must be positive"));
    }
    let (map_id, text) = map(&a.map)?;
    let grid = mrta_core::map::parse_map(&text, Path::new(&a.map), mrta_core::map::MapLimits::default())
        .map_err(bad)?;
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
        clock_ms_per_unit: a.clock_ms_per_unit,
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
    let progress = Progress::start();
    if a.find_max {
        return find_max(a, &runtime, &spec, &load, progress);
    }
    let report = runtime.block_on(mrta_tools::loadtest::run(&spec, &load));
    progress.stop();
    let failed: Vec<String> = a.threshold.iter().filter_map(|t| t.missed(&report)).collect();
    if a.json {
        print_json(&report)?;
    } else {
        print_report(&report);
        for t in &a.threshold {
            let mark = if t.missed(&report).is_some() { "FAIL" } else { "ok" };
            println!("  threshold {}: {mark} ({})", t.text, t.value_in(&report));
        }
    }
    if failed.is_empty() {
        Ok(())
    } else {
        Err(internal(format!("thresholds missed: {}", failed.join("; "))))
    }
}

/// `--map`: a file's stem and text, or a bundled map's id and text.
fn map(given: &str) -> Result<(String, String)> {
    let path = Path::new(given);
    if path.exists() || given.contains('/') || given.ends_with(".map") {
        let text =
            std::fs::read_to_string(path).map_err(|e| bad(format!("--map {given}: cannot read: {e}")))?;
        let id = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
        return Ok((id, text));
    }
    match mrta_tools::loadtest::bundled_map(given) {
        Some(text) => Ok((given.to_string(), text.to_string())),
        None => {
            let ids: Vec<&str> = mrta_tools::loadtest::bundled_map_ids().collect();
            Err(bad(format!("--map {given}: no such file, nor a bundled map ({})", ids.join(", "))))
        }
    }
}

/// One `--threshold`: a metric of the report, a comparison and a bound.
#[derive(Clone, Debug)]
struct Threshold {
    text: String,
    metric: &'static str,
    at_most: bool,
    bound: f64,
}

impl Threshold {
    const METRICS: [&str; 6] = ["p50_ms", "p95_ms", "p99_ms", "max_ms", "error_rate", "throughput_per_s"];

    fn parse(s: &str) -> std::result::Result<Self, String> {
        let (metric, at_most, bound) = match (s.split_once("<="), s.split_once(">=")) {
            (Some((m, b)), None) => (m, true, b),
            (None, Some((m, b))) => (m, false, b),
            _ => return Err(format!("{s}: expected METRIC<=VALUE or METRIC>=VALUE")),
        };
        let metric = (Self::METRICS.iter().find(|m| **m == metric.trim())).ok_or_else(|| {
            format!("{s}: unknown metric {metric:?}, expected one of {}", Self::METRICS.join(", "))
        })?;
        let bound = (bound.trim().parse::<f64>().ok().filter(|b| b.is_finite()))
            .ok_or_else(|| format!("{s}: {bound:?} is not a number"))?;
        Ok(Self { text: s.to_string(), metric, at_most, bound })
    }

    fn value_in(&self, r: &LoadReport) -> f64 {
        match self.metric {
            "p50_ms" => r.p50_ms,
            "p95_ms" => r.p95_ms,
            "p99_ms" => r.p99_ms,
            "max_ms" => r.max_ms,
            "error_rate" => r.errors as f64 / (r.events + r.errors).max(1) as f64,
            _ => r.throughput_per_s,
        }
    }

    /// Why `r` misses it, if it does.
    fn missed(&self, r: &LoadReport) -> Option<String> {
        let v = self.value_in(r);
        let ok = if self.at_most { v <= self.bound } else { v >= self.bound };
        (!ok).then(|| format!("{} was {v:.4}", self.text))
    }
}

/// A line on stderr each second while a load test runs, on a terminal only (a log or a CI
/// job gets the summary alone).
struct Progress(Option<(Arc<std::sync::atomic::AtomicBool>, std::thread::JoinHandle<()>)>);

impl Progress {
    fn start() -> Self {
        if !std::io::stderr().is_terminal() {
            return Self(None);
        }
        let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let stopped = stop.clone();
        let line = std::thread::spawn(move || {
            let started = std::time::Instant::now();
            let mut last = (0, started);
            while !stopped.load(std::sync::atomic::Ordering::Relaxed) {
                std::thread::sleep(Duration::from_secs(1));
                let (events, errors) = mrta_tools::loadtest::PROGRESS.now();
                let per_s = (events - last.0) as f64 / last.1.elapsed().as_secs_f64();
                last = (events, std::time::Instant::now());
                eprint!(
                    "\r{:>4.0} s: {events} events answered, {per_s:.0}/s now, {errors} errors   ",
                    started.elapsed().as_secs_f64()
                );
            }
            eprint!("\r{:60}\r", "");
        });
        Self(Some((stop, line)))
    }

    fn stop(self) {
        if let Some((stop, line)) = self.0 {
            stop.store(true, std::sync::atomic::Ordering::Relaxed);
            let _ = line.join();
        }
    }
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
    // only what was measured: creations are timed with --create-rate
    if report.creations_timed > 0 {
        println!(
            "  session creation:    p50 {:.2} ms   p99 {:.2} ms   ({} timed)",
            report.create_p50_ms, report.create_p99_ms, report.creations_timed
        );
    }
    if let Some(o) = &report.on_time {
        println!("  on time: mean share {:.4} over {} sessions run to their end", o.mean, o.sessions);
    }
    for e in &report.error_samples {
        println!("  error: {e}");
    }
}

/// `--find-max`: the search, a line on stderr per probe, and the capacity found.
fn find_max(
    a: &LoadtestArgs,
    runtime: &tokio::runtime::Runtime,
    spec: &LoadSpec,
    load: &Workload,
    progress: Progress,
) -> Result {
    let search = Search {
        slo_p99_ms: a.slo_p99_ms,
        start_rate: a.rate,
        max_probes: a.max_probes,
        runs: a.runs,
        budget: Duration::from_secs_f64(a.search_s),
        probe: spec.duration,
    };
    let probe = |rate: f64| {
        let spec = LoadSpec { rate, ..spec.clone() };
        async move { mrta_tools::loadtest::run(&spec, load).await }
    };
    // a probe's line replaces the progress line on a terminal
    let clear = if std::io::stderr().is_terminal() { "\r\x1b[K" } else { "" };
    let seen = |p: &Probe| {
        let r = &p.report;
        eprintln!(
            "{clear}probe at {:.0}/s, {} run(s): answered {:.0}/s, p50 {:.2} ms, p99 {:.2} ms (runs {:.2}-{:.2}), {} errors: {}",
            p.rate,
            p.runs.len(),
            r.throughput_per_s,
            r.p50_ms,
            r.p99_ms,
            p.p99_spread_ms[0],
            p.p99_spread_ms[1],
            r.errors,
            p.why.as_deref().unwrap_or("pass")
        );
    };
    let c = runtime.block_on(mrta_tools::loadtest::find_max(search, probe, seen));
    progress.stop();
    // the gate: a search that found nothing, or less than the rate expected, fails the command
    let gate = if c.max_rate == 0.0 {
        Some(format!("no rate met p99 {} ms with no errors", c.slo_p99_ms))
    } else {
        a.expect_min_rate
            .filter(|&min| c.max_rate < min)
            .map(|min| format!("max_rate {:.0}/s is under --expect-min-rate {min}", c.max_rate))
    };
    if a.json {
        print_json(&c)?;
        return gate.map_or(Ok(()), |g| Err(internal(g)));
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
    gate.map_or(Ok(()), |g| Err(internal(g)))
}
