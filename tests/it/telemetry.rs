//! OpenTelemetry export from the real `mrta serve` process: spans reach an OTLP/gRPC collector
//! (a real tonic server here) when `OTEL_EXPORTER_OTLP_ENDPOINT` is set, and an endpoint that
//! does not answer costs nothing but the failed exports.

use std::net::TcpListener;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use opentelemetry_proto::tonic::collector::trace::v1::trace_service_server::{
    TraceService, TraceServiceServer,
};
use opentelemetry_proto::tonic::collector::trace::v1::{
    ExportTraceServiceRequest, ExportTraceServiceResponse,
};
use opentelemetry_proto::tonic::common::v1::any_value::Value as Any;
use serde_json::json;

use crate::helpers::instance;
use crate::process::Serve;

/// A span as received.
#[derive(Debug, Clone)]
struct Got {
    service: String,
    name: String,
    /// OTLP's span kind: 1 internal, 2 server.
    kind: i32,
    attributes: Vec<(String, String)>,
    trace: Vec<u8>,
    id: Vec<u8>,
    parent: Vec<u8>,
}

impl Got {
    fn has(&self, key: &str, value: &str) -> bool {
        self.attributes.iter().any(|(k, v)| k == key && v == value)
    }
}

type Received = Arc<Mutex<Vec<Got>>>;

#[derive(Clone, Default)]
struct Collector {
    spans: Received,
}

fn text(v: Option<&opentelemetry_proto::tonic::common::v1::AnyValue>) -> String {
    match v.and_then(|v| v.value.as_ref()) {
        Some(Any::StringValue(s)) => s.clone(),
        Some(Any::IntValue(i)) => i.to_string(),
        Some(other) => format!("{other:?}"),
        None => String::new(),
    }
}

#[tonic::async_trait]
impl TraceService for Collector {
    async fn export(
        &self,
        request: tonic::Request<ExportTraceServiceRequest>,
    ) -> Result<tonic::Response<ExportTraceServiceResponse>, tonic::Status> {
        let mut spans = self.spans.lock().unwrap();
        for rs in request.into_inner().resource_spans {
            let attrs = rs.resource.map(|r| r.attributes).unwrap_or_default();
            let service = attrs.iter().find(|kv| kv.key == "service.name").map(|kv| text(kv.value.as_ref()));
            for span in rs.scope_spans.into_iter().flat_map(|s| s.spans) {
                let attributes =
                    span.attributes.iter().map(|kv| (kv.key.clone(), text(kv.value.as_ref()))).collect();
                spans.push(Got {
                    service: service.clone().unwrap_or_default(),
                    name: span.name,
                    kind: span.kind,
                    attributes,
                    trace: span.trace_id,
                    id: span.span_id,
                    parent: span.parent_span_id,
                });
            }
        }
        Ok(tonic::Response::new(ExportTraceServiceResponse { partial_success: None }))
    }
}

fn solve(base: &str, traceparent: Option<&str>) {
    let (body, _) = instance("maze-100-c10", 3, 12, 41);
    let mut body = body;
    body["policy"] = json!("edf");
    let mut request = ureq::post(&format!("{base}/v1/solve"));
    if let Some(t) = traceparent {
        request = request.header("traceparent", t);
    }
    assert_eq!(request.send_json(&body).unwrap().status().as_u16(), 200);
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// A client's trace: its trace id and the id of its span that made the call.
const TRACE: &str = "4bf92f3577b34da6a3ce929d0e0e4736";
const CLIENT_SPAN: &str = "00f067aa0ba902b7";

#[test]
fn spans_reach_an_otlp_collector_by_the_conventions_and_continue_the_clients_trace() {
    let collector = Collector::default();
    let spans = collector.spans.clone();
    let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(1).enable_all().build().unwrap();
    let listener = runtime.block_on(tokio::net::TcpListener::bind("127.0.0.1:0")).unwrap();
    let endpoint = format!("http://{}", listener.local_addr().unwrap());
    runtime.spawn(
        tonic::transport::Server::builder()
            .add_service(TraceServiceServer::new(collector))
            .serve_with_incoming(tokio_stream::wrappers::TcpListenerStream::new(listener)),
    );
    let env = vec![("OTEL_EXPORTER_OTLP_ENDPOINT", endpoint), ("OTEL_SERVICE_NAME", "mrta-test".into())];
    let served = Serve { env, ..Default::default() }.start();
    let traceparent = format!("00-{TRACE}-{CLIENT_SPAN}-01");
    solve(&served.base, Some(&traceparent));
    // gRPC: a unary call that fails, and a stream of two events on a new session
    runtime.block_on(async {
        use mrta_service::proto as pb;
        let mut client = pb::allocator_client::AllocatorClient::connect(served.grpc.clone()).await.unwrap();
        let mut missing = tonic::Request::new(pb::SessionRef { session_id: "s-none".into() });
        missing.metadata_mut().insert("traceparent", traceparent.parse().unwrap());
        assert_eq!(client.get_session(missing).await.unwrap_err().code(), tonic::Code::NotFound);
        let (body, _) = instance("maze-100-c10", 3, 12, 42);
        let mut spec = body;
        let map = spec.as_object_mut().unwrap().remove("map_id").unwrap();
        spec["map"] = map;
        let request = pb::solve_request(&serde_json::from_value(spec).unwrap(), Some("edf"));
        let created = client.create_session(request).await.unwrap().into_inner();
        let (tx, rx) = tokio::sync::mpsc::channel(4);
        let mut replies =
            client.stream(tokio_stream::wrappers::ReceiverStream::new(rx)).await.unwrap().into_inner();
        for a in &created.assignments[..2] {
            tx.send(pb::idle_event(&created.id, &a.robot, 40.0)).await.unwrap();
            assert!(replies.message().await.unwrap().unwrap().error.is_none());
        }
    });
    // queued spans are flushed at shutdown
    let (ok, err) = served.stop(Duration::from_secs(20));
    assert!(ok, "exit status: {err}");
    let spans = spans.lock().unwrap();
    let find = |name: &str| {
        spans.iter().find(|g| g.name == name).unwrap_or_else(|| panic!("no span {name} in {spans:?}")).clone()
    };

    // REST: a SERVER span named by its route template, in the client's trace
    let request = find("POST /v1/solve");
    assert_eq!(request.kind, 2, "SERVER");
    assert!(
        request.has("http.route", "/v1/solve") && request.has("http.response.status_code", "200"),
        "{request:?}"
    );
    assert!(request.has("http.request.method", "POST"), "{request:?}");
    assert_eq!((hex(&request.trace), hex(&request.parent)), (TRACE.to_string(), CLIENT_SPAN.to_string()));
    let solve = spans.iter().find(|g| g.name == "solve" && g.has("policy", "edf")).expect("a solve span");
    assert_eq!(solve.service, "mrta-test");
    assert_eq!(solve.parent, request.id, "the solve runs inside its request's trace");
    // gRPC: the call's span by the RPC conventions, its code, the client's trace
    let call = find("mrta.v1.Allocator/GetSession");
    assert_eq!(call.kind, 2, "SERVER");
    for (k, v) in [("rpc.system", "grpc"), ("rpc.method", "GetSession"), ("rpc.grpc.status_code", "5")] {
        assert!(call.has(k, v), "{k}={v}: {call:?}");
    }
    assert_eq!(hex(&call.trace), TRACE);
    // a stream's events are children of the stream's span, and decisions of their event
    let stream = find("mrta.v1.Allocator/Stream");
    let events: Vec<&Got> = spans.iter().filter(|g| g.name == "event").collect();
    assert_eq!(events.len(), 2, "{spans:?}");
    assert!(events.iter().all(|e| e.parent == stream.id && e.trace == stream.trace), "{events:?} {stream:?}");
    let decisions: Vec<&Got> = spans.iter().filter(|g| events.iter().any(|e| g.parent == e.id)).collect();
    assert!(
        !decisions.is_empty() && decisions.iter().all(|d| d.name == "decision" && d.has("policy", "edf")),
        "{decisions:?}"
    );
    // no source paths of the build machine
    for g in spans.iter() {
        assert!(g.attributes.iter().all(|(k, _)| !k.starts_with("code.")), "{g:?}");
        assert!(!g.has("uri", "/v1/solve"), "no raw paths: {g:?}");
    }
}

#[test]
fn an_endpoint_that_does_not_answer_is_harmless() {
    // a port that was free a moment ago: nothing answers there
    let dead = format!("http://{}", TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap());
    let env = vec![("OTEL_EXPORTER_OTLP_ENDPOINT", dead), ("OTEL_EXPORTER_OTLP_TIMEOUT", "1000".into())];
    let served = Serve { env, ..Default::default() }.start();
    solve(&served.base, None);
    solve(&served.base, None);
    let (ok, err) = served.stop(Duration::from_secs(20));
    assert!(ok, "exit status: {err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn onnx_runtimes_own_chatter_stays_out_of_the_default_log() {
    let models = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
    let served = crate::process::Serve { models: Some(&models), ..Default::default() }.start();
    // a decision with the bundled model, so the runtime and a session are up
    let (body, _) = crate::helpers::instance("maze-100-c10", 2, 6, 4);
    let url = format!("{}/v1/solve", served.base);
    let r = crate::helpers::reply(crate::helpers::agent().post(&url).send_json(&body));
    assert_eq!(r.status, 200, "{:?}", r.body);
    let (_, log) = served.stop(std::time::Duration::from_secs(30));
    let lines = log.lines().count();
    let chatter = log.lines().filter(|l| l.contains(" INFO ort")).count();
    assert_eq!(chatter, 0, "{chatter} of {lines} lines are ONNX Runtime's INFO:\n{log}");
    assert!(log.contains("loading ONNX Runtime"), "the model did load: {log}");
}
