//! Fleet events beyond `idle` against the real server: tasks added and cancelled, robots
//! joining and leaving, capacities changing, and map cells blocked and freed mid-session.

use mrta_core::map::{Cell, DistanceCache, Grid};
use serde_json::{Value, json};

use crate::helpers::{Reply, Server, drive, error_of, instance, spawn, with};
use crate::helpers::{routing, shipped};

fn create(s: &Server, body: &Value) -> (String, Value) {
    let created = s.post("/v1/sessions", &with(body.clone(), "policy", json!("edf")));
    assert_eq!(created.status, 201, "{:?}", created.body);
    (created.body["id"].as_str().unwrap().to_string(), created.body["assignments"].clone())
}

fn event(s: &Server, id: &str, e: Value) -> Reply {
    s.post(&format!("/v1/sessions/{id}/events"), &e)
}

fn view(s: &Server, id: &str) -> Value {
    s.get(&format!("/v1/sessions/{id}")).body
}

fn first_blocked(grid: &Grid) -> [u32; 2] {
    let i = (0..grid.len()).find(|&i| !grid.is_free_index(i)).unwrap();
    let c = grid.cell(i);
    [c.x, c.y]
}

fn cell_of(v: &Value) -> Cell {
    Cell::new(v[0].as_u64().unwrap() as u32, v[1].as_u64().unwrap() as u32)
}

/// Exact grid distance between two cells of `grid`.
fn distance(grid: &Grid, from: Cell, to: Cell) -> Option<f64> {
    DistanceCache::default().field(&routing(grid.clone()), to)?.get(from)
}

/// A refused event answers `code` on `field` and changes nothing.
fn refused(s: &Server, id: &str, e: Value, code: &str, field: Option<&str>) {
    let before = view(s, id);
    let r = event(s, id, e.clone());
    assert_eq!(error_of(&r), (code, field), "{e}: {:?}", r.body);
    assert_eq!(view(s, id), before, "after {e}");
}

#[test]
fn tasks_are_cancelled_and_added_and_waiting_robots_take_new_ones() {
    let s = spawn(|_| {});
    let map = "warehouse-100-s10";
    let (body, local) = instance(map, 2, 6, 31);
    let (id, first) = create(&s, &body);
    let assigned: Vec<&str> = first.as_array().unwrap().iter().map(|a| a["task"].as_str().unwrap()).collect();
    let pending: Vec<&str> =
        local.tasks.iter().map(|t| t.id.as_str()).filter(|t| !assigned.contains(t)).collect();

    let r = event(&s, &id, json!({"type": "task_cancelled", "time": 0.0, "task": pending[0]}));
    assert_eq!((r.status, &r.body["assignments"]), (200, &json!([])), "{:?}", r.body);
    let v = view(&s, &id);
    assert_eq!((v["pending_tasks"].as_u64(), v["schedule"]["tasks"].as_u64()), (Some(3), Some(5)));
    refused(
        &s,
        &id,
        json!({"type": "task_cancelled", "time": 0.0, "task": assigned[0]}),
        "failed_precondition",
        Some("task"),
    );
    refused(&s, &id, json!({"type": "task_cancelled", "time": 0.0, "task": pending[0]}), "not_found", None);

    // every task done: both robots wait
    drive(&s, &id, &first, &local);
    let v = view(&s, &id);
    assert!(v["robots"].as_array().unwrap().iter().all(|r| r["status"] == "waiting"), "{v}");
    let idle_at: Vec<f64> =
        v["robots"].as_array().unwrap().iter().map(|r| r["time"].as_f64().unwrap()).collect();

    let grid = shipped(&format!("{map}.map"));
    let cell = local.tasks[0].cell;
    let t = idle_at.iter().copied().fold(0.0, f64::max) + 50.0;
    let task = json!({"id": "late-1", "cell": [cell.x, cell.y], "workload": 10.0, "payload": 0, "deadline": t + 1e4});
    let bad = |key: &str, value: Value| {
        let mut task = task.clone();
        task[key] = value;
        json!({"type": "task_added", "time": t, "task": task})
    };
    refused(&s, &id, bad("cell", json!(first_blocked(&grid))), "invalid_argument", Some("task.cell"));
    refused(&s, &id, bad("payload", json!(3)), "invalid_argument", Some("task.payload"));
    refused(&s, &id, bad("deadline", json!(-1.0)), "invalid_argument", Some("task.deadline"));
    refused(&s, &id, bad("id", json!(pending[1])), "already_exists", None);

    let r = event(&s, &id, json!({"type": "task_added", "time": t, "task": task}));
    assert_eq!(r.status, 200, "{:?}", r.body);
    let a = &r.body["assignments"].as_array().unwrap()[..];
    assert_eq!(a.len(), 1, "one robot takes the one new task: {a:?}");
    assert_eq!((a[0]["task"].as_str(), a[0]["time"].as_f64()), (Some("late-1"), Some(t)));
    // the robot that has waited longest goes, from where it stands
    let robot = (0..2).min_by(|&i, &j| idle_at[i].total_cmp(&idle_at[j])).unwrap();
    assert_eq!(a[0]["robot"].as_str(), Some(local.robots[robot].id.as_str()));
    let here = cell_of(&v["robots"][robot]["cell"]);
    let d = distance(&grid, here, cell).unwrap();
    assert!((a[0]["arrive"].as_f64().unwrap() - (t + d / local.speed)).abs() < 1e-9, "{a:?}");
    let v = view(&s, &id);
    assert_eq!((v["pending_tasks"].as_u64(), v["schedule"]["tasks"].as_u64()), (Some(0), Some(6)));
}

#[test]
fn robots_join_leave_and_come_back() {
    let s = spawn(|_| {});
    let (body, local) = instance("maze-100-c10", 2, 20, 32);
    let (id, first) = create(&s, &body);
    let cell = local.tasks[5].cell;
    let newcomer = json!({"id": "r-new", "cell": [cell.x, cell.y], "capacity": [1.0]});

    let r = event(&s, &id, json!({"type": "robot_joined", "time": 0.0, "robot": newcomer}));
    assert_eq!(r.status, 200, "{:?}", r.body);
    let a = &r.body["assignments"][0];
    assert_eq!((a["robot"].as_str(), a["time"].as_f64()), (Some("r-new"), Some(0.0)));
    assert!(a["task"].is_string(), "{a}");
    refused(&s, &id, json!({"type": "robot_joined", "time": 0.0, "robot": newcomer}), "already_exists", None);
    let mut bad = newcomer.clone();
    (bad["id"], bad["capacity"]) = (json!("r-other"), json!([1.0, 2.0]));
    refused(
        &s,
        &id,
        json!({"type": "robot_joined", "time": 0.0, "robot": bad}),
        "invalid_argument",
        Some("robot.capacity"),
    );

    // a robot leaves halfway to its task: the task is pending again
    let a0 = &first[0];
    let (robot, task) = (a0["robot"].as_str().unwrap(), a0["task"].as_str().unwrap());
    let halfway = a0["arrive"].as_f64().unwrap() / 2.0;
    let pending = view(&s, &id)["pending_tasks"].as_u64().unwrap();
    let r = event(&s, &id, json!({"type": "robot_left", "time": halfway, "robot": robot}));
    assert_eq!(r.status, 200, "{:?}", r.body);
    let v = view(&s, &id);
    assert_eq!(v["pending_tasks"].as_u64(), Some(pending + 1));
    assert!(v["schedule"]["unassigned"].as_array().unwrap().contains(&json!(task)), "{v}");
    let gone = v["robots"].as_array().unwrap().iter().find(|r| r["id"] == robot).unwrap();
    assert_eq!(gone["status"], "left");
    refused(
        &s,
        &id,
        json!({"type": "idle", "robot": robot, "time": 500.0}),
        "failed_precondition",
        Some("robot"),
    );
    refused(
        &s,
        &id,
        json!({"type": "robot_left", "time": 500.0, "robot": robot}),
        "failed_precondition",
        Some("robot"),
    );

    // back again, elsewhere
    let back = json!({"id": robot, "cell": [cell.x, cell.y], "capacity": [1.0]});
    let r = event(&s, &id, json!({"type": "robot_joined", "time": 600.0, "robot": back}));
    assert_eq!(r.status, 200, "{:?}", r.body);
    assert_eq!(r.body["assignments"][0]["robot"].as_str(), Some(robot));
    assert_eq!(r.body["assignments"][0]["time"].as_f64(), Some(600.0));
    let v = view(&s, &id);
    assert_eq!(v["robots"].as_array().unwrap().len(), 3);
}

#[test]
fn a_capacity_change_takes_effect_from_the_next_task() {
    let s = spawn(|_| {});
    let (body, local) = instance("warehouse-100-s10", 2, 10, 33);
    let (id, first) = create(&s, &body);
    let a0 = &first[0];
    let robot = a0["robot"].as_str().unwrap();
    let finish = a0["finish"].as_f64().unwrap();
    refused(
        &s,
        &id,
        json!({"type": "capacity_changed", "time": finish, "robot": robot, "capacity": [1.0, 1.0]}),
        "invalid_argument",
        Some("capacity"),
    );
    refused(
        &s,
        &id,
        json!({"type": "capacity_changed", "time": finish, "robot": robot, "capacity": [-1.0]}),
        "invalid_argument",
        Some("capacity[0]"),
    );
    refused(
        &s,
        &id,
        json!({"type": "capacity_changed", "time": finish, "robot": "ghost", "capacity": [1.0]}),
        "invalid_argument",
        Some("robot"),
    );

    // the payload is taken off: nothing it can do
    let r = event(
        &s,
        &id,
        json!({"type": "capacity_changed", "time": finish, "robot": robot, "capacity": [0.0]}),
    );
    assert_eq!((r.status, &r.body["assignments"]), (200, &json!([])), "{:?}", r.body);
    let r = event(&s, &id, json!({"type": "idle", "time": finish, "robot": robot}));
    assert_eq!(r.body["assignments"][0]["task"], Value::Null, "{:?}", r.body);
    // and put back, twice as strong: it is woken and works twice as fast
    let later = finish + 10.0;
    let r =
        event(&s, &id, json!({"type": "capacity_changed", "time": later, "robot": robot, "capacity": [2.0]}));
    let a = &r.body["assignments"][0];
    assert_eq!((a["robot"].as_str(), a["time"].as_f64()), (Some(robot), Some(later)), "{:?}", r.body);
    let task = local.tasks.iter().find(|t| Some(t.id.as_str()) == a["task"].as_str()).unwrap();
    let service = a["finish"].as_f64().unwrap() - a["arrive"].as_f64().unwrap();
    assert!((service - task.workload / 2.0).abs() < 1e-9, "service {service}, workload {}", task.workload);
}

#[test]
fn blocked_cells_reroute_every_session_on_the_map_and_freeing_them_restores_it() {
    let s = spawn(|_| {});
    let map = "rooms-100-r8";
    let (body, local) = instance(map, 3, 30, 34);
    let (id, first) = create(&s, &body);
    let (other, other_first) = create(&s, &body);
    let taken: Vec<&Value> = other_first.as_array().unwrap().iter().map(|a| &a["task"]).collect();
    let spare = local.tasks.iter().find(|t| !taken.contains(&&json!(t.id))).unwrap();
    let rev0 = s.get(&format!("/v1/maps/{map}")).body["revision"].clone();
    let v = view(&s, &id);
    let heading = v["robots"][0]["cell"].clone();
    refused(
        &s,
        &id,
        json!({"type": "cells_changed", "time": 1.0, "blocked": [heading]}),
        "failed_precondition",
        Some("blocked[0]"),
    );
    refused(
        &s,
        &id,
        json!({"type": "cells_changed", "time": 1.0, "blocked": [[500, 1]]}),
        "invalid_argument",
        Some("blocked[0]"),
    );
    assert_eq!(s.get(&format!("/v1/maps/{map}")).body["revision"], rev0, "a refused change leaves the map");

    // a wall down the middle, leaving the cells of robots and tasks free
    let mut grid = shipped(&format!("{map}.map"));
    let keep: Vec<Cell> = (v["robots"].as_array().unwrap().iter().map(|r| cell_of(&r["cell"])))
        .chain(local.tasks.iter().map(|t| t.cell))
        .collect();
    let wall: Vec<Cell> =
        (0..80).map(|y| Cell::new(50, y)).filter(|&c| grid.is_free(c) && !keep.contains(&c)).collect();
    let old = grid.clone();
    wall.iter().for_each(|&c| grid.set(c, false));
    let wall_json: Vec<Value> = wall.iter().map(|c| json!([c.x, c.y])).collect();
    let r = event(&s, &id, json!({"type": "cells_changed", "time": 1.0, "blocked": wall_json}));
    assert_eq!(r.status, 200, "{:?}", r.body);
    let rev1 = s.get(&format!("/v1/maps/{map}")).body["revision"].clone();
    assert_ne!(rev1, rev0);
    assert_eq!(view(&s, &id)["map_revision"], rev1);

    // the next decision uses the new distances
    let a0 = &first[0];
    let (robot, finish) = (a0["robot"].as_str().unwrap(), a0["finish"].as_f64().unwrap());
    let here = cell_of(&heading);
    let changed = local.tasks.iter().any(|t| distance(&old, here, t.cell) != distance(&grid, here, t.cell));
    assert!(changed, "the wall changes some distance from {here}");
    let r = event(&s, &id, json!({"type": "idle", "time": finish, "robot": robot}));
    let a = &r.body["assignments"][0];
    let task = local.tasks.iter().find(|t| Some(t.id.as_str()) == a["task"].as_str()).unwrap();
    let d = distance(&grid, here, task.cell).unwrap();
    assert!((a["arrive"].as_f64().unwrap() - (finish + d / local.speed)).abs() < 1e-9, "{a}, d = {d}");

    // the other session moves to the new revision at its next event
    assert_eq!(view(&s, &other)["map_revision"], rev0);
    event(&s, &other, json!({"type": "task_cancelled", "time": 1.0, "task": spare.id}));
    assert_eq!(view(&s, &other)["map_revision"], rev1);

    // freeing the wall gives back the original content, so the original revision
    let r = event(&s, &id, json!({"type": "cells_changed", "time": 2.0, "freed": wall_json}));
    assert_eq!(r.status, 200, "{:?}", r.body);
    assert_eq!(s.get(&format!("/v1/maps/{map}")).body["revision"], rev0);
}

#[test]
fn the_learned_policy_follows_a_changing_fleet() {
    let s = spawn(|_| {});
    let (body, local) = instance("warehouse-100-s10", 3, 20, 35);
    let created = s.post("/v1/sessions", &with(body, "policy", json!("e2an-basic")));
    assert_eq!(created.status, 201, "{:?}", created.body);
    let id = created.body["id"].as_str().unwrap().to_string();
    let mut handed: Vec<Value> = created.body["assignments"].as_array().unwrap().clone();
    let taken: Vec<&Value> = handed.iter().map(|a| &a["task"]).collect();
    let spare = local.tasks.iter().find(|t| !taken.contains(&&json!(t.id))).unwrap().id.clone();
    let (c0, c1) = (local.tasks[0].cell, local.tasks[1].cell);
    let events = [
        json!({"type": "robot_joined", "time": 0.0, "robot": {"id": "r-new", "cell": [c0.x, c0.y], "capacity": [1.5]}}),
        json!({"type": "task_added", "time": 5.0, "task": {"id": "n1", "cell": [c1.x, c1.y], "workload": 20.0, "payload": 0, "deadline": 400.0}}),
        json!({"type": "task_added", "time": 6.0, "task": {"id": "n2", "cell": [c0.x, c0.y], "workload": 5.0, "payload": 0, "deadline": 900.0}}),
        json!({"type": "task_cancelled", "time": 7.0, "task": spare}),
        json!({"type": "capacity_changed", "time": 8.0, "robot": "r-new", "capacity": [0.5]}),
        json!({"type": "cells_changed", "time": 9.0, "blocked": [[50, 50], [51, 50], [52, 50]]}),
    ];
    for e in events {
        let r = event(&s, &id, e.clone());
        assert_eq!(r.status, 200, "{e}: {:?}", r.body);
        handed.extend(r.body["assignments"].as_array().unwrap().iter().cloned());
    }
    // r-new joined after the instance's robots: its ties come after theirs
    drive(&s, &id, &Value::Array(handed), &local);
    let v = view(&s, &id);
    assert_eq!(v["pending_tasks"].as_u64(), Some(0), "{v}");
    let schedule = &v["schedule"];
    let done: usize =
        schedule["robots"].as_array().unwrap().iter().map(|p| p["visits"].as_array().unwrap().len()).sum();
    assert_eq!(
        (done, schedule["tasks"].as_u64()),
        (21, Some(21)),
        "20 + 2 added - 1 cancelled, each done once"
    );
}

/// A session of two robots and two tasks (workload 12, deadline 500) from the report.
fn report_session(s: &Server, map: &str, robots: [[u32; 2]; 2], tasks: [[u32; 2]; 2]) -> (String, Value) {
    let body = json!({
        "map_id": map, "policy": "edf", "speed": 1.0, "payload_types": 1,
        "robots": [
            {"id": "r0", "cell": robots[0], "capacity": [1.0]},
            {"id": "r1", "cell": robots[1], "capacity": [1.0]}
        ],
        "tasks": [
            {"id": "tA", "cell": tasks[0], "workload": 12.0, "payload": 0, "deadline": 500.0},
            {"id": "tB", "cell": tasks[1], "workload": 12.0, "payload": 0, "deadline": 500.0}
        ]
    });
    create(s, &body)
}

fn assignment_of<'a>(assignments: &'a Value, robot: &str) -> &'a Value {
    assignments.as_array().unwrap().iter().find(|a| a["robot"] == robot).unwrap()
}

fn robot_view(v: &Value, robot: &str) -> Value {
    v["robots"].as_array().unwrap().iter().find(|r| r["id"] == robot).unwrap().clone()
}

#[test]
fn a_task_reported_finished_early_is_never_released_when_its_robot_leaves() {
    let s = spawn(|_| {});
    let (id, first) = report_session(&s, "maze-100-c10", [[73, 47], [65, 87]], [[64, 45], [62, 68]]);
    let r0 = assignment_of(&first, "r0");
    assert_eq!(r0["task"], "tA", "{first}");
    let early = r0["finish"].as_f64().unwrap() - 2.0;
    let r = event(&s, &id, json!({"type": "idle", "robot": "r0", "time": early, "finished": "tA"}));
    assert_eq!((r.status, &r.body["assignments"][0]["task"]), (200, &Value::Null), "{:?}", r.body);
    let v = view(&s, &id);
    assert_eq!((v["pending_tasks"].as_u64(), v["schedule"]["success"].as_u64()), (Some(0), Some(2)), "{v}");
    // r0 leaves a second later: what it reported done stays done
    let r = event(&s, &id, json!({"type": "robot_left", "robot": "r0", "time": early + 1.0}));
    assert_eq!((r.status, &r.body["assignments"]), (200, &json!([])), "{:?}", r.body);
    let v = view(&s, &id);
    assert_eq!((v["pending_tasks"].as_u64(), v["schedule"]["success"].as_u64()), (Some(0), Some(2)), "{v}");
    let visits = &v["schedule"]["robots"][0]["visits"];
    assert_eq!((&visits[0]["task"], visits[0]["finish"].as_f64()), (&json!("tA"), Some(early)), "{v}");
    // r1 finishes tB: nothing is left for it, tA least of all
    let r1_finish = assignment_of(&first, "r1")["finish"].as_f64().unwrap();
    let r = event(&s, &id, json!({"type": "idle", "robot": "r1", "time": r1_finish, "finished": "tB"}));
    assert_eq!(r.body["assignments"][0]["task"], Value::Null, "{:?}", r.body);
}

/// A 21x11 map with a wall at x = 10 and one door at (10, 5), uploaded as `door`.
fn upload_door(s: &Server) {
    let rows: Vec<String> =
        (0..11).map(|y| (0..21).map(|x| if x == 10 && y != 5 { '@' } else { '.' }).collect()).collect();
    let map = format!("type octile\nheight 11\nwidth 21\nmap\n{}\n", rows.join("\n"));
    let r = s.post_text("/v1/maps?id=door", &map);
    assert!(r.status == 201 || r.status == 200, "{:?}", r.body);
}

fn close_door(s: &Server, id: &str, time: f64) -> Reply {
    let r = event(s, id, json!({"type": "cells_changed", "time": time, "blocked": [[10, 5]]}));
    assert_eq!(r.status, 200, "{:?}", r.body);
    r
}

#[test]
fn a_task_reported_finished_before_its_arrival_stays_done_when_the_door_closes() {
    let s = spawn(|_| {});
    upload_door(&s);
    // r0 west of the door, tA beyond it; r1 and tB on the east side
    let (id, first) = report_session(&s, "door", [[2, 5], [20, 10]], [[14, 5], [19, 9]]);
    let r0 = assignment_of(&first, "r0");
    assert_eq!(r0["task"], "tA", "{first}");
    let done = r0["arrive"].as_f64().unwrap() - 1.0;
    let r = event(&s, &id, json!({"type": "idle", "robot": "r0", "time": done, "finished": "tA"}));
    assert_eq!(r.body["assignments"][0]["task"], Value::Null, "{:?}", r.body);
    let success = view(&s, &id)["schedule"]["success"].clone();
    let r = close_door(&s, &id, done + 0.5);
    assert!(r.body["assignments"].as_array().unwrap().iter().all(|a| a["robot"] != "r0"), "{:?}", r.body);
    let v = view(&s, &id);
    assert_eq!(v["schedule"]["success"], success, "{v}");
    assert_eq!(v["schedule"]["robots"][0]["visits"][0]["task"], "tA", "{v}");
    assert_eq!(robot_view(&v, "r0")["cell"], json!([14, 5]), "r0 stands where it did tA: {v}");
}

/// On the door map: r0 has done tA and reports itself idle at `cell`; r1 left, so tB (at
/// (16, 5), beyond the door) is r0's next task. Returns the server, the session and the reply.
fn r0_reports_from(tasks: [[u32; 2]; 2], cell: [u32; 2]) -> (Server, String, Reply) {
    let s = spawn(|_| {});
    upload_door(&s);
    let (id, first) = report_session(&s, "door", [[2, 5], [20, 10]], tasks);
    assert_eq!(assignment_of(&first, "r0")["task"], "tA", "{first}");
    let r = event(&s, &id, json!({"type": "robot_left", "robot": "r1", "time": 0.5}));
    assert_eq!(r.status, 200, "{:?}", r.body);
    let idle = json!({"type": "idle", "robot": "r0", "time": 30.0, "cell": cell, "finished": "tA"});
    let r = event(&s, &id, idle);
    assert_eq!(r.body["assignments"][0]["task"], "tB", "{:?}", r.body);
    (s, id, r)
}

#[test]
fn routes_and_map_changes_start_where_a_robot_said_it_is() {
    // beyond the door, beside tB
    let (s, id, r) = r0_reports_from([[5, 5], [16, 5]], [15, 5]);
    assert_eq!(r.body["assignments"][0]["arrive"].as_f64(), Some(31.0), "{:?}", r.body);
    let routes = s.get(&format!("/v1/sessions/{id}/routes")).body;
    let r0 = routes["robots"].as_array().unwrap().iter().find(|r| r["robot"] == "r0").unwrap();
    assert_eq!(r0["route"], json!([[15, 5], [16, 5]]), "{routes}");
    let v = robot_view(&view(&s, &id), "r0");
    assert_eq!((&v["from"], v["since"].as_f64()), (&json!([15, 5]), Some(30.0)), "{v}");
    // the door closes behind it: r0 keeps tB
    let r = close_door(&s, &id, 30.5);
    assert!(r.body["assignments"].as_array().unwrap().iter().all(|a| a["robot"] != "r0"), "{:?}", r.body);
    assert_eq!(robot_view(&view(&s, &id), "r0")["task"], "tB");
}

#[test]
fn a_robot_that_reports_itself_across_the_wall_is_re_planned_when_the_door_closes() {
    // back west: tB is through the door
    let (s, id, _) = r0_reports_from([[14, 5], [16, 5]], [3, 5]);
    let r = close_door(&s, &id, 31.0);
    let a = r.body["assignments"].as_array().unwrap();
    assert_eq!(a.len(), 1, "{a:?}");
    assert_eq!((&a[0]["robot"], &a[0]["task"]), (&json!("r0"), &Value::Null), "{a:?}");
    let v = view(&s, &id);
    assert_eq!(v["pending_tasks"].as_u64(), Some(1), "{v}");
    assert_eq!(robot_view(&v, "r0")["cell"], json!([3, 5]), "r0 waits where it said it is: {v}");
}
