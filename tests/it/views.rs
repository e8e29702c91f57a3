//! What a viewer reads of a session: the list of a tenant's sessions with their counts, a
//! session's state with its tasks and clock, and the grid it runs on.

use serde_json::{Value, json};

use crate::helpers::{instance, spawn, with};

fn cells(v: &Value) -> Vec<Value> {
    v.as_array().unwrap().clone()
}

#[test]
fn the_list_counts_every_task_of_each_session() {
    let s = spawn(|_| {});
    assert_eq!(s.get("/v1/sessions").body, json!({"sessions": []}));
    let mut ids = Vec::new();
    for (seed, policy) in [(11, "edf"), (12, "nearest")] {
        let (body, _) = instance("maze-100-c10", 3, 25, seed);
        let created = s.post("/v1/sessions", &with(body, "policy", json!(policy)));
        assert_eq!(created.status, 201, "{:?}", created.body);
        ids.push(created.body["id"].as_str().unwrap().to_string());
    }
    let listed = s.get("/v1/sessions");
    assert_eq!(listed.status, 200, "{:?}", listed.body);
    let sessions = listed.body["sessions"].as_array().unwrap();
    let mut seen: Vec<String> = sessions.iter().map(|s| s["id"].as_str().unwrap().to_string()).collect();
    seen.sort();
    ids.sort();
    assert_eq!(seen, ids);
    for summary in sessions {
        let view = s.get(&format!("/v1/sessions/{}", summary["id"].as_str().unwrap())).body;
        assert_eq!(summary["policy"], view["policy"]);
        assert_eq!(summary["robots"], 3);
        assert_eq!(summary["tasks"], 25);
        assert_eq!(view["tasks"].as_array().unwrap().len(), 25);
        assert_eq!(summary["pending"], view["pending_tasks"]);
        let counted: u64 = ["pending", "on_time", "late"].iter().map(|k| summary[k].as_u64().unwrap()).sum();
        assert_eq!(counted, 25, "every task is counted once: {summary}");
        assert_eq!((&summary["seq"], &summary["time"]), (&json!(0), &json!(0.0)));
    }
    assert_eq!(s.delete(&format!("/v1/sessions/{}", ids[0])).status, 204);
    assert_eq!(s.get("/v1/sessions").body["sessions"].as_array().unwrap().len(), 1);
}

#[test]
fn the_session_map_is_its_grid_with_the_cells_its_events_blocked() {
    let s = spawn(|_| {});
    let (body, _) = instance("maze-100-c10", 2, 10, 13);
    let created = s.post("/v1/sessions", &with(body, "policy", json!("edf")));
    let id = created.body["id"].as_str().unwrap();
    let map = s.get(&format!("/v1/sessions/{id}/map"));
    assert_eq!(map.status, 200, "{:?}", map.body);
    let info = s.get("/v1/maps/maze-100-c10").body;
    let m = &map.body;
    assert_eq!(
        (&m["width"], &m["height"], &m["revision"]),
        (&info["width"], &info["height"], &info["revision"])
    );
    let rows: Vec<&str> = m["rows"].as_array().unwrap().iter().map(|r| r.as_str().unwrap()).collect();
    assert_eq!(rows.len() as u64, info["height"].as_u64().unwrap());
    assert!(rows.iter().all(
        |r| r.len() as u64 == info["width"].as_u64().unwrap() && r.chars().all(|c| c == '.' || c == '@')
    ));
    let free: usize = rows.iter().map(|r| r.matches('.').count()).sum();
    assert_eq!(free as u64, info["free_cells"].as_u64().unwrap());
    assert_eq!(m["blocked_by_events"], json!([]));

    // block two free cells no robot uses, then free one of them
    let busy: Vec<Value> = s.get(&format!("/v1/sessions/{id}")).body["robots"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["cell"].clone())
        .collect();
    let mut free_cells = rows
        .iter()
        .enumerate()
        .flat_map(|(y, r)| r.char_indices().filter(|(_, c)| *c == '.').map(move |(x, _)| json!([x, y])));
    let pick: Vec<Value> = free_cells.by_ref().filter(|c| !busy.contains(c)).take(2).collect();
    let blocked = s.post(
        &format!("/v1/sessions/{id}/events"),
        &json!({"type": "cells_changed", "time": 1.0, "blocked": pick}),
    );
    assert_eq!(blocked.status, 200, "{:?}", blocked.body);
    let freed = s.post(
        &format!("/v1/sessions/{id}/events"),
        &json!({"type": "cells_changed", "time": 2.0, "freed": [pick[0]]}),
    );
    assert_eq!(freed.status, 200, "{:?}", freed.body);
    let m = s.get(&format!("/v1/sessions/{id}/map")).body;
    assert_eq!(cells(&m["blocked_by_events"]), vec![pick[1].clone()]);
    let (x, y) = (pick[1][0].as_u64().unwrap() as usize, pick[1][1].as_u64().unwrap() as usize);
    assert_eq!(m["rows"][y].as_str().unwrap().as_bytes()[x], b'@');
    assert_ne!(m["revision"], info["revision"]);
    let view = s.get(&format!("/v1/sessions/{id}")).body;
    assert_eq!((&view["seq"], &view["time"]), (&json!(2), &json!(2.0)));
}
