//! `mrta scenario`: instance sets from the paper's presets, and the presets themselves as the
//! trainer reads them.

use std::path::PathBuf;
use std::sync::Arc;

use clap::{Subcommand, ValueEnum};
use mrta_core::map::{Connectivity, DistanceCache, RoutingMap, parse_size, read_map, write_map};
use mrta_core::policy::Heuristic;
use mrta_core::problem::{
    BASIC_TYPES, Constraints, Instance, Preset, SPECIFIC_TYPES, bounds, constrain, generate_instance,
    instance_seed,
};
use serde_json::json;

use super::{Result, bad, create_dir, internal, print_json, progress};

/// A scenario preset, as the command line names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum PresetArg {
    /// One payload type: 7 robots, 100 tasks by default.
    Basic,
    /// Two basic payload types every robot carries, four specific types of which each robot
    /// carries one: 15 robots in 4 types, 100 tasks (25 basic, 75 specific) by default.
    Payload,
}

impl From<PresetArg> for Preset {
    fn from(p: PresetArg) -> Self {
        match p {
            PresetArg::Basic => Preset::Basic,
            PresetArg::Payload => Preset::Payload,
        }
    }
}

#[derive(Subcommand)]
pub enum ScenarioCommand {
    /// Write DIR/map.map (the fitted map) and DIR/instance-0000.json ...
    Gen {
        /// Scenario preset.
        #[arg(long, value_enum)]
        preset: PresetArg,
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
        /// Restrict this share of the tasks (0 to 1) to a few robots each (a `robots` list of
        /// 1 to --allowed-max robots equipped for the task). The robots, tasks and distances
        /// stay those of the same set without it.
        #[arg(long, default_value_t = 0.0, value_parser = parse_share)]
        allowed_share: f64,
        /// The most robots a restricted task allows.
        #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..))]
        allowed_max: u32,
        /// Give each task a priority drawn uniformly from this comma-separated list (e.g.
        /// 1,2,5); without it every priority is 1.
        #[arg(long, value_delimiter = ',', value_parser = parse_priority)]
        priorities: Vec<f64>,
    },
    /// Print the presets' parameters and the constants the trainer shares with this build
    /// (payload types, heuristic names); training/mrta_train/presets.json is this output.
    Presets {
        /// Print JSON (the trainer's format) instead of text.
        #[arg(long)]
        json: bool,
    },
}

pub fn run(command: ScenarioCommand) -> Result {
    match command {
        ScenarioCommand::Gen {
            preset,
            map,
            fit,
            robots,
            tasks,
            count,
            seed,
            out,
            with_distances,
            allowed_share,
            allowed_max,
            priorities,
        } => {
            let constraints = Constraints { allowed_share, allowed_max: allowed_max as usize, priorities };
            let mut grid = read_map(&map).map_err(bad)?;
            if let Some((w, h)) = fit {
                grid = grid.fit(w, h);
            }
            let preset = Preset::from(preset);
            let mut params = preset.params();
            params.robots = robots.unwrap_or(params.robots);
            params.tasks = tasks.unwrap_or(params.tasks);
            if params.robots == 0 || params.tasks == 0 {
                return Err(bad("--robots and --tasks must be at least 1"));
            }
            create_dir(&out)?;
            let map_file = out.join("map.map");
            write_map(&map_file, &grid).map_err(bad)?;
            let routing = RoutingMap::new(map_file.to_string_lossy(), Arc::new(grid), Connectivity::Eight);
            let cache = DistanceCache::default();
            let bar = progress(count as u64, "instances");
            for i in 0..count {
                let seed = instance_seed(seed, i as u64);
                let mut spec =
                    generate_instance(preset, &params, routing.grid(), "map.map", seed).map_err(bad)?;
                if !constraints.is_none() {
                    constrain(&mut spec, &constraints, seed);
                }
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
                preset.as_str(),
                params.robots,
                params.tasks,
                out.display()
            );
            Ok(())
        }
        ScenarioCommand::Presets { json } => presets(json),
    }
}

fn parse_share(s: &str) -> std::result::Result<f64, String> {
    let v: f64 = s.parse().map_err(|_| format!("{s:?} is not a number"))?;
    if (0.0..=1.0).contains(&v) { Ok(v) } else { Err(format!("must be in [0, 1], got {v}")) }
}

fn parse_priority(s: &str) -> std::result::Result<f64, String> {
    let v: f64 = s.trim().parse().map_err(|_| format!("{s:?} is not a number"))?;
    let (lo, hi) = bounds::PRIORITY;
    if (lo..=hi).contains(&v) {
        Ok(v)
    } else {
        Err(format!("a priority must be in [{lo:e}, {hi:e}], got {v}"))
    }
}

fn presets(json: bool) -> Result {
    if !json {
        for preset in Preset::ALL {
            let p = preset.params();
            println!(
                "{:8} {} robots, {} tasks, {} payload type(s), speed {}, deadline {:?}, capacity {:?}, workload {:?}",
                preset.as_str(),
                p.robots,
                p.tasks,
                preset.payload_types(),
                p.speed,
                p.deadline,
                p.capacity,
                p.workload
            );
        }
        return Ok(());
    }
    let presets: serde_json::Map<String, serde_json::Value> = Preset::ALL
        .iter()
        .map(|&preset| {
            let p = preset.params();
            let value = json!({
                "robots": p.robots, "tasks": p.tasks, "payload_types": preset.payload_types(),
                "speed": p.speed, "deadline": p.deadline, "capacity": p.capacity, "workload": p.workload,
            });
            (preset.as_str().to_string(), value)
        })
        .collect();
    print_json(&json!({
        "basic_types": BASIC_TYPES,
        "specific_types": SPECIFIC_TYPES,
        "heuristics": Heuristic::ALL.map(Heuristic::as_str),
        "presets": presets,
    }))
}
