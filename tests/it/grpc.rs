//! The gRPC API against the real server: the same core as REST, one long-lived stream for a
//! live fleet, health checking and reflection.

use mrta_core::fleet::IdleReplay;
use mrta_core::policy::Edf;
use mrta_core::policy::run_episode;
use mrta_core::sim::Schedule;
use mrta_service::proto as pb;
use mrta_service::proto::allocator_client::AllocatorClient;
use serde_json::Value;

use crate::helpers::{instance, spawn};

/// The REST body of an instance as the gRPC request, through the client builder.
fn request(body: &Value, policy: &str) -> pb::SolveRequest {
    let mut spec = body.clone();
    let map_id = spec.as_object_mut().unwrap().remove("map_id").unwrap();
    spec["map"] = map_id;
    pb::solve_request(&serde_json::from_value(spec).unwrap(), Some(policy))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn solve_and_errors_mirror_rest() {
    let s = spawn(|_| {});
    let (body, local) = instance("rooms-100-r8", 4, 30, 21);
    let mut client = AllocatorClient::connect(s.grpc.clone()).await.unwrap();
    let got = client.solve(request(&body, "edf")).await.unwrap().into_inner();
    let want = run_episode(&local, &mut Edf).unwrap();
    assert_eq!(got.success as usize, want.success);
    let visits = |p: &pb::RobotPlan| p.visits.iter().map(|v| v.task.clone()).collect::<Vec<_>>();
    let want_visits: Vec<Vec<String>> =
        want.robots.iter().map(|p| p.visits.iter().map(|v| v.task.clone()).collect()).collect();
    assert_eq!(got.robots.iter().map(visits).collect::<Vec<_>>(), want_visits);

    let mut searched = request(&body, "edf");
    searched.budget_ms = Some(150.0);
    let got = client.solve(searched).await.unwrap().into_inner();
    let search = got.search.expect("a solve with a budget reports its search");
    assert_eq!(
        (search.attempts[0].method.as_str(), search.attempts[0].success),
        ("greedy", want.success as u64)
    );
    assert!(got.success as usize >= want.success && search.budget_ms == 150.0);
    let mut session = request(&body, "edf");
    session.budget_ms = Some(150.0);
    let e = client.create_session(session).await.unwrap_err();
    assert!(e.code() == tonic::Code::InvalidArgument && e.message().contains("budget_ms"), "{}", e.message());

    let mut unknown = request(&body, "edf");
    unknown.map_id = "atlantis".into();
    assert_eq!(client.solve(unknown).await.unwrap_err().code(), tonic::Code::NotFound);
    let mut no_cell = request(&body, "edf");
    no_cell.tasks[2].cell = None;
    let e = client.solve(no_cell).await.unwrap_err();
    assert_eq!(e.code(), tonic::Code::InvalidArgument);
    assert!(e.message().contains("tasks[2].cell"), "{}", e.message());
    let mut blocked = request(&body, "edf");
    blocked.robots[0].cell = Some(pb::Cell { x: 0, y: 0 });
    let e = client.solve(blocked).await.unwrap_err();
    assert!(e.message().contains("robots[0].cell"), "{}", e.message());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_live_fleet_on_one_stream_is_the_offline_episode() {
    let s = spawn(|_| {});
    let (body, local) = instance("warehouse-100-s10", 4, 40, 22);
    let mut client = AllocatorClient::connect(s.grpc.clone()).await.unwrap();
    let created = client.create_session(request(&body, "edf")).await.unwrap().into_inner();
    // the forecast over gRPC is the REST one
    let session = pb::SessionRef { session_id: created.id.clone() };
    let forecast = client.forecast(session).await.unwrap().into_inner();
    let rest = s.get(&format!("/v1/sessions/{}/forecast", created.id)).body;
    let rest_tasks: Vec<&str> =
        rest["tasks"].as_array().unwrap().iter().map(|t| t["task"].as_str().unwrap()).collect();
    assert_eq!(forecast.tasks.iter().map(|t| t.task.as_str()).collect::<Vec<_>>(), rest_tasks);
    assert_eq!(
        (forecast.on_time, forecast.robots.len()),
        (rest["on_time"].as_u64().unwrap(), local.robots.len())
    );
    let missing = client.forecast(pb::SessionRef { session_id: "s-none".into() }).await.unwrap_err();
    assert_eq!(missing.code(), tonic::Code::NotFound);
    let (tx, rx) = tokio::sync::mpsc::channel(8);
    let mut replies =
        client.stream(tokio_stream::wrappers::ReceiverStream::new(rx)).await.unwrap().into_inner();
    let mut queue = IdleReplay::new(local.robots.iter().map(|r| r.id.clone()));
    let push = |q: &mut IdleReplay, a: &pb::Assignment| q.assigned(&a.robot, a.task.as_ref().and(a.finish));
    for a in &created.assignments {
        push(&mut queue, a);
    }
    // one bad event first: it is answered with an error and the stream goes on
    tx.send(pb::idle_event(&created.id, "ghost", 1.0)).await.unwrap();
    let r = replies.message().await.unwrap().unwrap();
    let err = r.error.unwrap();
    assert_eq!((err.code.as_str(), err.field.as_str()), ("invalid_argument", "robot"));
    tx.send(pb::idle_event("s-none", "r0", 1.0)).await.unwrap();
    assert_eq!(replies.message().await.unwrap().unwrap().error.unwrap().code, "not_found");
    let mut events = 0;
    while let Some((robot, time)) = queue.next_idle() {
        tx.send(pb::idle_event(&created.id, &robot, time)).await.unwrap();
        let r = replies.message().await.unwrap().unwrap();
        assert!(r.error.is_none(), "{:?}", r.error);
        for a in &r.assignments {
            push(&mut queue, a);
        }
        events += 1;
    }
    assert!(events >= 36);
    drop(tx);
    assert!(replies.message().await.unwrap().is_none(), "the stream ends when the fleet hangs up");
    // the same session seen over REST
    let view = s.get(&format!("/v1/sessions/{}", created.id));
    let schedule: Schedule = serde_json::from_value(view.body["schedule"].clone()).unwrap();
    schedule.validate(&local).unwrap();
    assert_eq!(schedule.robots, run_episode(&local, &mut Edf).unwrap().robots);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_checking_and_reflection_answer() {
    let s = spawn(|_| {});
    let channel = tonic::transport::Endpoint::from_shared(s.grpc.clone()).unwrap().connect().await.unwrap();
    let mut health = tonic_health::pb::health_client::HealthClient::new(channel.clone());
    let r = health
        .check(tonic_health::pb::HealthCheckRequest { service: "mrta.v1.Allocator".into() })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r.status, tonic_health::pb::health_check_response::ServingStatus::Serving as i32);
    use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
    use tonic_reflection::pb::v1::server_reflection_request::MessageRequest;
    use tonic_reflection::pb::v1::server_reflection_response::MessageResponse;
    let mut reflection = ServerReflectionClient::new(channel.clone());
    let req = tonic_reflection::pb::v1::ServerReflectionRequest {
        host: String::new(),
        message_request: Some(MessageRequest::ListServices(String::new())),
    };
    let mut replies =
        reflection.server_reflection_info(tokio_stream::iter([req])).await.unwrap().into_inner();
    let Some(MessageResponse::ListServicesResponse(list)) =
        replies.message().await.unwrap().unwrap().message_response
    else {
        panic!("no service list")
    };
    let names: Vec<String> = list.service.into_iter().map(|s| s.name).collect();
    for service in ["mrta.v1.Allocator", "grpc.health.v1.Health"] {
        assert!(names.iter().any(|n| n == service), "{service} is listed: {names:?}");
    }
    // v1alpha too: grpcio-reflection's client and older grpcurl speak only it
    use tonic_reflection::pb::v1alpha as alpha;
    let mut reflection = alpha::server_reflection_client::ServerReflectionClient::new(channel);
    let req = alpha::ServerReflectionRequest {
        host: String::new(),
        message_request: Some(alpha::server_reflection_request::MessageRequest::ListServices(String::new())),
    };
    let mut replies =
        reflection.server_reflection_info(tokio_stream::iter([req])).await.unwrap().into_inner();
    let Some(alpha::server_reflection_response::MessageResponse::ListServicesResponse(list)) =
        replies.message().await.unwrap().unwrap().message_response
    else {
        panic!("no v1alpha service list")
    };
    assert!(list.service.iter().any(|s| s.name == "mrta.v1.Allocator"), "{list:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_says_not_serving_while_readyz_says_503() {
    use tonic_health::pb::health_check_response::ServingStatus;
    let empty = tempfile::tempdir().unwrap();
    let dir = empty.path().to_path_buf();
    let s = std::sync::Arc::new(spawn(move |c| c.maps_dir = dir));
    let channel = tonic::transport::Endpoint::from_shared(s.grpc.clone()).unwrap().connect().await.unwrap();
    let mut health = tonic_health::pb::health_client::HealthClient::new(channel);
    // the whole server ("", as probes ask) and the Allocator alike
    let mut status = async || {
        let mut both = Vec::new();
        for service in ["", "mrta.v1.Allocator"] {
            let req = tonic_health::pb::HealthCheckRequest { service: service.into() };
            both.push(health.check(req).await.unwrap().into_inner().status);
        }
        both
    };
    let server = s.clone();
    let readyz = move || server.get("/readyz").status;
    assert_eq!(tokio::task::spawn_blocking(readyz.clone()).await.unwrap(), 503);
    assert_eq!(status().await, [ServingStatus::NotServing as i32; 2]);
    let map = std::fs::read_to_string(crate::helpers::maps_dir().join("maze-100-c10.map")).unwrap();
    let server = s.clone();
    let uploaded = tokio::task::spawn_blocking(move || server.post_text("/v1/maps?id=m", &map).status);
    assert_eq!(uploaded.await.unwrap(), 201);
    assert_eq!(tokio::task::spawn_blocking(readyz).await.unwrap(), 200);
    // health follows readiness as it changes (the reporter is updated asynchronously)
    for _ in 0..1000 {
        if status().await == [ServingStatus::Serving as i32; 2] {
            return;
        }
        tokio::time::sleep(std::time::Duration::from_millis(10)).await;
    }
    panic!("gRPC health never said SERVING once a map was registered");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_fleet_event_travels_on_the_stream() {
    use pb::fleet_event::Event as E;
    let s = spawn(|_| {});
    let (body, local) = instance("maze-100-c10", 2, 12, 23);
    let mut client = AllocatorClient::connect(s.grpc.clone()).await.unwrap();
    let created = client.create_session(request(&body, "edf")).await.unwrap().into_inner();
    let (tx, rx) = tokio::sync::mpsc::channel(8);
    let mut replies =
        client.stream(tokio_stream::wrappers::ReceiverStream::new(rx)).await.unwrap().into_inner();
    let id = created.id.clone();
    let mut send = async |e: E| {
        tx.send(pb::FleetEvent { session_id: id.clone(), event_id: None, event: Some(e) }).await.unwrap();
        replies.message().await.unwrap().unwrap()
    };
    let cell = |c: mrta_core::map::Cell| Some(pb::Cell { x: c.x, y: c.y });
    let task = pb::Task {
        id: "new".into(),
        cell: cell(local.tasks[0].cell),
        workload: 5.0,
        payload: 0,
        deadline: 900.0,
        robots: vec![local.robots[1].id.clone()],
        priority: Some(2.0),
    };
    let r = send(E::TaskAdded(pb::TaskAdded { time: 1.0, task: Some(task) })).await;
    assert!(r.error.is_none(), "{:?}", r.error);
    let pinned = &s.get(&format!("/v1/sessions/{}", created.id)).body["schedule"];
    assert!(pinned["weighted_success_rate"].is_number(), "{pinned}");
    let change = |robots: Vec<String>| {
        E::TaskConstraintsChanged(pb::TaskConstraintsChanged {
            time: 1.0,
            task: "new".into(),
            robots,
            priority: Some(5.0),
        })
    };
    let r = send(change(vec!["ghost".into()])).await;
    let err = r.error.unwrap();
    assert_eq!((err.code.as_str(), err.field.as_str()), ("invalid_argument", "robots[0]"), "{err:?}");
    let r = send(change(vec![])).await;
    assert!(r.error.is_none(), "{:?}", r.error);
    let r = send(E::TaskAdded(pb::TaskAdded { time: 1.0, task: None })).await;
    let err = r.error.unwrap();
    assert_eq!((err.code.as_str(), err.field.as_str()), ("invalid_argument", "task"));
    let r = send(E::TaskCancelled(pb::TaskCancelled { time: 1.0, task: "new".into() })).await;
    assert!(r.error.is_none(), "{:?}", r.error);
    let robot = pb::Robot { id: "r-new".into(), cell: cell(local.tasks[1].cell), capacity: vec![1.0] };
    let r = send(E::RobotJoined(pb::RobotJoined { time: 1.0, robot: Some(robot) })).await;
    assert_eq!(r.assignments.len(), 1, "{r:?}");
    assert_eq!(r.assignments[0].robot, "r-new");
    let r = send(E::CapacityChanged(pb::CapacityChanged {
        time: 2.0,
        robot: "r-new".into(),
        capacity: vec![2.0, 1.0],
    }))
    .await;
    assert_eq!(r.error.unwrap().field, "capacity");
    let r = send(E::RobotLeft(pb::RobotLeft { time: 2.0, robot: "r-new".into() })).await;
    assert!(r.error.is_none(), "{:?}", r.error);
    // blocking the cell a robot is heading to is refused; a far cell is fine
    let heading =
        local.tasks.iter().find(|t| Some(&t.id) == created.assignments[0].task.as_ref()).unwrap().cell;
    let r = send(E::CellsChanged(pb::CellsChanged {
        time: 3.0,
        blocked: vec![cell(heading).unwrap()],
        freed: vec![],
    }))
    .await;
    assert_eq!(r.error.unwrap().code, "failed_precondition");
    let grid = crate::helpers::shipped("maze-100-c10.map");
    let far = (0..grid.len())
        .rev()
        .map(|i| grid.cell(i))
        .find(|&c| {
            grid.is_free(c)
                && !local.tasks.iter().any(|t| t.cell == c)
                && !local.robots.iter().any(|r| r.cell == c)
        })
        .unwrap();
    let before = s.get("/v1/maps/maze-100-c10").body["revision"].clone();
    let r = send(E::CellsChanged(pb::CellsChanged {
        time: 3.0,
        blocked: vec![cell(far).unwrap()],
        freed: vec![],
    }))
    .await;
    assert!(r.error.is_none(), "{:?}", r.error);
    let view = s.get(&format!("/v1/sessions/{}", created.id)).body;
    assert_eq!(view["robots"][2]["status"], "left");
    let after = s.get("/v1/maps/maze-100-c10").body["revision"].clone();
    assert_ne!(after, before);
    assert_eq!(view["map_revision"], after);
}

// the guard only orders this test against the REST one, which runs on another thread
#[allow(clippy::await_holding_lock)]
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn past_the_concurrency_limit_grpc_sheds_calls_and_stream_events() {
    let _one_at_a_time = crate::helpers::SHEDDING.lock().unwrap_or_else(|e| e.into_inner());
    let s = std::sync::Arc::new(spawn(|c| c.limits.concurrency = 1));
    let shed = || s.metric("mrta_shed_total");
    let before = (shed(), s.metric("mrta_requests_total"));
    let (body, _) = instance("maze-100-c10", 2, 10, 24);
    let mut client = AllocatorClient::connect(s.grpc.clone()).await.unwrap();
    let created = client.create_session(request(&body, "edf")).await.unwrap().into_inner();
    let (tx, rx) = tokio::sync::mpsc::channel(8);
    let mut replies =
        client.stream(tokio_stream::wrappers::ReceiverStream::new(rx)).await.unwrap().into_inner();
    // a slow REST solve (about a second) holds the one slot both protocols share
    let (slow, _) = instance("maze-100-c10", 60, 400, 7);
    let slow = crate::helpers::with(slow, "policy", serde_json::json!("bigmrta"));
    let server = s.clone();
    let first = std::thread::spawn(move || server.post("/v1/solve", &slow).status);
    let waiting = s.clone();
    tokio::task::spawn_blocking(move || waiting.wait_for_request_in_flight()).await.unwrap();
    let e = client.solve(request(&body, "edf")).await.unwrap_err();
    assert_eq!(e.code(), tonic::Code::ResourceExhausted, "{e:?}");
    assert_eq!(e.metadata().get("retry-after").map(|v| v.to_str().unwrap()), Some("1"), "as REST's header");
    let robot = created.assignments[0].robot.clone();
    tx.send(pb::idle_event(&created.id, &robot, 500.0)).await.unwrap();
    let r = replies.message().await.unwrap().unwrap();
    let e = r.error.unwrap();
    assert_eq!(
        (e.code.as_str(), e.retry_after_s),
        ("resource_exhausted", Some(1)),
        "a shed event says when to retry"
    );
    assert_eq!(tokio::task::spawn_blocking(move || first.join().unwrap()).await.unwrap(), 200);
    // the stream goes on once the slot is free
    tx.send(pb::idle_event(&created.id, &robot, 500.0)).await.unwrap();
    let r = replies.message().await.unwrap().unwrap();
    assert!(r.error.is_none(), "{:?}", r.error);
    assert_eq!(shed() - before.0, 2.0);
    // gRPC calls and streamed events are counted as REST requests are: the shed call, two
    // events, and the REST solve and the metrics reads in between
    assert!(s.metric("mrta_requests_total") - before.1 >= 3.0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigterm_ends_open_streams_and_the_process_exits_within_the_grace_period() {
    use std::time::{Duration, Instant};
    let serve =
        crate::process::Serve { env: vec![("MRTA_SHUTDOWN_GRACE_S", "20".into())], ..Default::default() };
    let s = tokio::task::spawn_blocking(move || serve.start()).await.unwrap();
    let mut client = pb::allocator_client::AllocatorClient::connect(s.grpc.clone()).await.unwrap();
    let (body, _) = crate::helpers::instance("maze-100-c10", 2, 6, 11);
    let created =
        client.create_session(crate::replicas::grpc_request(&body, "edf")).await.unwrap().into_inner();
    // a stream the client keeps open: one event answered, then silence
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    let idle = pb::FleetEvent {
        session_id: created.id.clone(),
        event_id: Some("e1".into()),
        event: Some(pb::fleet_event::Event::Idle(pb::Idle {
            robot: created.assignments[0].robot.clone(),
            time: 1.0e6,
            ..Default::default()
        })),
    };
    tx.send(idle).await.unwrap();
    let mut replies =
        client.stream(tokio_stream::wrappers::ReceiverStream::new(rx)).await.unwrap().into_inner();
    assert!(replies.message().await.unwrap().unwrap().error.is_none());
    let stopping = Instant::now();
    let stopped = tokio::task::spawn_blocking(move || s.stop(Duration::from_secs(15)));
    let end =
        tokio::time::timeout(Duration::from_secs(10), replies.message()).await.expect("the stream ends");
    let status = end.expect_err("the stream ends with a status");
    assert_eq!(status.code(), tonic::Code::Unavailable, "{status}");
    assert!(status.message().contains("shutting down"), "{status}");
    let (clean, log) = stopped.await.unwrap();
    assert!(clean, "a clean exit: {log}");
    assert!(
        stopping.elapsed() < Duration::from_secs(10),
        "well within the grace period: {:?}",
        stopping.elapsed()
    );
    drop(tx);
}
