//! The plan policy driving a live fleet: followed as predicted, repaired when tasks come and go.

use std::time::{Duration, Instant};

use std::sync::Arc;

use crate::fleet::{Event, Fleet, FleetLimits};
use crate::map::DistanceCache;
use crate::map::RoutingMap;
use crate::policy::{Plan, PlanReport, PlanSpec, Policy};
use crate::problem::testing::scarce;
use crate::problem::{Instance, Task};

/// A fleet started by the plan policy `spec` on the scarce instance of `seed` (3 robots, 60
/// tasks), with what the plan predicted at its start.
struct Planned {
    instance: Instance,
    routing: Arc<RoutingMap>,
    cache: DistanceCache,
    policy: Plan,
    fleet: Fleet,
    predicted: PlanReport,
}

fn planned(spec: PlanSpec, seed: u64) -> Planned {
    let (instance, routing, cache) = scarce(seed);
    let mut policy = Plan::new(spec, seed);
    let limits = FleetLimits { robots: 10, tasks: 200 };
    let (fleet, _) = Fleet::start(instance.clone(), routing.clone(), limits, &mut policy).unwrap();
    let predicted = policy.planned().unwrap();
    Planned { instance, routing, cache, policy, fleet, predicted }
}

#[test]
fn a_plan_is_followed_and_repaired_when_tasks_come_and_go() {
    let Planned { instance, routing, cache, mut policy, mut fleet, predicted } =
        planned(PlanSpec { budget_ms: 50.0, improve_ms: 1.0 }, 5);
    // robots report idle when the plan said; at the third report a task comes in and the one
    // with the latest deadline (planned, not handed out yet) is cancelled
    let latest = instance.tasks.iter().max_by(|a, b| a.deadline.total_cmp(&b.deadline)).unwrap();
    let doomed = latest.id.clone();
    let cell = instance.tasks[0].cell;
    let mut events = 0;
    while let Some((robot, time)) = super::next_idle(&fleet) {
        events += 1;
        if events == 3 {
            let rush = Task::new("rush", cell, 5.0, 0, time + 400.0);
            let cancel = Event::TaskCancelled { time, task: doomed.clone() };
            for event in [Event::TaskAdded { time, task: rush }, cancel] {
                fleet.apply(event, routing.clone(), &cache, &mut policy).unwrap();
            }
        }
        fleet.apply(Event::idle(robot, time), routing.clone(), &cache, &mut policy).unwrap();
    }
    let schedule = fleet.schedule("plan");
    let done: Vec<&str> =
        schedule.robots.iter().flat_map(|r| r.visits.iter().map(|v| v.task.as_str())).collect();
    assert!(done.contains(&"rush"), "the new task was planned and handed out");
    assert!(!done.contains(&doomed.as_str()));
    assert_eq!(fleet.pending_count(), 0);
    // one task more and one fewer than planned: about what was predicted
    assert!(
        (schedule.success as f64 - predicted.predicted_on_time * 60.0).abs() <= 2.0,
        "{} vs {predicted:?}",
        schedule.success
    );
}

#[test]
fn a_plan_improved_between_events_is_never_worse_and_is_what_the_fleet_then_does() {
    // a short first search, then time between events to improve it
    let Planned { routing, cache, mut policy, mut fleet, predicted: before, .. } =
        planned(PlanSpec { budget_ms: 2.0, improve_ms: 0.0 }, 6);
    for _ in 0..10 {
        fleet.improve(&mut policy, Instant::now() + Duration::from_millis(20));
        let now = policy.planned().unwrap();
        assert!(now.predicted_on_time >= before.predicted_on_time, "{now:?} after {before:?}");
    }
    let after = policy.planned().unwrap();
    assert!(after.searched_ms >= before.searched_ms + 150.0, "{after:?} after {before:?}");
    assert!(after.improvements > before.improvements, "200 ms of search found nothing: {after:?}");
    assert_eq!(after.tasks, before.tasks, "the same pending tasks, in another order");
    // driven when it predicts, the fleet does what the improved plan said
    while let Some((robot, time)) = super::next_idle(&fleet) {
        fleet.apply(Event::idle(robot, time), routing.clone(), &cache, &mut policy).unwrap();
    }
    let success = fleet.schedule("plan").success as f64;
    assert_eq!(success, (after.predicted_on_time * 60.0).round(), "{after:?}");
}
