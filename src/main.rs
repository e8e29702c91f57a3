//! The `mrta` command line: maps, scenarios, solving and evaluating policies.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::time::Instant;

use clap::{Args, Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use mrta::bench::{bench_decisions, compare_with_torch};
use mrta::eval::{Summary, instance_files};
use mrta::loadtest::LoadSpec;
use mrta::map::npy::write_npy;
use mrta::map::{
    Components, Connectivity, DistanceCache, MapKind, RoutingMap, all_pairs, generate, parse_size, read_map,
    write_map,
};
use mrta::policy::{DEFAULT_MODEL, Device, E2anPolicy, Policy, PolicyName};
use mrta::problem::{Instance, Preset, generate_instance, instance_seed, load_instance};
use mrta::service::{App, ServiceConfig};
use mrta::sim::{Schedule, run_episode, schedule_from_plans};

#[derive(Parser)]
#[command(
    name = "mrta",
    version,
    about = "Multi-robot task allocation with deadlines on grid maps",
    after_help = "Example:\n  mrta scenario gen --preset basic --map maps/maze-100-c10.map --count 10 --out set\n  mrta eval --policy edf set\n  mrta solve --policy bigmrta set/instance-0000.json\n\nExit codes: 0 success, 2 bad input (one line on stderr), 1 internal error."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Inspect, generate and resample MovingAI grid maps.
    Maps {
        #[command(subcommand)]
        command: MapsCommand,
    },
    /// Generate instance sets from the paper's presets.
    Scenario {
        #[command(subcommand)]
        command: ScenarioCommand,
    },
    /// Run one policy on one instance and print the schedule JSON.
    Solve {
        /// Policy to run.
        #[arg(long, value_enum)]
        policy: PolicyName,
        /// Instance JSON file.
        instance: PathBuf,
        /// Seed for policies that sample (random).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[command(flatten)]
        model: ModelArgs,
    },
    /// Run the allocation service: REST on --http and gRPC on --grpc, with the maps and models folders.
    Serve(ServeArgs),
    /// Drive live sessions against a running server and report the decision latency.
    Loadtest(LoadtestArgs),
    /// Benchmarks.
    Bench {
        #[command(subcommand)]
        command: BenchCommand,
    },
    /// Run one policy over every *.json instance in a folder and print a summary JSON.
    Eval {
        /// Policy to run.
        #[arg(long, value_enum)]
        policy: PolicyName,
        /// Folder of instance JSON files (as written by `mrta scenario gen`).
        dir: PathBuf,
        /// Also write one CSV row per instance to this file.
        #[arg(long)]
        csv: Option<PathBuf>,
        /// Seed for policies that sample; instance i uses a seed derived from it and i.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Also write every schedule to this file, one JSON object per line, in file order.
        #[arg(long)]
        schedules: Option<PathBuf>,
        /// Memory bound of the distance-field cache shared by all instances, in MiB.
        #[arg(long, default_value_t = 256)]
        cache_mb: u64,
        #[command(flatten)]
        model: ModelArgs,
    },
    /// Score a reference solver's plans (per-robot task sequences, one JSON line per instance)
    /// on an instance folder by the simulator's rules; prints the same summary as `eval`.
    Replay {
        /// Folder of instance JSON files the plans were made for.
        dir: PathBuf,
        /// JSON lines: {"instance": "instance-0000.json", "plans": {"r0": ["t3", ...], ...}}.
        plans: PathBuf,
        /// Name of the method in the summary.
        #[arg(long, default_value = "plan")]
        label: String,
        /// Also write one CSV row per instance to this file.
        #[arg(long)]
        csv: Option<PathBuf>,
        /// Also write every schedule to this file, one JSON object per line, in file order.
        #[arg(long)]
        schedules: Option<PathBuf>,
    },
}

/// How `--policy e2an` finds and runs its model.
#[derive(Args)]
struct ModelArgs {
    /// ONNX model for `--policy e2an` (its card, NAME.json, must sit beside it).
    #[arg(long, default_value = DEFAULT_MODEL)]
    model: PathBuf,
    /// Where `e2an` runs inference.
    #[arg(long, value_enum, default_value_t = Device::Cpu)]
    device: Device,
    /// With `--device cuda`: fail instead of falling back to the CPU.
    #[arg(long)]
    strict: bool,
}

impl ModelArgs {
    /// The policy `name`: heuristics fresh with `seed`, e2an loaded from the model.
    fn policy(&self, name: PolicyName, seed: u64) -> Result<Box<dyn Policy>, Failure> {
        match name {
            PolicyName::E2an => {
                Ok(Box::new(E2anPolicy::load(&self.model, self.device, self.strict).map_err(bad)?))
            }
            other => other.build(seed).map_err(bad),
        }
    }
}

/// `mrta serve`: flags and `MRTA_*` variables override the `--config` file, which overrides
/// the defaults.
#[derive(Args)]
struct ServeArgs {
    /// REST listen address [default: 127.0.0.1:8080].
    #[arg(long, env = "MRTA_HTTP")]
    http: Option<std::net::SocketAddr>,
    /// gRPC listen address [default: 127.0.0.1:50051].
    #[arg(long, env = "MRTA_GRPC")]
    grpc: Option<std::net::SocketAddr>,
    /// Maps registered at start: every *.map, id = file stem [default: maps].
    #[arg(long, env = "MRTA_MAPS_DIR")]
    maps_dir: Option<PathBuf>,
    /// Models offered as policies: every NAME.onnx with its card NAME.json [default: models].
    #[arg(long, env = "MRTA_MODELS_DIR")]
    models_dir: Option<PathBuf>,
    /// TOML file with any of: http, maps_dir, models_dir, session_ttl_s, cache_mb, json_logs,
    /// [limits] body_bytes, map_side, robots, tasks, sessions, concurrency, request_timeout_ms.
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
    /// Log JSON lines instead of text.
    #[arg(long, env = "MRTA_JSON_LOGS")]
    json_logs: bool,
    /// Where models run inference [default: cpu]; cuda needs a build with `--features cuda`
    /// and falls back to the CPU with a warning (the log and /metrics say which runs).
    #[arg(long, env = "MRTA_DEVICE", value_enum)]
    device: Option<Device>,
}

impl ServeArgs {
    fn config(&self) -> Result<ServiceConfig, Failure> {
        let mut c = ServiceConfig::load(self.config.as_deref()).map_err(bad)?;
        if let Some(v) = self.http {
            c.http = v;
        }
        if let Some(v) = self.grpc {
            c.grpc = Some(v);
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
        if let Some(v) = self.cache_mb {
            c.cache_mb = v;
        }
        c.json_logs |= self.json_logs;
        if let Some(d) = self.device {
            c.device = match d {
                Device::Cpu => "cpu".into(),
                Device::Cuda => "cuda".into(),
            };
        }
        Ok(c)
    }
}

/// `mrta loadtest`: N concurrent `basic` sessions, each reporting its robots idle in turn.
#[derive(Args)]
struct LoadtestArgs {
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
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Per-decision latency (features + model run + mask, one thread) over whole `basic`
    /// episodes, and the process's peak memory.
    Decision {
        #[arg(long, default_value_t = 7)]
        robots: usize,
        #[arg(long, default_value_t = 100)]
        tasks: usize,
        /// Map to place robots and tasks on (fitted to 100x100).
        #[arg(long, default_value = "maps/maze-100-c10.map")]
        map: PathBuf,
        /// Policy to time.
        #[arg(long, value_enum, default_value_t = PolicyName::E2an)]
        policy: PolicyName,
        /// Episodes (instances of the same size, seeds 0, 1, ...).
        #[arg(long, default_value_t = 3)]
        episodes: usize,
        /// Print one JSON object instead of text.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        model: ModelArgs,
    },
}

#[derive(Subcommand)]
enum MapsCommand {
    /// Print a map's size, free cells and connected components.
    Show {
        /// MovingAI .map file.
        path: PathBuf,
    },
    /// Generate a map with a seeded generator and write it as a MovingAI file.
    Gen {
        #[command(subcommand)]
        kind: GenKind,
    },
    /// Export the all-pairs distance table over the free cells of a map's largest component,
    /// for the Python trainer: DIR/map.map, DIR/cells.npy (int32 [N, 2], x and y) and
    /// DIR/distances.npy (float32 [N, N], grid cells, inf = unreachable).
    Distances {
        /// MovingAI .map file.
        path: PathBuf,
        /// Resample the map to WIDTHxHEIGHT first (the paper uses 100x100).
        #[arg(long, value_parser = parse_size)]
        fit: Option<(u32, u32)>,
        /// 8 (octile, default) or 4.
        #[arg(long, default_value_t = 8, value_parser = parse_connectivity)]
        connectivity: u8,
        /// Worker threads.
        #[arg(long, default_value_t = 2)]
        threads: usize,
        /// Output folder (created if missing).
        #[arg(long, short)]
        out: PathBuf,
    },
    /// Resample a map to a new size by nearest neighbour.
    Fit {
        /// MovingAI .map file.
        path: PathBuf,
        /// Target size, WIDTHxHEIGHT.
        #[arg(long, value_parser = parse_size, default_value = "100x100")]
        fit: (u32, u32),
        /// Output .map file.
        #[arg(long, short)]
        out: PathBuf,
    },
}

#[derive(Args)]
struct GenCommon {
    /// Map size, WIDTHxHEIGHT.
    #[arg(long, value_parser = parse_size, default_value = "100x100")]
    size: (u32, u32),
    /// Random seed: the same seed gives the same map.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Output .map file.
    #[arg(long, short)]
    out: PathBuf,
}

#[derive(Subcommand)]
enum GenKind {
    /// A perfect maze with one-cell walls.
    Maze {
        /// Corridor width in cells.
        #[arg(long, default_value_t = 10)]
        corridor: u32,
        #[command(flatten)]
        common: GenCommon,
    },
    /// A grid of rooms joined by doors.
    Rooms {
        /// Room side in cells.
        #[arg(long, default_value_t = 8)]
        room: u32,
        /// Door width in cells.
        #[arg(long, default_value_t = 2)]
        door: u32,
        /// Probability of a door in each wall beyond those that connect every room.
        #[arg(long, default_value_t = 0.4)]
        extra_doors: f64,
        #[command(flatten)]
        common: GenCommon,
    },
    /// Random obstacles.
    Random {
        /// Fraction of blocked cells.
        #[arg(long, default_value_t = 0.2)]
        density: f64,
        #[command(flatten)]
        common: GenCommon,
    },
    /// City blocks between streets.
    City {
        /// Typical block side in cells.
        #[arg(long, default_value_t = 12)]
        block: u32,
        /// Street width in cells.
        #[arg(long, default_value_t = 3)]
        street: u32,
        #[command(flatten)]
        common: GenCommon,
    },
    /// Warehouse shelves with aisles.
    Warehouse {
        /// Shelf run length in cells.
        #[arg(long, default_value_t = 10)]
        shelf: u32,
        /// Aisle width in cells.
        #[arg(long, default_value_t = 2)]
        aisle: u32,
        #[command(flatten)]
        common: GenCommon,
    },
}

#[derive(Subcommand)]
enum ScenarioCommand {
    /// Write DIR/map.map (the fitted map) and DIR/instance-0000.json ...
    Gen {
        /// Scenario preset.
        #[arg(long, value_enum)]
        preset: Preset,
        /// MovingAI .map file to place robots and tasks on.
        #[arg(long)]
        map: PathBuf,
        /// Resample the map to WIDTHxHEIGHT first (the paper uses 100x100).
        #[arg(long, value_parser = parse_size)]
        fit: Option<(u32, u32)>,
        /// Robots per instance (default: the preset's, 7 basic / 15 payload).
        #[arg(long)]
        robots: Option<usize>,
        /// Tasks per instance (default: the preset's, 100).
        #[arg(long)]
        tasks: Option<usize>,
        /// Number of instances.
        #[arg(long, default_value_t = 100)]
        count: usize,
        /// Seed of the set; instance i gets a seed derived from it and i.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Output folder (created if missing).
        #[arg(long, short)]
        out: PathBuf,
        /// Fill the "distances" matrices in every instance.
        #[arg(long)]
        with_distances: bool,
    },
}

/// A failed command: bad input exits with 2, anything else with 1.
enum Failure {
    BadInput(String),
    Internal(String),
}

fn bad(e: impl std::fmt::Display) -> Failure {
    Failure::BadInput(e.to_string())
}

fn internal(e: impl std::fmt::Display) -> Failure {
    Failure::Internal(e.to_string())
}

/// Logs go to stderr; RUST_LOG sets the level (default: warnings, info for the service).
fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Serve(args) => args.config().and_then(|c| {
            let telemetry = mrta::telemetry::init("info", c.json_logs, true);
            let served = serve(c);
            telemetry.shutdown();
            served
        }),
        command => {
            mrta::telemetry::init("warn", false, false);
            run(command)
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(Failure::BadInput(msg)) => {
            eprintln!("error: {msg}");
            ExitCode::from(2)
        }
        Err(Failure::Internal(msg)) => {
            eprintln!("internal error: {msg}");
            ExitCode::from(1)
        }
    }
}

/// `mrta serve`: until Ctrl-C or SIGTERM, then drains the requests in flight.
fn serve(config: ServiceConfig) -> Result<(), Failure> {
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build().map_err(internal)?;
    runtime.block_on(async move {
        let (addr, grpc_addr) = (config.http, config.grpc);
        let app = App::new(config).map_err(bad)?;
        let listener = tokio::net::TcpListener::bind(addr)
            .await
            .map_err(|e| bad(format!("--http {addr}: cannot listen: {e}")))?;
        let grpc = match grpc_addr {
            Some(g) => Some(
                tokio::net::TcpListener::bind(g)
                    .await
                    .map_err(|e| bad(format!("--grpc {g}: cannot listen: {e}")))?,
            ),
            None => None,
        };
        tracing::info!(http = %addr, grpc = ?grpc_addr, "listening");
        mrta::service::serve(listener, grpc, app, shutdown_signal()).await.map_err(internal)?;
        tracing::info!("shut down");
        Ok(())
    })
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

fn run(command: Command) -> Result<(), Failure> {
    match command {
        Command::Maps { command } => maps(command),
        Command::Scenario {
            command:
                ScenarioCommand::Gen { preset, map, fit, robots, tasks, count, seed, out, with_distances },
        } => scenario_gen(preset, &map, fit, robots, tasks, count, seed, &out, with_distances),
        Command::Solve { policy, instance, seed, model } => solve(policy, &instance, seed, &model),
        Command::Bench {
            command: BenchCommand::Decision { robots, tasks, map, policy, episodes, json, model },
        } => bench_decision(robots, tasks, &map, policy, episodes, json, &model),
        Command::Eval { policy, dir, csv, seed, schedules, cache_mb, model } => {
            eval(policy, &dir, csv.as_deref(), seed, schedules.as_deref(), cache_mb, &model)
        }
        Command::Replay { dir, plans, label, csv, schedules } => replay(
            &dir,
            &plans,
            &label,
            &SetOutputs { csv: csv.as_deref(), schedules: schedules.as_deref(), cache_mb: 256 },
        ),
        Command::Serve(args) => args.config().and_then(serve),
        Command::Loadtest(args) => loadtest(&args),
    }
}

fn loadtest(a: &LoadtestArgs) -> Result<(), Failure> {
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
        duration: std::time::Duration::from_secs_f64(a.duration),
        policy: a.policy.clone(),
        map_id: map_id.clone(),
        robots: a.robots,
        tasks: a.tasks,
        seed: a.seed,
        warmup: std::time::Duration::from_secs_f64(a.warmup.clamp(0.0, a.duration)),
    };
    let instances = mrta::loadtest::instances(&spec, &grid, 4 * a.sessions).map_err(bad)?;
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build().map_err(internal)?;
    let report = runtime.block_on(async {
        mrta::loadtest::upload_map(&spec.http, &map_id, &text).await.map_err(bad)?;
        Ok::<_, Failure>(match &a.grpc {
            Some(url) => {
                let requests =
                    instances.iter().map(|i| mrta::service::grpc::request(i, a.policy.as_deref())).collect();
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

fn print_json(value: &impl serde::Serialize) -> Result<(), Failure> {
    let mut out = std::io::stdout().lock();
    serde_json::to_writer_pretty(&mut out, value).map_err(internal)?;
    writeln!(out).map_err(internal)
}

fn maps(command: MapsCommand) -> Result<(), Failure> {
    match command {
        MapsCommand::Show { path } => {
            let grid = read_map(&path).map_err(bad)?;
            let comps = Components::of(&grid);
            let largest = comps.largest().map_or(0, |id| comps.sizes()[id as usize]);
            println!("{}", path.display());
            println!("  size        {} x {} ({} cells)", grid.width(), grid.height(), grid.len());
            println!(
                "  free cells  {} ({:.1}%)",
                grid.free_count(),
                100.0 * grid.free_count() as f64 / grid.len() as f64
            );
            println!("  components  {} (largest: {} cells)", comps.count(), largest);
            Ok(())
        }
        MapsCommand::Distances { path, fit, connectivity, threads, out } => {
            let mut grid = read_map(&path).map_err(bad)?;
            if let Some((w, h)) = fit {
                grid = grid.fit(w, h);
            }
            std::fs::create_dir_all(&out)
                .map_err(|e| bad(format!("{}: cannot create: {e}", out.display())))?;
            write_map(&out.join("map.map"), &grid).map_err(bad)?;
            let cells = Components::of(&grid).largest_cells(&grid);
            let conn = Connectivity::try_from(connectivity).map_err(bad)?;
            let map = RoutingMap::new(path.to_string_lossy(), Arc::new(grid), conn);
            let bar = progress(cells.len() as u64, "fields");
            let table = all_pairs(&map, &cells, threads, &|| bar.inc(1));
            bar.finish_and_clear();
            let n = cells.len();
            let xy: Vec<i32> = cells.iter().flat_map(|c| [c.x as i32, c.y as i32]).collect();
            write_file(&out.join("cells.npy"), |w| write_npy(w, &[n, 2], &xy))?;
            write_file(&out.join("distances.npy"), |w| write_npy(w, &[n, n], &table))?;
            eprintln!("wrote {n} cells and a {n}x{n} distance table to {}", out.display());
            Ok(())
        }
        MapsCommand::Fit { path, fit: (w, h), out } => {
            let grid = read_map(&path).map_err(bad)?.fit(w, h);
            write_map(&out, &grid).map_err(bad)?;
            eprintln!("wrote {} ({w}x{h}, {} free cells)", out.display(), grid.free_count());
            Ok(())
        }
        MapsCommand::Gen { kind } => {
            let (kind, common) = match kind {
                GenKind::Maze { corridor, common } => (MapKind::Maze { corridor }, common),
                GenKind::Rooms { room, door, extra_doors, common } => {
                    (MapKind::Rooms { room, door, extra_doors }, common)
                }
                GenKind::Random { density, common } => (MapKind::Random { density }, common),
                GenKind::City { block, street, common } => (MapKind::City { block, street }, common),
                GenKind::Warehouse { shelf, aisle, common } => (MapKind::Warehouse { shelf, aisle }, common),
            };
            let (w, h) = common.size;
            kind.validate(w, h).map_err(bad)?;
            let grid = generate(&kind, w, h, common.seed);
            write_map(&common.out, &grid).map_err(bad)?;
            eprintln!(
                "wrote {} ({} {w}x{h}, seed {}, {} free cells)",
                common.out.display(),
                kind.name(),
                common.seed,
                grid.free_count()
            );
            Ok(())
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn scenario_gen(
    preset: Preset,
    map: &Path,
    fit: Option<(u32, u32)>,
    robots: Option<usize>,
    tasks: Option<usize>,
    count: usize,
    seed: u64,
    out: &Path,
    with_distances: bool,
) -> Result<(), Failure> {
    let mut grid = read_map(map).map_err(bad)?;
    if let Some((w, h)) = fit {
        grid = grid.fit(w, h);
    }
    let mut params = preset.params();
    params.robots = robots.unwrap_or(params.robots);
    params.tasks = tasks.unwrap_or(params.tasks);
    if params.robots == 0 || params.tasks == 0 {
        return Err(bad("--robots and --tasks must be at least 1"));
    }
    std::fs::create_dir_all(out).map_err(|e| bad(format!("{}: cannot create: {e}", out.display())))?;
    let map_file = out.join("map.map");
    write_map(&map_file, &grid).map_err(bad)?;
    let routing = RoutingMap::new(map_file.to_string_lossy(), Arc::new(grid), Connectivity::Eight);
    let cache = DistanceCache::default();
    let bar = progress(count as u64, "instances");
    for i in 0..count {
        let spec =
            generate_instance(preset, &params, routing.grid(), "map.map", instance_seed(seed, i as u64))
                .map_err(bad)?;
        let spec = if with_distances {
            Instance::new(spec, &routing, &cache).map_err(internal)?.to_spec(true)
        } else {
            spec
        };
        let file = out.join(format!("instance-{i:04}.json"));
        let json = serde_json::to_string(&spec).map_err(internal)?;
        std::fs::write(&file, json + "\n")
            .map_err(|e| bad(format!("{}: cannot write: {e}", file.display())))?;
        bar.inc(1);
    }
    bar.finish_and_clear();
    eprintln!(
        "wrote {count} {} instances ({} robots, {} tasks) and map.map to {}",
        format!("{preset:?}").to_lowercase(),
        params.robots,
        params.tasks,
        out.display()
    );
    Ok(())
}

fn parse_connectivity(s: &str) -> Result<u8, String> {
    let v: u8 = s.parse().map_err(|_| format!("connectivity must be 4 or 8, got {s:?}"))?;
    Connectivity::try_from(v).map(|_| v)
}

type FileWriter = std::io::BufWriter<std::fs::File>;

/// Creates a file behind a buffer; the error names the file.
fn create_file(path: &Path) -> Result<FileWriter, Failure> {
    let file =
        std::fs::File::create(path).map_err(|e| bad(format!("{}: cannot create: {e}", path.display())))?;
    Ok(std::io::BufWriter::new(file))
}

/// Writes a whole file through a buffer; errors name the file.
fn write_file(path: &Path, f: impl FnOnce(&mut FileWriter) -> std::io::Result<()>) -> Result<(), Failure> {
    let mut w = create_file(path)?;
    f(&mut w).and_then(|()| w.flush()).map_err(|e| bad(format!("{}: cannot write: {e}", path.display())))
}

fn progress(len: u64, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(len);
    let style = ProgressStyle::with_template(&format!("{{bar:40}} {{pos}}/{{len}} {what} ({{eta}} left)"));
    if let Ok(style) = style {
        bar.set_style(style);
    }
    bar
}

#[allow(clippy::too_many_arguments)]
fn bench_decision(
    robots: usize,
    tasks: usize,
    map: &Path,
    policy: PolicyName,
    episodes: usize,
    json: bool,
    model: &ModelArgs,
) -> Result<(), Failure> {
    if robots == 0 || tasks == 0 || episodes == 0 {
        return Err(bad("--robots, --tasks and --episodes must be at least 1"));
    }
    let grid = read_map(map).map_err(bad)?.fit(100, 100);
    let routing = RoutingMap::new(map.to_string_lossy(), Arc::new(grid), Connectivity::Eight);
    // Each task's field is read once, while its instance is built: a small cache keeps the
    // process's peak memory about inference, not about fields nobody reads again.
    let cache = DistanceCache::new(16 << 20);
    let mut params = Preset::Basic.params();
    (params.robots, params.tasks) = (robots, tasks);
    let instances = (0..episodes as u64)
        .map(|seed| {
            let spec =
                generate_instance(Preset::Basic, &params, routing.grid(), "map.map", seed).map_err(bad)?;
            Instance::new(spec, &routing, &cache).map_err(internal)
        })
        .collect::<Result<Vec<_>, _>>()?;
    let mut p = model.policy(policy, 0)?;
    let mut b = bench_decisions(p.as_mut(), &instances).map_err(internal)?;
    if policy == PolicyName::E2an {
        compare_with_torch(&mut b, &model.model, &instances, routing.grid());
    }
    if json {
        return print_json(&b);
    }
    println!(
        "{} on {} robots / {} tasks, {} decisions over {} episodes (one thread):",
        b.policy, b.robots, b.tasks, b.decisions, b.episodes
    );
    println!(
        "  p50 {:.3} ms   p99 {:.3} ms   mean {:.3} ms   max {:.3} ms",
        b.p50_ms, b.p99_ms, b.mean_ms, b.max_ms
    );
    if let Some(rss) = b.peak_rss_mb {
        println!("  peak resident memory of the process: {rss:.0} MB");
    }
    match (b.torch_p50_ms, b.torch_ratio, &b.torch_skipped) {
        (Some(t), Some(ratio), _) => {
            println!("  PyTorch eager on the same states: p50 {t:.3} ms ({ratio:.1}x the ONNX policy)")
        }
        (_, _, Some(why)) => println!("  PyTorch comparison skipped: {why}"),
        _ => {}
    }
    Ok(())
}

fn solve(policy: PolicyName, path: &Path, seed: u64, model: &ModelArgs) -> Result<(), Failure> {
    let cache = DistanceCache::default();
    let instance = load_instance(path, &cache).map_err(bad)?;
    for w in instance.warnings() {
        eprintln!("warning: {w}");
    }
    let schedule = run_episode(&instance, model.policy(policy, seed)?.as_mut()).map_err(internal)?;
    schedule.validate(&instance).map_err(|e| internal(format!("schedule failed validation: {e}")))?;
    print_json(&schedule)
}

#[derive(serde::Serialize)]
struct EvalSummary {
    policy: String,
    dir: String,
    instances: usize,
    success_rate: Summary,
    reward: Summary,
    decisions_per_second: f64,
}

fn eval(
    policy: PolicyName,
    dir: &Path,
    csv: Option<&Path>,
    seed: u64,
    schedules: Option<&Path>,
    cache_mb: u64,
    model: &ModelArgs,
) -> Result<(), Failure> {
    // A learned policy is deterministic and costly to load: one for every instance.
    let mut shared = if policy == PolicyName::E2an { Some(model.policy(policy, seed)?) } else { None };
    let out = SetOutputs { csv, schedules, cache_mb };
    evaluate_set(dir, &policy.to_string(), &out, |i, _, instance| {
        let mut fresh;
        let current: &mut dyn Policy = match shared.as_mut() {
            Some(p) => p.as_mut(),
            None => {
                fresh = model.policy(policy, instance_seed(seed, i as u64))?;
                fresh.as_mut()
            }
        };
        run_episode(instance, current).map_err(internal)
    })
}

/// `mrta replay`: the plans of a reference solver, one JSON line per instance in file order
/// (`{"instance": NAME, "plans": {ROBOT: [TASK, ...]}}`), scored by the simulator's rules.
fn replay(dir: &Path, plans: &Path, label: &str, out: &SetOutputs) -> Result<(), Failure> {
    let text =
        std::fs::read_to_string(plans).map_err(|e| bad(format!("{}: cannot read: {e}", plans.display())))?;
    #[derive(serde::Deserialize)]
    struct Line {
        instance: String,
        plans: mrta::sim::Plans,
    }
    let lines: Vec<Line> = (text.lines().enumerate())
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(n, l)| serde_json::from_str(l).map_err(|e| bad(format!("{}:{}: {e}", plans.display(), n + 1))))
        .collect::<Result<_, _>>()?;
    let by_name: std::collections::HashMap<&str, &mrta::sim::Plans> =
        lines.iter().map(|l| (l.instance.as_str(), &l.plans)).collect();
    evaluate_set(dir, label, out, |_, file, instance| {
        let name = file.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let plan = by_name
            .get(name.as_str())
            .ok_or_else(|| bad(format!("{}: no plan for {name}", plans.display())))?;
        schedule_from_plans(instance, plan, label)
            .map_err(|e| bad(format!("{}: {name}: {e}", plans.display())))
    })
}

/// Where `evaluate_set` also writes.
struct SetOutputs<'a> {
    csv: Option<&'a Path>,
    schedules: Option<&'a Path>,
    cache_mb: u64,
}

/// Runs `solve` on every instance of `dir`, validates each schedule, and prints the summary.
fn evaluate_set(
    dir: &Path,
    label: &str,
    out: &SetOutputs,
    mut solve: impl FnMut(usize, &Path, &mrta::problem::Instance) -> Result<Schedule, Failure>,
) -> Result<(), Failure> {
    let files =
        instance_files(dir).map_err(|e| bad(format!("{}: cannot read folder: {e}", dir.display())))?;
    if files.is_empty() {
        return Err(bad(format!("{}: no instance .json files", dir.display())));
    }
    let mut csv_out = out.csv.map(create_file).transpose()?;
    if let Some(f) = csv_out.as_mut() {
        writeln!(f, "instance,tasks,success,success_rate,reward,unassigned,ms").map_err(internal)?;
    }
    let mut schedules_out = out.schedules.map(create_file).transpose()?;
    let cache = DistanceCache::new(out.cache_mb << 20);
    let bar = progress(files.len() as u64, "instances");
    let (mut rates, mut rewards) = (Vec::new(), Vec::new());
    let (mut decisions, mut solve_time) = (0usize, 0.0f64);
    for (i, file) in files.iter().enumerate() {
        let instance = load_instance(file, &cache).map_err(bad)?;
        let start = Instant::now();
        let schedule = solve(i, file, &instance)?;
        let secs = start.elapsed().as_secs_f64();
        schedule
            .validate(&instance)
            .map_err(|e| internal(format!("{}: schedule failed validation: {e}", file.display())))?;
        decisions += schedule.robots.iter().map(|r| r.visits.len()).sum::<usize>();
        solve_time += secs;
        if let Some(f) = csv_out.as_mut() {
            let name = file.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            writeln!(
                f,
                "{name},{},{},{},{},{},{:.3}",
                schedule.tasks,
                schedule.success,
                schedule.success_rate,
                schedule.reward,
                schedule.unassigned.len(),
                secs * 1e3
            )
            .map_err(internal)?;
        }
        if let Some(w) = schedules_out.as_mut() {
            serde_json::to_writer(&mut *w, &schedule).map_err(internal)?;
            writeln!(w).map_err(internal)?;
        }
        rates.push(schedule.success_rate);
        rewards.push(schedule.reward);
        bar.inc(1);
    }
    bar.finish_and_clear();
    for w in csv_out.iter_mut().chain(schedules_out.iter_mut()) {
        w.flush().map_err(internal)?;
    }
    // Both are Some: there is at least one instance.
    let s = Summary::of(&rates).ok_or_else(|| internal("no rates"))?;
    eprintln!(
        "{label}: success rate median {:.3} (IQR {:.3}-{:.3}), mean {:.4}, min {:.3} over {} instances",
        s.median,
        s.q1,
        s.q3,
        s.mean,
        s.min,
        files.len()
    );
    let summary = EvalSummary {
        policy: label.to_string(),
        dir: dir.display().to_string(),
        instances: files.len(),
        success_rate: s,
        reward: Summary::of(&rewards).ok_or_else(|| internal("no rewards"))?,
        decisions_per_second: decisions as f64 / solve_time.max(1e-12),
    };
    print_json(&summary)
}
