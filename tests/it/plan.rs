//! The plan policy in live sessions: planned at creation, followed and repaired at each event,
//! forecast as planned, at least as good as the greedy rule it starts from, and re-planned
//! after a restart.

use std::collections::{HashMap, HashSet};

use mrta_core::fleet::IdleReplay;
use mrta_core::policy::{Edf, run_episode};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{Value, json};

use crate::helpers::{Server, drive, idle_queue, instance, owe_idle, spawn, with};

const POLICY: &str = "plan:budget_ms=100";

fn create(s: &Server, body: &Value) -> (String, Value) {
    let created = s.post("/v1/sessions", &with(body.clone(), "policy", json!(POLICY)));
    assert_eq!(created.status, 201, "{:?}", created.body);
    assert_eq!(created.body["policy"], "plan:budget_ms=100,improve_ms=0", "every option spelled out");
    (created.body["id"].as_str().unwrap().to_string(), created.body["assignments"].clone())
}

#[test]
fn a_planned_session_does_at_least_as_well_as_edf_and_forecasts_its_plan() {
    // with no improvement between events, the plan at creation is what it does
    let s = spawn(|c| c.improve.cores = 0);
    let (body, local) = instance("maze-100-c10", 3, 40, 41);
    let (id, first) = create(&s, &body);
    let forecast = s.get(&format!("/v1/sessions/{id}/forecast"));
    assert_eq!(forecast.status, 200, "{:?}", forecast.body);
    let plan = s.get(&format!("/v1/sessions/{id}")).body["plan"].clone();
    assert_eq!((&plan["tasks"], &plan["improved_at"]), (&json!(37), &json!(0.0)), "{plan}");
    drive(&s, &id, &first, &local);
    let view = s.get(&format!("/v1/sessions/{id}")).body;
    assert_eq!(view["pending_tasks"], 0);
    // driven when it predicted, the session does what the plan said it would
    let predicted = plan["predicted_on_time"].as_f64().unwrap() * 40.0;
    assert_eq!(view["schedule"]["success"].as_f64(), Some(predicted.round()), "{plan}");
    assert_eq!(view["plan"]["tasks"], 0);
    // the forecast was the plan: each robot did what it said, in its order
    for (plan, done) in
        forecast.body["robots"].as_array().unwrap().iter().zip(view["schedule"]["robots"].as_array().unwrap())
    {
        let done: Vec<&Value> = done["visits"].as_array().unwrap().iter().map(|v| &v["task"]).collect();
        let said: Vec<&Value> =
            std::iter::once(&plan["current"]).chain(plan["sequence"].as_array().unwrap()).collect();
        assert_eq!(done, said, "robot {}", plan["robot"]);
    }
    let on_time = view["schedule"]["success"].as_u64().unwrap();
    let edf = run_episode(&local, &mut Edf).unwrap();
    assert!(on_time as usize >= edf.success, "plan {on_time} < edf {}", edf.success);
}

#[test]
fn a_session_that_names_no_policy_is_planned_and_a_solve_runs_the_model() {
    let s = spawn(|c| (c.improve.cores, c.session_policy) = (0, None));
    let (body, local) = instance("maze-100-c10", 3, 30, 43);
    let policies = s.get("/v1/policies").body;
    assert_eq!(
        (&policies["session_default"], &policies["default"]),
        (&json!("plan:budget_ms=200,improve_ms=0"), &json!("e2an-basic"))
    );
    let created = s.post("/v1/sessions", &body);
    assert_eq!(created.status, 201, "{:?}", created.body);
    assert_eq!(created.body["policy"], policies["session_default"]);
    let id = created.body["id"].as_str().unwrap();
    assert!(s.get(&format!("/v1/sessions/{id}")).body["plan"]["predicted_on_time"].is_number());
    drive(&s, id, &created.body["assignments"], &local);
    assert_eq!(s.get(&format!("/v1/sessions/{id}")).body["pending_tasks"], 0);
    assert_eq!(s.post("/v1/solve", &body).body["policy"], "e2an-basic");
}

#[test]
fn a_server_told_a_session_policy_it_cannot_build_refuses_to_start() {
    let config = mrta_service::ServiceConfig {
        store: "memory".into(),
        session_policy: Some("plan:budget_ms=fast".into()),
        ..Default::default()
    };
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    let e = rt.block_on(mrta_service::App::open(config)).err().expect("refused");
    assert!(e.starts_with("session_policy: ") && e.contains("budget_ms=\"fast\""), "{e}");
}

#[test]
fn after_a_restart_a_planned_session_plans_again_from_where_it_is() {
    let dir = tempfile::tempdir().unwrap();
    let store = crate::store::sqlite(dir.path());
    let s = spawn(|c| c.store = store.clone());
    let (body, local) = instance("maze-100-c10", 3, 40, 42);
    let (id, first) = create(&s, &body);
    let mut queue = idle_queue(&local, &first);
    let mut s = Some(s);
    let mut events = 0;
    while let Some((robot, time)) = queue.next_idle() {
        events += 1;
        if events == 10 {
            // the server goes; the next one restores the session and plans from its state
            s.take().unwrap().shutdown();
            s = Some(spawn(|c| c.store = store.clone()));
        }
        let server = s.as_ref().unwrap();
        let idle = json!({"type": "idle", "robot": robot, "time": time});
        let r = server.post(&format!("/v1/sessions/{id}/events"), &idle);
        assert_eq!(r.status, 200, "event {events}: {:?}", r.body);
        owe_idle(&mut queue, &r.body["assignments"]);
    }
    assert!(events > 20, "{events}");
    let view = s.unwrap().get(&format!("/v1/sessions/{id}")).body;
    assert_eq!((view["pending_tasks"].as_u64(), view["seq"].as_u64()), (Some(0), Some(events)));
    assert_eq!(view["policy"], "plan:budget_ms=100,improve_ms=0");
}

/// Robots as they are: each reports done early or late by a random amount, now and then from
/// another cell than its task's, and a flaky network sends some reports twice. Every report is
/// answered, no task is handed out twice or to a robot without the payload, the plan keeps
/// every pending task and the forecast names each one, and the fleet runs out of work.
#[test]
fn a_planned_session_driven_off_plan_stays_whole() {
    let s = spawn(|_| {});
    let (body, local) = instance("maze-100-c10", 3, 40, 43);
    let (id, first) = create(&s, &body);
    let mut rng = ChaCha8Rng::seed_from_u64(43);
    let cells: Vec<Value> = local.tasks.iter().map(|t| json!([t.cell.x, t.cell.y])).collect();
    let mut queue = IdleReplay::new(local.robots.iter().map(|r| r.id.clone()));
    let mut handed = HashSet::new();
    // each robot's current task, to report it finished
    let mut current = HashMap::new();
    let mut owe = |queue: &mut IdleReplay,
                   rng: &mut ChaCha8Rng,
                   current: &mut HashMap<String, String>,
                   answer: &Value| {
        for a in answer.as_array().unwrap() {
            let robot = a["robot"].as_str().unwrap();
            let Some(task) = a["task"].as_str() else { continue };
            assert!(handed.insert(task.to_string()), "{task} handed out twice: {a}");
            let r = local.robots.iter().find(|r| r.id == robot).unwrap();
            let t = local.tasks.iter().find(|t| t.id == task).unwrap();
            assert!(r.capacity[t.payload] > 0.0, "{robot} cannot do {task}");
            let (start, finish) = (a["time"].as_f64().unwrap(), a["finish"].as_f64().unwrap());
            // from half its work early to 30 s late
            let report = rng.random_range((start + (finish - start) / 2.0)..(finish + 30.0));
            current.insert(robot.to_string(), task.to_string());
            queue.assigned(robot, Some(report));
        }
    };
    owe(&mut queue, &mut rng, &mut current, &first);
    let mut events = 0;
    while let Some((robot, time)) = queue.next_idle() {
        events += 1;
        let mut idle = json!({"type": "idle", "robot": robot, "time": time, "finished": current[&robot],
            "event_id": format!("e-{events}")});
        if rng.random_bool(0.3) {
            idle["cell"] = cells[rng.random_range(0..cells.len())].clone();
        }
        let r = s.post(&format!("/v1/sessions/{id}/events"), &idle);
        assert_eq!(r.status, 200, "event {events} {idle}: {:?}", r.body);
        if rng.random_bool(0.3) {
            let again = s.post(&format!("/v1/sessions/{id}/events"), &idle);
            assert_eq!(
                (again.status, &again.body),
                (200, &r.body),
                "a resent report gets the recorded reply"
            );
        }
        owe(&mut queue, &mut rng, &mut current, &r.body["assignments"]);
        let view = s.get(&format!("/v1/sessions/{id}")).body;
        assert_eq!(view["plan"]["tasks"], view["pending_tasks"], "event {events}: {}", view["plan"]);
        let forecast = s.get(&format!("/v1/sessions/{id}/forecast")).body;
        let named =
            forecast["robots"].as_array().unwrap().iter().map(|r| r["sequence"].as_array().unwrap().len());
        let unassigned = forecast["unassigned"].as_array().map_or(0, Vec::len);
        assert_eq!(Some(named.sum::<usize>() as u64 + unassigned as u64), view["pending_tasks"].as_u64());
    }
    let view = s.get(&format!("/v1/sessions/{id}")).body;
    assert_eq!((view["pending_tasks"].as_u64(), view["done"].as_bool()), (Some(0), Some(true)), "{view}");
    assert_eq!(handed.len(), 40, "every task was handed out once");
}

fn plan_of(s: &Server, id: &str) -> Value {
    s.get(&format!("/v1/sessions/{id}")).body["plan"].clone()
}

/// A plan session created with a short first search is improved between events, on a spare
/// core, with no event to prompt it, and its viewers are told; the session then does at least
/// what the improved plan said (improvement goes on while it is driven, and only ever keeps better plans).
#[test]
fn between_events_a_planned_session_is_improved_on_a_spare_core() {
    // owed for as long as the test may wait: at idle priority it may get little CPU beside other tests
    let s = spawn(|c| c.improve.session_ms = 600_000);
    let (body, local) = instance("maze-100-c10", 3, 60, 44);
    let created = s.post("/v1/sessions", &with(body, "policy", json!("plan:budget_ms=2")));
    assert_eq!(created.status, 201, "{:?}", created.body);
    let id = created.body["id"].as_str().unwrap().to_string();
    let watch = crate::watch::Watch::open(&s.base, &id, &[]);
    let hello = watch.next();
    let grpc = grpc_watch(&s.grpc, &id);
    let first = plan_of(&s, &id);
    assert_eq!(first["improvements"], 1, "the first search: {first}");
    let slices = s.metric("mrta_plan_search_slices_total");
    crate::helpers::wait_until("the plan is improved between events", || {
        plan_of(&s, &id)["improvements"].as_u64() > Some(1)
    });
    let improved = plan_of(&s, &id);
    // its viewers are told, with no event to carry it, so the page redraws the new plan
    let note = watch.next();
    assert_eq!((note.event.as_str(), &note.id), ("plan", &None), "{note:?}");
    assert_eq!(note.data["seq"], hello.data["seq"], "{note:?} after {hello:?}");
    assert!(note.data["plan"]["improvements"].as_u64() > Some(1), "{note:?}");
    let plan = grpc.recv_timeout(std::time::Duration::from_secs(30)).expect("a plan over gRPC's Watch");
    assert_eq!(Some(plan.seq), note.data["seq"].as_u64());
    assert!(plan.plan.unwrap().improvements > 1);
    let share = |p: &Value| p["predicted_on_time"].as_f64().unwrap();
    assert!(share(&improved) >= share(&first), "{improved} after {first}");
    assert!(improved["searched_ms"].as_f64() > first["searched_ms"].as_f64(), "{improved}");
    assert_eq!((&improved["tasks"], &improved["improved_at"]), (&first["tasks"], &json!(0.0)));
    assert!(s.metric("mrta_plan_search_slices_total") > slices);
    assert!(s.metric("mrta_plan_search_installed_total") >= 1.0);
    drive(&s, &id, &created.body["assignments"], &local);
    let view = s.get(&format!("/v1/sessions/{id}")).body;
    let done = view["schedule"]["success"].as_f64().unwrap();
    assert!(done >= (share(&improved) * 60.0).round(), "{done} done, {improved} planned");
}

/// The first plan note gRPC's `Watch` of session `id` sends (after its hello, which this waits
/// for, so that the stream is open when it returns).
fn grpc_watch(url: &str, id: &str) -> std::sync::mpsc::Receiver<mrta_service::proto::WatchPlan> {
    use mrta_service::proto::{self as pb, session_change::Kind};
    let (url, id) = (url.to_string(), id.to_string());
    let (opened, plans) = (std::sync::mpsc::channel(), std::sync::mpsc::channel());
    std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
        rt.block_on(async {
            let mut client = pb::allocator_client::AllocatorClient::connect(url).await.unwrap();
            let asked = pb::WatchRequest { session_id: id, last_seq: None, history: 0 };
            let mut stream = client.watch(asked).await.unwrap().into_inner();
            while let Ok(Some(m)) = stream.message().await {
                match m.kind {
                    Some(Kind::Hello(_)) => opened.0.send(()).unwrap(),
                    Some(Kind::Plan(p)) => return plans.0.send(p).unwrap(),
                    other => panic!("{other:?} before a plan"),
                }
            }
        });
    });
    opened.1.recv_timeout(std::time::Duration::from_secs(10)).expect("gRPC's Watch opens");
    plans.1
}

/// With `improve.cores = 0` a plan changes only at decisions: driven to its end, the session's
/// plan was searched once.
#[test]
fn with_improvement_off_a_plan_is_searched_only_at_its_first_decision() {
    let s = spawn(|c| c.improve.cores = 0);
    let (body, local) = instance("maze-100-c10", 3, 40, 45);
    let (id, first) = create(&s, &body);
    drive(&s, &id, &first, &local);
    let plan = plan_of(&s, &id);
    assert_eq!((&plan["improvements"], &plan["tasks"]), (&json!(1), &json!(0)), "{plan}");
}

/// The copy a search between events works on is held in the memory budget of work in flight:
/// while requests take all of it, no search begins; once it is free, they go on.
#[test]
fn no_plan_is_searched_between_events_while_the_memory_budget_is_taken() {
    let s = spawn(|c| c.improve.session_ms = 600_000);
    let (body, _) = instance("maze-100-c10", 3, 60, 47);
    let created = s.post("/v1/sessions", &with(body, "policy", json!("plan:budget_ms=2")));
    assert_eq!(created.status, 201, "{:?}", created.body);
    let id = created.body["id"].as_str().unwrap();
    // holding the session, no search begins (nor takes memory), and the one under way ends
    let held_session = s.app.sessions.get(id).unwrap();
    let lock = held_session.session.lock().unwrap();
    let improver = &s.app.improver;
    crate::helpers::wait_until("the search under way ends", || improver.searches().1 == 0);
    // everything left of the budget, a request's most at a time, then in smaller parts
    let (budget, mut taken, mut part) = (&s.app.budget, vec![], s.app.budget.limits().request);
    while part >= 1024 {
        match budget.reserve("the test", part) {
            Ok(hold) => taken.push(hold),
            Err(_) => part /= 2,
        }
    }
    drop(lock);
    let (begun, _) = improver.searches();
    std::thread::sleep(std::time::Duration::from_millis(800));
    assert_eq!(improver.searches(), (begun, 0), "a search began without memory for its copy");
    drop(taken);
    crate::helpers::wait_until("searches go on", || improver.searches().0 > begun);
}
