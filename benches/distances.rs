//! Distance matrices for a `basic` 7/100 instance on maze-128-128-10 fitted to 100x100:
//! cold cache, warm cache, and one `pathfinding::astar` call per pair, in one run.
//!
//! `cargo bench --bench distances`; maps are read from $MRTA_BENCH_MAPS (default ../shared/maps).

use std::path::PathBuf;
use std::sync::Arc;

use criterion::{Criterion, criterion_group, criterion_main};
use mrta_core::map::{Cell, Connectivity, DistanceCache, RoutingMap, astar_distance, read_map};
use mrta_core::problem::{Preset, generate_instance};

fn setup() -> Option<(RoutingMap, Vec<Cell>, Vec<Cell>)> {
    let dir = PathBuf::from(std::env::var("MRTA_BENCH_MAPS").unwrap_or_else(|_| "../shared/maps".into()));
    let path = dir.join("maze-128-128-10.map");
    let Ok(grid) = read_map(&path) else {
        eprintln!("skipping: {} not found (set MRTA_BENCH_MAPS)", path.display());
        return None;
    };
    let grid = grid.fit(100, 100);
    let spec = generate_instance(Preset::Basic, &Preset::Basic.params(), &grid, "map.map", 1).ok()?;
    let robots = spec.robots.iter().map(|r| r.cell).collect();
    let tasks = spec.tasks.iter().map(|t| t.cell).collect();
    Some((RoutingMap::new("maze-128-128-10@100x100", Arc::new(grid), Connectivity::Eight), robots, tasks))
}

fn distances(c: &mut Criterion) {
    let Some((map, robots, tasks)) = setup() else {
        return;
    };
    let mut g = c.benchmark_group("matrices_7x100");
    g.bench_function("cold_cache", |b| {
        b.iter(|| DistanceCache::new(64 << 20).matrices(&map, &robots, &tasks));
    });
    let warm = DistanceCache::new(64 << 20);
    warm.matrices(&map, &robots, &tasks);
    g.bench_function("warm_cache", |b| b.iter(|| warm.matrices(&map, &robots, &tasks)));
    g.sample_size(10);
    // The same pairs the matrices hold, using symmetry as the fields do: nR x nT + nT(nT-1)/2.
    g.bench_function("astar_per_pair", |b| {
        b.iter(|| {
            let mut sum = 0.0;
            for &r in &robots {
                for &t in &tasks {
                    sum += astar_distance(&map, r, t).unwrap_or(0.0);
                }
            }
            for (i, &a) in tasks.iter().enumerate() {
                for &b in &tasks[i + 1..] {
                    sum += astar_distance(&map, a, b).unwrap_or(0.0);
                }
            }
            sum
        })
    });
    g.finish();
    let field = map.field(tasks[0]);
    c.bench_function("one_field_100x100", |b| b.iter(|| map.field(tasks[0])));
    drop(field);
}

criterion_group!(benches, distances);
criterion_main!(benches);
