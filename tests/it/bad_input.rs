//! Bad input is a 4xx that says what is wrong (issue 16, part 5): strict JSON, media types,
//! methods.

use serde_json::json;

use crate::helpers::{error_of, instance, reply, spawn, with};

#[test]
fn json_bodies_are_one_value_with_unique_keys_and_say_so() {
    let s = spawn(|_| {});
    let (body, _) = instance("maze-100-c10", 2, 6, 1);
    let body = with(body, "policy", json!("edf"));
    let url = format!("{}/v1/solve", s.base);
    let post = |text: String, content_type: Option<&str>| {
        let r = s.agent.post(&url);
        let r = match content_type {
            Some(t) => r.content_type(t),
            None => r,
        };
        reply(r.send(text))
    };
    assert_eq!(post(body.to_string(), Some("application/json")).status, 200);
    assert_eq!(post(body.to_string(), None).status, 200, "no Content-Type: read as JSON");
    let trailing = post(format!("{body} {{}}"), Some("application/json"));
    assert_eq!((trailing.status, error_of(&trailing).0), (400, "invalid_argument"), "{:?}", trailing.body);
    // the same key twice: serde would silently keep the last one
    let text = body.to_string().replacen("\"policy\":\"edf\"", "\"policy\":\"edf\",\"speed\":0.5", 1);
    assert!(text.contains("0.5"), "the duplicate is in the body");
    let twice = post(text, Some("application/json"));
    assert_eq!(twice.status, 400, "{:?}", twice.body);
    assert!(
        twice.body["error"]["message"].as_str().unwrap().contains("\"speed\" appears twice"),
        "{:?}",
        twice.body
    );
    let form = post(body.to_string(), Some("application/x-www-form-urlencoded"));
    assert_eq!((form.status, error_of(&form).0), (415, "unsupported_media_type"), "{:?}", form.body);
}

#[test]
fn a_method_a_path_does_not_take_is_405_with_a_body_and_allow() {
    let s = spawn(|_| {});
    let r = s
        .agent
        .run(
            ureq::http::Request::builder()
                .method("PUT")
                .uri(format!("{}/v1/sessions/x", s.base))
                .body(())
                .unwrap(),
        )
        .unwrap();
    assert_eq!(r.status().as_u16(), 405);
    let allow = r.headers().get("allow").map(|v| v.to_str().unwrap().to_string()).unwrap_or_default();
    assert!(allow.contains("GET") && allow.contains("DELETE"), "Allow: {allow:?}");
    let body: serde_json::Value = serde_json::from_reader(r.into_body().into_reader()).unwrap();
    assert_eq!(body["error"]["code"], "method_not_allowed", "{body}");
    assert!(body["error"]["message"].as_str().unwrap().contains("GET"), "{body}");
}

#[test]
fn extreme_numbers_are_refused_naming_the_field() {
    let s = spawn(|_| {});
    let (body, _) = instance("maze-100-c10", 2, 6, 2);
    let body = with(body, "policy", json!("edf"));
    let cases = [
        ("speed", json!(5e-324), "speed"),
        ("speed", json!(1e300), "speed"),
        ("capacity", json!([1e-310]), "robots[0].capacity[0]"),
        ("workload", json!(1e308), "tasks[0].workload"),
        ("deadline", json!(1e300), "tasks[0].deadline"),
    ];
    for (what, value, field) in cases {
        let mut b = body.clone();
        match what {
            "speed" => b["speed"] = value.clone(),
            "capacity" => b["robots"][0]["capacity"] = value.clone(),
            "workload" => b["tasks"][0]["workload"] = value.clone(),
            _ => b["tasks"][0]["deadline"] = value.clone(),
        }
        for path in ["/v1/solve", "/v1/sessions"] {
            let r = s.post(path, &b);
            assert_eq!(
                (r.status, error_of(&r)),
                (400, ("invalid_argument", Some(field))),
                "{path} {what} {value}: {:?}",
                r.body
            );
        }
    }
    // and an event's time
    let created = s.post("/v1/sessions", &body);
    let id = created.body["id"].as_str().unwrap();
    let robot = created.body["assignments"][0]["robot"].clone();
    let r =
        s.post(&format!("/v1/sessions/{id}/events"), &json!({"type": "idle", "robot": robot, "time": 1e300}));
    assert_eq!((r.status, error_of(&r)), (400, ("invalid_argument", Some("time"))), "{:?}", r.body);
}

/// A payload-preset instance (6 types) on a bundled map, as the API takes it.
fn payload_instance(seed: u64) -> serde_json::Value {
    use mrta_core::problem::{Preset, generate_instance};
    let map = "maze-100-c10";
    let grid = crate::helpers::shipped(&format!("{map}.map"));
    let mut p = Preset::Payload.params();
    (p.robots, p.tasks) = (4, 12);
    let spec = generate_instance(Preset::Payload, &p, &grid, map, seed).unwrap();
    let mut body = serde_json::to_value(&spec).unwrap();
    body.as_object_mut().unwrap().remove("map");
    with(body, "map_id", json!(map))
}

#[test]
fn a_policy_that_cannot_serve_the_payload_types_is_422_and_the_default_fits() {
    let s = spawn(|_| {});
    let payload = payload_instance(3);
    let types = payload["payload_types"].as_u64().unwrap();
    assert!(types > 1, "a payload instance has several types");
    // no policy: the bundled payload model runs, and the reply says so
    let solved = s.post("/v1/solve", &payload);
    assert_eq!(
        (solved.status, solved.body["policy"].as_str()),
        (200, Some("e2an-payload")),
        "{:?}",
        solved.body
    );
    let created = s.post("/v1/sessions", &payload);
    assert_eq!(
        (created.status, created.body["policy"].as_str()),
        (201, Some("e2an-payload")),
        "{:?}",
        created.body
    );
    // a one-type model on it, and the payload model on a one-type instance: 422 naming both
    for (body, policy) in [
        (with(payload.clone(), "policy", json!("e2an-basic")), "e2an-basic"),
        (with(instance("maze-100-c10", 2, 6, 5).0, "policy", json!("e2an-payload")), "e2an-payload"),
    ] {
        for path in ["/v1/solve", "/v1/sessions"] {
            let r = s.post(path, &body);
            assert_eq!(
                (r.status, error_of(&r)),
                (422, ("policy_mismatch", Some("policy"))),
                "{path} {policy}: {:?}",
                r.body
            );
            let message = r.body["error"]["message"].as_str().unwrap();
            assert!(message.contains(policy) && message.contains("payload type"), "{message}");
        }
    }
    // a heuristic serves any instance
    assert_eq!(s.post("/v1/solve", &with(payload, "policy", json!("edf"))).status, 200);
}

/// Raw bytes on the wire: what a broken or hostile gRPC client sends.
#[derive(Clone, Copy, Default)]
struct Raw;

impl tonic::codec::Codec for Raw {
    type Encode = Vec<u8>;
    type Decode = Vec<u8>;
    type Encoder = Raw;
    type Decoder = Raw;
    fn encoder(&mut self) -> Raw {
        Raw
    }
    fn decoder(&mut self) -> Raw {
        Raw
    }
}

impl tonic::codec::Encoder for Raw {
    type Item = Vec<u8>;
    type Error = tonic::Status;
    fn encode(&mut self, item: Vec<u8>, buf: &mut tonic::codec::EncodeBuf<'_>) -> Result<(), tonic::Status> {
        prost::bytes::BufMut::put_slice(buf, &item);
        Ok(())
    }
}

impl tonic::codec::Decoder for Raw {
    type Item = Vec<u8>;
    type Error = tonic::Status;
    fn decode(&mut self, buf: &mut tonic::codec::DecodeBuf<'_>) -> Result<Option<Vec<u8>>, tonic::Status> {
        let n = prost::bytes::Buf::remaining(buf);
        Ok(Some(prost::bytes::Buf::copy_to_bytes(buf, n).to_vec()))
    }
}

/// Sends `bytes` as the request of `method` (`/mrta.v1.Allocator/Solve`, say).
pub async fn raw_unary(grpc: &str, method: &'static str, bytes: Vec<u8>) -> Result<Vec<u8>, tonic::Status> {
    let channel = tonic::transport::Endpoint::from_shared(grpc.to_string()).unwrap().connect().await.unwrap();
    let mut client = tonic::client::Grpc::new(channel);
    client.ready().await.unwrap();
    let path = tonic::codegen::http::uri::PathAndQuery::from_static(method);
    client.unary(tonic::Request::new(bytes), path, Raw).await.map(|r| r.into_inner())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn undecodable_protobuf_is_invalid_argument_in_calls_and_streams() {
    let s = spawn(|_| {});
    // a truncated length-delimited field, an unterminated varint, a reserved wire type
    for bytes in [vec![0x0a, 0x10, b'm'], vec![0x08, 0xff, 0xff], vec![0x0f, 0x01]] {
        for method in ["/mrta.v1.Allocator/Solve", "/mrta.v1.Allocator/CreateSession"] {
            let e = raw_unary(&s.grpc, method, bytes.clone()).await.unwrap_err();
            assert_eq!(e.code(), tonic::Code::InvalidArgument, "{method} {bytes:?}: {}", e.message());
            assert!(e.message().contains("undecodable"), "{}", e.message());
        }
    }
    // inside a stream: the stream ends with INVALID_ARGUMENT
    let channel = tonic::transport::Endpoint::from_shared(s.grpc.clone()).unwrap().connect().await.unwrap();
    let mut client = tonic::client::Grpc::new(channel);
    client.ready().await.unwrap();
    let path = tonic::codegen::http::uri::PathAndQuery::from_static("/mrta.v1.Allocator/Stream");
    let frames = tokio_stream::iter(vec![vec![0x0a, 0x10, b's']]);
    let outcome = match client.streaming(tonic::Request::new(frames), path, Raw).await {
        Err(e) => e,
        Ok(replies) => {
            let mut replies = replies.into_inner();
            loop {
                match replies.message().await {
                    Err(e) => break e,
                    Ok(Some(_)) => continue,
                    Ok(None) => panic!("the stream ended without an error"),
                }
            }
        }
    };
    assert_eq!(outcome.code(), tonic::Code::InvalidArgument, "{}", outcome.message());
}

#[test]
fn an_unknown_field_of_an_instance_body_is_named_with_the_fields_the_body_takes() {
    let s = spawn(|_| {});
    let (body, _) = instance("maze-100-c10", 2, 6, 1);
    for route in ["/v1/solve", "/v1/sessions"] {
        let r = s.post(route, &with(body.clone(), "robot_count", json!(2)));
        assert_eq!(
            (r.status, error_of(&r)),
            (400, ("invalid_argument", Some("robot_count"))),
            "{:?}",
            r.body
        );
        let message = r.body["error"]["message"].as_str().unwrap();
        for field in ["map_id", "policy", "seed", "budget_ms", "speed", "robots", "tasks"] {
            assert!(message.contains(field), "{route}: {message}");
        }
        assert!(
            !message.contains("distances"),
            "{route}: the CLI file's fields are not the body's: {message}"
        );
        // precomputed distances are the CLI file's: the service computes its own
        let r = s.post(route, &with(body.clone(), "distances", json!({"robot_task": [], "task_task": []})));
        assert_eq!((r.status, error_of(&r).1), (400, Some("distances")), "{:?}", r.body);
    }
}
