//! One list of event kinds, and every place that names them agrees with it: the domain's
//! `Event`, the REST JSON and the stored log (their serde tags), the gRPC contract's `FleetEvent` oneof, openapi.yaml's `Event`
//! schema and the operator page's label table. A kind missing from one of them fails here.

use std::collections::BTreeSet;
use std::path::PathBuf;

use mrta_core::fleet::Event;
use mrta_core::map::Cell;
use mrta_core::problem::{Robot, Task};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn kinds() -> BTreeSet<String> {
    Event::KINDS.iter().map(|k| k.to_string()).collect()
}

/// One event of every kind (a kind added to `Event` without a sample here fails below).
fn samples() -> Vec<Event> {
    let (time, robot, task) = (1.0, "r0".to_string(), "t0".to_string());
    vec![
        Event::idle("r0", time),
        Event::TaskAdded { time, task: Task::new("t9", Cell::new(1, 1), 1.0, 0, 9.0) },
        Event::TaskCancelled { time, task: task.clone() },
        Event::RobotJoined {
            time,
            robot: Robot { id: "r9".into(), cell: Cell::new(0, 0), capacity: vec![1.0] },
        },
        Event::RobotLeft { time, robot: robot.clone() },
        Event::CapacityChanged { time, robot, capacity: vec![1.0] },
        Event::TaskConstraintsChanged { time, task, robots: None, priority: 1.0 },
        Event::CellsChanged { time, blocked: vec![], freed: vec![] },
    ]
}

#[test]
fn the_wire_and_the_store_name_each_event_by_its_kind() {
    let samples = samples();
    let tagged: BTreeSet<String> = (samples.iter())
        .map(|e| {
            let rest = serde_json::to_value(mrta_service::api::v1::Event::from(e.clone())).unwrap();
            let stored = serde_json::to_value(mrta_store::stored::StoredEvent::from(e)).unwrap();
            assert_eq!(rest["type"], e.kind(), "{e:?}");
            assert_eq!(stored["type"], e.kind(), "{e:?}");
            e.kind().to_string()
        })
        .collect();
    assert_eq!(tagged, kinds(), "one sample of every kind");
}

/// Today the REST JSON and the stored record of an event are the same JSON (they may part at a
/// later version, on purpose, each with a test of its own), and every wire gives back the
/// event it was given: JSON on both, and protobuf.
#[test]
fn every_kind_reads_back_the_same_from_rest_the_store_and_protobuf() {
    use mrta_service::api::v1;
    use mrta_service::proto as pb;
    use mrta_store::stored::StoredEvent;
    for e in samples() {
        let rest = serde_json::to_value(v1::Event::from(e.clone())).unwrap();
        let stored = serde_json::to_value(StoredEvent::from(&e)).unwrap();
        assert_eq!(rest, stored, "{}", e.kind());
        let from_rest: v1::Event = serde_json::from_value(rest).unwrap();
        assert_eq!(Event::from(from_rest), e, "REST JSON of {}", e.kind());
        let from_store: StoredEvent = serde_json::from_value(stored).unwrap();
        assert_eq!(Event::from(from_store), e, "stored record of {}", e.kind());
        let wire = pb::fleet_event::Event::from(&e);
        assert_eq!(Event::try_from(wire).unwrap(), e, "protobuf of {}", e.kind());
    }
}

#[test]
fn the_proto_has_a_field_for_every_event_kind() {
    let proto = std::fs::read_to_string(root().join("proto/mrta/v1/mrta.proto")).unwrap();
    let message = &proto[proto.find("message FleetEvent {").unwrap()..];
    let oneof = &message[message.find("oneof event {").unwrap()..];
    let body = &oneof[..oneof.find('}').unwrap()];
    // `Idle idle = 2;`: the field's name is the kind
    let fields: BTreeSet<String> =
        (body.lines().skip(1)).filter_map(|l| l.split_whitespace().nth(1).map(str::to_string)).collect();
    assert_eq!(fields, kinds());
}

#[test]
fn openapi_has_a_schema_for_every_event_kind() {
    let text = std::fs::read_to_string(root().join("openapi.yaml")).unwrap();
    let spec: serde_yaml::Value = serde_yaml::from_str(&text).unwrap();
    let schemas = &spec["components"]["schemas"];
    let listed: BTreeSet<String> = (schemas["Event"]["oneOf"].as_sequence().unwrap().iter())
        .map(|r| {
            let name = r["$ref"].as_str().unwrap().rsplit('/').next().unwrap();
            let kind = &schemas[name]["properties"]["type"]["enum"][0];
            kind.as_str().unwrap_or_else(|| panic!("{name} names its type")).to_string()
        })
        .collect();
    assert_eq!(listed, kinds());
}

#[test]
fn the_page_labels_every_event_kind() {
    let js = std::fs::read_to_string(root().join("ui/session.js")).unwrap();
    let table = &js[js.find("const EVENT_LABELS = {").unwrap()..];
    let body = &table[..table.find("\n};").unwrap()];
    let keys: BTreeSet<String> = (body.lines().skip(1))
        .filter(|l| l.starts_with("  ") && !l.starts_with("   "))
        .filter_map(|l| l.trim().split(':').next().map(str::to_string))
        .collect();
    assert_eq!(keys, kinds());
}
