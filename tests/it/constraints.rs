//! Task constraints: a task's `robots` list (only these may take it; one pins it) and its
//! `priority` (its weight in `weighted_success_rate`), offline, in every policy, and live.

use mrta_core::map::DistanceCache;
use mrta_core::policy::{BigMrta, Catalog, Device, Edf, Policy, anytime_solve, run_episode};
use mrta_core::problem::{Constraints, Instance, Preset, constrain, generate_instance};
use mrta_core::sim::{Schedule, SimState};
use serde_json::{Value, json};

use crate::helpers::{error_of, instance, mrta, open_instance, routing, shipped, spawn, stderr, with};

/// A generated instance of `preset` with `share` of its tasks restricted to 1 to `max` robots
/// and priorities 1, 2 or 5.
fn constrained(
    preset: Preset,
    robots: usize,
    tasks: usize,
    seed: u64,
    (share, max): (f64, usize),
) -> Instance {
    let map = routing(shipped("warehouse-100-s10.map"));
    let mut p = preset.params();
    (p.robots, p.tasks) = (robots, tasks);
    let mut spec = generate_instance(preset, &p, map.grid(), "map.map", seed).unwrap();
    let c = Constraints { allowed_share: share, allowed_max: max, priorities: vec![1.0, 2.0, 5.0] };
    constrain(&mut spec, &c, seed);
    Instance::new(spec, &map, &DistanceCache::default()).unwrap()
}

/// Every visit of `s` is by a robot its task allows; the schedule is valid.
fn respects(inst: &Instance, s: &Schedule, what: &str) {
    s.validate(inst).unwrap_or_else(|e| panic!("{what}: {e}"));
    for plan in &s.robots {
        for v in &plan.visits {
            let task = inst.tasks.iter().find(|t| t.id == v.task).unwrap();
            assert!(task.allows(&plan.id), "{what}: {} did {} (robots {:?})", plan.id, v.task, task.robots);
        }
    }
}

#[test]
fn no_policy_ever_gives_a_task_to_a_robot_outside_its_list() {
    let catalog = Catalog::open(std::path::Path::new("models"), Device::Cpu, false);
    let mut restricted_done = 0;
    for (preset, robots) in [(Preset::Basic, 5), (Preset::Payload, 8)] {
        for (seed, limits) in [(1, (0.3, 3)), (2, (0.7, 2)), (3, (1.0, 1))] {
            let inst = constrained(preset, robots, 30, seed, limits);
            let mut names: Vec<String> = (catalog.list().into_iter())
                .filter(|p| p.payload_types.is_none_or(|k| k == inst.payload_types))
                .map(|p| p.name)
                .collect();
            names.push("rollout:guide=edf,base=bigmrta,k=3".into());
            names.retain(|n| n != "rollout" || preset == Preset::Basic);
            let models = names.iter().filter(|n| n.starts_with("e2an") || n.starts_with("ff")).count();
            assert!(models >= 2, "the bundled models are in the list: {names:?}");
            for name in &names {
                let (_, mut policy) = catalog.build(Some(name), seed).unwrap();
                let s = run_episode(&inst, policy.as_mut()).unwrap();
                respects(&inst, &s, &format!("{name}, {preset:?} seed {seed}"));
                restricted_done += (s.robots.iter().flat_map(|p| &p.visits))
                    .filter(|v| inst.tasks.iter().any(|t| t.id == v.task && t.robots.is_some()))
                    .count();
            }
            let budget = mrta_core::policy::Budget::from_now(std::time::Duration::from_millis(60));
            let guide = || Ok::<_, mrta_core::policy::EpisodeError>(Box::new(Edf) as Box<dyn Policy>);
            let (s, _) = anytime_solve(&inst, &mut Edf, guide, budget).unwrap();
            respects(&inst, &s, &format!("anytime, {preset:?} seed {seed}"));
        }
    }
    assert!(restricted_done > 100, "restricted tasks were done {restricted_done} times");
}

#[test]
fn a_pinned_task_goes_to_its_robot_even_when_another_is_closer() {
    let inst = open_instance(
        30,
        1,
        json!({
            "map": "m", "speed": 1.0, "payload_types": 1,
            "robots": [{"id": "near", "cell": [1, 0], "capacity": [1.0]}, {"id": "far", "cell": [20, 0], "capacity": [1.0]}],
            "tasks": [{"id": "pinned", "cell": [0, 0], "workload": 1.0, "payload": 0, "deadline": 50.0, "robots": ["far"]},
                      {"id": "open", "cell": [25, 0], "workload": 1.0, "payload": 0, "deadline": 50.0}]
        }),
    );
    let mut state = SimState::new(&inst);
    assert_eq!(state.mask(0), vec![false, true]);
    let err = state.assign(0, 0).unwrap_err().to_string();
    assert!(err.contains("`robots` list"), "{err}");
    for mut policy in [Box::new(Edf) as Box<dyn Policy>, Box::new(BigMrta)] {
        let s = run_episode(&inst, policy.as_mut()).unwrap();
        respects(&inst, &s, policy.name());
        let far: Vec<&str> = s.robots[1].visits.iter().map(|v| v.task.as_str()).collect();
        assert!(far.contains(&"pinned"), "{}: {far:?}", policy.name());
    }
}

/// One robot between two tasks of the same deadline; `priority` is the second task's.
fn tie(priority: f64) -> Instance {
    open_instance(
        30,
        1,
        json!({
            "map": "m", "speed": 1.0, "payload_types": 1,
            "robots": [{"id": "r", "cell": [10, 0], "capacity": [1.0]}],
            "tasks": [{"id": "a", "cell": [9, 0], "workload": 1.0, "payload": 0, "deadline": 3.0},
                      {"id": "b", "cell": [12, 0], "workload": 1.0, "payload": 0, "deadline": 3.0, "priority": priority}]
        }),
    )
}

#[test]
fn priorities_break_edf_ties_weigh_bigmrta_and_make_the_weighted_rate() {
    // b is farther (it finishes at 3, a at 2): BiG-MRTA's damped weight (20^0.15 = 1.57) has to
    // outweigh the 1.4 of its incentive's fall with the finish time
    for (priority, first) in [(1.0, 0), (20.0, 1)] {
        let inst = tie(priority);
        let state = SimState::new(&inst);
        assert_eq!(Edf.choose(&state, 0).unwrap(), Some(first), "edf, priority {priority}");
        assert_eq!(BigMrta.choose(&state, 0).unwrap(), Some(first), "bigmrta, priority {priority}");
        // only the first task is on time: the weighted rate counts its weight
        let s = run_episode(&inst, &mut Edf).unwrap();
        assert_eq!(s.success, 1);
        let want = if first == 0 { 1.0 / (1.0 + priority) } else { priority / (1.0 + priority) };
        assert!((s.weighted_success_rate - want).abs() < 1e-12, "{} != {want}", s.weighted_success_rate);
        assert!((s.success_rate - 0.5).abs() < 1e-12);
        s.validate(&inst).unwrap();
        let mut tampered = s.clone();
        tampered.weighted_success_rate = 0.5 + f64::from(first == 0) * 0.25;
        assert!(tampered.validate(&inst).unwrap_err().contains("weighted"));
    }
}

#[test]
fn a_schedule_that_breaks_a_robots_list_fails_validation() {
    let inst = tie(1.0);
    let mut spec = inst.to_spec(false);
    spec.robots.push(mrta_core::problem::Robot {
        id: "s".into(),
        cell: mrta_core::map::Cell::new(0, 0),
        capacity: vec![1.0],
    });
    spec.tasks[1].robots = Some(vec!["s".into()]);
    let other = Instance::new(
        spec,
        &routing(mrta_core::map::Grid::from_fn(30, 1, |_| true)),
        &DistanceCache::default(),
    )
    .unwrap();
    let mut s = run_episode(&other, &mut Edf).unwrap();
    respects(&other, &s, "edf");
    // hand robot s's task to r
    let moved = s.robots[1].visits.pop().unwrap();
    s.robots[0].visits.push(moved);
    let err = s.validate(&other).unwrap_err();
    assert!(err.contains("robots list"), "{err}");
}

#[test]
fn bad_robots_lists_and_priorities_are_named() {
    let base = json!({
        "map": "m", "speed": 1.0, "payload_types": 1,
        "robots": [{"id": "r0", "cell": [0, 0], "capacity": [1.0]}, {"id": "r1", "cell": [1, 0], "capacity": [0.0]}],
        "tasks": [{"id": "t0", "cell": [2, 0], "workload": 1.0, "payload": 0, "deadline": 9.0}]
    });
    let map = routing(mrta_core::map::Grid::from_fn(5, 1, |_| true));
    let check = |edit: Value| {
        let mut spec = base.clone();
        for (k, v) in edit.as_object().unwrap() {
            spec["tasks"][0][k] = v.clone();
        }
        let spec: mrta_core::problem::InstanceSpec = serde_json::from_value(spec).unwrap();
        Instance::new(spec, &map, &DistanceCache::default()).map(|i| i.warnings()).map_err(|e| e.to_string())
    };
    let cases = [
        (json!({"robots": ["ghost"]}), "tasks[0].robots[0]: no robot \"ghost\""),
        (json!({"robots": []}), "tasks[0].robots: must name at least one robot"),
        (json!({"robots": ["r0", "r0"]}), "tasks[0].robots[1]: robot \"r0\" is listed twice"),
        (json!({"priority": 0.0}), "tasks[0].priority: must be in"),
        (json!({"priority": -2.0}), "tasks[0].priority: must be in"),
    ];
    for (edit, want) in cases {
        let err = check(edit.clone()).unwrap_err();
        assert!(err.starts_with(want), "{edit}: {err}");
    }
    // allowed only to a robot that is not equipped: unservable, a warning
    let warnings = check(json!({"robots": ["r1"]})).unwrap();
    assert_eq!(warnings.len(), 1);
    assert!(warnings[0].message.contains("none of its allowed robots [\"r1\"]"), "{}", warnings[0]);
    assert!(check(json!({"robots": ["r0"], "priority": 5.0})).unwrap().is_empty());
}

#[test]
fn scenario_gen_writes_constrained_instances_over_the_same_base() {
    let dir = tempfile::tempdir().unwrap();
    let (plain, constrained) = (dir.path().join("plain"), dir.path().join("constrained"));
    let map = crate::helpers::maps_dir().join("rooms-100-r8.map");
    let gen_args = |out: &std::path::Path, extra: &[&str]| {
        let mut args: Vec<String> =
            ["scenario", "gen", "--preset", "payload", "--robots", "8", "--tasks", "40"]
                .map(String::from)
                .into();
        args.extend(["--count", "3", "--seed", "4", "--map"].map(String::from));
        args.push(map.to_string_lossy().into_owned());
        args.push("--out".into());
        args.push(out.to_string_lossy().into_owned());
        args.extend(extra.iter().map(|s| s.to_string()));
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        mrta(&args)
    };
    let o = gen_args(&plain, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = gen_args(&constrained, &["--allowed-share", "0.3", "--priorities", "1,2,5"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let read = |dir: &std::path::Path| -> Value {
        serde_json::from_str(&std::fs::read_to_string(dir.join("instance-0001.json")).unwrap()).unwrap()
    };
    let (a, b) = (read(&plain), read(&constrained));
    assert_eq!(a["robots"], b["robots"]);
    let tasks = b["tasks"].as_array().unwrap();
    let restricted: Vec<&Value> = tasks.iter().filter(|t| t.get("robots").is_some()).collect();
    assert!((4..=24).contains(&restricted.len()), "{} of 40 restricted", restricted.len());
    for (t, base) in tasks.iter().zip(a["tasks"].as_array().unwrap()) {
        assert_eq!((&t["cell"], &t["deadline"]), (&base["cell"], &base["deadline"]));
        if let Some(robots) = t.get("robots") {
            let n = robots.as_array().unwrap().len();
            assert!((1..=3).contains(&n), "{t}");
        }
        let p = t.get("priority").and_then(Value::as_f64).unwrap_or(1.0);
        assert!([1.0, 2.0, 5.0].contains(&p), "{t}");
    }
    for bad in [["--allowed-share", "1.5"], ["--priorities", "1,0"], ["--priorities", "x"]] {
        let o = gen_args(&dir.path().join("bad"), &bad);
        assert_eq!(o.status.code(), Some(2), "{bad:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(bad[0]), "{bad:?}: {}", stderr(&o));
    }
    // evaluated, the CSV has the weighted rate
    let csv = dir.path().join("eval.csv");
    let o =
        mrta(&["eval", "--policy", "bigmrta", constrained.to_str().unwrap(), "--csv", csv.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = std::fs::read_to_string(&csv).unwrap();
    assert!(text.lines().next().unwrap().contains(",success_rate,weighted_success_rate,"), "{text}");
}

fn create(s: &crate::helpers::Server, body: &Value) -> (String, Value) {
    let created = s.post("/v1/sessions", &with(body.clone(), "policy", json!("edf")));
    assert_eq!(created.status, 201, "{:?}", created.body);
    (created.body["id"].as_str().unwrap().to_string(), created.body["assignments"].clone())
}

#[test]
fn live_sessions_take_constraints_on_added_tasks_and_change_them_on_pending_ones() {
    let s = spawn(|_| {});
    // two robots and one task: one robot waits with nothing to do
    let (body, local) = instance("warehouse-100-s10", 2, 1, 41);
    let (id, first) = create(&s, &body);
    let event = |e: Value| s.post(&format!("/v1/sessions/{id}/events"), &e);
    let busy = first.as_array().unwrap().iter().find(|a| a["task"].is_string()).unwrap()["robot"].clone();
    let busy = busy.as_str().unwrap();
    let waiting = local.robots.iter().map(|r| r.id.as_str()).find(|r| *r != busy).unwrap();
    let cell = json!(local.tasks[0].cell);
    let task = |id: &str, robots: Value| json!({"id": id, "cell": cell, "workload": 1.0, "payload": 0, "deadline": 1e6, "robots": robots});

    // a task for the busy robot only: the waiting one does not take it
    let r = event(json!({"type": "task_added", "time": 1.0, "task": task("mine", json!([busy]))}));
    assert_eq!((r.status, &r.body["assignments"]), (200, &json!([])), "{:?}", r.body);
    let r = event(json!({"type": "task_added", "time": 1.0, "task": task("x", json!(["ghost"]))}));
    assert_eq!(error_of(&r), ("invalid_argument", Some("task.robots[0]")), "{:?}", r.body);

    // refused changes name what is wrong and change nothing
    let change = |task: &str, robots: Value, priority: Value| json!({"type": "task_constraints_changed", "time": 2.0, "task": task, "robots": robots, "priority": priority});
    let before = s.get(&format!("/v1/sessions/{id}")).body;
    for (e, want) in [
        (change("mine", json!(["ghost"]), json!(1.0)), ("invalid_argument", Some("robots[0]"))),
        (change("mine", json!([waiting]), json!(0.0)), ("invalid_argument", Some("priority"))),
        (change("nope", json!([waiting]), json!(1.0)), ("not_found", None)),
        (
            change(local.tasks[0].id.as_str(), json!([waiting]), json!(1.0)),
            ("failed_precondition", Some("task")),
        ),
    ] {
        let r = event(e.clone());
        assert_eq!(error_of(&r), want, "{e}: {:?}", r.body);
    }
    assert_eq!(s.get(&format!("/v1/sessions/{id}")).body, before);

    // re-pinned to the waiting robot: it takes the task at once
    let r = event(change("mine", json!([waiting]), json!(5.0)));
    assert_eq!(r.status, 200, "{:?}", r.body);
    let got = r.body["assignments"].as_array().unwrap();
    assert_eq!(got.len(), 1, "{got:?}");
    assert_eq!((got[0]["robot"].as_str(), got[0]["task"].as_str()), (Some(waiting), Some("mine")));
    let view = s.get(&format!("/v1/sessions/{id}")).body;
    assert!(view["schedule"]["weighted_success_rate"].is_number(), "{view}");
}

#[test]
fn constraints_survive_a_restart_and_hold_to_the_end_of_the_session() {
    let dir = tempfile::tempdir().unwrap();
    let url = crate::store::sqlite(dir.path());
    let s = spawn(|c| c.store = url.clone());
    let local = constrained(Preset::Basic, 4, 24, 7, (0.5, 2));
    let mut body = serde_json::to_value(local.to_spec(false)).unwrap();
    let obj = body.as_object_mut().unwrap();
    obj.remove("map");
    obj.insert("map_id".into(), json!("warehouse-100-s10"));
    let created = s.post("/v1/sessions", &with(body, "policy", json!("bigmrta")));
    assert_eq!(created.status, 201, "{:?}", created.body);
    let id = created.body["id"].as_str().unwrap().to_string();
    let mut driver = crate::store::Driver::new(&id, &created.body["assignments"], &local);
    let events = format!("/v1/sessions/{id}/events");
    // a pending task re-pinned, before the first idle report
    let assigned: Vec<&str> =
        created.body["assignments"].as_array().unwrap().iter().filter_map(|a| a["task"].as_str()).collect();
    let pending = local.tasks.iter().find(|t| !assigned.contains(&t.id.as_str())).unwrap();
    let pin = json!({"type": "task_constraints_changed", "time": 0.0, "task": pending.id, "robots": [local.robots[3].id], "priority": 5.0});
    let r = s.post(&events, &pin);
    driver.answered(pin, &r);
    for _ in 0..6 {
        let e = driver.next().unwrap();
        let r = s.post(&events, &e);
        driver.answered(e, &r);
    }
    let before = s.get(&format!("/v1/sessions/{id}")).body;
    s.shutdown();

    let s = spawn(|c| c.store = url.clone());
    let mut now = s.get(&format!("/v1/sessions/{id}")).body;
    let mut before = before;
    for v in [&mut now, &mut before] {
        v.as_object_mut().unwrap().remove("last_decision_ms");
    }
    assert_eq!(now, before, "the session is as it was");
    while let Some(e) = driver.next() {
        let r = s.post(&events, &e);
        driver.answered(e, &r);
    }
    let schedule: Schedule =
        serde_json::from_value(s.get(&format!("/v1/sessions/{id}")).body["schedule"].clone()).unwrap();
    let mut pinned = local.clone();
    let t = pinned.tasks.iter().position(|t| t.id == pending.id).unwrap();
    (pinned.tasks[t].robots, pinned.tasks[t].priority) = (Some(vec![local.robots[3].id.clone()]), 5.0);
    respects(&pinned, &schedule, "bigmrta, live across a restart");
    let done_by =
        schedule.robots.iter().find(|p| p.visits.iter().any(|v| v.task == pending.id)).map(|p| &p.id);
    assert!(done_by.is_none_or(|r| *r == local.robots[3].id), "{done_by:?}");
}
