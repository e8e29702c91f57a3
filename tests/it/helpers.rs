//! Shared fixtures.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::Arc;

use mrta::map::{Connectivity, DistanceCache, Grid, RoutingMap, read_map};
use mrta::problem::{Instance, InstanceSpec, Preset, generate_instance};

/// The project's own maps folder.
pub fn maps_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("maps")
}

/// The real benchmark maps, or `None` (with a message) when the folder is absent.
pub fn bench_maps() -> Option<PathBuf> {
    let dir = std::env::var("MRTA_BENCH_MAPS")
        .map(PathBuf::from)
        .unwrap_or_else(|_| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/maps"));
    if dir.is_dir() {
        Some(dir)
    } else {
        eprintln!("skipping: benchmark maps not found at {} (set MRTA_BENCH_MAPS)", dir.display());
        None
    }
}

pub fn shipped(name: &str) -> Grid {
    read_map(&maps_dir().join(name)).expect("shipped map parses")
}

pub fn routing(grid: Grid) -> RoutingMap {
    RoutingMap::new("test", Arc::new(grid), Connectivity::Eight)
}

/// A `basic` instance with `robots` and `tasks` on a shipped map.
pub fn basic_instance(map: &str, robots: usize, tasks: usize, seed: u64) -> Instance {
    let map = routing(shipped(map));
    let mut p = Preset::Basic.params();
    p.robots = robots;
    p.tasks = tasks;
    let spec = generate_instance(Preset::Basic, &p, map.grid(), "map.map", seed).expect("generates");
    Instance::new(spec, &map, &DistanceCache::default()).expect("valid")
}

/// An instance on an open grid from a JSON literal (map field ignored).
pub fn open_instance(width: u32, height: u32, json: serde_json::Value) -> Instance {
    let spec: InstanceSpec = serde_json::from_value(json).expect("spec parses");
    let map = routing(Grid::from_fn(width, height, |_| true));
    Instance::new(spec, &map, &DistanceCache::default()).expect("valid")
}

/// Runs the mrta binary.
pub fn mrta(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mrta")).args(args).output().expect("runs")
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A small `basic` set (3 robots, 20 tasks, 4 instances) on the bundled rooms map.
pub fn gen_set(dir: &Path, extra: &[&str]) {
    let map = maps_dir().join("rooms-100-r8.map");
    let out = dir.to_str().unwrap();
    let mut args = vec![
        "scenario",
        "gen",
        "--preset",
        "basic",
        "--map",
        map.to_str().unwrap(),
        "--robots",
        "3",
        "--tasks",
        "20",
        "--count",
        "4",
        "--seed",
        "9",
        "--out",
        out,
    ];
    args.extend_from_slice(extra);
    let o = mrta(&args);
    assert!(o.status.success(), "{}", stderr(&o));
}

/// Held by tests that count shed requests: the metrics are per process, shared by every
/// server a test starts.
pub static SHEDDING: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// The value of an unlabelled Prometheus counter or gauge in `text`.
pub fn metric(text: &str, name: &str) -> f64 {
    text.lines()
        .find_map(|l| l.strip_prefix(name)?.strip_prefix(' ')?.trim().parse().ok())
        .unwrap_or_else(|| panic!("no metric {name} in\n{text}"))
}
