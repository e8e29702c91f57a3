use mrta_core::policy::{BigMrta, Edf, Heuristic, Nearest, Policy, run_episode};
use mrta_core::sim::SimState;
use serde_json::json;

use crate::helpers::{basic_instance, open_instance};

/// r0 can do tA (finish 2) or tB (finish 3) on time; r1 can only do tA on time.
fn contested() -> mrta_core::problem::Instance {
    open_instance(
        30,
        1,
        json!({
            "map": "m", "speed": 1.0, "payload_types": 1,
            "robots": [{"id": "r0", "cell": [10, 0], "capacity": [1.0]}, {"id": "r1", "cell": [14, 0], "capacity": [1.0]}],
            "tasks": [{"id": "tA", "cell": [11, 0], "workload": 1.0, "payload": 0, "deadline": 5.0},
                      {"id": "tB", "cell": [8, 0], "workload": 1.0, "payload": 0, "deadline": 6.0}]
        }),
    )
}

#[test]
fn greedy_rules_take_the_closest_earliest_task_and_matching_leaves_it_to_the_robot_that_needs_it() {
    let inst = contested();
    let mut state = SimState::new(&inst);
    let r = state.decision_robot().unwrap();
    assert_eq!(r, 0);
    assert_eq!(Edf.choose(&state, r).unwrap(), Some(0));
    assert_eq!(Nearest.choose(&state, r).unwrap(), Some(0));
    assert_eq!(BigMrta.choose(&state, r).unwrap(), Some(1));
    let big = run_episode(&inst, &mut BigMrta).unwrap();
    let edf = run_episode(&inst, &mut Edf).unwrap();
    assert_eq!((big.success, edf.success), (2, 1));
}

#[test]
fn edf_prefers_on_time_tasks_then_falls_back_to_the_earliest_deadline() {
    let inst = open_instance(
        40,
        1,
        json!({
            "map": "m", "speed": 1.0, "payload_types": 1,
            "robots": [{"id": "r", "cell": [0, 0], "capacity": [1.0]}],
            "tasks": [{"id": "hopeless", "cell": [30, 0], "workload": 1.0, "payload": 0, "deadline": 5.0},
                      {"id": "later", "cell": [20, 0], "workload": 1.0, "payload": 0, "deadline": 50.0},
                      {"id": "soon", "cell": [10, 0], "workload": 1.0, "payload": 0, "deadline": 40.0}]
        }),
    );
    let mut state = SimState::new(&inst);
    let r = state.decision_robot().unwrap();
    assert_eq!(Edf.choose(&state, r).unwrap(), Some(2), "earliest deadline among the on-time ones");
    assert_eq!(Nearest.choose(&state, r).unwrap(), Some(2), "nearest among the on-time ones");
    state.assign(r, 2).unwrap();
    state.assign(r, 1).unwrap();
    // only the hopeless task is left: both fall back to it
    assert_eq!(Edf.choose(&state, r).unwrap(), Some(0));
    assert_eq!(Nearest.choose(&state, r).unwrap(), Some(0));
}

#[test]
fn random_is_seeded_and_uniform_over_valid_tasks() {
    let inst = basic_instance("rooms-100-r8.map", 4, 30, 2);
    let run = |seed| run_episode(&inst, Heuristic::Random.build(seed).as_mut()).unwrap();
    assert_eq!(run(5), run(5));
    assert_ne!(run(5).robots, run(6).robots);
    // first choice over many seeds covers many tasks
    let mut first = std::collections::HashSet::new();
    for seed in 0..200 {
        let mut state = SimState::new(&inst);
        let r = state.decision_robot().unwrap();
        first.insert(Heuristic::Random.build(seed).choose(&state, r).unwrap().unwrap());
    }
    assert!(first.len() > 20, "only {} distinct first picks", first.len());
}

#[test]
fn all_policies_give_valid_schedules_on_generated_instances() {
    for (map, robots, tasks) in
        [("maze-100-c10.map", 7, 100), ("warehouse-100-s10.map", 4, 50), ("city-100-b12.map", 10, 60)]
    {
        for seed in 0..3 {
            let inst = basic_instance(map, robots, tasks, seed);
            let mut rates = Vec::new();
            for name in Heuristic::ALL {
                let s = run_episode(&inst, name.build(seed).as_mut()).unwrap();
                s.validate(&inst).unwrap_or_else(|e| panic!("{name} on {map}: {e}"));
                assert_eq!(s.unassigned.len(), 0);
                rates.push((name, s.success_rate));
            }
            let rate = |n| rates.iter().find(|(m, _)| *m == n).unwrap().1;
            assert!(rate(Heuristic::Edf) >= rate(Heuristic::Random), "{map}: {rates:?}");
        }
    }
}
