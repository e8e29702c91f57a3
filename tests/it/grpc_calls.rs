//! gRPC does everything REST does: a call for each REST operation (the exceptions in one
//! list), and a controller that speaks only gRPC manages its maps and sessions, reads its
//! robots back and watches a session, with REST's answers and errors.

use std::collections::BTreeSet;
use std::time::Duration;

use mrta_service::proto as pb;
use mrta_service::proto::allocator_client::AllocatorClient;
use serde_json::Value;
use tonic::Code;

use crate::helpers::{instance, maps_dir, spawn};

/// REST operations with no Allocator call, and what serves their purpose on gRPC.
const REST_ONLY: [(&str, &str); 3] = [
    ("getHealth", "grpc.health.v1.Health"),
    ("getReady", "grpc.health.v1.Health"),
    ("getMetrics", "Prometheus scrapes it over HTTP"),
];

/// Operations whose call is not named as the operation is, in PascalCase.
const NAMED_OTHERWISE: [(&str, &str); 3] =
    [("postEvent", "Stream"), ("getForecast", "Forecast"), ("watchSession", "Watch")];

fn pascal(operation: &str) -> String {
    let mut c = operation.chars();
    c.next().map(|f| f.to_ascii_uppercase().to_string() + c.as_str()).unwrap_or_default()
}

#[test]
fn every_rest_operation_has_its_grpc_call_and_every_call_its_operation() {
    let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let spec: Value =
        serde_yaml::from_str(&std::fs::read_to_string(root.join("openapi.yaml")).unwrap()).unwrap();
    let mut operations = BTreeSet::new();
    for (path, methods) in spec["paths"].as_object().unwrap() {
        for (method, op) in methods.as_object().unwrap() {
            let id =
                op["operationId"].as_str().unwrap_or_else(|| panic!("{method} {path} has no operationId"));
            operations.insert(id.to_string());
        }
    }
    let proto = std::fs::read_to_string(root.join("proto/mrta/v1/mrta.proto")).unwrap();
    let calls: BTreeSet<String> = (proto.lines())
        .filter_map(|l| l.trim().strip_prefix("rpc "))
        .map(|l| l.split('(').next().unwrap().trim().to_string())
        .collect();
    let counterpart = |op: &str| {
        NAMED_OTHERWISE.iter().find(|(o, _)| *o == op).map_or_else(|| pascal(op), |(_, c)| c.to_string())
    };
    let mut paired = BTreeSet::new();
    for op in &operations {
        if REST_ONLY.iter().any(|(o, _)| o == op) {
            continue;
        }
        let call = counterpart(op);
        assert!(calls.contains(&call), "REST's {op} has no gRPC call {call}");
        paired.insert(call);
    }
    let unpaired: Vec<&String> = calls.difference(&paired).collect();
    assert!(unpaired.is_empty(), "gRPC calls with no REST operation: {unpaired:?}");
    for (op, _) in REST_ONLY.iter().chain(&NAMED_OTHERWISE) {
        assert!(operations.contains(*op), "the exceptions name {op}, which openapi.yaml lacks");
    }
}

/// The REST body of an instance as the gRPC request.
fn request(body: &Value, policy: &str) -> pb::SolveRequest {
    let mut spec = body.clone();
    let map_id = spec.as_object_mut().unwrap().remove("map_id").unwrap();
    spec["map"] = map_id;
    pb::solve_request(&serde_json::from_value(spec).unwrap(), Some(policy))
}

fn cells(v: &Value) -> Vec<(u32, u32)> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|c| (c[0].as_u64().unwrap() as u32, c[1].as_u64().unwrap() as u32))
        .collect()
}

fn pb_cells(c: &[pb::Cell]) -> Vec<(u32, u32)> {
    c.iter().map(|c| (c.x, c.y)).collect()
}

/// A watch's next message (none: the stream ended), within a bound.
async fn next(changes: &mut tonic::Streaming<pb::SessionChange>) -> Option<pb::SessionChange> {
    let next = tokio::time::timeout(Duration::from_secs(20), changes.message()).await;
    next.expect("a message in time").expect("no error")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_grpc_only_controller_manages_maps_and_sessions_as_rest_does() {
    let s = spawn(|_| {});
    let mut client = AllocatorClient::connect(s.grpc.clone()).await.unwrap();

    // policies and maps
    let policies = client.list_policies(pb::ListPoliciesRequest {}).await.unwrap().into_inner();
    let rest = s.get("/v1/policies").body;
    assert_eq!(policies.default, rest["default"].as_str().unwrap());
    assert_eq!(policies.session_default, rest["session_default"].as_str().unwrap());
    let names: Vec<&str> = policies.policies.iter().map(|p| p.name.as_str()).collect();
    let rest_names: Vec<&str> =
        rest["policies"].as_array().unwrap().iter().map(|p| p["name"].as_str().unwrap()).collect();
    assert_eq!(names, rest_names);
    let rollout = policies.policies.iter().find(|p| p.kind == "rollout").unwrap();
    assert_eq!(rollout.options["k"].default.as_deref(), Some("4"));
    let text = std::fs::read_to_string(maps_dir().join("maze-100-c10.map")).unwrap();
    let upload = pb::UploadMapRequest { map_id: Some("mine".into()), text: text.into_bytes() };
    let uploaded = client.upload_map(upload.clone()).await.unwrap().into_inner();
    assert!(uploaded.created);
    let map = uploaded.map.unwrap();
    assert_eq!((map.id.as_str(), map.source.as_str(), map.free_cells), ("mine", "uploaded", 8900));
    assert!(!client.upload_map(upload).await.unwrap().into_inner().created, "the same id again replaces it");
    let maps = client.list_maps(pb::ListMapsRequest {}).await.unwrap().into_inner().maps;
    let rest_maps = s.get("/v1/maps").body;
    let ids = |m: &[pb::MapInfo]| m.iter().map(|m| (m.id.clone(), m.source.clone())).collect::<Vec<_>>();
    let rest_ids: Vec<(String, String)> = (rest_maps["maps"].as_array().unwrap().iter())
        .map(|m| (m["id"].as_str().unwrap().into(), m["source"].as_str().unwrap().into()))
        .collect();
    assert_eq!(ids(&maps), rest_ids);
    let got = client.get_map(pb::MapRef { map_id: "mine".into() }).await.unwrap().into_inner();
    assert_eq!(got.revision, map.revision);
    client.delete_map(pb::MapRef { map_id: "mine".into() }).await.unwrap();
    let gone = client.get_map(pb::MapRef { map_id: "mine".into() }).await.unwrap_err();
    assert_eq!(gone.code(), Code::NotFound);
    assert!(gone.message().contains("GET /v1/maps"), "it points the way: {}", gone.message());

    // a session: its state, routes, grid and list entry are REST's
    let (body, _) = instance("maze-100-c10", 3, 20, 41);
    let created = client.create_session(request(&body, "edf")).await.unwrap().into_inner();
    let session = || pb::SessionRef { session_id: created.id.clone() };
    let state = client.get_session(session()).await.unwrap().into_inner();
    let rest = s.get(&format!("/v1/sessions/{}", created.id)).body;
    assert_eq!((state.seq, state.pending_tasks), (0, rest["pending_tasks"].as_u64().unwrap()));
    for (r, want) in state.robots.iter().zip(rest["robots"].as_array().unwrap()) {
        assert_eq!(
            (r.id.as_str(), r.status.as_str()),
            (want["id"].as_str().unwrap(), want["status"].as_str().unwrap())
        );
        assert_eq!(r.task.as_deref(), want["task"].as_str());
    }
    assert_eq!(state.tasks.len(), 20);
    let routes = client.get_routes(session()).await.unwrap().into_inner();
    let rest_routes = s.get(&format!("/v1/sessions/{}/routes", created.id)).body;
    for (r, want) in routes.robots.iter().zip(rest_routes["robots"].as_array().unwrap()) {
        assert_eq!(pb_cells(&r.route), cells(&want["route"]), "{}", r.robot);
    }
    let grid = client.get_session_map(session()).await.unwrap().into_inner();
    let rest_grid = s.get(&format!("/v1/sessions/{}/map", created.id)).body;
    assert_eq!(serde_json::to_value(&grid.rows).unwrap(), rest_grid["rows"]);
    let listed = client.list_sessions(pb::ListSessionsRequest {}).await.unwrap().into_inner().sessions;
    assert_eq!(listed.iter().map(|l| l.id.as_str()).collect::<Vec<_>>(), [created.id.as_str()]);
    // a session runs on the map: resetting it is refused, with REST's message
    let bundled = pb::MapRef { map_id: "maze-100-c10".into() };
    let refused = client.delete_map(bundled).await.unwrap_err();
    let rest_refused = s.delete("/v1/maps/maze-100-c10");
    let rest_message = rest_refused.body["error"]["message"].as_str().unwrap();
    assert!(refused.message().starts_with(rest_message), "{} / {rest_message}", refused.message());
    assert_ne!(refused.code(), Code::Ok);

    // watching it: hello, then each accepted event, then gone when it is deleted
    let watch = pb::WatchRequest { session_id: created.id.clone(), last_seq: None, history: 0 };
    let mut changes = client.watch(watch).await.unwrap().into_inner();
    use pb::session_change::Kind;
    let Some(Kind::Hello(hello)) = next(&mut changes).await.unwrap().kind else { panic!("hello first") };
    assert_eq!((hello.session_id.as_str(), hello.seq), (created.id.as_str(), 0));
    let robot = created.assignments[0].robot.clone();
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    let mut replies =
        client.stream(tokio_stream::wrappers::ReceiverStream::new(rx)).await.unwrap().into_inner();
    tx.send(pb::idle_event(&created.id, &robot, 30.0)).await.unwrap();
    let reply = replies.message().await.unwrap().unwrap();
    assert!(reply.error.is_none(), "{:?}", reply.error);
    let Some(Kind::Change(change)) = next(&mut changes).await.unwrap().kind else { panic!("a change") };
    assert_eq!(change.seq, 1);
    let event = change.event.unwrap();
    assert_eq!(event.session_id, created.id);
    let Some(pb::fleet_event::Event::Idle(idle)) = event.event else { panic!("the idle event") };
    assert_eq!((idle.robot.as_str(), idle.time), (robot.as_str(), 30.0));
    assert_eq!(change.assignments.len(), reply.assignments.len());
    // a watcher that saw nothing since seq 0 is told to resync
    let behind = pb::WatchRequest { session_id: created.id.clone(), last_seq: Some(0), history: 0 };
    let mut late = client.watch(behind).await.unwrap().into_inner();
    assert!(matches!(next(&mut late).await.unwrap().kind, Some(Kind::Hello(_))));
    assert!(matches!(next(&mut late).await.unwrap().kind, Some(Kind::Resync(_))));

    client.delete_session(session()).await.unwrap();
    let Some(Kind::Gone(_)) = next(&mut changes).await.unwrap().kind else { panic!("gone last") };
    assert!(next(&mut changes).await.is_none(), "the stream ends after gone");
    let missing = client.get_session(session()).await.unwrap_err();
    assert_eq!(missing.code(), Code::NotFound);
    assert_eq!(s.get(&format!("/v1/sessions/{}", created.id)).status, 404);
    assert!(client.list_sessions(pb::ListSessionsRequest {}).await.unwrap().into_inner().sessions.is_empty());
    let unknown = pb::WatchRequest { session_id: "s-none".into(), last_seq: None, history: 0 };
    assert_eq!(client.watch(unknown).await.unwrap_err().code(), Code::NotFound);
}
