//! `mrta bench decision`: per-decision latency of a policy over whole episodes;
//! `mrta bench recovery`: a restarted server's first answer for each of many stored sessions;
//! `mrta bench distances`: one instance's distance matrices, cold and warm;
//! `mrta bench flood`: a running server's answers beside one peer's idle connections.

use std::path::PathBuf;
use std::sync::Arc;

use clap::{Args, Subcommand};
use mrta_core::map::{Connectivity, DistanceCache, RoutingMap, parse_size, read_map};
use mrta_core::problem::{Instance, Preset, generate_instance};
use mrta_tools::bench::{
    DistanceCase, FloodSpec, bench_decisions, bench_distances, bench_flood, bench_recovery,
    compare_with_torch,
};

use super::scenario::PresetArg;
use super::{InstanceSize, ModelArgs, POLICY_HELP, Result, bad, internal, print_json};

#[derive(Subcommand)]
pub enum BenchCommand {
    /// Per-decision latency (features + model run + mask, one thread) over whole episodes of a
    /// preset, and the process's peak memory.
    Decision {
        /// Scenario preset of the episodes (`payload` for the payload models: robots that
        /// cannot serve most tasks, so most edges are masked).
        #[arg(long, value_enum, default_value = "basic")]
        preset: PresetArg,
        /// Robots per episode [default: the preset's, 7 basic / 15 payload].
        #[arg(long)]
        robots: Option<usize>,
        /// Tasks per episode [default: the preset's, 100].
        #[arg(long)]
        tasks: Option<usize>,
        /// Map to place robots and tasks on (fitted to 100x100).
        #[arg(long, default_value = "maps/maze-100-c10.map")]
        map: PathBuf,
        #[arg(long, help = POLICY_HELP, default_value = "e2an")]
        policy: String,
        /// Episodes (instances of the same size, seeds 0, 1, ...).
        #[arg(long, default_value_t = 3)]
        episodes: usize,
        /// A second policy (e.g. a model of --models-dir by name: e2an-basic) timed in the
        /// same states, decision by decision, for a latency ratio that the machine's load
        /// does not skew.
        #[arg(long, value_name = "POLICY")]
        against: Option<String>,
        /// Print one JSON object instead of text.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        model: ModelArgs,
    },
    /// Restart time with many stored sessions: creates and drives --sessions sessions (7
    /// robots, 100 tasks each) on --store, restarts, and times each session's first answer
    /// (its restore from the event log).
    Recovery(RecoveryArgs),
    /// A running server's latency for a normal client while one peer holds --connections idle
    /// connections open: each port, each kind of idle connection (silent TCP, an HTTP/2 preface
    /// alone, HTTP/1 keep-alive), and a baseline without. Start the server first (`make run`).
    Flood(FloodArgs),
    /// The distance matrices of one fresh `basic` instance (robot-to-task and task-to-task,
    /// built one task's field at a time as the server does), from a cold cache and again from
    /// the warm one, and the process's peak memory.
    Distances(DistancesArgs),
}

#[derive(Args)]
pub struct FloodArgs {
    /// The server's REST address (HOST:PORT).
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub http: std::net::SocketAddr,
    /// Its gRPC address; `off` measures REST alone.
    #[arg(long, default_value = "127.0.0.1:50051")]
    pub grpc: String,
    /// The flooding peer's own address: a loopback alias for a local server (Linux routes all
    /// of 127.0.0.0/8 to loopback), so the timed requests come from another one.
    #[arg(long, default_value = "127.0.0.2")]
    pub from: std::net::IpAddr,
    /// Idle connections the peer opens for each row (mind `ulimit -n`).
    #[arg(long, default_value_t = 5000)]
    pub connections: usize,
    /// Timed requests per row, each on a fresh connection.
    #[arg(long, default_value_t = 200)]
    pub requests: usize,
    /// A bearer key for REST, when the server wants one (or MRTA_KEY).
    #[arg(long, env = "MRTA_KEY")]
    pub key: Option<String>,
    /// Print one JSON array instead of a table.
    #[arg(long)]
    pub json: bool,
}

#[derive(Args)]
pub struct RecoveryArgs {
    /// Sessions to store.
    #[arg(long, default_value_t = 1000)]
    pub sessions: usize,
    /// Idle events in each session's log.
    #[arg(long, default_value_t = 20)]
    pub events: usize,
    /// A heuristic or a model of --models-dir.
    #[arg(long, default_value = "edf")]
    pub policy: String,
    /// The store to fill (it should be empty) [default: SQLite in a fresh temporary folder].
    #[arg(long)]
    pub store: Option<String>,
    /// Bundled map the sessions run on.
    #[arg(long, default_value = "maze-100-c10")]
    pub map: String,
    #[arg(long, default_value = "maps")]
    pub maps_dir: PathBuf,
    #[arg(long, default_value = "models")]
    pub models_dir: PathBuf,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

#[derive(Args)]
pub struct DistancesArgs {
    /// Map to place robots and tasks on.
    #[arg(long, default_value = "maps/maze-100-c10.map")]
    pub map: PathBuf,
    /// Resample the map to WIDTHxHEIGHT first (nearest neighbour).
    #[arg(long, value_parser = parse_size)]
    pub fit: Option<(u32, u32)>,
    #[command(flatten)]
    pub size: InstanceSize,
    /// 4- or 8-connected moves.
    #[arg(long, default_value_t = 8)]
    pub connectivity: u8,
    /// The field cache's budget, in MiB (the server's `cache_mb`).
    #[arg(long, default_value_t = 256)]
    pub cache_mb: u64,
    /// Threads computing fields at once (each holds one field) [default: every core].
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=1024))]
    pub threads: Option<u64>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

pub fn run(command: BenchCommand) -> Result {
    let (preset, robots, tasks, map, policy, episodes, against, json, model) = match command {
        BenchCommand::Decision { preset, robots, tasks, map, policy, episodes, against, json, model } => {
            (Preset::from(preset), robots, tasks, map, policy, episodes, against, json, model)
        }
        BenchCommand::Recovery(a) => return recovery(a),
        BenchCommand::Distances(a) => return distances(a),
        BenchCommand::Flood(a) => return flood(a),
    };
    if robots == Some(0) || tasks == Some(0) || episodes == 0 {
        return Err(bad("--robots, --tasks and --episodes must be at least 1"));
    }
    let grid = read_map(&map).map_err(bad)?.fit(100, 100);
    let routing = RoutingMap::new(map.to_string_lossy(), Arc::new(grid), Connectivity::Eight);
    // Each task's field is read once, while its instance is built: a small cache keeps the
    // process's peak memory about inference, not about fields nobody reads again.
    let cache = DistanceCache::new(16 << 20);
    let mut params = preset.params();
    params.robots = robots.unwrap_or(params.robots);
    params.tasks = tasks.unwrap_or(params.tasks);
    let instances = (0..episodes as u64)
        .map(|seed| {
            let spec = generate_instance(preset, &params, routing.grid(), "map.map", seed).map_err(bad)?;
            Instance::new(spec, &routing, &cache).map_err(internal)
        })
        .collect::<Result<Vec<_>>>()?;
    let mut p = model.build(&policy, 0, preset.payload_types())?;
    let mut other = against.map(|a| model.build(&a, 0, preset.payload_types())).transpose()?;
    let mut b = bench_decisions(p.as_mut(), other.as_deref_mut(), &instances).map_err(internal)?;
    if let Some(file) = model.model_file(&policy) {
        compare_with_torch(&mut b, &file, &instances, routing.grid());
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
    if let Some(a) = &b.against {
        println!(
            "  {} in the same states: p50 {:.3} ms   p99 {:.3} ms   (p50 ratio {:.2})",
            a.policy, a.p50_ms, a.p99_ms, a.p50_ratio
        );
    }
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

fn flood(a: FloodArgs) -> Result {
    if a.requests == 0 {
        return Err(bad("--requests must be at least 1"));
    }
    let grpc = match a.grpc.as_str() {
        "off" => None,
        g => Some(g.parse().map_err(|e| bad(format!("--grpc {g:?}: {e} (HOST:PORT or off)")))?),
    };
    let spec = FloodSpec {
        rest: a.http,
        grpc,
        from: a.from,
        connections: a.connections,
        requests: a.requests,
        key: a.key,
    };
    let rows = bench_flood(&spec, &|row| eprintln!("measuring {row} ...")).map_err(bad)?;
    if a.json {
        return print_json(&rows);
    }
    println!(
        "{:<5} {:<22} {:>7} {:>9} {:>9} {:>9} {:>7}",
        "port", "flood", "opened", "p50 ms", "p99 ms", "max ms", "failed"
    );
    for r in rows {
        println!(
            "{:<5} {:<22} {:>7} {:>9.2} {:>9.2} {:>9.2} {:>7}",
            r.port, r.flood, r.opened, r.p50_ms, r.p99_ms, r.max_ms, r.failed
        );
    }
    Ok(())
}

fn recovery(a: RecoveryArgs) -> Result {
    let RecoveryArgs { sessions, events, policy, store, map, maps_dir, models_dir, json } = a;
    if sessions == 0 {
        return Err(bad("--sessions must be at least 1"));
    }
    let scratch = tempfile::tempdir().map_err(internal)?;
    let store = store.unwrap_or_else(|| format!("sqlite://{}", scratch.path().join("mrta.db").display()));
    let config = mrta_service::ServiceConfig { maps_dir, models_dir, store, ..Default::default() };
    let bar = indicatif::ProgressBar::new(sessions as u64).with_message("sessions stored");
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} {msg} ({eta} left)")
            .map_err(internal)?,
    );
    let b = bench_recovery(config, &map, &policy, sessions, events, &|n| bar.set_position(n as u64))
        .map_err(bad)?;
    bar.finish_and_clear();
    if json {
        return print_json(&b);
    }
    println!(
        "{} sessions ({}, {} events each) on {}, stored in {:.1} s; after a restart:",
        b.sessions, b.policy, b.events_per_session, b.store, b.fill_s
    );
    println!("  the store opened in {:.1} ms", b.open_ms);
    println!(
        "  first answer per session: p50 {:.2} ms   p99 {:.2} ms   max {:.2} ms",
        b.first_answer_p50_ms, b.first_answer_p99_ms, b.first_answer_max_ms
    );
    println!("  every session answered {:.2} s after the restart (one after the other)", b.all_answered_s);
    Ok(())
}

fn distances(a: DistancesArgs) -> Result {
    let DistancesArgs { map, fit, size, connectivity, cache_mb, threads, json } = a;
    let threads = threads.map_or_else(mrta_core::cores::count, |t| t as usize);
    if size.robots == 0 || size.tasks == 0 {
        return Err(bad("--robots and --tasks must be at least 1"));
    }
    let connectivity = match connectivity {
        4 => Connectivity::Four,
        8 => Connectivity::Eight,
        other => return Err(bad(format!("--connectivity {other}: must be 4 or 8"))),
    };
    let grid = read_map(&map).map_err(bad)?;
    let grid = match fit {
        Some((w, h)) => grid.fit(w, h),
        None => grid,
    };
    let name = map.to_string_lossy();
    let routing = RoutingMap::new(name.as_ref(), Arc::new(grid), connectivity);
    let (robots, tasks, seed) = (size.robots, size.tasks, size.seed);
    let case = DistanceCase {
        name: &name,
        map: &routing,
        robots,
        tasks,
        seed,
        cache_bytes: cache_mb << 20,
        threads,
    };
    let b = bench_distances(case).map_err(bad)?;
    if json {
        return print_json(&b);
    }
    println!(
        "{} ({}x{}, {} free cells), {} robots / {} tasks, {} thread(s):",
        b.map, b.width, b.height, b.free_cells, b.robots, b.tasks, b.threads
    );
    println!(
        "  cold_ms {:.1}   warm_ms {:.1}   ({} fields computed, {:.0} MiB kept in the cache)",
        b.cold_ms, b.warm_ms, b.fields_computed, b.cache_mb
    );
    if let Some(rss) = b.peak_rss_mb {
        println!("  peak_rss_mb {rss:.0}");
    }
    Ok(())
}
