//! Availability under abuse and overload, against the real server: work ends when its request
//! does, no connection pattern of one peer locks the others out, and shutdown keeps its drain
//! time. The flood comes from 127.0.0.2 (Linux routes all of 127.0.0.0/8 to loopback) and the
//! others from 127.0.0.1.

use std::net::SocketAddr;
use std::time::{Duration, Instant};

use serde_json::{Value, json};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

use crate::helpers::{error_of, instance, spawn, wait_until, with};
use crate::process::Serve;

/// An instance whose rollout takes minutes on these cores: 20 robots, 600 tasks, 8 candidates
/// per decision, each followed to the end of the episode.
fn heavy() -> Value {
    let (body, _) = instance("maze-100-c10", 20, 600, 1);
    with(body, "policy", json!("rollout:guide=edf,k=8"))
}

fn small() -> Value {
    let (body, _) = instance("maze-100-c10", 2, 6, 4);
    with(body, "policy", json!("edf"))
}

#[test]
fn a_solve_past_its_deadline_frees_its_cores_and_the_next_request_is_served() {
    let s = spawn(|c| c.limits.request_timeout_ms = 1500);
    let cores = s.app.exec.idle_cores();
    let r = s.post("/v1/solve", &heavy());
    assert_eq!((r.status, error_of(&r).0), (503, "deadline_exceeded"), "{:?}", r.body);
    let answered = Instant::now();
    // the job stopped at its next check: every core is free (it held one for minutes before)
    wait_until("the cancelled job gives its core back", || s.app.exec.idle_cores() == cores);
    let freed = answered.elapsed();
    assert!(s.metric("mrta_cancelled_job_stop_seconds_count") >= 1.0);
    let stop_ms = s.metric("mrta_cancelled_job_stop_seconds_sum") * 1e3;
    eprintln!("deadline to stopped job: {stop_ms:.1} ms (server side); 503 to every core free: {freed:?}");
    let r = s.post("/v1/sessions", &small());
    assert_eq!(r.status, 201, "{:?}", r.body);
}

#[test]
fn a_creation_past_its_deadline_never_exists_not_even_after_a_restart() {
    let dir = tempfile::tempdir().unwrap();
    let store = format!("sqlite://{}", dir.path().join("mrta.db").display());
    let config = |c: &mut mrta_service::ServiceConfig| {
        c.store = store.clone();
        c.limits.request_timeout_ms = 1000;
    };
    let s = spawn(config);
    let cores = s.app.exec.idle_cores();
    let r = s.post("/v1/sessions", &heavy());
    assert_eq!((r.status, error_of(&r).0), (503, "deadline_exceeded"), "{:?}", r.body);
    wait_until("the cancelled creation stops", || s.app.exec.idle_cores() == cores);
    let listed = s.get("/v1/sessions");
    assert_eq!(listed.body["sessions"], json!([]), "{:?}", listed.body);
    s.shutdown();
    let s = spawn(config);
    assert_eq!(s.get("/v1/sessions").body["sessions"], json!([]), "none in the store either");
}

/// What one peer's idle connections look like: a socket that says nothing, an HTTP/2 preface
/// and nothing after it, an HTTP/1 keep-alive connection after one request.
async fn idle_connections(to: SocketAddr, n: usize) -> Vec<tokio::net::TcpStream> {
    let mut held = Vec::with_capacity(n);
    for i in 0..n {
        let socket = tokio::net::TcpSocket::new_v4().unwrap();
        socket.bind("127.0.0.2:0".parse().unwrap()).unwrap();
        let Ok(Ok(mut c)) = tokio::time::timeout(Duration::from_secs(1), socket.connect(to)).await else {
            continue;
        };
        let said: &[u8] = match i % 3 {
            0 => b"",
            1 => b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n",
            _ => b"GET /healthz HTTP/1.1\r\nhost: x\r\n\r\n",
        };
        if c.write_all(said).await.is_ok() && i % 3 == 2 {
            let mut answer = [0u8; 512];
            let _ = tokio::time::timeout(Duration::from_millis(200), c.read(&mut answer)).await;
        }
        held.push(c);
    }
    held
}

fn percentile(mut ms: Vec<f64>, p: f64) -> f64 {
    ms.sort_by(f64::total_cmp);
    ms[((ms.len() - 1) as f64 * p).round() as usize]
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_peers_idle_connections_lock_no_one_else_out_on_either_port() {
    let s = spawn(|c| {
        // below the flood, so a cap per peer is what keeps room for the others
        c.limits.connections = 512;
        c.limits.header_timeout_ms = 1000;
        c.limits.idle_timeout_ms = 2000;
    });
    let rest: SocketAddr = s.base.trim_start_matches("http://").parse().unwrap();
    let grpc: SocketAddr = s.grpc.trim_start_matches("http://").parse().unwrap();
    let flood = [idle_connections(rest, 1200).await, idle_connections(grpc, 1200).await];
    let (refused_rest, refused_grpc) = s.app.connections.refused();
    assert!(refused_rest > 0 && refused_grpc > 0, "refused {refused_rest}, {refused_grpc}");
    // a client elsewhere: a fresh connection per request, on both ports
    let (mut rest_ms, mut grpc_ms) = (Vec::new(), Vec::new());
    for _ in 0..20 {
        let started = Instant::now();
        let url = format!("{}/v1/policies", s.base);
        let r = tokio::task::spawn_blocking(move || {
            let agent: ureq::Agent =
                ureq::Agent::config_builder().timeout_global(Some(Duration::from_secs(5))).build().into();
            agent.get(&url).call().map(|r| r.status().as_u16())
        })
        .await
        .unwrap();
        assert_eq!(r.unwrap(), 200);
        rest_ms.push(started.elapsed().as_secs_f64() * 1e3);
        let started = Instant::now();
        let channel = (tonic::transport::Endpoint::from_shared(s.grpc.clone()).unwrap())
            .connect_timeout(Duration::from_secs(5))
            .timeout(Duration::from_secs(5))
            .connect()
            .await
            .unwrap();
        let mut health = tonic_health::pb::health_client::HealthClient::new(channel);
        health.check(tonic_health::pb::HealthCheckRequest::default()).await.unwrap();
        grpc_ms.push(started.elapsed().as_secs_f64() * 1e3);
    }
    eprintln!(
        "beside {} idle connections: REST p50 {:.1} ms, p99 {:.1} ms; gRPC p50 {:.1} ms, p99 {:.1} ms",
        flood[0].len() + flood[1].len(),
        percentile(rest_ms.clone(), 0.5),
        percentile(rest_ms, 0.99),
        percentile(grpc_ms.clone(), 0.5),
        percentile(grpc_ms, 0.99),
    );
    // and the idle ones do not stay: no first request in time, or idle after it
    let open = || s.app.connections.open();
    wait_until("the idle connections are closed", || open().0 <= 1 && open().1 == 0);
    drop(flood);
}

/// `mrta serve` as a process, with `toml` as its config file (kept in the folder returned).
fn serve_with(toml: &str) -> (tempfile::TempDir, crate::process::Served) {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("mrta.toml");
    std::fs::write(&config, toml).unwrap();
    let served =
        Serve { env: vec![("MRTA_CONFIG", config.display().to_string())], ..Serve::default() }.start();
    (dir, served)
}

#[test]
fn sigterm_cancels_a_solve_past_the_drain_time_and_exits_within_a_second_of_it() {
    let (_dir, served) = serve_with("shutdown_grace_s = 2\n[limits]\nrequest_timeout_ms = 600000\n");
    let url = format!("{}/v1/solve", served.base);
    let solve = std::thread::spawn(move || {
        crate::helpers::reply(crate::helpers::agent().post(&url).send_json(heavy()))
    });
    let metrics = format!("{}/metrics", served.base);
    wait_until("the solve is in flight", || {
        let mut r = ureq::get(&metrics).call().unwrap();
        let text = r.body_mut().read_to_string().unwrap();
        crate::helpers::metric(&text, "mrta_requests_in_flight") >= 1.0
    });
    let stopped = Instant::now();
    // the drain (2 s), a second for the cancelled job, and room for a busy machine
    let (clean, log) = served.stop(Duration::from_secs(8));
    eprintln!("SIGTERM with a solve in flight: exited after {:?} (drain time 2 s)", stopped.elapsed());
    assert!(clean, "{log}");
    assert!(log.contains("cancelling them"), "{log}");
    let answer = solve.join().unwrap();
    assert_eq!((answer.status, error_of(&answer).0), (503, "deadline_exceeded"), "{:?}", answer.body);
}

#[test]
fn sigterm_closes_idle_connections_at_once_instead_of_waiting_the_drain_time() {
    let (_dir, served) = serve_with("shutdown_grace_s = 30\n");
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    let addr = |base: &str| base.trim_start_matches("http://").parse::<SocketAddr>().unwrap();
    let flood = runtime.block_on(async {
        [idle_connections(addr(&served.base), 30).await, idle_connections(addr(&served.grpc), 30).await]
    });
    let stopped = Instant::now();
    let (clean, log) = served.stop(Duration::from_secs(10));
    eprintln!("SIGTERM with idle connections: exited after {:?} (drain time 30 s)", stopped.elapsed());
    assert!(clean, "{log}");
    assert!(!log.contains("drain time is over"), "nothing was in flight to drain: {log}");
    drop(flood);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_grpc_clients_own_mistakes_are_not_logged_as_server_errors() {
    use mrta_service::proto as pb;
    let served = Serve::default().start();
    let mut client = pb::allocator_client::AllocatorClient::connect(served.grpc.clone()).await.unwrap();
    let request = pb::SolveRequest { map_id: "no-such-map".into(), ..Default::default() };
    for _ in 0..5 {
        let status = client.solve(request.clone()).await.unwrap_err();
        assert!(matches!(status.code(), tonic::Code::NotFound | tonic::Code::InvalidArgument), "{status:?}");
    }
    drop(client);
    let (_, log) = tokio::task::spawn_blocking(move || served.stop(Duration::from_secs(30))).await.unwrap();
    assert!(!log.contains("ERROR"), "{log}");
}

/// Tenant acme's `heavy` solve (after `setup` with its key), and meanwhile a small solve of
/// tenant globex: answered while acme's still runs, not after it.
fn a_small_solve_beside(heavy: Value, setup: impl FnOnce(&crate::helpers::Server, &str)) {
    let dir = tempfile::tempdir().unwrap();
    let keys = dir.path().join("keys.toml");
    let (acme, globex) = (crate::auth::new_key(&keys, "acme"), crate::auth::new_key(&keys, "globex"));
    let s = spawn(|c| {
        c.keys_file = Some(keys.clone());
        c.limits.request_timeout_ms = 8000;
    });
    setup(&s, &acme);
    let post = |key: &str, body: Value| {
        let url = format!("{}/v1/solve", s.base);
        let r = crate::helpers::agent()
            .post(&url)
            .header("authorization", format!("Bearer {key}"))
            .send_json(body);
        crate::helpers::reply(r)
    };
    std::thread::scope(|scope| {
        let heavy = scope.spawn(|| post(&acme, heavy));
        let cores = s.app.exec.idle_cores();
        wait_until("acme's solve holds a core", || s.app.exec.idle_cores() < cores);
        let started = Instant::now();
        let r = post(&globex, small());
        eprintln!("globex's small solve beside acme's heavy one: {:?}", started.elapsed());
        assert_eq!(r.status, 200, "{:?}", r.body);
        assert!(!heavy.is_finished(), "served while the heavy solve still runs, not after it");
        let r = heavy.join().unwrap();
        assert!(r.status == 200 || error_of(&r).0 == "deadline_exceeded", "{:?}", r.body);
    });
}

#[test]
fn a_small_solve_of_one_tenant_is_served_beside_another_tenants_long_rollout() {
    a_small_solve_beside(heavy(), |_, _| {});
}

#[test]
fn a_small_solve_of_one_tenant_is_served_beside_another_tenants_distance_fields() {
    // 1,500 tasks on an open 600x600 map: a field of 360,000 cells for each
    let side = 600;
    let map = format!(
        "type octile\nheight {side}\nwidth {side}\nmap\n{}",
        format!("{}\n", ".".repeat(side)).repeat(side)
    );
    let cell = |i: usize| json!([(i * 7919) % side, (i * 104_729) % side]);
    let robots: Vec<Value> =
        (0..20).map(|i| json!({"id": format!("r{i}"), "cell": cell(i), "capacity": [1.0]})).collect();
    let tasks: Vec<Value> = (0..1500)
        .map(|i| json!({"id": format!("t{i}"), "cell": cell(i + 20), "workload": 1.0, "payload": 0, "deadline": 1e6}))
        .collect();
    let body = json!({"map_id": "floor", "connectivity": 8, "speed": 1.0, "payload_types": 1, "policy": "edf",
        "robots": robots, "tasks": tasks});
    a_small_solve_beside(body, |s, key| {
        let url = format!("{}/v1/maps?id=floor", s.base);
        let r =
            crate::helpers::agent().post(&url).header("authorization", format!("Bearer {key}")).send(&map);
        assert_eq!(crate::helpers::reply(r).status, 201);
    });
}

#[test]
fn bench_flood_measures_every_port_and_kind_of_idle_connection() {
    let s = spawn(|_| {});
    let (http, grpc) = (s.base.trim_start_matches("http://"), s.grpc.trim_start_matches("http://"));
    let args = [
        "bench",
        "flood",
        "--http",
        http,
        "--grpc",
        grpc,
        "--connections",
        "30",
        "--requests",
        "3",
        "--json",
    ];
    let out = crate::helpers::mrta(&args);
    assert!(out.status.success(), "{}", crate::helpers::stderr(&out));
    let rows: Vec<Value> = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(rows.len(), 8, "two ports, a baseline and three kinds each: {rows:?}");
    for row in &rows {
        assert_eq!(row["failed"], 0, "{row}");
        assert!(row["p99_ms"].as_f64().unwrap() > 0.0, "{row}");
    }
    let out = crate::helpers::mrta(&["bench", "flood", "--grpc", "nowhere"]);
    assert!(
        !out.status.success() && crate::helpers::stderr(&out).contains("--grpc"),
        "{}",
        crate::helpers::stderr(&out)
    );
}
