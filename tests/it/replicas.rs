//! Any replica serves any session: several `mrta serve` processes on one PostgreSQL database.
//! A server URL comes from MRTA_TEST_POSTGRES (`.ci/postgres` starts a throw-away one; CI sets
//! it), and each test makes a database of its own there. Without it the tests skip, saying so.

use std::sync::{Arc, Barrier};

use serde_json::{Value, json};

use mrta_core::fleet::IdleReplay;
use mrta_core::sim::Schedule;
use mrta_service::proto as pb;

use crate::helpers::{Reply, agent, error_of, instance, reply, skipped, with};
use crate::process::{Serve, Served};
use crate::store::{Driver, offline};

/// A fresh database on the test server, as a store URL.
fn database() -> Option<String> {
    let Ok(server) = std::env::var("MRTA_TEST_POSTGRES") else {
        skipped("replicas: MRTA_TEST_POSTGRES is unset (`.ci/postgres` starts a server and prints its URL)");
        return None;
    };
    use rand::Rng;
    let name = format!("mrta_test_{:016x}", rand::rng().random::<u64>());
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    runtime.block_on(async {
        use sqlx::Connection;
        let mut admin =
            sqlx::postgres::PgConnection::connect(&server).await.expect("MRTA_TEST_POSTGRES answers");
        let create = format!("CREATE DATABASE {name}");
        sqlx::query(sqlx::AssertSqlSafe(create)).execute(&mut admin).await.unwrap();
    });
    let (base, _) = server.rsplit_once('/').expect("a URL ending in /DATABASE");
    Some(format!("{base}/{name}"))
}

fn replicas(store: &str, n: usize) -> Vec<Served> {
    let models = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
    let serve = Serve { models: Some(&models), store: store.to_string(), ..Default::default() };
    (0..n).map(|_| serve.start()).collect()
}

fn post(base: &str, path: &str, body: &Value) -> Reply {
    reply(agent().post(&format!("{base}{path}")).send_json(body))
}

fn schedule(base: &str, id: &str) -> Schedule {
    let view = reply(agent().get(&format!("{base}/v1/sessions/{id}")).call());
    assert_eq!(view.status, 200, "{:?}", view.body);
    serde_json::from_value(view.body["schedule"].clone()).unwrap()
}

#[test]
fn events_alternating_between_two_replicas_are_one_episode() {
    let Some(store) = database() else { return };
    let servers = replicas(&store, 2);
    let (a, b) = (&servers[0].base, &servers[1].base);
    let text = std::fs::read_to_string(crate::helpers::maps_dir().join("rooms-100-r8.map")).unwrap();
    let uploaded = reply(agent().post(&format!("{a}/v1/maps?id=hall")).send(&text));
    assert_eq!(uploaded.status, 201, "{:?}", uploaded.body);
    // the id is taken for the whole deployment: B refuses other content and serves A's map
    let other = std::fs::read_to_string(crate::helpers::maps_dir().join("maze-100-c10.map")).unwrap();
    let clash = reply(agent().post(&format!("{b}/v1/maps?id=hall")).send(&other));
    assert_eq!((clash.status, error_of(&clash).0), (409, "already_exists"), "{:?}", clash.body);
    let on_b = reply(agent().get(&format!("{b}/v1/maps/hall")).call());
    assert_eq!(on_b.body["revision"], uploaded.body["revision"], "B serves A's map");
    let (body, local) = instance("rooms-100-r8", 4, 30, 81);
    for policy in ["edf", "e2an-basic"] {
        // created on A, on a map uploaded to A: B finds both in the store
        let created = post(
            a,
            "/v1/sessions",
            &with(with(body.clone(), "map_id", json!("hall")), "policy", json!(policy)),
        );
        assert_eq!(created.status, 201, "{:?}", created.body);
        let mut d = Driver::new(created.body["id"].as_str().unwrap(), &created.body["assignments"], &local);
        let mut at = 0;
        while let Some(e) = d.next() {
            let r = post(&servers[at % 2].base, &format!("/v1/sessions/{}/events", d.id), &e);
            d.answered(e, &r);
            at += 1;
        }
        let want = offline(&local, policy).robots;
        assert_eq!(schedule(a, &d.id).robots, want, "{policy} on A");
        assert_eq!(schedule(b, &d.id).robots, want, "{policy} on B");
    }
}

#[test]
fn one_idle_event_at_two_replicas_at_once_gives_one_assignment() {
    let Some(store) = database() else { return };
    let servers = replicas(&store, 2);
    let bases: Vec<String> = servers.iter().map(|s| s.base.clone()).collect();
    let (body, local) = instance("maze-100-c10", 5, 60, 82);
    for with_ids in [false, true] {
        let created = post(&bases[0], "/v1/sessions", &with(body.clone(), "policy", json!("edf")));
        let id = created.body["id"].as_str().unwrap().to_string();
        // both replicas hold the session before the race
        bases.iter().for_each(|b| {
            assert_eq!(reply(agent().get(&format!("{b}/v1/sessions/{id}")).call()).status, 200)
        });
        let mut d = Driver::new(&id, &created.body["assignments"], &local);
        let mut handed = Vec::new();
        for _ in 0..12 {
            let Some(mut e) = d.next() else { break };
            if !with_ids {
                e.as_object_mut().unwrap().remove("event_id");
            }
            let barrier = Arc::new(Barrier::new(2));
            let racers: Vec<_> = (bases.iter().cloned())
                .map(|base| {
                    let (barrier, e, path) =
                        (barrier.clone(), e.clone(), format!("/v1/sessions/{id}/events"));
                    std::thread::spawn(move || {
                        barrier.wait();
                        post(&base, &path, &e)
                    })
                })
                .collect();
            let replies: Vec<Reply> = racers.into_iter().map(|t| t.join().unwrap()).collect();
            let won: Vec<&Reply> = replies.iter().filter(|r| r.status == 200).collect();
            if with_ids {
                assert_eq!(
                    won.len(),
                    2,
                    "a retried id is answered from the log: {:?}",
                    replies.iter().map(|r| &r.body).collect::<Vec<_>>()
                );
                assert_eq!(won[0].body, won[1].body, "the same reply");
            } else {
                assert_eq!(won.len(), 1, "{:?}", replies.iter().map(|r| &r.body).collect::<Vec<_>>());
                let lost = replies.iter().find(|r| r.status != 200).unwrap();
                assert_eq!(error_of(lost).0, "stale_event", "{:?}", lost.body);
            }
            for a in won[0].body["assignments"].as_array().unwrap() {
                handed.extend(a["task"].as_str().map(str::to_string));
            }
            d.answered(e, won[0]);
        }
        let mut unique = handed.clone();
        unique.sort();
        unique.dedup();
        assert_eq!(unique.len(), handed.len(), "no task handed out twice: {handed:?}");
        let visits: usize = schedule(&bases[1], &id).robots.iter().map(|r| r.visits.len()).sum();
        assert_eq!(visits, handed.len() + local.robots.len(), "every handed task once, nothing more");
    }
}

/// The REST instance body as a gRPC request.
pub fn grpc_request(body: &Value, policy: &str) -> pb::SolveRequest {
    let mut spec = body.clone();
    spec["map"] = spec.as_object_mut().unwrap().remove("map_id").unwrap();
    pb::solve_request(&serde_json::from_value(spec).unwrap(), Some(policy))
}

/// An open event stream to one replica.
struct Stream {
    tx: tokio::sync::mpsc::Sender<pb::FleetEvent>,
    replies: tonic::Streaming<pb::EventReply>,
}

/// Sends `event` and waits for its answer; none when the stream broke first.
async fn ask(on: &mut Stream, event: pb::FleetEvent) -> Option<pb::EventReply> {
    on.tx.send(event).await.ok()?;
    on.replies.message().await.ok().flatten()
}

async fn stream(url: &str) -> Stream {
    let mut client = pb::allocator_client::AllocatorClient::connect(url.to_string()).await.unwrap();
    let (tx, rx) = tokio::sync::mpsc::channel(8);
    let replies = client.stream(tokio_stream::wrappers::ReceiverStream::new(rx)).await.unwrap().into_inner();
    Stream { tx, replies }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_writes_keep_their_own_outcomes_on_postgres() {
    let Some(url) = tokio::task::spawn_blocking(database).await.unwrap() else { return };
    crate::store::concurrent_writes_keep_their_own_outcomes(&url).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_grpc_stream_goes_on_at_another_replica_after_kill_9() {
    let Some(store) = tokio::task::spawn_blocking(database).await.unwrap() else { return };
    let mut servers = tokio::task::spawn_blocking(move || replicas(&store, 2)).await.unwrap();
    let b = servers.pop().unwrap();
    let a = servers.pop().unwrap();
    let (body, local) = instance("warehouse-100-s10", 4, 40, 83);
    let mut client = pb::allocator_client::AllocatorClient::connect(a.grpc.clone()).await.unwrap();
    let created = client.create_session(grpc_request(&body, "e2an-basic")).await.unwrap().into_inner();
    let mut queue = IdleReplay::new(local.robots.iter().map(|r| r.id.clone()));
    let told = |q: &mut IdleReplay, assignments: &[pb::Assignment]| {
        for a in assignments.iter().filter(|a| a.task.is_some()) {
            q.assigned(&a.robot, a.finish);
        }
    };
    told(&mut queue, &created.assignments);
    let mut on = stream(&a.grpc).await;
    let (mut sent, mut a_alive, mut failed_over) = (0, Some(a), false);
    while let Some((robot, time)) = queue.next_idle() {
        let event = pb::FleetEvent {
            event_id: Some(format!("{robot}@{time}")),
            ..pb::idle_event(&created.id, &robot, time)
        };
        let answer = if sent == 12 {
            // half-way, A dies with this event in flight: it may or may not have been applied
            on.tx.send(event.clone()).await.unwrap();
            let a = a_alive.take().unwrap();
            tokio::task::spawn_blocking(move || a.kill()).await.unwrap();
            on.replies.message().await.ok().flatten()
        } else {
            ask(&mut on, event.clone()).await
        };
        let answer = match answer {
            Some(answer) => answer,
            // the stream broke: re-send what was not acknowledged, with its id, to B
            None => {
                assert!(a_alive.is_none() && !failed_over, "only A's death breaks the stream");
                failed_over = true;
                on = stream(&b.grpc).await;
                ask(&mut on, event).await.expect("B answers")
            }
        };
        assert!(answer.error.is_none(), "{:?}", answer.error);
        told(&mut queue, &answer.assignments);
        sent += 1;
    }
    assert!(failed_over, "the stream went on at B");
    let id = created.id.clone();
    let base = b.base.clone();
    let got = tokio::task::spawn_blocking(move || schedule(&base, &id)).await.unwrap();
    assert_eq!(got.robots, offline(&local, "e2an-basic").robots, "the offline episode");
    tokio::task::spawn_blocking(move || drop(b)).await.unwrap();
}

#[test]
fn a_viewer_on_one_replica_hears_of_events_another_accepted() {
    let Some(store) = database() else { return };
    let servers = replicas(&store, 2);
    let (a, b) = (&servers[0].base, &servers[1].base);
    let (body, _) = instance("maze-100-c10", 3, 20, 83);
    let created = post(a, "/v1/sessions", &with(body, "policy", json!("edf")));
    assert_eq!(created.status, 201, "{:?}", created.body);
    let id = created.body["id"].as_str().unwrap();
    let watch = crate::watch::Watch::open(a, id, &[]);
    assert_eq!(watch.next().event, "hello");
    let first =
        created.body["assignments"].as_array().unwrap().iter().find(|a| a["task"].is_string()).unwrap();
    let idle = json!({"type": "idle", "robot": first["robot"], "time": first["finish"]});
    let on_b = post(b, &format!("/v1/sessions/{id}/events"), &idle);
    assert_eq!(on_b.status, 200, "{:?}", on_b.body);
    // A learns of it at its next check (every 5 s) and says so
    let resync = watch.next();
    assert_eq!(resync.event, "resync", "{resync:?}");
    assert!(resync.data["reason"].as_str().unwrap().contains("another replica"), "{resync:?}");
    // an event on A itself is a change, numbered after B's
    let a_view = reply(agent().get(&format!("{a}/v1/sessions/{id}")).call());
    assert_eq!(a_view.body["seq"], 1, "A reads B's event from the store");
    let next = on_b.body["assignments"][0].clone();
    let idle = json!({"type": "idle", "robot": next["robot"], "time": next["finish"]});
    assert_eq!(post(a, &format!("/v1/sessions/{id}/events"), &idle).status, 200);
    let change = watch.next();
    assert_eq!((change.event.as_str(), &change.data["seq"]), ("change", &json!(2)), "{change:?}");
}

#[test]
fn replicas_agree_on_a_tenants_map_through_copy_on_write_reset_and_deletion() {
    let Some(store) = database() else { return };
    let servers = replicas(&store, 2);
    let (r1, r2) = (&servers[0].base, &servers[1].base);
    let get = |base: &str, path: &str| reply(agent().get(&format!("{base}{path}")).call());
    let delete = |base: &str, path: &str| reply(agent().delete(&format!("{base}{path}")).call());
    // a task walled in on r1: its eight neighbours blocked in the tenant's copy of the map
    let grid = crate::helpers::shipped("rooms-100-r8.map");
    let around = |c: mrta_core::map::Cell| {
        let (x, y) = (c.x as i64, c.y as i64);
        let cells: Vec<[i64; 2]> = (-1..=1)
            .flat_map(|dx| (-1..=1).map(move |dy| [x + dx, y + dy]))
            .filter(|&[a, b]| [a, b] != [x, y])
            .collect();
        cells
    };
    let free =
        |[a, b]: [i64; 2]| a >= 0 && b >= 0 && grid.is_free(mrta_core::map::Cell::new(a as u32, b as u32));
    let walled = grid.free_cells().find(|&c| c.x > 50 && around(c).into_iter().all(free)).unwrap();
    let start = grid.free_cells().next().unwrap();
    let body = |policy: &str| {
        json!({"map_id": "rooms-100-r8", "connectivity": 8, "speed": 1.0, "payload_types": 1, "policy": policy,
            "robots": [{"id": "r0", "cell": [start.x, start.y], "capacity": [1.0]}],
            "tasks": [{"id": "walled", "cell": [walled.x, walled.y], "workload": 1.0, "payload": 0, "deadline": 1e6}]})
    };
    let bundled = get(r2, "/v1/maps/rooms-100-r8").body["revision"].clone();
    let created = post(r1, "/v1/sessions", &body("edf"));
    assert_eq!(created.status, 201, "{:?}", created.body);
    let id = created.body["id"].as_str().unwrap();
    let wall = json!({"type": "cells_changed", "time": 0.5, "blocked": around(walled)});
    let r = post(r1, &format!("/v1/sessions/{id}/events"), &wall);
    assert_eq!(r.status, 200, "{:?}", r.body);
    let copy = get(r1, "/v1/maps/rooms-100-r8").body["revision"].clone();
    assert_ne!(copy, bundled);
    // r2 serves the copy: the same revision, and the walled task is out of reach there too
    assert_eq!(get(r2, "/v1/maps/rooms-100-r8").body["revision"], copy);
    let visits = |base: &str| {
        let r = post(base, "/v1/solve", &body("edf"));
        assert_eq!(r.status, 200, "{:?}", r.body);
        r.body["robots"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| p["visits"].as_array().unwrap().len())
            .sum::<usize>()
    };
    assert_eq!((visits(r1), visits(r2)), (0, 0), "the walled task is unreachable on both replicas");
    // reset on r2 once the session on it ended (on r1): the bundled map again, on r1 too
    assert_eq!(delete(r2, "/v1/maps/rooms-100-r8").status, 409, "a session runs on it");
    assert_eq!(delete(r1, &format!("/v1/sessions/{id}")).status, 204);
    assert_eq!(delete(r2, "/v1/maps/rooms-100-r8").status, 204);
    assert_eq!(get(r1, "/v1/maps/rooms-100-r8").body["revision"], bundled);
    assert_eq!((visits(r1), visits(r2)), (1, 1), "reachable again on both");
    // an upload deleted on one replica is gone on the other
    let text = std::fs::read_to_string(crate::helpers::maps_dir().join("maze-100-c10.map")).unwrap();
    assert_eq!(reply(agent().post(&format!("{r1}/v1/maps?id=hall")).send(&text)).status, 201);
    assert_eq!(get(r2, "/v1/maps/hall").status, 200);
    assert_eq!(delete(r2, "/v1/maps/hall").status, 204);
    let r = get(r1, "/v1/maps/hall");
    assert_eq!((r.status, error_of(&r).0), (404, "not_found"), "{:?}", r.body);
}
