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
    attributes: Vec<(String, String)>,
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
                    attributes,
                    id: span.span_id,
                    parent: span.parent_span_id,
                });
            }
        }
        Ok(tonic::Response::new(ExportTraceServiceResponse { partial_success: None }))
    }
}

fn solve(base: &str) {
    let (body, _) = instance("maze-100-c10", 3, 12, 41);
    let mut body = body;
    body["policy"] = json!("edf");
    let r = ureq::post(&format!("{base}/v1/solve")).send_json(&body).unwrap();
    assert_eq!(r.status().as_u16(), 200);
}

#[test]
fn spans_reach_an_otlp_collector_when_an_endpoint_is_set() {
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
    solve(&served.base);
    // queued spans are flushed at shutdown
    let (ok, err) = served.stop(Duration::from_secs(20));
    assert!(ok, "exit status: {err}");
    let spans = spans.lock().unwrap();
    let find = |name: &str, key: &str, value: &str| {
        let hit = spans.iter().find(|g| g.name == name && g.has(key, value));
        hit.unwrap_or_else(|| panic!("no {name} span with {key}={value} in {spans:?}")).clone()
    };
    let request = find("request", "uri", "/v1/solve");
    let solve = find("solve", "policy", "edf");
    assert_eq!(solve.service, "mrta-test");
    assert_eq!(solve.parent, request.id, "the solve runs inside its request's trace");
}

#[test]
fn an_endpoint_that_does_not_answer_is_harmless() {
    // a port that was free a moment ago: nothing answers there
    let dead = format!("http://{}", TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap());
    let env = vec![("OTEL_EXPORTER_OTLP_ENDPOINT", dead), ("OTEL_EXPORTER_OTLP_TIMEOUT", "1000".into())];
    let served = Serve { env, ..Default::default() }.start();
    solve(&served.base);
    solve(&served.base);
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
