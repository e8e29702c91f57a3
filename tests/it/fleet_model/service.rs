//! The model-checked sequences against the real service: each one, already played on a fleet
//! in process and checked against the model, is played again over REST (with event ids, and
//! retries of some) and over a gRPC stream on a server that keeps its sessions in SQLite; every
//! reply must equal the fleet's, both sessions must end in the fleet's state, and so must
//! both after the server restarts and restores them from the store.

use mrta_core::fleet::Assignment;
use mrta_core::map::{Grid, to_movingai};
use mrta_service::proto as pb;
use mrta_service::proto::allocator_client::AllocatorClient;
use serde_json::{Value, json};

use mrta_service::api::v1;

use super::{Run, play_run, wire};
use crate::helpers::{Server, spawn};

/// Sequences (of the edf policy) and events in each: bounded, seeded.
const SEQUENCES: u64 = 4;
const EVENTS: usize = 80;

fn serve(dir: &std::path::Path) -> Server {
    let store = crate::store::sqlite(dir);
    spawn(move |c| c.store = store)
}

/// What a client sees of a session, the parts the fleet owns.
fn state(view: &Value) -> Value {
    json!({
        "robots": view["robots"], "tasks": view["tasks"], "pending": view["pending_tasks"],
        "visits": view["schedule"]["robots"], "success": view["schedule"]["success"],
        "seq": view["seq"], "time": view["time"],
    })
}

/// The session's instance as the API takes it, on map `map_id`.
fn body(run: &Run, map_id: &str) -> Value {
    let i = &run.instance;
    json!({
        "map_id": map_id, "policy": "edf", "speed": i.speed, "payload_types": i.payload_types,
        "robots": i.robots, "tasks": i.tasks,
    })
}

fn from_pb(a: &pb::Assignment) -> Assignment {
    Assignment {
        robot: a.robot.clone(),
        task: a.task.clone(),
        time: a.time,
        arrive: a.arrive,
        finish: a.finish,
        on_time: a.on_time,
    }
}

fn upload(s: &Server, id: &str, grid: &Grid) {
    let r = s.post_text(&format!("/v1/maps?id={id}"), &to_movingai(grid));
    assert!(r.status == 200 || r.status == 201, "{:?}", r.body);
}

fn view(s: &Server, id: &str) -> Value {
    let r = s.get(&format!("/v1/sessions/{id}"));
    assert_eq!(r.status, 200, "{:?}", r.body);
    r.body
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fleet_model_sessions_agree_over_rest_grpc_and_a_restart() {
    for seed in 0..SEQUENCES {
        let (events, failed, run) = play_run("edf", 7_000 + seed, None, EVENTS);
        assert!(failed.is_none(), "seed {seed}: {failed:?}");
        let run = run.expect("the run started");
        let dir = tempfile::tempdir().unwrap();
        let s = serve(dir.path());
        let grid = run.revisions[&run.start_revision].grid().clone();
        upload(&s, "model-rest", &grid);
        upload(&s, "model-grpc", &grid);
        let want_first = json!(v1::assignments(&run.first));

        // REST, half the events with ids, and every accepted one with an id retried
        let created = s.post("/v1/sessions", &body(&run, "model-rest"));
        assert_eq!((created.status, &created.body["assignments"]), (201, &want_first), "seed {seed}");
        let rest = created.body["id"].as_str().unwrap().to_string();
        for (i, (event, outcome)) in events.iter().zip(&run.outcomes).enumerate() {
            let mut e = wire(event);
            if i % 2 == 0 {
                e["event_id"] = json!(format!("e{i}"));
            }
            let path = format!("/v1/sessions/{rest}/events");
            let r = s.post(&path, &e);
            let what = format!("seed {seed}, REST event {i} {e}: {:?}", r.body);
            match outcome {
                Some(reply) => {
                    assert_eq!(
                        (r.status, &r.body["assignments"]),
                        (200, &json!(v1::assignments(reply))),
                        "{what}"
                    );
                    if i % 2 == 0 {
                        let again = s.post(&path, &e);
                        assert_eq!((again.status, &again.body), (200, &r.body), "a retry: {what}");
                    }
                }
                None => assert!((400..500).contains(&r.status), "refused by the fleet: {what}"),
            }
        }

        // gRPC, one stream
        let mut client = AllocatorClient::connect(s.grpc.clone()).await.unwrap();
        let mut spec = body(&run, "model-grpc");
        let fields = spec.as_object_mut().unwrap();
        fields.remove("policy");
        spec["map"] = fields.remove("map_id").unwrap();
        let request = pb::solve_request(&serde_json::from_value(spec).unwrap(), Some("edf"));
        let created = client.create_session(request).await.unwrap().into_inner();
        let first: Vec<Assignment> = created.assignments.iter().map(from_pb).collect();
        assert_eq!(first, run.first, "seed {seed}: gRPC start");
        let (tx, rx) = tokio::sync::mpsc::channel(4);
        let mut replies =
            client.stream(tokio_stream::wrappers::ReceiverStream::new(rx)).await.unwrap().into_inner();
        for (i, (event, outcome)) in events.iter().zip(&run.outcomes).enumerate() {
            tx.send(pb::fleet_event(&created.id, None, event)).await.unwrap();
            let r = replies.message().await.unwrap().expect("a reply per event");
            let what = format!("seed {seed}, gRPC event {i} {}: {r:?}", wire(event));
            match outcome {
                Some(reply) => {
                    assert!(r.error.is_none(), "{what}");
                    assert_eq!(&r.assignments.iter().map(from_pb).collect::<Vec<_>>(), reply, "{what}");
                }
                None => assert!(r.error.is_some(), "refused by the fleet: {what}"),
            }
        }
        drop(tx);

        // both end where the fleet did, and again after a restart from the store
        let fleet = json!({
            "robots": run.fleet.robots().into_iter().map(v1::views::RobotView::from).collect::<Vec<_>>(),
            "pending": run.fleet.pending_count(),
            "visits": run.fleet.schedule("edf").robots,
        });
        let before = [state(&view(&s, &rest)), state(&view(&s, &created.id))];
        for got in &before {
            let got = json!({"robots": got["robots"], "pending": got["pending"], "visits": got["visits"]});
            assert_eq!(got, fleet, "seed {seed}");
        }
        assert_eq!(before[0], before[1], "seed {seed}: REST and gRPC");
        s.shutdown();
        let s = serve(dir.path());
        let after = [state(&view(&s, &rest)), state(&view(&s, &created.id))];
        assert_eq!(after, before, "seed {seed}: restored from SQLite");
    }
}
