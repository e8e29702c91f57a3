//! A bounded, seeded fuzz suite (issue 16, part 7): mutated REST requests and gRPC messages
//! against a real in-process server. No answer may be a 5xx, the server must stay up, and an
//! event that is refused must leave its session as it was. `MRTA_FUZZ_SEED` replays a run;
//! every failure names the seed and the case.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{Value, json};

use crate::bad_input::raw_unary;
use crate::helpers::{instance, spawn};

pub(crate) fn seed() -> u64 {
    std::env::var("MRTA_FUZZ_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or(16)
}

/// A value a client might send where another was expected.
fn odd_value(rng: &mut ChaCha8Rng) -> Value {
    match rng.random_range(0..16) {
        0 => Value::Null,
        1 => json!(true),
        2 => json!(0),
        3 => json!(-1),
        4 => json!(1e308),
        5 => json!(-1e308),
        6 => json!(5e-324),
        7 => json!(u64::MAX),
        8 => json!(i64::MIN),
        9 => json!(""),
        10 => json!("x".repeat(rng.random_range(1..300))),
        11 => json!([]),
        12 => json!([0]),
        13 => json!([[1, 2]]),
        14 => json!({}),
        _ => json!(rng.random_range(-1e6..1e6)),
    }
}

/// `v` with one node somewhere replaced, removed or grown.
pub(crate) fn mutate(v: &mut Value, rng: &mut ChaCha8Rng) {
    let depth_stop = rng.random_bool(0.3);
    match v {
        Value::Object(map) if !map.is_empty() && !depth_stop => {
            let keys: Vec<String> = map.keys().cloned().collect();
            let key = &keys[rng.random_range(0..keys.len())];
            match rng.random_range(0..6) {
                0 => {
                    map.remove(key);
                }
                1 => {
                    map.insert(format!("extra{}", rng.random_range(0..3)), odd_value(rng));
                }
                _ => mutate(map.get_mut(key).unwrap(), rng),
            }
        }
        Value::Array(items) if !items.is_empty() && !depth_stop => {
            let i = rng.random_range(0..items.len());
            match rng.random_range(0..6) {
                0 => {
                    items.remove(i);
                }
                1 => {
                    let copy = items[i].clone();
                    items.push(copy);
                }
                _ => mutate(&mut items[i], rng),
            }
        }
        other => *other = odd_value(rng),
    }
}

/// The body as bytes, now and then broken below the JSON level.
fn bytes_of(v: &Value, rng: &mut ChaCha8Rng) -> Vec<u8> {
    let mut b = v.to_string().into_bytes();
    match rng.random_range(0..10) {
        0 if !b.is_empty() => b.truncate(rng.random_range(0..b.len())),
        1 if !b.is_empty() => {
            let i = rng.random_range(0..b.len());
            b[i] = rng.random();
        }
        2 => b.extend_from_slice(b" {}"),
        3 if b.len() > 2 && b[0] == b'{' => {
            // a key twice
            let dup = b"\"time\": 1, \"time\": 2, ".to_vec();
            b.splice(1..1, dup);
        }
        _ => {}
    }
    b
}

/// What a fuzzed event is aimed at.
struct Target {
    id: String,
    robots: Vec<String>,
}

fn an_event(rng: &mut ChaCha8Rng, t: &Target) -> Value {
    let robot = t.robots[rng.random_range(0..t.robots.len())].clone();
    let time = rng.random_range(0.0..500.0);
    let cell = json!([rng.random_range(0..100), rng.random_range(0..100)]);
    match rng.random_range(0..8) {
        0 => json!({"type": "idle", "robot": robot, "time": time}),
        1 => {
            json!({"type": "idle", "robot": robot, "time": time, "cell": cell, "event_id": format!("e{}", rng.random_range(0..20))})
        }
        2 => {
            json!({"type": "task_added", "time": time, "task": {"id": format!("n{}", rng.random_range(0..50)), "cell": cell, "workload": 3.0, "payload": 0, "deadline": 400.0}})
        }
        3 => json!({"type": "task_cancelled", "time": time, "task": format!("t{}", rng.random_range(0..10))}),
        4 => json!({"type": "robot_left", "time": time, "robot": robot}),
        5 => {
            json!({"type": "capacity_changed", "time": time, "robot": robot, "capacity": [rng.random_range(0.0..3.0)]})
        }
        6 => {
            let robots = if rng.random_bool(0.3) {
                Value::Null
            } else {
                json!([robot.as_str(), "ghost"][..rng.random_range(0..3)])
            };
            let priority = [1.0, 5.0, 0.0, -1.0, 1e9][rng.random_range(0..5)];
            json!({"type": "task_constraints_changed", "time": time, "task": format!("t{}", rng.random_range(0..10)), "robots": robots, "priority": priority})
        }
        _ => json!({"type": "cells_changed", "time": time, "blocked": [cell], "freed": []}),
    }
}

fn a_map(rng: &mut ChaCha8Rng) -> String {
    let (w, h) = (rng.random_range(0..12), rng.random_range(0..12));
    let mut text = format!("type octile\nheight {h}\nwidth {w}\nmap\n");
    for _ in 0..h {
        let row: String = (0..w).map(|_| ['.', '@', 'T', 'x', '\u{e9}'][rng.random_range(0..5)]).collect();
        text.push_str(&row);
        text.push('\n');
    }
    let mut b = text.into_bytes();
    if rng.random_bool(0.3) && !b.is_empty() {
        let i = rng.random_range(0..b.len());
        b[i] = rng.random();
    }
    String::from_utf8_lossy(&b).into_owned()
}

#[test]
fn two_thousand_mutated_rest_requests_get_no_5xx_and_refused_events_change_nothing() {
    let seed = seed();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let s = spawn(|c| c.limits.request_timeout_ms = 20_000);
    let (body, _) = instance("maze-100-c10", 3, 8, 7);
    let created = s.post("/v1/sessions", &body);
    assert_eq!(created.status, 201, "{:?}", created.body);
    let robots = (created.body["assignments"].as_array().unwrap().iter())
        .map(|a| a["robot"].as_str().unwrap().to_string())
        .collect();
    let target = Target { id: created.body["id"].as_str().unwrap().to_string(), robots };
    let view = |s: &crate::helpers::Server| s.get(&format!("/v1/sessions/{}", target.id));
    let (mut refused, mut accepted) = (0, 0);
    for case in 0..2000 {
        let what = rng.random_range(0..10);
        let (method, path, content_type, bytes, event) = match what {
            0..=3 => {
                let mut e = an_event(&mut rng, &target);
                if rng.random_bool(0.7) {
                    mutate(&mut e, &mut rng);
                }
                (
                    "POST",
                    format!("/v1/sessions/{}/events", target.id),
                    "application/json",
                    bytes_of(&e, &mut rng),
                    true,
                )
            }
            4 | 5 => {
                let mut b = body.clone();
                mutate(&mut b, &mut rng);
                let path = if rng.random_bool(0.5) { "/v1/solve" } else { "/v1/sessions" };
                ("POST", path.to_string(), "application/json", bytes_of(&b, &mut rng), false)
            }
            6 => (
                "POST",
                format!("/v1/maps?id=m{}", rng.random_range(0..5)),
                "text/plain",
                a_map(&mut rng).into_bytes(),
                false,
            ),
            7 => {
                let paths = [
                    "/v1/maps/maze-100-c10",
                    "/v1/maps/..%2f..",
                    "/v1/sessions/s-nope",
                    "/v1/policies",
                    "/v1/sessions/%00",
                ];
                let methods = ["GET", "DELETE", "PUT", "PATCH", "POST"];
                let (m, p) = (methods[rng.random_range(0..5)], paths[rng.random_range(0..5)]);
                (m, p.to_string(), "application/json", b"{}".to_vec(), false)
            }
            _ => {
                let mut e = an_event(&mut rng, &target);
                mutate(&mut e, &mut rng);
                let types = [
                    "text/plain",
                    "application/json; charset=utf-8",
                    "",
                    "application/x-www-form-urlencoded",
                    "application/jsonx",
                ];
                let ct = types[rng.random_range(0..types.len())];
                ("POST", format!("/v1/sessions/{}/events", target.id), ct, bytes_of(&e, &mut rng), true)
            }
        };
        if method == "DELETE" && path.contains(&target.id) {
            continue;
        }
        let before = event.then(|| view(&s).body);
        let url = format!("{}{path}", s.base);
        let request = ureq::http::Request::builder().method(method).uri(&url);
        let request =
            if content_type.is_empty() { request } else { request.header("content-type", content_type) };
        let answer = s.agent.run(request.body(bytes.clone()).unwrap());
        let r = crate::helpers::reply(answer);
        let context = || {
            format!(
                "seed {seed} case {case}: {method} {path} {:?}",
                String::from_utf8_lossy(&bytes[..bytes.len().min(300)])
            )
        };
        assert!(r.status < 500, "{}: {} {:?}", context(), r.status, r.body);
        if let Some(before) = before {
            if r.status >= 400 {
                refused += 1;
                assert_eq!(
                    view(&s).body,
                    before,
                    "{}: refused with {} and yet changed the session",
                    context(),
                    r.status
                );
            } else {
                accepted += 1;
            }
        }
    }
    assert_eq!(s.get("/healthz").status, 200, "seed {seed}: the server is down");
    assert!(
        refused > 100 && accepted > 10,
        "seed {seed}: {refused} events refused, {accepted} accepted: the mutations miss"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn three_hundred_mutated_grpc_messages_get_no_internal_errors() {
    use mrta_service::proto as pb;
    use prost::Message;
    let seed = seed();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x6770_6363);
    let s = spawn(|_| {});
    let (body, _) = instance("maze-100-c10", 3, 8, 9);
    let mut spec = body.clone();
    spec["map"] = spec.as_object_mut().unwrap().remove("map_id").unwrap();
    let request = pb::solve_request(&serde_json::from_value(spec).unwrap(), Some("edf"));
    let mut client = pb::allocator_client::AllocatorClient::connect(s.grpc.clone()).await.unwrap();
    let created = client.create_session(request.clone()).await.unwrap().into_inner();
    let bad = |code: tonic::Code| {
        matches!(code, tonic::Code::Internal | tonic::Code::Unknown | tonic::Code::DataLoss)
    };
    // 200 unary calls: messages with odd fields, and bytes that are not quite messages
    for case in 0..200 {
        let mut m = request.clone();
        match rng.random_range(0..8) {
            0 => m.speed = [0.0, -1.0, f64::NAN, f64::INFINITY, 1e308][rng.random_range(0..5)],
            1 => m.connectivity = rng.random(),
            2 => m.payload_types = rng.random(),
            3 if !m.robots.is_empty() => {
                let i = rng.random_range(0..m.robots.len());
                m.robots[i].cell = None;
                m.robots[i].capacity = vec![f64::NAN; rng.random_range(0..3)];
            }
            4 if !m.tasks.is_empty() => {
                let i = rng.random_range(0..m.tasks.len());
                m.tasks[i].deadline = [0.0, -5.0, f64::MAX, f64::MIN_POSITIVE][rng.random_range(0..4)];
                m.tasks[i].payload = rng.random();
            }
            5 => m.map_id = ["", "..", "nope", "maze-100-c10/../x"][rng.random_range(0..4)].into(),
            6 => m.policy = ["nope", "e2an-payload", "", "random"][rng.random_range(0..4)].into(),
            _ => m.tasks.clear(),
        }
        let mut bytes = m.encode_to_vec();
        if rng.random_bool(0.4) && !bytes.is_empty() {
            let i = rng.random_range(0..bytes.len());
            bytes[i] = rng.random();
            if rng.random_bool(0.5) {
                bytes.truncate(rng.random_range(0..bytes.len()));
            }
        }
        let method = if rng.random_bool(0.5) {
            "/mrta.v1.Allocator/Solve"
        } else {
            "/mrta.v1.Allocator/CreateSession"
        };
        if let Err(e) = raw_unary(&s.grpc, method, bytes).await {
            assert!(!bad(e.code()), "seed {seed} case {case}: {method}: {:?} {}", e.code(), e.message());
        }
    }
    // 100 events inside one stream: each refused one is answered in-band and the stream goes on
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    let mut replies =
        client.stream(tokio_stream::wrappers::ReceiverStream::new(rx)).await.unwrap().into_inner();
    let robots: Vec<String> = created.assignments.iter().map(|a| a.robot.clone()).collect();
    for case in 0..100 {
        let robot = robots[rng.random_range(0..robots.len())].clone();
        let time = [rng.random_range(0.0..300.0), f64::NAN, -1.0, 1e300][rng.random_range(0..4)];
        let kind = match rng.random_range(0..4) {
            0 => pb::fleet_event::Event::Idle(pb::Idle { robot, time, cell: None, finished: None }),
            1 => pb::fleet_event::Event::Idle(pb::Idle {
                robot: "ghost".into(),
                time,
                cell: Some(pb::Cell { x: u32::MAX, y: 3 }),
                finished: Some("t1".into()),
            }),
            2 => pb::fleet_event::Event::RobotLeft(pb::RobotLeft { robot, time }),
            _ => pb::fleet_event::Event::CellsChanged(pb::CellsChanged {
                time,
                blocked: vec![pb::Cell { x: rng.random_range(0..120), y: 5 }],
                freed: vec![],
            }),
        };
        let session = if rng.random_bool(0.9) { created.id.clone() } else { "s-nope".into() };
        let event_id = Some(format!("g{}", rng.random_range(0..30)));
        let event = pb::FleetEvent { session_id: session, event_id, event: Some(kind) };
        tx.send(event).await.unwrap();
        match replies.message().await {
            Ok(Some(reply)) => {
                if let Some(e) = reply.error {
                    assert!(e.code != "internal", "seed {seed} stream case {case}: {e:?}");
                }
            }
            Ok(None) => panic!("seed {seed} stream case {case}: the stream ended"),
            Err(e) => {
                assert!(!bad(e.code()), "seed {seed} stream case {case}: {:?} {}", e.code(), e.message())
            }
        }
    }
    assert_eq!(s.get("/healthz").status, 200, "seed {seed}: the server is down");
}

mod properties {
    use std::path::Path;

    use mrta_core::map::{DistanceCache, MapLimits, parse_map};
    use mrta_core::problem::{Instance, InstanceSpec};
    use proptest::prelude::*;
    use proptest::test_runner::{Config, RngSeed};
    use rand::SeedableRng;

    use super::mutate;
    use crate::helpers::{instance, routing, shipped};

    fn config() -> Config {
        Config {
            cases: 400,
            rng_seed: RngSeed::Fixed(super::seed()),
            failure_persistence: None,
            ..Config::default()
        }
    }

    proptest! {
        #![proptest_config(config())]

        #[test]
        fn the_map_parser_refuses_arbitrary_bytes_without_panicking(
            bytes in proptest::collection::vec(any::<u8>(), 0..400),
            header in any::<bool>(),
        ) {
            let mut text = if header { "type octile\nheight 3\nwidth 4\nmap\n".to_string() } else { String::new() };
            text.push_str(&String::from_utf8_lossy(&bytes));
            if let Ok(grid) = parse_map(&text, Path::new("fuzz"), MapLimits { max_width: 64, max_height: 64 }) {
                prop_assert!(grid.width() <= 64 && grid.height() <= 64);
            }
        }

        #[test]
        fn the_instance_validator_refuses_mutated_instances_without_panicking(seed in any::<u64>(), rounds in 1usize..4) {
            let (body, _) = instance("maze-100-c10", 3, 8, 11);
            let mut spec = body;
            spec["map"] = spec.as_object_mut().unwrap().remove("map_id").unwrap();
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            for _ in 0..rounds {
                mutate(&mut spec, &mut rng);
            }
            if let Ok(spec) = serde_json::from_value::<InstanceSpec>(spec) {
                let map = routing(shipped("maze-100-c10.map"));
                if let Ok(instance) = Instance::new(spec, &map, &DistanceCache::default()) {
                    // whatever passes keeps every time the simulator computes finite
                    let speed = instance.speed;
                    prop_assert!(speed.is_finite() && speed > 0.0);
                    for t in &instance.tasks {
                        prop_assert!(t.deadline.is_finite() && t.workload.is_finite());
                    }
                }
            }
        }
    }
}
