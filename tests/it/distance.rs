use std::sync::Arc;

use mrta_core::map::{
    Cell, Connectivity, DistanceCache, Grid, MapKind, RoutingMap, astar_distance, generate, read_map,
};
use proptest::prelude::*;

use crate::helpers::{bench_maps, maps_dir};

/// Maps of every kind, plus real benchmark maps (fitted small) where present.
fn maps() -> Vec<(String, Grid)> {
    let mut out: Vec<(String, Grid)> = std::fs::read_dir(maps_dir())
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "map"))
        .map(|p| (p.display().to_string(), read_map(&p).unwrap().fit(60, 60)))
        .collect();
    out.push(("maze-1".into(), generate(&MapKind::Maze { corridor: 1 }, 41, 41, 9)));
    if let Some(dir) = bench_maps() {
        for name in ["maze-128-128-2.map", "room-64-64-8.map", "random-64-64-20.map", "den001d.map"] {
            out.push((name.into(), read_map(&dir.join(name)).unwrap().fit(64, 64)));
        }
    }
    out.sort_by(|a, b| a.0.cmp(&b.0));
    out
}

fn routings(conn: Connectivity) -> Vec<(String, RoutingMap)> {
    maps().into_iter().map(|(name, g)| (name.clone(), RoutingMap::new(name, Arc::new(g), conn))).collect()
}

fn free_cell(map: &RoutingMap, k: usize) -> Cell {
    let n = map.grid().free_count();
    map.grid().free_cells().nth(k % n).unwrap()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 32, .. ProptestConfig::default() })]

    /// Fields agree with an independent A* search on random pairs of every map, both
    /// connectivities, including unreachable pairs.
    #[test]
    fn fields_match_astar(pairs in proptest::collection::vec((any::<usize>(), any::<usize>()), 6)) {
        for conn in [Connectivity::Eight, Connectivity::Four] {
            for (name, map) in routings(conn) {
                for &(a, b) in &pairs {
                    let (s, t) = (free_cell(&map, a), free_cell(&map, b));
                    let field = map.field(s).unwrap().get(t);
                    let reference = astar_distance(&map, s, t);
                    match (field, reference) {
                        (Some(f), Some(r)) => prop_assert!((f - r).abs() <= 1e-4, "{name} {conn:?} {s}->{t}: field {f}, astar {r}"),
                        (None, None) => {}
                        other => prop_assert!(false, "{name} {conn:?} {s}->{t}: reachability differs: {other:?}"),
                    }
                }
            }
        }
    }
}

#[test]
fn octile_costs_on_an_open_grid() {
    let map = RoutingMap::new("open", Arc::new(Grid::from_fn(10, 10, |_| true)), Connectivity::Eight);
    let f = map.field(Cell::new(0, 0)).unwrap();
    assert!((f.get(Cell::new(3, 7)).unwrap() - (4.0 + 3.0 * 2f64.sqrt())).abs() < 1e-9);
    let four = RoutingMap::new("open", Arc::new(Grid::from_fn(10, 10, |_| true)), Connectivity::Four);
    assert_eq!(four.field(Cell::new(0, 0)).unwrap().get(Cell::new(3, 7)), Some(10.0));
}

#[test]
fn no_corner_cutting() {
    // .@
    // ..   the diagonal (0,0)->(1,1) passes the blocked corner (1,0): not allowed
    let g = Grid::from_fn(2, 2, |c| c != Cell::new(1, 0));
    let map = RoutingMap::new("corner", Arc::new(g), Connectivity::Eight);
    assert_eq!(map.field(Cell::new(0, 0)).unwrap().get(Cell::new(1, 1)), Some(2.0));
}

#[test]
fn unreachable_and_blocked_are_explicit() {
    let g = Grid::from_fn(5, 1, |c| c.x != 2);
    let map = RoutingMap::new("split", Arc::new(g), Connectivity::Eight);
    let f = map.field(Cell::new(0, 0)).unwrap();
    assert_eq!(f.get(Cell::new(4, 0)), None);
    assert_eq!(f.get(Cell::new(2, 0)), None);
    assert_eq!(f.get(Cell::new(9, 9)), None);
    assert!(map.field(Cell::new(2, 0)).is_none(), "no field from a blocked cell");
    let m = DistanceCache::default().matrices(&map, &[Cell::new(0, 0)], &[Cell::new(1, 0), Cell::new(4, 0)]);
    assert_eq!(m.robot_task.get(0, 0), Some(1.0));
    assert_eq!(m.robot_task.get(0, 1), None);
    assert_eq!(m.task_task.to_rows(), vec![vec![Some(0.0), None], vec![None, Some(0.0)]]);
}

/// The bundled rooms map, 8-connected.
fn rooms() -> RoutingMap {
    let g = read_map(&maps_dir().join("rooms-100-r8.map")).unwrap();
    RoutingMap::new("rooms", Arc::new(g), Connectivity::Eight)
}

#[test]
fn matrices_match_fields_from_every_point() {
    let map = rooms();
    let cells: Vec<Cell> = map.grid().free_cells().step_by(397).take(12).collect();
    let (robots, tasks) = cells.split_at(4);
    let m = DistanceCache::default().matrices(&map, robots, tasks);
    for (r, &rc) in robots.iter().enumerate() {
        let f = map.field(rc).unwrap();
        for (t, &tc) in tasks.iter().enumerate() {
            let (a, b) = (m.robot_task.get(r, t).unwrap(), f.get(tc).unwrap());
            assert!((a - b).abs() < 1e-9, "symmetry: {a} vs {b}");
        }
    }
}

#[test]
fn fields_on_several_threads_give_the_same_matrices_and_stop_when_told() {
    let map = rooms();
    let cells: Vec<Cell> = map.grid().free_cells().step_by(131).take(60).collect();
    let (robots, tasks) = cells.split_at(7);
    let one = DistanceCache::default().matrices(&map, robots, tasks);
    let cache = DistanceCache::new(0).with_threads(3);
    let three = cache.matrices(&map, robots, tasks);
    assert_eq!(three.robot_task.to_rows(), one.robot_task.to_rows());
    assert_eq!(three.task_task.to_rows(), one.task_task.to_rows());
    assert_eq!(cache.stats().misses, tasks.len() as u64, "each field computed once");
    // a stop seen by any thread stops them all
    let asked = std::sync::atomic::AtomicUsize::new(0);
    let stopped = cache.matrices_until(&map, robots, tasks, || {
        asked.fetch_add(1, std::sync::atomic::Ordering::Relaxed) >= 5
    });
    assert!(stopped.is_none());
    assert!(cache.stats().misses < 2 * tasks.len() as u64 - 10, "it stopped early");
    // the helper threads see the caller's cancellation (a request past its deadline)
    let cancelled = Arc::new(std::sync::atomic::AtomicBool::new(true));
    let got = mrta_core::cancel::scope(cancelled, || {
        cache.matrices_until(&map, robots, tasks, mrta_core::cancel::requested)
    });
    assert!(got.is_none(), "a cancelled scope stops every thread");
}

#[test]
fn cache_hits_share_fields_and_respect_the_revision() {
    let cache = DistanceCache::default();
    let a = RoutingMap::new("m", Arc::new(Grid::from_fn(6, 1, |_| true)), Connectivity::Eight);
    let f1 = cache.field(&a, Cell::new(0, 0)).unwrap();
    let f2 = cache.field(&a, Cell::new(0, 0)).unwrap();
    assert!(Arc::ptr_eq(&f1, &f2), "second lookup is a hit");
    // same id, new contents: a different revision, never the stale field
    let b = RoutingMap::new("m", Arc::new(Grid::from_fn(6, 1, |c| c.x != 3)), Connectivity::Eight);
    assert_ne!(a.revision(), b.revision());
    assert_eq!(cache.field(&b, Cell::new(0, 0)).unwrap().get(Cell::new(5, 0)), None);
    assert_eq!(cache.field(&a, Cell::new(0, 0)).unwrap().get(Cell::new(5, 0)), Some(5.0));
    // connectivity is part of the key too
    let c = RoutingMap::new("m", Arc::new(Grid::from_fn(6, 1, |_| true)), Connectivity::Four);
    assert!(!Arc::ptr_eq(&cache.field(&c, Cell::new(0, 0)).unwrap(), &f1));
}

#[test]
fn cache_stays_within_its_memory_bound() {
    let g = Grid::from_fn(100, 100, |_| true);
    let map = RoutingMap::new("big", Arc::new(g), Connectivity::Eight);
    let one = map.field(Cell::new(0, 0)).unwrap().bytes() as u64;
    let cache = DistanceCache::new(10 * one);
    for x in 0..40 {
        cache.field(&map, Cell::new(x, 0)).unwrap();
    }
    let held = cache.weighted_bytes();
    assert!(held <= 10 * one, "holds {held} bytes, bound {}", 10 * one);
    assert!(held > 0);
}
