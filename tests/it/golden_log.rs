//! A session log written by an earlier version stays readable. `tests/fixtures/golden-log/`
//! holds a SQLite store written by the version that introduced it (`mrta.db`: one session on
//! `warehouse-100-s10` through every event kind, with and without event ids) and the session's
//! view then (`view.json`). Every later version must restore it to that view, answer its event
//! ids' retries from the log, and go on taking events. Rewriting the fixture is for a new
//! stored version beside it, never for this one: `MRTA_WRITE_GOLDEN=1 cargo test golden`.

use std::path::{Path, PathBuf};

use serde_json::{Value, json};

use crate::helpers::{Server, instance, spawn};

const MAP: &str = "warehouse-100-s10";

fn fixture() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/golden-log")
}

/// A maps folder with the one map the session runs on.
fn maps_dir(dir: &Path) -> PathBuf {
    let maps = dir.join("maps");
    std::fs::create_dir_all(&maps).unwrap();
    let name = format!("{MAP}.map");
    std::fs::copy(crate::helpers::maps_dir().join(&name), maps.join(&name)).unwrap();
    maps
}

fn server(dir: &Path) -> Server {
    let (store, maps) = (format!("sqlite://{}", dir.join("mrta.db").display()), maps_dir(dir));
    spawn(move |c| {
        c.store = store;
        c.maps_dir = maps;
        // the fixture's session was last used when it was written: kept, not expired as idle
        c.session_ttl_s = 10 * 365 * 24 * 3600;
    })
}

fn post(s: &Server, id: &str, event: Value) -> Value {
    let r = s.post(&format!("/v1/sessions/{id}/events"), &event);
    assert_eq!(r.status, 200, "{event}: {:?}", r.body);
    r.body
}

/// The robot told its task first, and when its task ends.
fn next_idle(view: &Value) -> Option<(String, f64, Value, String)> {
    (view["robots"].as_array().unwrap().iter())
        .filter(|r| r["status"] == "assigned")
        .min_by(|a, b| a["time"].as_f64().unwrap().total_cmp(&b["time"].as_f64().unwrap()))
        .map(|r| {
            let (id, time) = (r["id"].as_str().unwrap().to_string(), r["time"].as_f64().unwrap());
            (id, time, r["cell"].clone(), r["task"].as_str().unwrap().to_string())
        })
}

fn view(s: &Server, id: &str) -> Value {
    let mut v = s.get(&format!("/v1/sessions/{id}")).body;
    // this process's own measurement, not the session's
    v.as_object_mut().unwrap().remove("last_decision_ms");
    v
}

/// `view` with only the top-level fields the fixture recorded: a later version's view may say
/// more (`done` came after the fixture), but what the fixture says must read back the same.
fn recorded_fields(view: &Value, recorded: &Value) -> Value {
    let keep = |k: &String| recorded.get(k).is_some();
    Value::Object(
        view.as_object()
            .unwrap()
            .iter()
            .filter(|(k, _)| keep(k))
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect(),
    )
}

/// Free cells of the session's map that no robot stands on or heads to, and no task is on.
fn free_cells(s: &Server, id: &str, v: &Value) -> Vec<Value> {
    let rows = s.get(&format!("/v1/sessions/{id}/map")).body["rows"].clone();
    let mut taken: Vec<Value> = v["robots"].as_array().unwrap().iter().map(|r| r["cell"].clone()).collect();
    taken.extend(v["tasks"].as_array().unwrap().iter().map(|t| t["cell"].clone()));
    let rows: Vec<String> = serde_json::from_value(rows).unwrap();
    (rows.iter().enumerate())
        .flat_map(|(y, row)| row.char_indices().filter(|(_, c)| *c == '.').map(move |(x, _)| json!([x, y])))
        .filter(|c| !taken.contains(c))
        .collect()
}

/// A task no robot did, does or heads to.
fn pending_task(v: &Value) -> String {
    let visited: Vec<&Value> = (v["schedule"]["robots"].as_array().unwrap().iter())
        .flat_map(|r| r["visits"].as_array().unwrap().iter().map(|visit| &visit["task"]))
        .collect();
    let robots = v["robots"].as_array().unwrap();
    (v["tasks"].as_array().unwrap().iter())
        .map(|t| &t["id"])
        .find(|t| !visited.contains(t) && !robots.iter().any(|r| r["task"] == **t))
        .and_then(Value::as_str)
        .expect("a pending task")
        .to_string()
}

/// One session through every event kind; answers its id and the events sent with an id, each
/// with the assignments it was answered.
fn write_session(s: &Server) -> (String, Vec<Value>) {
    let (body, _) = instance(MAP, 3, 12, 41);
    let created = s.post("/v1/sessions", &crate::helpers::with(body, "policy", json!("edf")));
    assert_eq!(created.status, 201, "{:?}", created.body);
    let id = created.body["id"].as_str().unwrap().to_string();
    let mut with_ids = Vec::new();
    let mut send = |event: Value| {
        let reply = post(s, &id, event.clone());
        if event.get("event_id").is_some() {
            with_ids.push(json!({"event": event, "assignments": reply["assignments"]}));
        }
    };
    let (robot, time, ..) = next_idle(&view(s, &id)).unwrap();
    send(json!({"type": "idle", "robot": robot, "time": time, "event_id": "e-idle"}));
    let t = time + 1.0;
    let v = view(s, &id);
    let mut free = free_cells(s, &id, &v).into_iter();
    let (wall, task_cell, joined_at, reported_at) =
        (free.next().unwrap(), free.nth(40).unwrap(), free.nth(40).unwrap(), free.nth(40).unwrap());
    let task =
        json!({"id": "added", "cell": task_cell, "workload": 2.0, "payload": 0, "deadline": t + 400.0});
    send(json!({"type": "task_added", "time": t, "task": task, "event_id": "e-added"}));
    let constraints = json!({"type": "task_constraints_changed", "time": t, "task": "added", "robots": ["r0", "r1"], "priority": 2.0});
    send(constraints);
    send(
        json!({"type": "capacity_changed", "time": t, "robot": "r1", "capacity": [2.0], "event_id": "e-capacity"}),
    );
    send(json!({"type": "cells_changed", "time": t, "blocked": [wall], "event_id": "e-block"}));
    send(json!({"type": "cells_changed", "time": t + 0.5, "freed": [wall]}));
    send(json!({"type": "robot_left", "time": t + 1.0, "robot": "r2", "event_id": "e-left"}));
    let joined = json!({"id": "r3", "cell": joined_at, "capacity": [1.5]});
    send(json!({"type": "robot_joined", "time": t + 1.0, "robot": joined}));
    let cancelled = pending_task(&view(s, &id));
    send(json!({"type": "task_cancelled", "time": t + 1.0, "task": cancelled, "event_id": "e-cancelled"}));
    // a robot that finished early, somewhere else
    let (robot, time, _, task) = next_idle(&view(s, &id)).unwrap();
    let early = (time - 1.0).max(t + 1.0);
    let idle = json!({"type": "idle", "robot": robot, "time": early, "cell": reported_at, "finished": task, "event_id": "e-early"});
    send(idle);
    for _ in 0..6 {
        let Some((robot, time, ..)) = next_idle(&view(s, &id)) else { break };
        send(json!({"type": "idle", "robot": robot, "time": time}));
    }
    (id, with_ids)
}

fn write_fixture() {
    let dir = tempfile::tempdir().unwrap();
    let s = server(dir.path());
    let (id, with_ids) = write_session(&s);
    let v = view(&s, &id);
    s.shutdown();
    // one self-contained file: the write-ahead log folded in
    let db = format!("sqlite://{}", dir.path().join("mrta.db").display());
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    rt.block_on(async {
        use sqlx::Connection;
        let mut conn = sqlx::SqliteConnection::connect(&db).await.unwrap();
        for pragma in ["PRAGMA wal_checkpoint(TRUNCATE)", "PRAGMA journal_mode = DELETE", "VACUUM"] {
            sqlx::query(pragma).execute(&mut conn).await.unwrap();
        }
        conn.close().await.unwrap();
    });
    std::fs::create_dir_all(fixture()).unwrap();
    std::fs::copy(dir.path().join("mrta.db"), fixture().join("mrta.db")).unwrap();
    let expected = json!({"session": id, "view": v, "with_ids": with_ids});
    std::fs::write(fixture().join("view.json"), serde_json::to_string_pretty(&expected).unwrap() + "\n")
        .unwrap();
}

#[test]
fn a_log_written_by_the_first_stored_version_restores_and_goes_on() {
    if std::env::var_os("MRTA_WRITE_GOLDEN").is_some() {
        write_fixture();
    }
    let expected: Value =
        serde_json::from_str(&std::fs::read_to_string(fixture().join("view.json")).unwrap()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(fixture().join("mrta.db"), dir.path().join("mrta.db")).unwrap();
    let s = server(dir.path());
    let id = expected["session"].as_str().unwrap();
    let restored = view(&s, id);
    assert_eq!(recorded_fields(&restored, &expected["view"]), expected["view"], "the session as it was");
    let kinds: std::collections::BTreeSet<&str> = (expected["view"]["seq"].as_u64().into_iter())
        .flat_map(|_| expected["with_ids"].as_array().unwrap().iter())
        .filter_map(|e| e["event"]["type"].as_str())
        .collect();
    assert!(kinds.len() >= 6, "the fixture's events with ids cover most kinds: {kinds:?}");
    // each event id's retry: the recorded reply, and nothing changes
    for sent in expected["with_ids"].as_array().unwrap() {
        let again = post(&s, id, sent["event"].clone());
        assert_eq!(again["assignments"], sent["assignments"], "{}", sent["event"]);
    }
    assert_eq!(
        recorded_fields(&view(&s, id), &expected["view"]),
        expected["view"],
        "retries changed nothing"
    );
    // and it goes on
    if let Some((robot, time, ..)) = next_idle(&restored) {
        post(&s, id, json!({"type": "idle", "robot": robot, "time": time}));
        assert_eq!(view(&s, id)["seq"].as_u64(), Some(restored["seq"].as_u64().unwrap() + 1));
    }
}
