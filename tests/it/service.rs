//! The REST service, started for real on 127.0.0.1:0 and spoken to over HTTP.

use std::path::PathBuf;
use std::time::Duration;

use mrta_core::map::{Cell, DistanceCache};
use mrta_core::policy::Edf;
use mrta_core::policy::run_episode;
use mrta_core::sim::Schedule;
use serde_json::{Value, json};

use crate::helpers::{Server, drive, error_of, instance, reply, routing, shipped, spawn, wait_until, with};

#[test]
fn health_readiness_and_metrics() {
    let s = spawn(|_| {});
    assert_eq!(s.get("/healthz").body, json!({"status": "ok"}));
    let ready = s.get("/readyz");
    assert_eq!(ready.status, 200);
    assert_eq!(ready.body["maps"], 5);
    assert_eq!(ready.body["model_loaded"], true);
    assert_eq!(ready.body["default_policy"], "e2an-basic");
    let (body, _) = instance("maze-100-c10", 3, 10, 1);
    assert_eq!(s.post("/v1/solve", &with(body.clone(), "policy", json!("edf"))).status, 200);
    assert_eq!(s.post("/v1/sessions", &with(body, "policy", json!("edf"))).status, 201);
    let m = s.get("/metrics");
    let text = m.body.as_str().unwrap();
    for name in [
        "mrta_decision_seconds_bucket{policy=\"edf\",le=\"0.001\"}",
        "mrta_decision_seconds_count{policy=\"edf\"}",
        "mrta_sessions 1",
        "mrta_distance_cache_misses_total",
        "mrta_inference_info{provider=\"cpu\",default_policy=\"e2an-basic\"} 1",
    ] {
        assert!(text.contains(name), "metrics lack {name}:\n{text}");
    }
    assert_eq!(error_of(&s.get("/v1/nothing-here")), ("not_found", None));
}

#[test]
fn maps_are_listed_uploaded_and_checked() {
    let s = spawn(|_| {});
    let list = s.get("/v1/maps");
    let ids: Vec<&str> =
        list.body["maps"].as_array().unwrap().iter().map(|m| m["id"].as_str().unwrap()).collect();
    assert_eq!(ids, ["city-100-b12", "maze-100-c10", "random-100-d20", "rooms-100-r8", "warehouse-100-s10"]);
    let text = "type octile\nheight 2\nwidth 3\nmap\n..@\n...\n";
    let up = s.post_text("/v1/maps?id=tiny", text);
    assert_eq!(up.status, 201, "{:?}", up.body);
    assert_eq!(
        (up.body["id"].as_str(), up.body["width"].as_u64(), up.body["free_cells"].as_u64()),
        (Some("tiny"), Some(3), Some(5))
    );
    assert_eq!(s.post_text("/v1/maps?id=tiny", text).status, 200, "the same map again is fine");
    let other = s.post_text("/v1/maps?id=tiny", "type octile\nheight 1\nwidth 1\nmap\n.\n");
    assert_eq!((other.status, error_of(&other).0), (409, "already_exists"));
    let anonymous = s.post_text("/v1/maps", text);
    assert!(anonymous.body["id"].as_str().unwrap().starts_with("map-"));
    let bad = s.post_text("/v1/maps", "type octile\nheight 2\nwidth 3\nmap\n..\n...\n");
    assert_eq!((bad.status, error_of(&bad)), (400, ("invalid_argument", Some("body"))));
    assert!(bad.body["error"]["message"].as_str().unwrap().contains("body:5"), "{:?}", bad.body);
    assert_eq!(s.get("/v1/maps/tiny").body["height"], 2);
    assert_eq!(error_of(&s.get("/v1/maps/none")), ("not_found", None));
    assert_eq!(error_of(&s.post_text("/v1/maps?id=no%20spaces", text)), ("invalid_argument", Some("id")));
}

#[test]
fn solve_returns_the_schedule_of_the_simulator() {
    let s = spawn(|_| {});
    let (body, local) = instance("rooms-100-r8", 4, 30, 2);
    for policy in ["edf", "bigmrta", "e2an-basic"] {
        let r = s.post("/v1/solve", &with(body.clone(), "policy", json!(policy)));
        assert_eq!(r.status, 200, "{policy}: {:?}", r.body);
        let schedule: Schedule = serde_json::from_value(r.body).unwrap();
        schedule.validate(&local).unwrap();
        assert_eq!(schedule.policy, policy);
        if policy == "edf" {
            assert_eq!(schedule.robots, run_episode(&local, &mut Edf).unwrap().robots);
        }
    }
    // no policy: the bundled model
    let r = s.post("/v1/solve", &body);
    assert_eq!(r.body["policy"], "e2an-basic");
}

#[test]
fn bad_requests_name_the_field_and_never_500() {
    let s = spawn(|c| c.limits.robots = 10);
    let (body, _) = instance("maze-100-c10", 3, 10, 3);
    let cases: Vec<(Value, u16, &str, Option<&str>)> = vec![
        (json!({"speed": 1}), 400, "invalid_argument", Some("map_id")),
        (with(body.clone(), "map_id", json!("atlantis")), 404, "not_found", None),
        (with(body.clone(), "speed", json!("fast")), 400, "invalid_argument", Some("speed")),
        (with(body.clone(), "policy", json!("oracle")), 404, "not_found", None),
        (with(body.clone(), "map", json!("x.map")), 400, "invalid_argument", Some("map")),
        (with(body.clone(), "colour", json!("red")), 400, "invalid_argument", None),
    ];
    for (b, status, code, field) in cases {
        let r = s.post("/v1/solve", &b);
        assert_eq!((r.status, error_of(&r).0), (status, code), "{b}: {:?}", r.body);
        if field.is_some() {
            assert_eq!(error_of(&r).1, field, "{:?}", r.body);
        }
    }
    let mut blocked = body.clone();
    blocked["robots"][1]["cell"] = json!([0, 0]);
    let r = s.post("/v1/solve", &blocked);
    assert_eq!(error_of(&r), ("invalid_argument", Some("robots[1].cell")), "{:?}", r.body);
    let mut deep = body.clone();
    deep["tasks"][2]["deadline"] = json!("soon");
    assert_eq!(error_of(&s.post("/v1/solve", &deep)), ("invalid_argument", Some("tasks[2].deadline")));
    let (big, _) = instance("maze-100-c10", 11, 10, 3);
    let r = s.post("/v1/solve", &big);
    assert_eq!((r.status, error_of(&r).0), (413, "too_large"));
    let url = format!("{}/v1/solve", s.base);
    let r = reply(s.agent.post(&url).content_type("application/json").send("{not json"));
    assert_eq!((r.status, error_of(&r)), (400, ("invalid_argument", None)));
}

#[test]
fn a_session_driven_to_the_end_is_the_offline_episode() {
    let s = spawn(|_| {});
    let (body, local) = instance("warehouse-100-s10", 4, 40, 4);
    for policy in ["edf", "e2an-basic"] {
        let created = s.post("/v1/sessions", &with(body.clone(), "policy", json!(policy)));
        assert_eq!(created.status, 201, "{:?}", created.body);
        let id = created.body["id"].as_str().unwrap().to_string();
        assert_eq!(created.body["assignments"].as_array().unwrap().len(), 4, "every robot starts at once");
        let events = drive(&s, &id, &created.body["assignments"], &local);
        assert!(events >= 36, "{events} idle events");
        let view = s.get(&format!("/v1/sessions/{id}"));
        assert_eq!(view.body["pending_tasks"], 0);
        let schedule: Schedule = serde_json::from_value(view.body["schedule"].clone()).unwrap();
        schedule.validate(&local).unwrap();
        if policy == "edf" {
            assert_eq!(schedule.robots, run_episode(&local, &mut Edf).unwrap().robots);
        }
        assert!(s.get("/metrics").body.as_str().unwrap().contains("mrta_sessions 1"));
        assert_eq!(s.delete(&format!("/v1/sessions/{id}")).status, 204);
        assert_eq!(error_of(&s.get(&format!("/v1/sessions/{id}"))), ("not_found", None));
        assert_eq!(s.delete(&format!("/v1/sessions/{id}")).status, 404);
    }
}

#[test]
fn rejected_events_leave_the_session_unchanged() {
    let s = spawn(|_| {});
    let (body, local) = instance("maze-100-c10", 3, 12, 5);
    let created = s.post("/v1/sessions", &with(body, "policy", json!("edf")));
    let id = created.body["id"].as_str().unwrap();
    let path = format!("/v1/sessions/{id}/events");
    let r0 = &created.body["assignments"][0];
    let robot = r0["robot"].as_str().unwrap();
    let finish = r0["finish"].as_f64().unwrap();
    let ok = s.post(&path, &json!({"type": "idle", "robot": robot, "time": finish}));
    assert_eq!(ok.status, 200);
    let before = s.get(&format!("/v1/sessions/{id}")).body;
    let free = local.tasks[0].cell;
    let cases = [
        (json!({"type": "idle", "robot": "ghost", "time": 1.0}), "invalid_argument", Some("robot")),
        (json!({"type": "idle", "robot": robot, "time": finish - 1.0}), "stale_event", None),
        (json!({"type": "idle", "robot": robot, "time": -5.0}), "invalid_argument", Some("time")),
        (
            json!({"type": "idle", "robot": robot, "time": finish + 1.0, "cell": [0, 0]}),
            "invalid_argument",
            Some("cell"),
        ),
        (
            json!({"type": "idle", "robot": robot, "time": finish + 1.0, "cell": [500, 2]}),
            "invalid_argument",
            Some("cell"),
        ),
        (json!({"type": "teleport", "robot": robot}), "invalid_argument", None),
        (json!({"type": "idle", "robot": robot}), "invalid_argument", None),
    ];
    for (event, code, field) in cases {
        let r = s.post(&path, &event);
        assert_eq!(error_of(&r).0, code, "{event}: {:?}", r.body);
        if field.is_some() {
            assert_eq!(error_of(&r).1, field, "{event}: {:?}", r.body);
        }
        assert_eq!(s.get(&format!("/v1/sessions/{id}")).body, before, "after {event}");
    }
    assert_eq!(
        error_of(
            &s.post("/v1/sessions/s-nope/events", &json!({"type": "idle", "robot": robot, "time": 1.0}))
        )
        .0,
        "not_found"
    );
    // a robot that shows up somewhere else is routed from there
    let later = finish + 100.0;
    let moved =
        s.post(&path, &json!({"type": "idle", "robot": robot, "time": later, "cell": [free.x, free.y]}));
    assert_eq!(moved.status, 200, "{:?}", moved.body);
    let a = &moved.body["assignments"][0];
    let task = local.tasks.iter().find(|t| Some(t.id.as_str()) == a["task"].as_str()).unwrap();
    let map = routing(shipped("maze-100-c10.map"));
    let d = DistanceCache::default().field(&map, task.cell).unwrap().get(Cell::new(free.x, free.y)).unwrap();
    let arrive = a["arrive"].as_f64().unwrap();
    assert!(
        (arrive - (later + d / local.speed)).abs() < 1e-9,
        "arrive {arrive}, expected {}",
        later + d / local.speed
    );
}

#[test]
fn limits_on_sessions_and_body_size() {
    let s = spawn(|c| {
        c.limits.sessions = 1;
        c.limits.body_bytes = 20_000;
    });
    let (body, _) = instance("maze-100-c10", 3, 10, 6);
    assert_eq!(s.post("/v1/sessions", &with(body.clone(), "policy", json!("edf"))).status, 201);
    let full = s.post("/v1/sessions", &with(body.clone(), "policy", json!("edf")));
    assert_eq!((full.status, error_of(&full).0), (503, "resource_exhausted"));
    assert!(full.retry_after.is_some());
    let (huge, _) = instance("maze-100-c10", 3, 400, 6);
    let r = s.post("/v1/solve", &huge);
    assert_eq!((r.status, error_of(&r).0), (413, "too_large"), "{:?}", r.body);
}

#[test]
fn past_the_concurrency_limit_requests_are_shed() {
    let _one_at_a_time = crate::helpers::SHEDDING.lock().unwrap_or_else(|e| e.into_inner());
    let s = spawn(|c| c.limits.concurrency = 1);
    let before = s.metric("mrta_shed_total");
    // one request in flight at most: a slow solve (about a second) holds the slot
    let (slow, _) = instance("maze-100-c10", 60, 400, 7);
    let slow = with(slow, "policy", json!("bigmrta"));
    std::thread::scope(|scope| {
        let first = scope.spawn(|| s.post("/v1/solve", &slow));
        s.wait_for_request_in_flight();
        let shed = s.get("/v1/maps");
        assert_eq!((shed.status, error_of(&shed).0), (503, "resource_exhausted"), "{:?}", shed.body);
        assert_eq!(shed.retry_after.as_deref(), Some("1"));
        assert_eq!(first.join().unwrap().status, 200);
    });
    assert_eq!(s.metric("mrta_shed_total") - before, 1.0);
}

#[test]
fn sessions_expire_after_their_ttl() {
    let s = spawn(|c| c.session_ttl_s = 1);
    let (body, _) = instance("maze-100-c10", 2, 5, 8);
    let id =
        s.post("/v1/sessions", &with(body, "policy", json!("edf"))).body["id"].as_str().unwrap().to_string();
    let started = std::time::Instant::now();
    assert_eq!(s.get(&format!("/v1/sessions/{id}")).status, 200);
    // a second after it was last used (watched through the metrics, which do not touch it)
    wait_until("the session expires", || s.metric("mrta_sessions") == 0.0);
    assert!(started.elapsed() >= Duration::from_millis(900), "expired after {:?}", started.elapsed());
    assert_eq!(s.get(&format!("/v1/sessions/{id}")).status, 404);
}

#[test]
fn shutdown_drains_requests_in_flight() {
    let s = spawn(|_| {});
    let (slow, _) = instance("maze-100-c10", 60, 400, 9);
    let slow = with(slow, "policy", json!("bigmrta"));
    let url = format!("{}/v1/solve", s.base);
    let agent = s.agent.clone();
    let first = std::thread::spawn(move || {
        reply(agent.post(&url).content_type("application/json").send(slow.to_string()))
    });
    s.wait_for_request_in_flight();
    let base = s.base.clone();
    s.shutdown();
    assert_eq!(first.join().unwrap().status, 200, "the request in flight finished");
    let after = ureq::get(&format!("{base}/healthz")).call();
    assert!(after.is_err(), "no longer listening");
}

#[test]
fn a_model_published_while_running_is_offered_and_sessions_keep_theirs() {
    let models = tempfile::tempdir().unwrap();
    let bundled = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models");
    let copy = |stem: &str, as_name: &str| {
        for ext in ["onnx", "edges.onnx", "json", "pt"] {
            let from = bundled.join(format!("{stem}.{ext}"));
            if from.exists() {
                // the trainer's way: write beside, then rename into place
                let tmp = models.path().join(format!(".{as_name}.{ext}.tmp"));
                std::fs::copy(&from, &tmp).unwrap();
                std::fs::rename(&tmp, models.path().join(format!("{as_name}.{ext}"))).unwrap();
            }
        }
    };
    copy("e2an-basic", "e2an-basic");
    let dir = models.path().to_path_buf();
    let s = spawn(move |c| c.models_dir = dir);
    let names = |s: &Server| -> Vec<String> {
        s.get("/v1/policies").body["policies"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| p["name"].as_str().unwrap().to_string())
            .collect()
    };
    assert_eq!(names(&s), ["random", "edf", "nearest", "bigmrta", "rollout", "plan", "e2an-basic"]);
    let (body, local) = instance("maze-100-c10", 3, 15, 10);
    let created = s.post("/v1/sessions", &with(body.clone(), "policy", json!("e2an-basic")));
    assert_eq!(created.status, 201);
    copy("ffe-basic", "e2an-next");
    assert!(names(&s).contains(&"e2an-next".to_string()), "published without a restart");
    assert_eq!(s.post("/v1/solve", &with(body, "policy", json!("e2an-next"))).status, 200);
    // the running session still has its own model, even with the file gone
    for ext in ["onnx", "edges.onnx", "json", "pt"] {
        let _ = std::fs::remove_file(models.path().join(format!("e2an-basic.{ext}")));
    }
    let id = created.body["id"].as_str().unwrap();
    drive(&s, id, &created.body["assignments"], &local);
    let view = s.get(&format!("/v1/sessions/{id}"));
    assert_eq!(
        (view.body["policy"].as_str(), view.body["pending_tasks"].as_u64()),
        (Some("e2an-basic"), Some(0))
    );
}

#[test]
fn slow_bodies_hold_no_slot_and_time_out() {
    use std::io::{Read, Write};
    let s = spawn(|c| {
        c.limits.concurrency = 8;
        c.limits.body_timeout_ms = 3000;
    });
    let addr = s.base.trim_start_matches("http://").to_string();
    // 100 clients that send headers and a part of the body, then stall
    let stalled: Vec<std::net::TcpStream> = (0..100)
        .map(|_| {
            let mut c = std::net::TcpStream::connect(&addr).unwrap();
            let head = "POST /v1/solve HTTP/1.1\r\nhost: x\r\ncontent-type: application/json\r\ncontent-length: 1000\r\n\r\n{\"map_id\":";
            c.write_all(head.as_bytes()).unwrap();
            c
        })
        .collect();
    crate::helpers::wait_until("the stalled clients are connected", || s.app.connections.open().0 >= 100);
    let open = s.metric("mrta_connections_open{transport=\"http\"}");
    assert!(open >= 101.0, "the gauge counts them and the metrics request's own: {open}");
    // everyone else is served: a body route and a read
    let (body, _) = instance("maze-100-c10", 2, 6, 4);
    assert_eq!(s.post("/v1/solve", &with(body, "policy", json!("edf"))).status, 200, "a solve beside them");
    assert_eq!(s.get("/v1/policies").status, 200);
    // and a stalled one gets 408 once its body is late
    let mut first = stalled.into_iter().next().unwrap();
    first.set_read_timeout(Some(std::time::Duration::from_secs(20))).unwrap();
    let mut answer = vec![0; 512];
    let n = first.read(&mut answer).unwrap();
    let answer = String::from_utf8_lossy(&answer[..n]);
    assert!(answer.starts_with("HTTP/1.1 408"), "{answer}");
    assert!(answer.contains("limits.body_timeout_ms"), "{answer}");
}

#[test]
fn headers_that_never_finish_are_cut_off_and_open_connections_are_capped() {
    use std::io::{Read, Write};
    use std::time::{Duration, Instant};
    let s = spawn(|c| {
        c.limits.header_timeout_ms = 500;
        c.limits.connections = 3;
    });
    let addr = s.base.trim_start_matches("http://").to_string();
    // headers begun and never ended: the server closes the connection after the timeout
    let before = s.app.connections.open().0;
    let mut half = std::net::TcpStream::connect(&addr).unwrap();
    half.write_all(b"GET /v1/policies HTTP/1.1\r\nhost: x\r\n").unwrap();
    half.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    let started = Instant::now();
    let mut buf = [0u8; 256];
    let n = half.read(&mut buf).unwrap_or(0);
    let answer = String::from_utf8_lossy(&buf[..n]);
    assert!(n == 0 || answer.starts_with("HTTP/1.1 408"), "{answer}");
    assert!(started.elapsed() < Duration::from_secs(5), "closed after {:?}", started.elapsed());
    drop(half);
    crate::helpers::wait_until("the cut-off connection is gone", || s.app.connections.open().0 <= before);

    // three connections that say nothing take every slot; a fourth client waits
    let idle: Vec<_> = (0..3).map(|_| std::net::TcpStream::connect(&addr).unwrap()).collect();
    crate::helpers::wait_until("the idle connections are accepted", || s.app.connections.open().0 == 3);
    let quick = ureq::Agent::config_builder()
        .http_status_as_error(false)
        .timeout_global(Some(Duration::from_millis(300)))
        .build();
    let quick: ureq::Agent = quick.into();
    assert!(quick.get(&format!("{}/v1/policies", s.base)).call().is_err(), "served past the connection cap");
    // once they are cut off (or leave), it is served
    drop(idle);
    crate::helpers::wait_until("a slot is free", || {
        crate::helpers::agent()
            .get(&format!("{}/v1/policies", s.base))
            .call()
            .is_ok_and(|r| r.status() == 200)
    });
}

#[test]
fn a_robot_walled_off_by_another_sessions_map_change_is_re_planned_in_the_next_reply() {
    let s = spawn(|_| {});
    let map =
        format!("type octile\nheight 20\nwidth 20\nmap\n{}", format!("{}\n", ".".repeat(20)).repeat(20));
    assert_eq!(s.post_text("/v1/maps?id=yard", &map).status, 201);
    let robot = |id: &str, x: u32, y: u32| json!({"id": id, "cell": [x, y], "capacity": [1.0]});
    let task = |id: &str, x: u32, y: u32, deadline: f64| json!({"id": id, "cell": [x, y], "workload": 1.0, "payload": 0, "deadline": deadline});
    let session = |robots: Value, tasks: Value| {
        let body = json!({"map_id": "yard", "connectivity": 8, "speed": 1.0, "payload_types": 1,
            "policy": "edf", "robots": robots, "tasks": tasks});
        let r = s.post("/v1/sessions", &body);
        assert_eq!(r.status, 201, "{:?}", r.body);
        r.body
    };
    let b = session(json!([robot("r0", 0, 0)]), json!([task("far", 18, 0, 30.0), task("near", 3, 3, 90.0)]));
    assert_eq!(b["assignments"][0]["task"], "far");
    let a = session(json!([robot("a0", 2, 19)]), json!([task("a-task", 4, 19, 90.0)]));
    // the other session walls the yard at x = 10 while r0 is on its way
    let wall: Vec<Value> = (0..20).map(|y| json!([10, y])).collect();
    let changed = json!({"type": "cells_changed", "time": 2.0, "blocked": wall});
    let r = s.post(&format!("/v1/sessions/{}/events", a["id"].as_str().unwrap()), &changed);
    assert_eq!(r.status, 200, "{:?}", r.body);
    // the next reply r0's session gets re-plans it: `near`, reachable on its side
    let added = json!({"type": "task_added", "time": 3.0, "task": task("late", 1, 1, 200.0)});
    let r = s.post(&format!("/v1/sessions/{}/events", b["id"].as_str().unwrap()), &added);
    assert_eq!(r.status, 200, "{:?}", r.body);
    let r0: Vec<&Value> =
        r.body["assignments"].as_array().unwrap().iter().filter(|x| x["robot"] == "r0").collect();
    assert_eq!(r0.len(), 1, "{:?}", r.body);
    assert_ne!(r0[0]["task"], "far", "{:?}", r.body);
    assert!(r0[0]["task"].is_string(), "r0 has reachable work: {:?}", r.body);
}

#[test]
fn deleting_a_map_takes_its_name_away_or_resets_a_changed_bundled_one_once_no_session_runs_on_it() {
    let s = spawn(|_| {});
    let bundled = s.get("/v1/maps/maze-100-c10").body["revision"].clone();
    // a bundled map nobody changed is read-only
    let r = s.delete("/v1/maps/maze-100-c10");
    assert_eq!((r.status, error_of(&r).0), (409, "failed_precondition"), "{:?}", r.body);
    // a change makes the tenant a copy; deleting it is the bundled map again
    let (body, _) = instance("maze-100-c10", 2, 6, 4);
    let created = s.post("/v1/sessions", &with(body, "policy", json!("edf")));
    let id = created.body["id"].as_str().unwrap().to_string();
    let free = shipped("maze-100-c10.map").free_cells().last().unwrap();
    let block = json!({"type": "cells_changed", "time": 1.0, "blocked": [[free.x, free.y]]});
    assert_eq!(s.post(&format!("/v1/sessions/{id}/events"), &block).status, 200);
    let copy = s.get("/v1/maps/maze-100-c10").body;
    assert_ne!(copy["revision"], bundled, "the tenant's copy");
    assert_eq!(copy["source"], "copy", "{copy}");
    assert_eq!(copy["copy_of"]["id"], "maze-100-c10");
    assert_eq!(copy["copy_of"]["revision"], bundled);
    assert_eq!(copy["copy_of"]["blocked"], json!([[free.x, free.y]]), "the cells its events blocked");
    let listed = s.get("/v1/maps").body;
    let entry = listed["maps"].as_array().unwrap().iter().find(|m| m["id"] == "maze-100-c10").unwrap();
    assert_eq!(entry["source"], "copy", "listed as the copy, not as the bundled map: {entry}");
    // not while a session runs on it: the refusal names it
    let r = s.delete("/v1/maps/maze-100-c10");
    assert_eq!((r.status, error_of(&r).0), (409, "failed_precondition"), "{:?}", r.body);
    assert!(r.body["error"]["message"].as_str().unwrap().contains(&id), "{:?}", r.body);
    assert_eq!(s.delete(&format!("/v1/sessions/{id}")).status, 204);
    assert_eq!(s.delete("/v1/maps/maze-100-c10").status, 204);
    assert_eq!(s.get("/v1/maps/maze-100-c10").body["revision"], bundled, "reset to the bundled map");
    // an upload is gone for new requests once its sessions ended
    let map = format!("type octile\nheight 8\nwidth 8\nmap\n{}", format!("{}\n", ".".repeat(8)).repeat(8));
    assert_eq!(s.post_text("/v1/maps?id=yard", &map).status, 201);
    let body = json!({"map_id": "yard", "connectivity": 8, "speed": 1.0, "payload_types": 1, "policy": "edf",
        "robots": [{"id": "r0", "cell": [0, 0], "capacity": [1.0]}],
        "tasks": [{"id": "t0", "cell": [5, 5], "workload": 1.0, "payload": 0, "deadline": 90.0}]});
    let on_yard = s.post("/v1/sessions", &body);
    assert_eq!(on_yard.status, 201, "{:?}", on_yard.body);
    assert_eq!(s.delete("/v1/maps/yard").status, 409);
    assert_eq!(s.delete(&format!("/v1/sessions/{}", on_yard.body["id"].as_str().unwrap())).status, 204);
    assert_eq!(s.delete("/v1/maps/yard").status, 204);
    let (r, listed) = (s.get("/v1/maps/yard"), s.get("/v1/maps"));
    assert_eq!((r.status, error_of(&r).0), (404, "not_found"));
    assert!(!listed.body["maps"].as_array().unwrap().iter().any(|m| m["id"] == "yard"), "{:?}", listed.body);
    assert_eq!(s.post("/v1/sessions", &body).status, 404, "no new session on it");
    assert_eq!(s.delete("/v1/maps/yard").status, 404, "deleted already");
}

#[test]
fn not_found_errors_point_to_what_exists() {
    let s = spawn(|_| {});
    let r = s.get("/v1/maps/maze-100-c1O");
    let message = r.body["error"]["message"].as_str().unwrap();
    assert!(r.status == 404 && message.contains("GET /v1/maps"), "{message}");
    let (body, _) = instance("maze-100-c10", 2, 6, 4);
    let r = s.post("/v1/solve", &with(body, "policy", json!("e2an-basci")));
    let (code, field) = error_of(&r);
    let message = r.body["error"]["message"].as_str().unwrap();
    assert_eq!((r.status, code, field), (404, "not_found", Some("policy")), "{message}");
    assert!(
        message.contains("did you mean \"e2an-basic\"") && message.contains("GET /v1/policies"),
        "{message}"
    );
    let r = s.get("/v1/sessions/s-nothing");
    assert!(r.body["error"]["message"].as_str().unwrap().contains("GET /v1/sessions"), "{:?}", r.body);
    let r = s.get("/v1/nothing-here");
    let message = r.body["error"]["message"].as_str().unwrap();
    assert!(message.starts_with("route \"GET /v1/nothing-here\" not found"), "{message}");
}

#[test]
fn a_session_with_nothing_left_says_so_and_a_done_task_cannot_be_cancelled() {
    let s = spawn(|_| {});
    let map = format!("type octile\nheight 8\nwidth 8\nmap\n{}", format!("{}\n", ".".repeat(8)).repeat(8));
    assert_eq!(s.post_text("/v1/maps?id=yard", &map).status, 201);
    let task =
        |id: &str, x: u32| json!({"id": id, "cell": [x, 5], "workload": 1.0, "payload": 0, "deadline": 90.0});
    let body = json!({"map_id": "yard", "connectivity": 8, "speed": 1.0, "payload_types": 1, "policy": "edf",
        "robots": [{"id": "r0", "cell": [0, 0], "capacity": [1.0]}], "tasks": [task("t0", 5), task("t1", 7)]});
    let created = s.post("/v1/sessions", &body);
    let id = created.body["id"].as_str().unwrap().to_string();
    let first = created.body["assignments"][0]["task"].as_str().unwrap().to_string();
    let events = format!("/v1/sessions/{id}/events");
    let cancel = |task: &str| json!({"type": "task_cancelled", "time": 1.0, "task": task});
    let r = s.post(&events, &cancel(&first));
    let message = r.body["error"]["message"].as_str().unwrap();
    assert!(r.status == 409 && message.contains("robot \"r0\" is on it"), "{message}");
    assert_eq!(s.get(&format!("/v1/sessions/{id}")).body["done"], false);
    let r = s.post(&events, &json!({"type": "idle", "robot": "r0", "time": 10.0, "finished": first}));
    assert_eq!((r.status, &r.body["done"]), (200, &json!(false)), "one task left: {:?}", r.body);
    let second = r.body["assignments"][0]["task"].as_str().unwrap().to_string();
    let r = s.post(&events, &json!({"type": "idle", "robot": "r0", "time": 20.0, "finished": second}));
    assert_eq!(r.status, 200, "{:?}", r.body);
    assert_eq!(
        (&r.body["assignments"][0]["task"], &r.body["done"]),
        (&Value::Null, &json!(true)),
        "{:?}",
        r.body
    );
    assert_eq!(s.get(&format!("/v1/sessions/{id}")).body["done"], true);
    let r = s.post(&events, &cancel(&first));
    let message = r.body["error"]["message"].as_str().unwrap();
    assert!(r.status == 409 && message.contains("it is done"), "{message}");
    // new work starts it again
    let added = json!({"type": "task_added", "time": 21.0, "task": task("t2", 3)});
    let r = s.post(&events, &added);
    assert_eq!((r.status, &r.body["done"]), (200, &json!(false)), "{:?}", r.body);
}
