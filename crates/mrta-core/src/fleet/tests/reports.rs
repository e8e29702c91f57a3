//! What robots report is a fact: a task reported finished stays done, and a robot's route
//! and the map changes that cut it off start where it said it is.

use serde_json::json;

use super::*;

/// A 21x11 map with a wall at x = 10 and one door at (10, 5), open or blocked.
fn door_map(open: bool) -> Arc<RoutingMap> {
    let grid = Grid::from_fn(21, 11, move |c| c.x != 10 || (open && c.y == 5));
    Arc::new(RoutingMap::new("door", Arc::new(grid), Connectivity::Eight))
}

/// `r0` at (2, 5), west of the door, and `tasks` for it (payload 0); `r1` in the east corner
/// with a task of its own (payload 1), out of the way.
fn door_fleet(cache: &DistanceCache, tasks: serde_json::Value) -> (Fleet, Vec<Assignment>) {
    let routing = door_map(true);
    let mut tasks = tasks.as_array().unwrap().clone();
    tasks.push(json!({"id": "r1s", "cell": [19, 9], "workload": 1.0, "payload": 1, "deadline": 900.0}));
    let spec: InstanceSpec = serde_json::from_value(json!({
        "map": "door", "speed": 1.0, "payload_types": 2,
        "robots": [
            {"id": "r0", "cell": [2, 5], "capacity": [1.0, 0.0]},
            {"id": "r1", "cell": [20, 10], "capacity": [0.0, 1.0]}
        ],
        "tasks": tasks
    }))
    .unwrap();
    let instance = Instance::new(spec, &routing, cache).unwrap();
    Fleet::start(instance, routing, LIMITS, &mut Edf).unwrap()
}

fn door_task(id: &str, x: u32, deadline: f64) -> serde_json::Value {
    json!({"id": id, "cell": [x, 5], "workload": 4.0, "payload": 0, "deadline": deadline})
}

fn idle_at(robot: &str, time: f64, cell: Option<Cell>, finished: Option<&str>) -> Event {
    Event::Idle { robot: robot.into(), time, cell, finished: finished.map(String::from) }
}

fn success(fleet: &Fleet) -> usize {
    fleet.schedule("x").success
}

fn is_pending(fleet: &Fleet, task: &str) -> bool {
    let t = fleet.instance().tasks.iter().position(|t| t.id == task).unwrap();
    fleet.state().is_pending(t)
}

/// The door closes at `time` (checked first, as the map's owner does).
fn close_door(fleet: &mut Fleet, time: f64, cache: &DistanceCache) -> Vec<Assignment> {
    fleet.check_cells(time, &[Cell::new(10, 5)]).unwrap();
    let e = Event::CellsChanged { time, blocked: vec![Cell::new(10, 5)], freed: vec![] };
    fleet.apply(e, door_map(false), cache, &mut Edf).unwrap()
}

#[test]
fn a_task_reported_finished_early_stays_done_when_the_robot_leaves() {
    let (mut fleet, first, routing, cache) = started();
    // r0 finishes t0 early and gets t2; r1 finishes t1 early and has nothing left
    let r0_finish = first[0].finish.unwrap();
    let a = fleet.apply(idle_at("r0", r0_finish - 1.0, None, Some("t0")), routing.clone(), &cache, &mut Edf);
    assert_eq!(task_of(&a.unwrap(), "r0").as_deref(), Some("t2"));
    let r1_finish = first[1].finish.unwrap();
    let a = fleet.apply(idle_at("r1", r1_finish - 1.5, None, Some("t1")), routing.clone(), &cache, &mut Edf);
    assert_eq!(a.unwrap(), vec![Assignment::nothing("r1", r1_finish - 1.5)]);
    assert_eq!(success(&fleet), 3);
    // r1 leaves a moment later: t1 is done, not pending again
    let left = Event::RobotLeft { time: r1_finish - 1.0, robot: "r1".into() };
    assert!(fleet.apply(left, routing, &cache, &mut Edf).unwrap().is_empty());
    assert_eq!(fleet.pending_count(), 0);
    assert_eq!(success(&fleet), 3);
    let visits = fleet.schedule("x").robots[1].visits.clone();
    assert_eq!(visits.len(), 1, "{visits:?}");
    assert_eq!(visits[0].finish, r1_finish - 1.5, "done at the reported time");
}

#[test]
fn a_task_reported_finished_before_its_predicted_arrival_survives_a_map_change() {
    let cache = DistanceCache::default();
    let (mut fleet, first) = door_fleet(&cache, json!([door_task("over", 14, 100.0)]));
    let r0 = first.iter().find(|a| a.robot == "r0").unwrap();
    assert_eq!(r0.task.as_deref(), Some("over"), "{first:?}");
    let done = r0.arrive.unwrap() - 1.0;
    let a = fleet.apply(idle_at("r0", done, None, Some("over")), door_map(true), &cache, &mut Edf).unwrap();
    assert_eq!(a, vec![Assignment::nothing("r0", done)]);
    let before = success(&fleet);
    // the door closes behind r0: the task stays done, r0 stays where it did it
    let a = close_door(&mut fleet, done + 0.5, &cache);
    assert!(a.iter().all(|a| a.robot != "r0"), "r0 is not re-planned: {a:?}");
    assert!(!is_pending(&fleet, "over"), "a reported task is never pending again");
    assert_eq!(success(&fleet), before);
    assert_eq!(fleet.robots()[0].cell, Cell::new(14, 5), "r0 stands at the task's cell");
    let visit = &fleet.schedule("x").robots[0].visits[0];
    assert_eq!((visit.arrive, visit.finish), (done, done), "done at the reported time");
}

#[test]
fn a_robot_reporting_itself_beside_its_next_task_is_routed_from_there_and_keeps_it() {
    let cache = DistanceCache::default();
    let (mut fleet, first) =
        door_fleet(&cache, json!([door_task("west", 5, 50.0), door_task("east", 16, 300.0)]));
    assert_eq!(task_of(&first, "r0").as_deref(), Some("west"), "{first:?}");
    // r0 finished `west` and reports itself beyond the door, beside `east`
    let beside = Cell::new(15, 5);
    let a = fleet.apply(idle_at("r0", 40.0, Some(beside), Some("west")), door_map(true), &cache, &mut Edf);
    let a = a.unwrap();
    assert_eq!((task_of(&a, "r0").as_deref(), a[0].arrive), (Some("east"), Some(41.0)), "{a:?}");
    let routes = fleet.routes(&cache);
    let route = &routes.iter().find(|r| r.robot == "r0").unwrap().route;
    assert_eq!(route.as_slice(), [beside, Cell::new(16, 5)], "from where it said it is");
    // closing the door behind it changes nothing for r0
    let a = close_door(&mut fleet, 40.5, &cache);
    assert!(a.iter().all(|a| a.robot != "r0"), "r0 can still reach its task: {a:?}");
    assert!(!is_pending(&fleet, "east"));
    assert_eq!(fleet.robots()[0].task.as_deref(), Some("east"));
}

#[test]
fn a_robot_reporting_itself_across_the_wall_is_re_planned_when_the_door_closes() {
    let cache = DistanceCache::default();
    let (mut fleet, first) =
        door_fleet(&cache, json!([door_task("east1", 14, 50.0), door_task("east2", 16, 300.0)]));
    assert_eq!(task_of(&first, "r0").as_deref(), Some("east1"), "{first:?}");
    // r0 finished `east1` and reports itself back west; it gets `east2`, through the door
    let west = Cell::new(3, 5);
    let a = fleet.apply(idle_at("r0", 40.0, Some(west), Some("east1")), door_map(true), &cache, &mut Edf);
    assert_eq!(task_of(&a.unwrap(), "r0").as_deref(), Some("east2"));
    let routes = fleet.routes(&cache);
    assert_eq!(routes.iter().find(|r| r.robot == "r0").unwrap().route[0], west);
    // the door closes: `east2` is out of reach from where r0 set out, so it is pending again
    let a = close_door(&mut fleet, 41.0, &cache);
    assert_eq!(a, vec![Assignment::nothing("r0", 41.0)]);
    assert!(is_pending(&fleet, "east2"));
    assert_eq!(fleet.robots()[0].cell, west, "r0 waits where it set out from");
}
