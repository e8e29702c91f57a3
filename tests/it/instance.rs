use std::collections::HashSet;

use mrta_core::map::{Components, DistanceCache, Grid};
use mrta_core::problem::{
    Instance, InstanceError, InstanceSpec, Preset, generate_instance, instance_seed, load_instance,
};
use serde_json::json;

use crate::helpers::{routing, shipped};

fn base() -> serde_json::Value {
    json!({
        "map": "map.map", "connectivity": 8, "speed": 4.0, "payload_types": 2,
        "robots": [{"id": "r0", "cell": [0, 0], "capacity": [1.5, 0.0]},
                   {"id": "r1", "cell": [4, 0], "capacity": [0.0, 2.0]}],
        "tasks": [{"id": "t0", "cell": [2, 2], "workload": 12.0, "payload": 0, "deadline": 300.0},
                  {"id": "t1", "cell": [4, 4], "workload": 10.0, "payload": 1, "deadline": 100.0}]
    })
}

/// The error for `base()` with one edit, on a 5x5 grid whose cell (1, 1) is blocked.
fn error_for(edit: impl FnOnce(&mut serde_json::Value)) -> String {
    let mut v = base();
    edit(&mut v);
    let spec: InstanceSpec = serde_json::from_value(v).expect("parses");
    let map = routing(Grid::from_fn(5, 5, |c| !(c.x == 1 && c.y == 1)));
    match Instance::new(spec, &map, &DistanceCache::default()) {
        Err(InstanceError::Invalid { field, message }) => format!("{field}: {message}"),
        other => panic!("expected a validation error, got {other:?}"),
    }
}

#[test]
fn validation_names_the_field() {
    type Edit = Box<dyn FnOnce(&mut serde_json::Value)>;
    let cases: Vec<(Edit, &str)> = vec![
        (Box::new(|v| v["robots"][1]["cell"] = json!([1, 1])), "robots[1].cell: cell [1, 1] is blocked"),
        (
            Box::new(|v| v["tasks"][0]["cell"] = json!([5, 0])),
            "tasks[0].cell: cell [5, 0] is outside the 5x5 map",
        ),
        (
            Box::new(|v| v["tasks"][1]["id"] = json!("t0")),
            "tasks[1].id: duplicate id \"t0\" (first used by tasks[0])",
        ),
        (
            Box::new(|v| v["robots"][1]["id"] = json!("r0")),
            "robots[1].id: duplicate id \"r0\" (first used by robots[0])",
        ),
        (
            Box::new(|v| v["tasks"][0]["workload"] = json!(-1.0)),
            "tasks[0].workload: must be in [1e-6, 1e9], got -1",
        ),
        (
            // a task always takes time (an idle report at the moment it was given is a repeat)
            Box::new(|v| v["tasks"][0]["workload"] = json!(0.0)),
            "tasks[0].workload: must be in [1e-6, 1e9], got 0",
        ),
        (
            Box::new(|v| v["tasks"][1]["deadline"] = json!(0.0)),
            "tasks[1].deadline: must be in [1e-6, 1e12], got 0",
        ),
        (
            Box::new(|v| v["robots"][0]["capacity"][1] = json!(-0.5)),
            "robots[0].capacity[1]: must be 0 (not equipped) or in [1e-3, 1e9], got -0.5",
        ),
        (
            Box::new(|v| v["robots"][0]["capacity"] = json!([1.0])),
            "robots[0].capacity: has 1 entries, expected payload_types = 2",
        ),
        (
            Box::new(|v| v["tasks"][1]["payload"] = json!(2)),
            "tasks[1].payload: 2 is out of range: payload_types = 2",
        ),
        (Box::new(|v| v["speed"] = json!(0.0)), "speed: must be in [1e-3, 1e6], got 0"),
        (Box::new(|v| v["robots"] = json!([])), "robots: needs at least one robot"),
        (Box::new(|v| v["tasks"][0]["id"] = json!("")), "tasks[0].id: must not be empty"),
        (
            Box::new(|v| {
                v["distances"] = json!({"robot_task": [[1.0, 2.0]], "task_task": [[0.0, 1.0], [1.0, 0.0]]})
            }),
            "distances.robot_task: has 1 rows, expected 2",
        ),
        (
            Box::new(|v| {
                v["distances"] =
                    json!({"robot_task": [[1.0, 2.0], [1.0]], "task_task": [[0.0, 1.0], [1.0, 0.0]]})
            }),
            "distances.robot_task[1]: has 1 entries, expected 2",
        ),
        (
            Box::new(|v| {
                v["distances"] =
                    json!({"robot_task": [[1.0, 2.0], [1.0, -3.0]], "task_task": [[0.0, 1.0], [1.0, 0.0]]})
            }),
            "distances.robot_task[1][1]: must be a finite number >= 0 or null, got -3",
        ),
    ];
    for (edit, want) in cases {
        assert_eq!(error_for(edit), want);
    }
}

#[test]
fn unknown_fields_and_bad_connectivity_are_refused_by_the_parser() {
    let mut v = base();
    v["robots"][0]["speed"] = json!(2.0);
    let err = serde_json::from_value::<InstanceSpec>(v).unwrap_err().to_string();
    assert!(err.contains("unknown field `speed`"), "{err}");
    let mut v = base();
    v["connectivity"] = json!(6);
    let err = serde_json::from_value::<InstanceSpec>(v).unwrap_err().to_string();
    assert!(err.contains("connectivity must be 4 or 8, got 6"), "{err}");
}

#[test]
fn given_distances_are_used_and_null_is_unreachable() {
    let mut v = base();
    v["distances"] = json!({"robot_task": [[3.0, null], [null, 7.5]], "task_task": [[0.0, 1.0], [1.0, 0.0]]});
    let spec: InstanceSpec = serde_json::from_value(v).unwrap();
    let inst =
        Instance::new(spec, &routing(Grid::from_fn(5, 5, |_| true)), &DistanceCache::default()).unwrap();
    assert_eq!(inst.distances.robot_task.get(0, 0), Some(3.0));
    assert_eq!(inst.distances.robot_task.get(0, 1), None);
    let back = serde_json::to_value(inst.to_spec(true)).unwrap();
    assert_eq!(back["distances"]["robot_task"], json!([[3.0, null], [null, 7.5]]));
}

#[test]
fn a_task_no_robot_can_serve_is_reported_not_fatal() {
    let mut v = base();
    v["robots"][1]["capacity"] = json!([1.0, 0.0]);
    let spec: InstanceSpec = serde_json::from_value(v).unwrap();
    let inst =
        Instance::new(spec, &routing(Grid::from_fn(5, 5, |_| true)), &DistanceCache::default()).unwrap();
    let w = inst.warnings();
    assert_eq!(w.len(), 1);
    assert_eq!(w[0].field, "tasks[1]");
    assert!(w[0].message.contains("\"t1\""), "{}", w[0]);
}

#[test]
fn files_resolve_the_map_relative_to_the_instance_and_report_json_errors() {
    let dir = tempfile::tempdir().unwrap();
    let sub = dir.path().join("set");
    std::fs::create_dir(&sub).unwrap();
    std::fs::write(
        sub.join("map.map"),
        "type octile\nheight 5\nwidth 5\nmap\n.....\n.....\n.....\n.....\n.....\n",
    )
    .unwrap();
    let file = sub.join("i.json");
    std::fs::write(&file, serde_json::to_string_pretty(&base()).unwrap()).unwrap();
    let inst = load_instance(&file, &DistanceCache::default()).unwrap();
    assert!((inst.distances.robot_task.get(0, 0).unwrap() - 2.0 * 2f64.sqrt()).abs() < 1e-9);

    std::fs::write(&file, "{\n  \"map\": \"map.map\",\n  \"speed\": oops\n}").unwrap();
    let err = load_instance(&file, &DistanceCache::default()).unwrap_err().to_string();
    assert!(err.starts_with(&format!("{}:3:", file.display())), "{err}");

    let mut v = base();
    v["map"] = json!("missing.map");
    std::fs::write(&file, v.to_string()).unwrap();
    let err = load_instance(&file, &DistanceCache::default()).unwrap_err().to_string();
    assert!(err.contains("missing.map: cannot read"), "{err}");
}

#[test]
fn basic_preset_follows_the_paper() {
    let grid = shipped("maze-100-c10.map");
    let p = Preset::Basic.params();
    let spec = generate_instance(Preset::Basic, &p, &grid, "map.map", 11).unwrap();
    assert_eq!((spec.robots.len(), spec.tasks.len(), spec.payload_types, spec.speed), (7, 100, 1, 4.0));
    let comps = Components::of(&grid);
    let largest = comps.largest();
    let mut cells = HashSet::new();
    for r in &spec.robots {
        assert!((1.0..=2.0).contains(&r.capacity[0]));
        assert_eq!(comps.label(&grid, r.cell), largest);
        assert!(cells.insert(r.cell), "cells are distinct");
    }
    for t in &spec.tasks {
        assert!(
            (10.0..=15.0).contains(&t.workload) && (36.0..=540.0).contains(&t.deadline) && t.payload == 0
        );
        assert_eq!(comps.label(&grid, t.cell), largest);
        assert!(cells.insert(t.cell), "cells are distinct");
    }
    let again = generate_instance(Preset::Basic, &p, &grid, "map.map", 11).unwrap();
    assert_eq!(serde_json::to_string(&spec).unwrap(), serde_json::to_string(&again).unwrap());
    let other = generate_instance(Preset::Basic, &p, &grid, "map.map", 12).unwrap();
    assert_ne!(serde_json::to_string(&spec).unwrap(), serde_json::to_string(&other).unwrap());
}

#[test]
fn payload_preset_has_typed_robots_and_the_task_mix() {
    let grid = shipped("warehouse-100-s10.map");
    for (robots, tasks, lo, hi) in [(15, 100, 2, 6), (8, 50, 1, 3), (30, 200, 4, 12)] {
        let mut p = Preset::Payload.params();
        p.robots = robots;
        p.tasks = tasks;
        for seed in 0..10 {
            let spec =
                generate_instance(Preset::Payload, &p, &grid, "map.map", instance_seed(3, seed)).unwrap();
            assert_eq!(spec.payload_types, 6);
            let mut per_type = [0usize; 4];
            for r in &spec.robots {
                assert!(r.capacity[0] >= 1.0 && r.capacity[1] >= 1.0, "every robot carries both basic types");
                let specific: Vec<usize> = (2..6).filter(|&k| r.capacity[k] > 0.0).collect();
                assert_eq!(specific.len(), 1, "exactly one specific type: {:?}", r.capacity);
                per_type[specific[0] - 2] += 1;
            }
            assert!(per_type.iter().all(|&n| (lo..=hi).contains(&n)), "{robots} robots: {per_type:?}");
            let basic = spec.tasks.iter().filter(|t| t.payload < 2).count();
            assert_eq!(basic, tasks / 4);
        }
    }
}

#[test]
fn too_small_a_map_is_an_error() {
    let grid = Grid::from_fn(3, 3, |_| true);
    let err = generate_instance(Preset::Basic, &Preset::Basic.params(), &grid, "m", 0).unwrap_err();
    assert_eq!(
        err.to_string(),
        "the map's largest component has 9 free cells, fewer than the 107 robots and tasks to place"
    );
}
