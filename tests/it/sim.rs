use mrta_core::policy::{Edf, Heuristic, Policy, run_episode};
use mrta_core::sim::{Location, Schedule, SimError, SimState};
use serde_json::json;

use crate::helpers::open_instance;

/// A 10 x 1 corridor: r0 at x=0 (capacity 2), r1 at x=9 (capacity 1), speed 2.
fn corridor(t2_deadline: f64) -> mrta_core::problem::Instance {
    open_instance(
        10,
        1,
        json!({
            "map": "m", "speed": 2.0, "payload_types": 1,
            "robots": [{"id": "r0", "cell": [0, 0], "capacity": [2.0]}, {"id": "r1", "cell": [9, 0], "capacity": [1.0]}],
            "tasks": [{"id": "t0", "cell": [2, 0], "workload": 4.0, "payload": 0, "deadline": 10.0},
                      {"id": "t1", "cell": [8, 0], "workload": 2.0, "payload": 0, "deadline": 3.0},
                      {"id": "t2", "cell": [5, 0], "workload": 1.0, "payload": 0, "deadline": t2_deadline}]
        }),
    )
}

#[test]
fn edf_episode_matches_hand_computed_times() {
    let inst = corridor(100.0);
    let s = run_episode(&inst, &mut Edf).unwrap();
    let got = serde_json::to_value(&s).unwrap();
    assert_eq!(
        got,
        json!({
            "policy": "edf",
            "robots": [
                {"id": "r0", "visits": [{"task": "t0", "arrive": 1.0, "start": 1.0, "finish": 3.0, "on_time": true}]},
                {"id": "r1", "visits": [{"task": "t1", "arrive": 0.5, "start": 0.5, "finish": 2.5, "on_time": true},
                                        {"task": "t2", "arrive": 4.0, "start": 4.0, "finish": 5.0, "on_time": true}]}
            ],
            "unassigned": [], "success": 3, "tasks": 3, "success_rate": 1.0, "weighted_success_rate": 1.0,
            "reward": (-(3.0f64 + 5.0) / 100.0).exp()
        })
    );
    s.validate(&inst).unwrap();
}

#[test]
fn a_late_task_is_done_but_fails_and_sets_the_reward() {
    let inst = corridor(2.9);
    let s = run_episode(&inst, &mut Edf).unwrap();
    assert_eq!((s.success, s.tasks), (2, 3));
    let late = &s.robots[1].visits[1];
    assert_eq!((late.task.as_str(), late.finish, late.on_time), ("t2", 5.0, false));
    assert!((s.reward - (-5.0 / 2.9)).abs() < 1e-12);
    s.validate(&inst).unwrap();
}

#[test]
fn decision_robot_is_earliest_then_lowest_index_and_robots_without_tasks_retire() {
    let inst = open_instance(
        6,
        1,
        json!({
            "map": "m", "speed": 1.0, "payload_types": 2,
            "robots": [{"id": "a", "cell": [0, 0], "capacity": [0.0, 1.0]}, {"id": "b", "cell": [5, 0], "capacity": [1.0, 0.0]}],
            "tasks": [{"id": "t", "cell": [3, 0], "workload": 1.0, "payload": 0, "deadline": 50.0},
                      {"id": "u", "cell": [4, 0], "workload": 1.0, "payload": 0, "deadline": 50.0}]
        }),
    );
    let mut state = SimState::new(&inst);
    // both at time 0: "a" has the lower index but no valid task, so it retires and "b" decides
    assert_eq!(state.peek_decision_robot(), Some(0));
    assert_eq!(state.decision_robot(), Some(1));
    assert!(!state.robot(0).active);
    assert_eq!(state.mask(1), vec![true, true]);
    let v = state.assign(1, 1).unwrap();
    assert_eq!((v.arrive, v.finish), (1.0, 2.0));
    assert_eq!(state.robot(1).at, Location::Task(1));
    assert_eq!(state.mask(1), vec![true, false]);
    assert_eq!(
        state.assign(1, 1),
        Err(SimError::InvalidTask { robot: 1, task: 1, reason: "it is not pending" })
    );
    assert_eq!(
        state.assign(0, 0),
        Err(SimError::InvalidTask { robot: 0, task: 0, reason: "the robot is not equipped for its payload" })
    );
    assert_eq!(state.assign(0, 7), Err(SimError::NoSuchTask { task: 7, tasks: 2 }));
    state.assign(1, 0).unwrap();
    assert_eq!(state.decision_robot(), None, "no task pending ends the episode");
}

#[test]
fn unservable_and_unreachable_tasks_stay_unassigned() {
    // a wall at x = 3 cuts t_far off; t_heavy needs payload 1, which nobody carries
    let spec = json!({
        "map": "m", "speed": 1.0, "payload_types": 2,
        "robots": [{"id": "r", "cell": [0, 0], "capacity": [1.0, 0.0]}],
        "tasks": [{"id": "t_near", "cell": [1, 0], "workload": 1.0, "payload": 0, "deadline": 10.0},
                  {"id": "t_far", "cell": [5, 0], "workload": 1.0, "payload": 0, "deadline": 10.0},
                  {"id": "t_heavy", "cell": [2, 0], "workload": 1.0, "payload": 1, "deadline": 10.0}]
    });
    let spec: mrta_core::problem::InstanceSpec = serde_json::from_value(spec).unwrap();
    let map = crate::helpers::routing(mrta_core::map::Grid::from_fn(6, 1, |c| c.x != 3));
    let inst =
        mrta_core::problem::Instance::new(spec, &map, &mrta_core::map::DistanceCache::default()).unwrap();
    assert_eq!(inst.warnings().len(), 2);
    let s = run_episode(&inst, &mut Edf).unwrap();
    assert_eq!(s.unassigned, vec!["t_far", "t_heavy"]);
    assert_eq!(s.success, 1);
    // each never-assigned task adds -1
    assert_eq!(s.reward, -2.0);
    s.validate(&inst).unwrap();
}

#[test]
fn validate_catches_tampering() {
    let inst = corridor(100.0);
    let good = run_episode(&inst, &mut Edf).unwrap();
    let tamper = |f: &dyn Fn(&mut Schedule)| {
        let mut s = good.clone();
        f(&mut s);
        s.validate(&inst).unwrap_err()
    };
    assert!(tamper(&|s| s.robots[0].visits[0].finish = 2.9).contains("derived"));
    assert!(tamper(&|s| s.robots[1].visits[1].on_time = false).contains("on_time"));
    assert!(tamper(&|s| s.unassigned.push("t0".into())).contains("listed twice"));
    assert!(
        tamper(&|s| {
            s.robots[1].visits.pop();
        })
        .contains("neither visited nor unassigned")
    );
    assert!(
        tamper(&|s| {
            let v = s.robots[1].visits.pop().unwrap();
            s.unassigned.push(v.task);
        })
        .contains("could serve it")
    );
    assert!(tamper(&|s| s.success = 2).contains("listed success 2"));
    assert!(tamper(&|s| s.reward = 0.5).contains("reward"));
    assert!(tamper(&|s| s.robots.swap(0, 1)).contains("expected"));
}

/// Breaks the rules on purpose.
struct Cheater;

impl Policy for Cheater {
    fn name(&self) -> &str {
        "cheater"
    }
    fn choose(
        &mut self,
        _: &SimState<'_>,
        _: usize,
    ) -> Result<Option<usize>, mrta_core::policy::PolicyError> {
        Ok(Some(99))
    }
}

#[test]
fn a_policy_that_picks_an_invalid_task_is_an_error() {
    let err = run_episode(&corridor(100.0), &mut Cheater).unwrap_err();
    assert_eq!(err.to_string(), "policy cheater: task index 99 is out of range (3 tasks)");
}

#[test]
fn every_policy_finishes_every_servable_task() {
    let inst = corridor(100.0);
    for name in Heuristic::ALL {
        let s = run_episode(&inst, name.build(1).as_mut()).unwrap();
        let done: usize = s.robots.iter().map(|r| r.visits.len()).sum();
        assert_eq!(done, 3, "{name}");
        s.validate(&inst).unwrap();
    }
}

#[test]
fn a_plan_is_scored_by_the_simulator_and_leftovers_go_to_the_robot_free_first() {
    use mrta_core::sim::{Plans, schedule_from_plans};
    let inst = corridor(100.0);
    let plans: Plans = [("r0".to_string(), vec!["t1".to_string()])].into();
    let s = schedule_from_plans(&inst, &plans, "plan").unwrap();
    s.validate(&inst).unwrap();
    let visits =
        |r: usize| s.robots[r].visits.iter().map(|v| (v.task.as_str(), v.finish)).collect::<Vec<_>>();
    // r0 goes 8 cells to t1 (late: 5 > 3); leftovers by deadline: t0 to r1 (free at 0), t2 to r0
    assert_eq!(visits(0), [("t1", 5.0), ("t2", 7.0)]);
    assert_eq!(visits(1), [("t0", 7.5)]);
    assert_eq!(s.success, 2);
    for (plans, expect) in [
        (vec![("r0", vec!["t9"])], "unknown task"),
        (vec![("r0", vec!["t0", "t0"])], "not pending"),
        (vec![("r7", vec!["t0"])], "unknown robot"),
    ] {
        let plans: Plans = plans
            .into_iter()
            .map(|(r, ts)| (r.to_string(), ts.into_iter().map(String::from).collect()))
            .collect();
        let err = schedule_from_plans(&inst, &plans, "plan").unwrap_err();
        assert!(err.contains(expect), "{err}");
    }
}
