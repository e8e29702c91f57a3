//! `mrta bench distances`: the distance matrices of one fresh instance, as a session or a
//! solve builds them (`DistanceCache::matrices`, one task's field at a time on each thread),
//! from a cold cache and again from the warm one, and the process's peak memory.

use std::time::Instant;

use serde::Serialize;

use super::peak_rss_mb;
use mrta_core::map::{DistanceCache, RoutingMap};
use mrta_core::problem::{Preset, ScenarioError, generate_instance};

/// What one run measured.
#[derive(Debug, Clone, Serialize)]
pub struct DistanceBench {
    pub map: String,
    pub width: u32,
    pub height: u32,
    pub free_cells: usize,
    pub robots: usize,
    pub tasks: usize,
    /// Threads computing fields at once.
    pub threads: usize,
    /// The matrices from an empty cache.
    pub cold_ms: f64,
    /// The same matrices again, from what the cache kept.
    pub warm_ms: f64,
    /// Fields the cold run computed, and what the cache holds after it.
    pub fields_computed: u64,
    pub cache_mb: f64,
    /// Peak resident set of the whole process (VmHWM), when the OS reports it.
    pub peak_rss_mb: Option<f64>,
}

/// Builds `robots` x `tasks` matrices of a `basic` instance (seeded) on `map` with a cache of
/// `cache_bytes` computing fields on `threads` threads.
/// One run of [`bench_distances`]: a `basic` instance of `robots` and `tasks` (from `seed`) on
/// `map` (called `name`), its fields computed by `threads` threads into a cache of
/// `cache_bytes`.
#[derive(Clone, Copy)]
pub struct DistanceCase<'a> {
    pub name: &'a str,
    pub map: &'a RoutingMap,
    pub robots: usize,
    pub tasks: usize,
    pub seed: u64,
    pub cache_bytes: u64,
    pub threads: usize,
}

pub fn bench_distances(case: DistanceCase) -> Result<DistanceBench, ScenarioError> {
    let DistanceCase { name, map, robots, tasks, seed, cache_bytes, threads } = case;
    let mut params = Preset::Basic.params();
    (params.robots, params.tasks) = (robots, tasks);
    let spec = generate_instance(Preset::Basic, &params, map.grid(), "map.map", seed)?;
    let robot_cells: Vec<_> = spec.robots.iter().map(|r| r.cell).collect();
    let task_cells: Vec<_> = spec.tasks.iter().map(|t| t.cell).collect();
    let cache = DistanceCache::new(cache_bytes).with_threads(threads);
    let timed = || {
        let started = Instant::now();
        let m = cache.matrices(map, &robot_cells, &task_cells);
        std::hint::black_box(m);
        started.elapsed().as_secs_f64() * 1e3
    };
    let cold_ms = timed();
    let stats = cache.stats();
    let warm_ms = timed();
    let grid = map.grid();
    Ok(DistanceBench {
        map: name.to_string(),
        width: grid.width(),
        height: grid.height(),
        free_cells: grid.free_count(),
        robots,
        tasks,
        threads,
        cold_ms,
        warm_ms,
        fields_computed: stats.misses,
        cache_mb: stats.bytes as f64 / (1 << 20) as f64,
        peak_rss_mb: peak_rss_mb(),
    })
}
