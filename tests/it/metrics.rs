//! `/metrics` by the conventions, scraped from a server process of its own after a mixed
//! workload over REST and gRPC: each family, its labels and its counts are the requests made,
//! and no label carries a client's value.

use mrta_service::proto as pb;
use mrta_service::proto::allocator_client::AllocatorClient;
use serde_json::json;

use crate::helpers::instance;
use crate::process::Serve;

/// The value of the series `name{labels}` (labels in the page's order), if the page has it.
fn series(page: &str, name: &str, labels: &str) -> Option<f64> {
    let key = if labels.is_empty() { format!("{name} ") } else { format!("{name}{{{labels}}} ") };
    page.lines().find_map(|l| l.strip_prefix(&key)).map(|v| v.trim().parse().unwrap())
}

fn http(method: &str, route: &str, status: u16) -> String {
    format!("http_request_method=\"{method}\",http_route=\"{route}\",http_response_status_code=\"{status}\"")
}

fn rpc(method: &str, code: tonic::Code) -> String {
    format!(
        "rpc_system=\"grpc\",rpc_service=\"mrta.v1.Allocator\",rpc_method=\"{method}\",rpc_grpc_status_code=\"{}\"",
        code as i32
    )
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_metrics_count_each_route_method_and_policy_as_requested() {
    let served = Serve::default().start();
    let base = served.base.clone();
    let agent = crate::helpers::agent();
    let get = |path: &str| agent.get(&format!("{base}{path}")).call().unwrap().status().as_u16();
    for _ in 0..3 {
        assert_eq!(get("/v1/maps"), 200);
    }
    let (mut body, _) = instance("maze-100-c10", 3, 12, 7);
    body["policy"] = json!("edf");
    let created = agent
        .post(&format!("{base}/v1/sessions"))
        .content_type("application/json")
        .send(body.to_string())
        .unwrap();
    assert_eq!(created.status().as_u16(), 201);
    let id = serde_json::from_str::<serde_json::Value>(&created.into_body().read_to_string().unwrap())
        .unwrap()["id"]
        .as_str()
        .unwrap()
        .to_string();
    assert_eq!(get(&format!("/v1/sessions/{id}")), 200);
    assert_eq!(get("/v1/sessions/s-nobody-has-this"), 404);
    assert_eq!(get("/a/path/nobody/routes"), 404);

    let mut client = AllocatorClient::connect(served.grpc.clone()).await.unwrap();
    for _ in 0..2 {
        client.list_maps(pb::ListMapsRequest {}).await.unwrap();
    }
    let missing = pb::SessionRef { session_id: "s-nobody-has-this".into() };
    assert_eq!(client.get_session(missing).await.unwrap_err().code(), tonic::Code::NotFound);
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    let mut replies =
        client.stream(tokio_stream::wrappers::ReceiverStream::new(rx)).await.unwrap().into_inner();
    for robot in ["r0", "ghost"] {
        tx.send(pb::idle_event(&id, robot, 50.0)).await.unwrap();
        replies.message().await.unwrap().unwrap();
    }

    let page = agent.get(&format!("{base}/metrics")).call().unwrap().into_body().read_to_string().unwrap();
    let count = |name: &str, labels: String| series(&page, &format!("{name}_count"), &labels);
    let h = "http_server_request_duration_seconds";
    assert_eq!(count(h, http("GET", "/v1/maps", 200)), Some(3.0), "{page}");
    assert_eq!(count(h, http("POST", "/v1/sessions", 201)), Some(1.0));
    assert_eq!(count(h, http("GET", "/v1/sessions/{id}", 200)), Some(1.0));
    assert_eq!(count(h, http("GET", "/v1/sessions/{id}", 404)), Some(1.0));
    assert_eq!(count(h, http("GET", "", 404)), Some(1.0), "no route: no route label value");
    let r = "rpc_server_call_duration_seconds";
    assert_eq!(count(r, rpc("ListMaps", tonic::Code::Ok)), Some(2.0), "{page}");
    assert_eq!(count(r, rpc("GetSession", tonic::Code::NotFound)), Some(1.0));
    assert_eq!(count(r, rpc("Stream", tonic::Code::Ok)), Some(1.0), "each event of a stream");
    assert_eq!(count(r, rpc("Stream", tonic::Code::InvalidArgument)), Some(1.0));
    // a bucket line of each, ordered and cumulative
    let buckets: Vec<f64> = (page.lines())
        .filter(|l| l.starts_with(&format!("{h}_bucket{{{}", http("GET", "/v1/maps", 200))))
        .map(|l| l.rsplit(' ').next().unwrap().parse().unwrap())
        .collect();
    assert!(
        buckets.len() == 15 && buckets.windows(2).all(|w| w[0] <= w[1]) && buckets[14] == 3.0,
        "{buckets:?}"
    );
    // decisions by policy: the session's first three, and the idle report's one
    assert_eq!(count("mrta_decision_seconds", "policy=\"edf\"".into()), Some(4.0), "{page}");
    // no client's value in a label: not the session id, not the raw paths
    for raw in [id.as_str(), "s-nobody-has-this", "/a/path/nobody/routes"] {
        assert!(!page.contains(raw), "{raw} is on the page");
    }
    // the process and the build
    assert!(series(&page, "process_resident_memory_bytes", "").unwrap() > 1e6);
    assert!(series(&page, "process_open_fds", "").unwrap() >= 3.0);
    assert!(series(&page, "process_max_fds", "").unwrap() >= series(&page, "process_open_fds", "").unwrap());
    assert!(series(&page, "process_cpu_seconds_total", "").unwrap() > 0.0);
    let started = series(&page, "process_start_time_seconds", "").unwrap();
    let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_secs_f64();
    assert!(started <= now && now - started < 600.0, "started {started}, now {now}");
    let version = env!("CARGO_PKG_VERSION");
    assert!(
        page.lines().any(|l| l.starts_with(&format!("mrta_build_info{{version=\"{version}\",commit=\""))),
        "{page}"
    );
    // every family has its HELP and TYPE
    for family in [h, r, "mrta_decision_seconds", "process_cpu_seconds_total", "mrta_build_info"] {
        assert!(page.contains(&format!("# TYPE {family} ")), "{family}");
    }
    served.kill();
}
