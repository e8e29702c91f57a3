//! Events are safe to retry: a repeat with its event id gets the recorded reply and changes
//! nothing, a repeat without one is a stale report, and a whole episode delivered with
//! duplicates and late repeats is still the offline episode. Against the real server.

use rand::{Rng, SeedableRng};
use serde_json::{Value, json};

use mrta_core::policy::{Edf, run_episode};
use mrta_core::sim::Schedule;

use crate::helpers::{Reply, Server, error_of, idle_queue, instance, owe_idle, spawn, with};

fn create(s: &Server, body: &Value) -> (String, Value) {
    let created = s.post("/v1/sessions", &with(body.clone(), "policy", json!("edf")));
    assert_eq!(created.status, 201, "{:?}", created.body);
    (created.body["id"].as_str().unwrap().to_string(), created.body["assignments"].clone())
}

fn post_event(s: &Server, id: &str, e: &Value) -> Reply {
    s.post(&format!("/v1/sessions/{id}/events"), e)
}

fn schedule(s: &Server, id: &str) -> Schedule {
    serde_json::from_value(s.get(&format!("/v1/sessions/{id}")).body["schedule"].clone()).unwrap()
}

/// No robot's visits overlap in time: each starts after the one before it finished.
fn assert_no_overlap(schedule: &Schedule) {
    for robot in &schedule.robots {
        for pair in robot.visits.windows(2) {
            assert!(pair[1].arrive >= pair[0].finish, "{}: {:?} overlaps {:?}", robot.id, pair[1], pair[0]);
        }
    }
}

#[test]
fn a_retried_event_gets_its_recorded_reply_and_changes_nothing() {
    let s = spawn(|_| {});
    let (body, _) = instance("maze-100-c10", 3, 15, 61);
    let (id, first) = create(&s, &body);
    let a = &first[0];
    let (robot, finish) = (a["robot"].as_str().unwrap(), a["finish"].as_f64().unwrap());
    let idle = json!({"type": "idle", "robot": robot, "time": finish, "event_id": "e-1"});
    let reply = post_event(&s, &id, &idle);
    assert_eq!(reply.status, 200, "{:?}", reply.body);
    let view = s.get(&format!("/v1/sessions/{id}")).body;
    for _ in 0..3 {
        let again = post_event(&s, &id, &idle);
        assert_eq!((again.status, &again.body), (200, &reply.body), "the recorded reply");
    }
    // the same id in the Idempotency-Key header
    let url = format!("{}/v1/sessions/{id}/events", s.base);
    let bare = json!({"type": "idle", "robot": robot, "time": finish});
    let r = s.agent.post(&url).header("Idempotency-Key", "e-1").content_type("application/json");
    let header = crate::helpers::reply(r.send(bare.to_string()));
    assert_eq!((header.status, &header.body), (200, &reply.body));
    assert_eq!(s.get(&format!("/v1/sessions/{id}")).body, view, "retries changed nothing");
    // the same id with another event
    let other = json!({"type": "idle", "robot": robot, "time": finish + 1.0, "event_id": "e-1"});
    let r = post_event(&s, &id, &other);
    assert_eq!((r.status, error_of(&r)), (422, ("idempotency_key_reused", Some("event_id"))), "{:?}", r.body);
    // without an id the repeat is stale, and says what the robot was told
    let r = post_event(&s, &id, &bare);
    assert_eq!((r.status, error_of(&r).0), (409, "stale_event"), "{:?}", r.body);
    assert_eq!(r.body["error"]["current"], reply.body["assignments"][0]);
    // so is a report naming another task than the robot's current one
    let named = json!({"type": "idle", "robot": robot, "time": finish + 50.0, "finished": a["task"]});
    let r = post_event(&s, &id, &named);
    assert_eq!((r.status, error_of(&r).0), (409, "stale_event"), "{:?}", r.body);
    assert_eq!(s.get(&format!("/v1/sessions/{id}")).body, view, "refusals changed nothing");
    // naming the current one is news
    let current = &reply.body["assignments"][0];
    let next_finish = current["finish"].as_f64().expect("15 tasks for 3 robots: a second task");
    let done = json!({"type": "idle", "robot": robot, "time": next_finish, "finished": current["task"]});
    assert_eq!(post_event(&s, &id, &done).status, 200);
    let r = post_event(&s, &id, &json!({"type": "idle", "robot": robot, "time": 1e6, "event_id": ""}));
    assert_eq!(error_of(&r), ("invalid_argument", Some("event_id")));
}

#[test]
fn fifty_identical_idle_events_at_once_give_one_assignment() {
    let s = spawn(|_| {});
    let (body, _) = instance("maze-100-c10", 3, 30, 62);
    for with_id in [false, true] {
        let (id, first) = create(&s, &body);
        let a = &first[0];
        let mut idle = json!({"type": "idle", "robot": a["robot"], "time": a["finish"]});
        if with_id {
            idle["event_id"] = json!("same");
        }
        let replies: Vec<Reply> = std::thread::scope(|scope| {
            let posts: Vec<_> = (0..50).map(|_| scope.spawn(|| post_event(&s, &id, &idle))).collect();
            posts.into_iter().map(|p| p.join().unwrap()).collect()
        });
        let ok: Vec<&Reply> = replies.iter().filter(|r| r.status == 200).collect();
        if with_id {
            assert_eq!(ok.len(), 50, "every copy is answered");
            assert!(ok.iter().all(|r| r.body == ok[0].body), "with the one recorded reply");
        } else {
            assert_eq!(ok.len(), 1, "one copy is news");
            assert!(replies.iter().filter(|r| r.status != 200).all(|r| error_of(r).0 == "stale_event"));
        }
        let schedule = schedule(&s, &id);
        let visits: usize = schedule.robots.iter().map(|r| r.visits.len()).sum();
        let started = first.as_array().unwrap().iter().filter(|a| a["task"].is_string()).count();
        assert_eq!(visits, started + 1, "one new assignment (with id: {with_id})");
        assert_no_overlap(&schedule);
    }
}

#[test]
fn an_episode_delivered_with_duplicates_and_late_repeats_is_the_offline_episode() {
    let s = spawn(|_| {});
    let (body, local) = instance("warehouse-100-s10", 4, 40, 63);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(63);
    for with_ids in [true, false] {
        let (id, first) = create(&s, &body);
        let mut queue = idle_queue(&local, &first);
        let (mut sent, mut handed) = (Vec::new(), first.as_array().unwrap().len());
        while let Some((robot, time)) = queue.next_idle() {
            let mut e = json!({"type": "idle", "robot": robot, "time": time});
            if with_ids {
                e["event_id"] = json!(format!("{robot}@{time}"));
            }
            let copies = rng.random_range(1..=3);
            let replies: Vec<Reply> = (0..copies).map(|_| post_event(&s, &id, &e)).collect();
            assert_eq!(replies[0].status, 200, "{:?}", replies[0].body);
            for r in &replies[1..] {
                if with_ids {
                    assert_eq!((r.status, &r.body), (200, &replies[0].body));
                } else {
                    assert_eq!(error_of(r).0, "stale_event", "{:?}", r.body);
                }
            }
            owe_idle(&mut queue, &replies[0].body["assignments"]);
            handed += replies[0].body["assignments"].as_array().unwrap().len();
            // now and then an earlier event arrives again, late
            if !sent.is_empty() && rng.random_bool(0.3) {
                let late: &Value = &sent[rng.random_range(0..sent.len())];
                let r = post_event(&s, &id, late);
                let code = error_of(&r).0;
                assert!(r.status == 200 && with_ids || code == "stale_event", "{late}: {:?}", r.body);
            }
            sent.push(e);
        }
        let schedule = schedule(&s, &id);
        assert_eq!(schedule.robots, run_episode(&local, &mut Edf).unwrap().robots, "ids: {with_ids}");
        assert_no_overlap(&schedule);
        let visits: usize = schedule.robots.iter().map(|r| r.visits.len()).sum();
        let told_nothing = handed - visits;
        assert!(told_nothing <= local.robots.len(), "every recorded visit was handed out once");
    }
}

/// The ids' randomness is a unit test of `new_id` (mrta-service's served.rs); here, that a
/// created session is found by the id it was given, and two sessions never share one.
#[test]
fn a_created_session_is_found_by_its_id() {
    let s = spawn(|_| {});
    let (body, _) = instance("maze-100-c10", 2, 4, 64);
    let ids: Vec<String> = (0..3).map(|_| create(&s, &body).0).collect();
    assert!(ids[0] != ids[1] && ids[1] != ids[2] && ids[0] != ids[2], "{ids:?}");
    for id in &ids {
        assert!(id.starts_with("s-") && id.len() == 28, "{id}");
        assert_eq!(s.get(&format!("/v1/sessions/{id}")).status, 200);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stream_replays_a_resent_event_and_refuses_a_stale_one() {
    use mrta_service::proto as pb;
    let s = spawn(|_| {});
    let (body, _) = instance("maze-100-c10", 3, 15, 65);
    let mut spec = body.clone();
    spec["map"] = spec.as_object_mut().unwrap().remove("map_id").unwrap();
    let request = pb::solve_request(&serde_json::from_value(spec).unwrap(), Some("edf"));
    let mut client = pb::allocator_client::AllocatorClient::connect(s.grpc.clone()).await.unwrap();
    let created = client.create_session(request).await.unwrap().into_inner();
    let (tx, rx) = tokio::sync::mpsc::channel(8);
    let mut replies =
        client.stream(tokio_stream::wrappers::ReceiverStream::new(rx)).await.unwrap().into_inner();
    let first = &created.assignments[0];
    let idle = pb::idle_event(&created.id, &first.robot, first.finish.unwrap());
    // a client that reconnects re-sends what was not acknowledged, with its id
    let with_id = pb::FleetEvent { event_id: Some("r-1".into()), ..idle.clone() };
    let mut answers = Vec::new();
    for e in [with_id.clone(), with_id, idle] {
        tx.send(e).await.unwrap();
        answers.push(replies.message().await.unwrap().unwrap());
    }
    assert!(answers[0].error.is_none(), "{:?}", answers[0].error);
    assert_eq!(answers[1], answers[0], "the recorded reply");
    let stale = answers[2].error.clone().expect("a repeat without an id is stale");
    assert_eq!(stale.code, "stale_event");
    assert_eq!(stale.current.as_ref(), answers[0].assignments.first(), "with what the robot was told");
}
