//! The fleet without any transport: each event's effect, refusals that change nothing, and a
//! whole episode of idle events equal to the offline episode.

use std::sync::Arc;

use serde_json::json;

use super::*;
use crate::map::{Connectivity, Grid, read_map};
use crate::policy::{Edf, Heuristic, run_episode};
use crate::problem::{InstanceSpec, Preset, Robot, Task, generate_instance};

pub(crate) const LIMITS: FleetLimits = FleetLimits { robots: 10, tasks: 50 };

pub(crate) fn open_map(side: u32) -> Arc<RoutingMap> {
    Arc::new(RoutingMap::new("open", Arc::new(Grid::from_fn(side, side, |_| true)), Connectivity::Eight))
}

/// Two robots on a 20x20 open grid: `r0` does payload 0, `r1` payload 1.
pub(crate) fn small(routing: &RoutingMap, cache: &DistanceCache) -> Instance {
    let spec: InstanceSpec = serde_json::from_value(json!({
        "map": "open", "speed": 1.0, "payload_types": 2,
        "robots": [
            {"id": "r0", "cell": [0, 0], "capacity": [1.0, 0.0]},
            {"id": "r1", "cell": [19, 19], "capacity": [0.0, 1.0]}
        ],
        "tasks": [
            {"id": "t0", "cell": [2, 0], "workload": 1.0, "payload": 0, "deadline": 100.0},
            {"id": "t1", "cell": [17, 19], "workload": 1.0, "payload": 1, "deadline": 100.0},
            {"id": "t2", "cell": [5, 0], "workload": 1.0, "payload": 0, "deadline": 100.0}
        ]
    }))
    .unwrap();
    Instance::new(spec, routing, cache).unwrap()
}

fn started() -> (Fleet, Vec<Assignment>, Arc<RoutingMap>, DistanceCache) {
    let (routing, cache) = (open_map(20), DistanceCache::default());
    let instance = small(&routing, &cache);
    let (fleet, first) = Fleet::start(instance, routing.clone(), LIMITS, &mut Edf).unwrap();
    (fleet, first, routing, cache)
}

fn task_of(a: &[Assignment], robot: &str) -> Option<String> {
    a.iter().find(|a| a.robot == robot).and_then(|a| a.task.clone())
}

/// Everything a client can see of a fleet.
fn snapshot(f: &Fleet) -> String {
    let i = f.instance();
    format!("{:?} {:?} {:?} {:?} {}", f.robots(), f.schedule("x"), i.robots, i.tasks, f.revision())
}

#[test]
fn every_robot_gets_a_first_task_or_is_told_there_is_none() {
    let (fleet, first, _, _) = started();
    assert_eq!(first.len(), 2);
    assert_eq!(task_of(&first, "r0").as_deref(), Some("t0"));
    assert_eq!(task_of(&first, "r1").as_deref(), Some("t1"));
    assert_eq!(fleet.pending_count(), 1);
    assert!(fleet.robots().iter().all(|r| r.status == RobotStatus::Assigned));
}

#[test]
fn an_idle_robot_gets_its_next_task_and_then_nothing() {
    let (mut fleet, first, routing, cache) = started();
    let finish = first[0].finish.unwrap();
    let idle = |robot: &str, time| Event::idle(robot, time);
    let a = fleet.apply(idle("r0", finish), routing.clone(), &cache, &mut Edf).unwrap();
    assert_eq!(task_of(&a, "r0").as_deref(), Some("t2"));
    assert_eq!(a[0].arrive, Some(finish + 3.0));
    let a = fleet.apply(idle("r1", 10.0), routing, &cache, &mut Edf).unwrap();
    assert_eq!(a, vec![Assignment::nothing("r1", 10.0)]);
    assert_eq!(fleet.robots()[1].status, RobotStatus::Waiting);
}

#[test]
fn a_robot_reporting_another_cell_is_routed_from_there() {
    let (mut fleet, first, routing, cache) = started();
    let time = first[0].finish.unwrap();
    let e = Event::Idle { robot: "r0".into(), time, cell: Some(Cell::new(5, 3)), finished: None };
    let a = fleet.apply(e, routing, &cache, &mut Edf).unwrap();
    assert_eq!(task_of(&a, "r0").as_deref(), Some("t2"));
    // octile distance from (5, 3) to (5, 0)
    assert_eq!(a[0].arrive, Some(time + 3.0));
}

#[test]
fn an_added_task_wakes_a_waiting_robot_and_a_cancelled_one_is_gone() {
    let (mut fleet, _, routing, cache) = started();
    let idle = Event::idle("r1", 10.0);
    assert_eq!(fleet.apply(idle, routing.clone(), &cache, &mut Edf).unwrap()[0].task, None);
    let task = Task::new("t3", Cell::new(19, 10), 2.0, 1, 200.0);
    let a = fleet.apply(Event::TaskAdded { time: 12.0, task }, routing.clone(), &cache, &mut Edf).unwrap();
    assert_eq!(a.len(), 1);
    assert_eq!((a[0].robot.as_str(), a[0].task.as_deref(), a[0].time), ("r1", Some("t3"), 12.0));
    let cancel = Event::TaskCancelled { time: 13.0, task: "t2".into() };
    assert!(fleet.apply(cancel, routing, &cache, &mut Edf).unwrap().is_empty());
    assert!(fleet.instance().tasks.iter().all(|t| t.id != "t2"));
    assert_eq!(fleet.pending_count(), 0);
}

#[test]
fn a_robot_that_leaves_releases_its_task_and_one_that_joins_gets_work() {
    let (mut fleet, first, routing, cache) = started();
    // r0 leaves before finishing t0: t0 is pending again
    let left = Event::RobotLeft { time: 1.0, robot: "r0".into() };
    assert!(fleet.apply(left, routing.clone(), &cache, &mut Edf).unwrap().is_empty());
    assert_eq!(fleet.pending_count(), 2);
    assert!(first[0].finish.unwrap() > 1.0);
    let joined = Robot { id: "r2".into(), cell: Cell::new(3, 0), capacity: vec![1.0, 0.0] };
    let a = fleet.apply(Event::RobotJoined { time: 2.0, robot: joined }, routing, &cache, &mut Edf).unwrap();
    assert_eq!((a[0].robot.as_str(), a[0].task.as_deref(), a[0].time), ("r2", Some("t0"), 2.0));
    assert_eq!(fleet.robots()[0].status, RobotStatus::Left);
}

#[test]
fn a_new_capacity_applies_from_the_next_task() {
    let (mut fleet, first, routing, cache) = started();
    let change = Event::CapacityChanged { time: 0.5, robot: "r0".into(), capacity: vec![0.5, 0.0] };
    assert!(fleet.apply(change, routing.clone(), &cache, &mut Edf).unwrap().is_empty());
    let time = first[0].finish.unwrap();
    let a = fleet.apply(Event::idle("r0", time), routing, &cache, &mut Edf).unwrap();
    // workload 1 at capacity 0.5
    assert_eq!(a[0].finish.unwrap() - a[0].arrive.unwrap(), 2.0);
}

#[test]
fn a_new_map_revision_reroutes_the_fleet() {
    let (mut fleet, first, routing, cache) = started();
    // a wall at x = 4 with one gap at the bottom: t2 (5, 0) is now far from r0 (2, 0)
    let wall = Grid::from_fn(20, 20, |c| !(c.x == 4 && c.y < 19));
    let rebased = Arc::new(RoutingMap::new("open", Arc::new(wall), Connectivity::Eight));
    assert_ne!(rebased.revision(), routing.revision());
    assert_eq!(fleet.check_cells(1.0, &[Cell::new(4, 0)]).ok(), Some(()));
    let e = Event::CellsChanged { time: 1.0, blocked: vec![Cell::new(4, 0)], freed: vec![] };
    fleet.apply(e, rebased.clone(), &cache, &mut Edf).unwrap();
    assert_eq!(fleet.revision(), rebased.revision());
    let time = first[0].finish.unwrap();
    let a = fleet.apply(Event::idle("r0", time), rebased, &cache, &mut Edf).unwrap();
    assert!(a[0].arrive.unwrap() - time > 30.0, "{a:?}");
}

#[test]
fn refused_events_change_nothing() {
    let (mut fleet, first, routing, cache) = started();
    let finish = first[0].finish.unwrap();
    let task = |id: &str, cell: Cell, payload| Task::new(id, cell, 1.0, payload, 9.0);
    let refused: Vec<(Event, &str)> = vec![
        (Event::idle("nobody", 1.0), "robot"),
        (Event::idle("r0", f64::NAN), "time"),
        (
            Event::Idle { robot: "r0".into(), time: finish, cell: Some(Cell::new(20, 0)), finished: None },
            "cell",
        ),
        (Event::TaskAdded { time: 1.0, task: task("t0", Cell::new(1, 1), 0) }, "duplicate"),
        (Event::TaskAdded { time: 1.0, task: task("t9", Cell::new(1, 1), 2) }, "task.payload"),
        (Event::TaskCancelled { time: 1.0, task: "t0".into() }, "task"),
        (Event::TaskCancelled { time: 1.0, task: "t7".into() }, "not found"),
        (Event::CapacityChanged { time: 1.0, robot: "r0".into(), capacity: vec![1.0] }, "capacity"),
        (Event::RobotJoined { time: 1.0, robot: fleet.instance().robots[0].clone() }, "duplicate"),
    ];
    for (event, why) in refused {
        let before = snapshot(&fleet);
        let err = fleet.apply(event.clone(), routing.clone(), &cache, &mut Edf).unwrap_err();
        let field = match &err {
            FleetError::Invalid { field, .. } | FleetError::Conflict { field, .. } => field.as_str(),
            FleetError::Duplicate { .. } => "duplicate",
            FleetError::NotFound { .. } => "not found",
            other => panic!("{event:?}: {other}"),
        };
        assert_eq!(field, why, "{event:?}: {err}");
        assert_eq!(snapshot(&fleet), before, "{event:?}");
    }
    // r0 heads to t0 at (2, 0): that cell cannot be blocked
    let err = fleet.check_cells(1.0, &[Cell::new(9, 9), Cell::new(2, 0)]).unwrap_err();
    assert!(matches!(err, FleetError::Conflict { ref field, .. } if field == "blocked[1]"), "{err}");
    // r0 finishes t0 and gets t2 at `finish`: a repeat of that report (or one before it), or
    // one naming another task than t2, is stale and answers what r0 was told
    let idle = Event::idle("r0", finish);
    fleet.apply(idle, routing.clone(), &cache, &mut Edf).unwrap();
    let before = snapshot(&fleet);
    let naming =
        |done: &str| Event::Idle { robot: "r0".into(), time: 50.0, cell: None, finished: Some(done.into()) };
    for event in [Event::idle("r0", finish - 1.0), Event::idle("r0", finish), naming("t0"), naming("t1")] {
        let err = fleet.apply(event.clone(), routing.clone(), &cache, &mut Edf).unwrap_err();
        let FleetError::Stale { current, .. } = &err else { panic!("{event:?}: {err}") };
        assert_eq!((current.task.as_deref(), current.time), (Some("t2"), finish), "{event:?}");
        assert_eq!(snapshot(&fleet), before, "{event:?}");
    }
    // naming the right task is news
    let a = fleet.apply(naming("t2"), routing.clone(), &cache, &mut Edf).unwrap();
    assert_eq!(a, vec![Assignment::nothing("r0", 50.0)]);
}

#[test]
fn growing_past_the_limits_is_refused() {
    let (routing, cache) = (open_map(20), DistanceCache::default());
    let limits = FleetLimits { robots: 2, tasks: 3 };
    let (mut fleet, _) = Fleet::start(small(&routing, &cache), routing.clone(), limits, &mut Edf).unwrap();
    let task = Task::new("t9", Cell::new(1, 1), 1.0, 0, 9.0);
    let err =
        fleet.apply(Event::TaskAdded { time: 1.0, task }, routing.clone(), &cache, &mut Edf).unwrap_err();
    assert!(matches!(err, FleetError::TooLarge { what: "tasks", count: 4, limit: 3 }), "{err}");
    let robot = Robot { id: "r9".into(), cell: Cell::new(1, 1), capacity: vec![1.0, 1.0] };
    let err = fleet.apply(Event::RobotJoined { time: 1.0, robot }, routing, &cache, &mut Edf).unwrap_err();
    assert!(matches!(err, FleetError::TooLarge { what: "robots", .. }), "{err}");
}

/// Reports every robot idle when the fleet expects it, earliest first (ties: lowest index),
/// until none has work: the order the simulator decides in.
fn drive(fleet: &mut Fleet, routing: &Arc<RoutingMap>, cache: &DistanceCache, policy: &mut dyn Policy) {
    while let Some((robot, time)) = next_idle(fleet) {
        fleet.apply(Event::idle(robot, time), routing.clone(), cache, policy).unwrap();
    }
}

/// The robot the fleet expects to report idle next, and when: the earliest with a task.
pub(crate) fn next_idle(fleet: &Fleet) -> Option<(String, f64)> {
    let robots = fleet.robots();
    (robots.iter().filter(|r| r.status == RobotStatus::Assigned))
        .min_by(|a, b| a.time.total_cmp(&b.time))
        .map(|r| (r.id.clone(), r.time))
}

#[test]
fn idle_events_at_the_predicted_times_replay_the_offline_episode() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../maps/rooms-100-r8.map");
    let grid = Arc::new(read_map(&path).unwrap());
    let routing = Arc::new(RoutingMap::new("rooms", grid, Connectivity::Eight));
    let cache = DistanceCache::default();
    let mut params = Preset::Basic.params();
    (params.robots, params.tasks) = (4, 40);
    for seed in 0..3 {
        let spec = generate_instance(Preset::Basic, &params, routing.grid(), "map.map", seed).unwrap();
        let instance = Instance::new(spec, &routing, &cache).unwrap();
        for h in [Heuristic::Edf, Heuristic::Bigmrta, Heuristic::Random] {
            let name = h.as_str();
            let offline = run_episode(&instance, h.build(7).as_mut()).unwrap();
            let mut policy = h.build(7);
            let (mut fleet, _) =
                Fleet::start(instance.clone(), routing.clone(), LIMITS_BIG, policy.as_mut()).unwrap();
            drive(&mut fleet, &routing, &cache, policy.as_mut());
            let live = fleet.schedule(name);
            assert_eq!(live.robots, offline.robots, "{name}, seed {seed}");
            assert_eq!(live.success, offline.success, "{name}, seed {seed}");
            assert_eq!(fleet.pending_count(), offline.unassigned.len());
        }
    }
}

const LIMITS_BIG: FleetLimits = FleetLimits { robots: 200, tasks: 2000 };

/// A fleet driven by a live policy, its log recorded as a store would keep it.
struct Recording {
    fleet: Fleet,
    first: Vec<Assignment>,
    log: Vec<Logged>,
}

impl Recording {
    fn apply(
        &mut self,
        event: Event,
        routing: &Arc<RoutingMap>,
        cache: &DistanceCache,
        policy: &mut dyn Policy,
    ) {
        let reply = self.fleet.apply(event.clone(), routing.clone(), cache, policy).unwrap();
        self.log.push(Logged { event, revision: routing.revision(), reply });
    }
}

#[test]
fn a_fleet_restored_from_its_log_is_the_fleet_that_was() {
    let (routing, cache) = (open_map(20), DistanceCache::default());
    let instance = small(&routing, &cache);
    let mut live = Heuristic::Random.build(3);
    let (fleet, first) = Fleet::start(instance.clone(), routing.clone(), LIMITS_BIG, live.as_mut()).unwrap();
    let mut rec = Recording { fleet, first, log: Vec::new() };
    let task = Task::new("t3", Cell::new(10, 10), 2.0, 0, 90.0);
    rec.apply(Event::TaskAdded { time: 0.5, task }, &routing, &cache, live.as_mut());
    // the map changes: later entries are on another revision
    let wall = Arc::new(RoutingMap::new(
        "open",
        Arc::new(Grid::from_fn(20, 20, |c| c != Cell::new(4, 1))),
        Connectivity::Eight,
    ));
    let blocked = Event::CellsChanged { time: 1.0, blocked: vec![Cell::new(4, 1)], freed: vec![] };
    rec.apply(blocked, &wall, &cache, live.as_mut());
    for _ in 0..4 {
        let Some(r) = rec
            .fleet
            .robots()
            .into_iter()
            .filter(|r| r.status == RobotStatus::Assigned)
            .min_by(|a, b| a.time.total_cmp(&b.time))
        else {
            break;
        };
        rec.apply(Event::idle(r.id, r.time), &wall, &cache, live.as_mut());
    }
    let revisions = [routing.clone(), wall.clone()];
    let at = |rev: u64| revisions.iter().find(|m| m.revision() == rev).cloned();
    let start = (routing.revision(), rec.first.as_slice());
    let restored = Fleet::restore(instance.clone(), LIMITS_BIG, start, &rec.log, &at, &cache).unwrap();
    assert_eq!(snapshot(&restored), snapshot(&rec.fleet));
    assert!(rec.log.len() >= 4, "{:?}", rec.log);
    // a log that says something else is refused, not followed
    let mut forged = rec.log.clone();
    let decided = (forged.iter_mut().rev().flat_map(|l| l.reply.iter_mut()))
        .find(|a| a.finish.is_some())
        .expect("a decision in the log");
    decided.finish = decided.finish.map(|f| f + 1.0);
    let err = Fleet::restore(instance.clone(), LIMITS_BIG, start, &forged, &at, &cache).unwrap_err();
    assert!(matches!(err, RestoreError::Diverged { .. }), "{err}");
    let unknown = |_: u64| None;
    let err = Fleet::restore(instance, LIMITS_BIG, start, &rec.log, &unknown, &cache).unwrap_err();
    assert!(matches!(err, RestoreError::UnknownRevision(_)), "{err}");
}

#[test]
fn a_refused_event_on_a_new_map_revision_leaves_the_wake_to_the_next_accepted_one() {
    let cache = DistanceCache::default();
    let walled = |gap: bool| {
        let grid = Grid::from_fn(20, 20, move |c| c.x != 10 || (gap && c.y == 5));
        Arc::new(RoutingMap::new("walled", Arc::new(grid), Connectivity::Eight))
    };
    let (closed, open) = (walled(false), walled(true));
    let spec: InstanceSpec = serde_json::from_value(json!({
        "map": "walled", "speed": 1.0, "payload_types": 2,
        "robots": [{"id": "r0", "cell": [0, 0], "capacity": [1.0, 0.0]}],
        "tasks": [
            {"id": "far", "cell": [15, 5], "workload": 1.0, "payload": 0, "deadline": 100.0},
            {"id": "nobody", "cell": [1, 1], "workload": 1.0, "payload": 1, "deadline": 100.0}
        ]
    }))
    .unwrap();
    let instance = Instance::new(spec, &closed, &cache).unwrap();
    let (mut fleet, first) = Fleet::start(instance, closed, LIMITS, &mut Edf).unwrap();
    assert_eq!(first, vec![Assignment::nothing("r0", 0.0)], "the task is behind the wall");
    // the wall opens (another session's cells_changed); the first event on it is refused
    let err = fleet.apply(Event::idle("ghost", 1.0), open.clone(), &cache, &mut Edf).unwrap_err();
    assert!(matches!(err, FleetError::Invalid { .. }), "{err}");
    // the next accepted event wakes r0, which can reach the task now
    let cancel = Event::TaskCancelled { time: 2.0, task: "nobody".into() };
    let a = fleet.apply(cancel, open, &cache, &mut Edf).unwrap();
    assert_eq!(a.len(), 1, "{a:?}");
    assert_eq!((a[0].robot.as_str(), a[0].task.as_deref(), a[0].time), ("r0", Some("far"), 2.0));
}

#[test]
fn a_robot_whose_task_is_walled_off_by_a_map_change_is_re_planned_at_once() {
    let cache = DistanceCache::default();
    let walled = |wall: bool| {
        let grid = Grid::from_fn(20, 20, move |c| !(wall && c.x == 10));
        Arc::new(RoutingMap::new("walled", Arc::new(grid), Connectivity::Eight))
    };
    let (open, closed) = (walled(false), walled(true));
    let spec: InstanceSpec = serde_json::from_value(json!({
        "map": "walled", "speed": 1.0, "payload_types": 2,
        "robots": [{"id": "r0", "cell": [0, 0], "capacity": [1.0, 0.0]}, {"id": "r1", "cell": [19, 19], "capacity": [0.0, 1.0]}],
        "tasks": [
            {"id": "far", "cell": [18, 0], "workload": 1.0, "payload": 0, "deadline": 30.0},
            {"id": "near", "cell": [3, 3], "workload": 1.0, "payload": 0, "deadline": 90.0},
            {"id": "its", "cell": [19, 15], "workload": 1.0, "payload": 1, "deadline": 95.0},
            {"id": "spare", "cell": [19, 18], "workload": 1.0, "payload": 1, "deadline": 99.0}
        ]
    }))
    .unwrap();
    let instance = Instance::new(spec, &open, &cache).unwrap();
    let (mut fleet, first) = Fleet::start(instance, open, LIMITS, &mut Edf).unwrap();
    assert_eq!(task_of(&first, "r0").as_deref(), Some("far"), "{first:?}");
    // another session walls the map at x = 10 while r0 is on its way (it arrives at 18)
    let a = fleet.apply(Event::TaskCancelled { time: 2.0, task: "spare".into() }, closed, &cache, &mut Edf);
    let a = a.unwrap();
    let r0: Vec<_> = a.iter().filter(|a| a.robot == "r0").collect();
    assert_eq!(r0.len(), 1, "r0 is re-planned in this very reply: {a:?}");
    assert_eq!((r0[0].task.as_deref(), r0[0].time), (Some("near"), 2.0), "{a:?}");
    let far = fleet.instance().tasks.iter().position(|t| t.id == "far").unwrap();
    assert!(fleet.state().is_pending(far), "the walled-off task is pending again");
    // a robot on its side of the wall keeps its task
    assert!(a.iter().all(|a| a.robot != "r1"), "{a:?}");
}

mod plan;
mod reports;
