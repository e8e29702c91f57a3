//! Quotas and the memory budget (issue 16, part 3): one tenant cannot take what the others
//! need, and no request takes more memory than the server was given.

use std::time::{Duration, Instant};

use mrta_service::proto::allocator_client::AllocatorClient;
use serde_json::{Value, json};

use crate::helpers::{error_of, instance, spawn, wait_until, with};
use crate::process::Serve;

/// An open `side` x `side` map in MovingAI form.
fn open_map(side: usize) -> String {
    format!(
        "type octile\nheight {side}\nwidth {side}\nmap\n{}",
        format!("{}\n", ".".repeat(side)).repeat(side)
    )
}

/// `robots` robots and `tasks` tasks spread over an open `side` x `side` map `map_id`
/// (seeded: the same every run).
fn spread(map_id: &str, side: u32, robots: usize, tasks: usize) -> Value {
    let cell = |i: usize, salt: u64| {
        let h = (i as u64 + 1).wrapping_mul(0x9e37_79b9_7f4a_7c15 ^ salt);
        json!([(h >> 7) % side as u64, (h >> 29) % side as u64])
    };
    json!({
        "map_id": map_id, "connectivity": 4, "speed": 1.0, "payload_types": 1, "policy": "edf",
        "robots": (0..robots).map(|i| json!({"id": format!("r{i}"), "cell": cell(i, 1), "capacity": [1.0]})).collect::<Vec<_>>(),
        "tasks": (0..tasks).map(|i| json!({"id": format!("t{i}"), "cell": cell(i, 2), "workload": 1.0, "payload": 0, "deadline": 1e6})).collect::<Vec<_>>(),
    })
}

fn rss_mib(pid: u32) -> f64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    let line = status.lines().find(|l| l.starts_with("VmRSS:")).unwrap();
    line.split_whitespace().nth(1).unwrap().parse::<f64>().unwrap() / 1024.0
}

#[test]
fn the_largest_request_on_the_largest_map_stays_within_the_budget_and_stops_at_its_deadline() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("mrta.toml");
    // 32 + 128 + 200 MiB: what the server's data may take beyond its base
    std::fs::write(
        &config,
        "cache_mb = 32\n[memory]\nrequest_mb = 100\nin_flight_mb = 128\nsessions_mb = 200\n\
         [limits]\nrequest_timeout_ms = 3000\n",
    )
    .unwrap();
    let served =
        Serve { env: vec![("MRTA_CONFIG", config.display().to_string())], ..Default::default() }.start();
    let agent = crate::helpers::agent();
    let upload = agent.post(&format!("{}/v1/maps?id=open1024", served.base)).content_type("text/plain");
    assert_eq!(crate::helpers::reply(upload.send(open_map(1024))).status, 201);
    let pid = served.pid();
    let base = rss_mib(pid);
    let peak = std::sync::Arc::new(std::sync::Mutex::new(base));
    let done = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let sampler = {
        let (peak, done) = (peak.clone(), done.clone());
        std::thread::spawn(move || {
            while !done.load(std::sync::atomic::Ordering::Relaxed) {
                let now = rss_mib(pid);
                let mut p = peak.lock().unwrap();
                *p = p.max(now);
                drop(p);
                std::thread::sleep(Duration::from_millis(20));
            }
        })
    };
    // 2,000 distance fields of 8 MiB each: about a minute of work, past the 3 s deadline
    let started = Instant::now();
    let body = spread("open1024", 1024, 1, 2000);
    let r = crate::helpers::reply(
        agent
            .post(&format!("{}/v1/sessions", served.base))
            .content_type("application/json")
            .send(body.to_string()),
    );
    assert!(matches!(r.status, 201 | 413 | 503), "{} {:?}", r.status, r.body);
    if r.status == 503 {
        assert_eq!(error_of(&r).0, "deadline_exceeded", "{:?}", r.body);
    }
    // the job stopped with its request: the next bulk request does not wait a minute for it
    let (small, _) = instance("maze-100-c10", 2, 6, 3);
    let after = crate::helpers::reply(
        agent
            .post(&format!("{}/v1/solve", served.base))
            .content_type("application/json")
            .send(small.to_string()),
    );
    assert_eq!(after.status, 200, "{:?}", after.body);
    assert!(
        started.elapsed() < Duration::from_secs(20),
        "the cancelled job held its core for {:?}",
        started.elapsed()
    );
    done.store(true, std::sync::atomic::Ordering::Relaxed);
    sampler.join().unwrap();
    let grew = *peak.lock().unwrap() - base;
    let budget = 32.0 + 128.0 + 200.0;
    assert!(
        grew <= budget * 1.1,
        "RSS grew by {grew:.0} MiB, past the budget of {budget} MiB by more than 10%"
    );
}

#[test]
fn past_the_per_request_budget_is_413_at_once_and_past_the_shared_one_503() {
    let s = spawn(|c| {
        c.memory.request_mb = Some(40);
        c.memory.in_flight_mb = Some(60);
        c.limits.request_timeout_ms = 4000;
    });
    let upload = s.agent.post(&format!("{}/v1/maps?id=open512", s.base)).content_type("text/plain");
    assert_eq!(crate::helpers::reply(upload.send(open_map(512))).status, 201);
    // 200 x 2,000: its matrices alone are 35 MB
    let started = Instant::now();
    let r = s.post("/v1/solve", &spread("open512", 512, 200, 2000));
    assert_eq!(r.status, 413, "{:?}", r.body);
    let message = r.body["error"]["message"].as_str().unwrap();
    assert!(message.contains("MiB") && message.contains("memory.request_mb"), "{message}");
    assert!(started.elapsed() < Duration::from_secs(2), "refused after {:?}", started.elapsed());

    // one request holding most of the budget of work in flight: the next one waits its turn
    let big = spread("open512", 512, 1, 2000);
    let (base, agent) = (s.base.clone(), s.agent.clone());
    let first = std::thread::spawn(move || {
        let post = agent.post(&format!("{base}/v1/sessions")).content_type("application/json");
        crate::helpers::reply(post.send(big.to_string())).status
    });
    wait_until("the first holds its memory", || s.metric("mrta_memory_in_flight_bytes") > 0.0);
    let r = s.post("/v1/sessions", &spread("open512", 512, 1, 2000));
    assert_eq!(r.status, 503, "{:?}", r.body);
    assert!(r.retry_after.is_some());
    assert!(r.body["error"]["message"].as_str().unwrap().contains("memory.in_flight_mb"), "{:?}", r.body);
    assert!(matches!(first.join().unwrap(), 201 | 503));
    wait_until("the budget is free again", || {
        s.post("/v1/solve", &spread("open512", 512, 1, 10)).status == 200
    });
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn past_a_quota_is_429_with_retry_after_naming_it_on_both_transports() {
    let s = spawn(|c| {
        c.quotas.sessions = 2;
        c.quotas.maps = 1;
        c.quotas.events_per_s = 0.2;
        c.quotas.events_burst = 3.0;
    });
    let s = std::sync::Arc::new(s);
    let blocking = |f: Box<dyn FnOnce(&crate::helpers::Server) -> crate::helpers::Reply + Send>| {
        let s = s.clone();
        tokio::task::spawn_blocking(move || f(&s))
    };
    let (body, _) = instance("maze-100-c10", 2, 6, 5);
    let b = body.clone();
    let first =
        blocking(Box::new(move |s| s.post("/v1/sessions", &with(b, "policy", json!("edf"))))).await.unwrap();
    assert_eq!(first.status, 201, "{:?}", first.body);
    let b = body.clone();
    assert_eq!(blocking(Box::new(move |s| s.post("/v1/sessions", &b))).await.unwrap().status, 201);
    let b = body.clone();
    let third = blocking(Box::new(move |s| s.post("/v1/sessions", &b))).await.unwrap();
    assert_eq!(third.status, 429, "{:?}", third.body);
    assert_eq!(error_of(&third).0, "quota_exceeded");
    assert!(
        third.body["error"]["message"].as_str().unwrap().contains("quotas.sessions 2"),
        "{:?}",
        third.body
    );
    assert!(third.retry_after.is_some());

    // gRPC: RESOURCE_EXHAUSTED with retry-after metadata
    let mut client = AllocatorClient::connect(s.grpc.clone()).await.unwrap();
    let mut spec = body.clone();
    spec["map"] = spec.as_object_mut().unwrap().remove("map_id").unwrap();
    let request = mrta_service::proto::solve_request(&serde_json::from_value(spec).unwrap(), Some("edf"));
    let e = client.create_session(request).await.unwrap_err();
    assert_eq!(e.code(), tonic::Code::ResourceExhausted, "{}", e.message());
    assert!(e.message().contains("quotas.sessions"), "{}", e.message());
    assert!(e.metadata().get("retry-after").is_some());

    // maps: one upload, then 429
    let map = open_map(8);
    let m = map.clone();
    assert_eq!(blocking(Box::new(move |s| s.post_text("/v1/maps?id=small", &m))).await.unwrap().status, 201);
    let m = open_map(9);
    let r = blocking(Box::new(move |s| s.post_text("/v1/maps?id=other", &m))).await.unwrap();
    assert_eq!(r.status, 429, "{:?}", r.body);
    assert!(r.body["error"]["message"].as_str().unwrap().contains("quotas.maps 1"), "{:?}", r.body);

    // events: a burst of 3, then 429 and the session unchanged
    let id = first.body["id"].as_str().unwrap().to_string();
    let robot = first.body["assignments"][0]["robot"].as_str().unwrap().to_string();
    let r = blocking(Box::new(move |s| {
        let path = format!("/v1/sessions/{id}/events");
        let idle = json!({"type": "idle", "robot": robot, "time": 1.0e6});
        let answers: Vec<u16> = (0..3).map(|_| s.post(&path, &idle).status).collect();
        assert!(answers.iter().all(|&a| a != 429), "{answers:?}");
        let before = s.get(&format!("/v1/sessions/{id}")).body;
        let r = s.post(&path, &idle);
        assert_eq!(s.get(&format!("/v1/sessions/{id}")).body, before, "a refused event changes nothing");
        r
    }))
    .await
    .unwrap();
    assert_eq!(r.status, 429, "{:?}", r.body);
    assert!(r.body["error"]["message"].as_str().unwrap().contains("quotas.events_per_s"), "{:?}", r.body);
    assert!(r.retry_after.is_some());
}

#[test]
fn maps_past_the_maps_memory_budget_are_503_and_a_maps_folder_past_it_is_refused() {
    // a 1024 x 1024 map keeps 3 MiB; the bundled ones about 150 KiB together
    let s = spawn(|c| c.memory.maps_mb = Some(4));
    let held = s.metric("mrta_memory_maps_bytes");
    assert!(held > 0.0 && held < f64::from(1 << 20), "the bundled maps: {held} bytes");
    assert_eq!(s.post_text("/v1/maps?id=big", &open_map(1024)).status, 201);
    assert_eq!(s.metric("mrta_memory_maps_bytes"), held + f64::from(3 << 20));
    let r = s.post_text("/v1/maps?id=bigger", &open_map(1024));
    assert_eq!(r.status, 503, "{:?}", r.body);
    assert!(r.retry_after.is_some());
    let message = r.body["error"]["message"].as_str().unwrap();
    assert!(message.contains("memory.maps_mb") && message.contains("of 4 MiB"), "{message}");
    // a small map still fits
    assert_eq!(s.post_text("/v1/maps?id=small", &open_map(64)).status, 201);

    let dir = tempfile::tempdir().unwrap();
    for name in ["a", "b"] {
        std::fs::write(dir.path().join(format!("{name}.map")), open_map(1024)).unwrap();
    }
    let config = mrta_service::ServiceConfig {
        maps_dir: dir.path().to_path_buf(),
        store: "memory".into(),
        memory: mrta_service::MemoryConfig { maps_mb: Some(5), ..Default::default() },
        ..Default::default()
    };
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    let e = rt.block_on(mrta_service::App::open(config)).err().expect("refused");
    assert!(e.contains("6 MiB, more than memory.maps_mb 5"), "{e}");
}
