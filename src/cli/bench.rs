//! `mrta bench decision`: per-decision latency of a policy over whole `basic` episodes.

use std::path::PathBuf;
use std::sync::Arc;

use clap::Subcommand;
use mrta::bench::{bench_decisions, compare_with_torch};
use mrta::map::{Connectivity, DistanceCache, RoutingMap, read_map};
use mrta::problem::{Instance, Preset, generate_instance};

use super::{ModelArgs, POLICY_HELP, Result, bad, internal, print_json};

#[derive(Subcommand)]
pub enum BenchCommand {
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
        #[arg(long, help = POLICY_HELP, default_value = "e2an")]
        policy: String,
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

pub fn run(command: BenchCommand) -> Result {
    let BenchCommand::Decision { robots, tasks, map, policy, episodes, json, model } = command;
    if robots == 0 || tasks == 0 || episodes == 0 {
        return Err(bad("--robots, --tasks and --episodes must be at least 1"));
    }
    let grid = read_map(&map).map_err(bad)?.fit(100, 100);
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
        .collect::<Result<Vec<_>>>()?;
    let mut p = model.build(&policy, 0)?;
    let mut b = bench_decisions(p.as_mut(), &instances).map_err(internal)?;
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
