//! The durable store: a restart or a `kill -9` loses no acknowledged session, map or event, and
//! a session driven to its end across them is the offline episode. Against real servers on a
//! real SQLite file.

use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde_json::{Value, json};

use mrta_core::fleet::IdleReplay;
use mrta_core::policy::{Catalog, Device, run_episode};
use mrta_core::problem::Instance;
use mrta_core::sim::Schedule;

use crate::helpers::{Reply, maps_dir, reply, spawn, with};
use crate::process::Serve;

fn models() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("models")
}

pub fn sqlite(dir: &Path) -> String {
    format!("sqlite://{}", dir.join("mrta.db").display())
}

/// The offline episode of `local` with the bundled `policy`.
pub fn offline(local: &Instance, policy: &str) -> Schedule {
    let (_, mut p) = Catalog::open(&models(), Device::Cpu, false).build(Some(policy), 0).unwrap();
    run_episode(local, p.as_mut()).unwrap()
}

/// A client that drives one session as a fleet would, each idle report carrying an id
/// (`ROBOT@TIME`), so it can re-send any event it got no answer to.
pub struct Driver {
    pub id: String,
    queue: IdleReplay,
    /// Every reply the server acknowledged, with its event.
    pub acknowledged: Vec<(Value, Value)>,
}

impl Driver {
    pub fn new(id: &str, first: &Value, local: &Instance) -> Self {
        let mut d = Self {
            id: id.to_string(),
            queue: IdleReplay::new(local.robots.iter().map(|r| r.id.clone())),
            acknowledged: Vec::new(),
        };
        d.told(first);
        d
    }

    fn told(&mut self, assignments: &Value) {
        for a in assignments.as_array().unwrap() {
            if a["task"].is_string() {
                self.queue.assigned(a["robot"].as_str().unwrap(), a["finish"].as_f64());
            }
        }
    }

    /// The next idle report, or none at the episode's end.
    pub fn next(&mut self) -> Option<Value> {
        let (robot, time) = self.queue.next_idle()?;
        Some(json!({"type": "idle", "robot": robot, "time": time, "event_id": format!("{robot}@{time}")}))
    }

    /// Records the server's answer to `event`.
    pub fn answered(&mut self, event: Value, r: &Reply) {
        assert_eq!(r.status, 200, "{event}: {:?}", r.body);
        self.told(&r.body["assignments"]);
        self.acknowledged.push((event, r.body.clone()));
    }
}

fn schedule_of(view: &Value) -> Schedule {
    serde_json::from_value(view["schedule"].clone()).unwrap()
}

#[test]
fn sessions_maps_and_event_ids_survive_a_restart() {
    let dir = tempfile::tempdir().unwrap();
    let url = sqlite(dir.path());
    let s = spawn(|c| c.store = url.clone());
    let text = std::fs::read_to_string(maps_dir().join("warehouse-100-s10.map")).unwrap();
    assert_eq!(s.post_text("/v1/maps?id=depot", &text).status, 201);
    let (body, local) = crate::helpers::instance("warehouse-100-s10", 4, 30, 5);
    let body = with(body, "map_id", json!("depot"));
    let mut drivers = Vec::new();
    for policy in ["edf", "e2an-basic"] {
        let created = s.post("/v1/sessions", &with(body.clone(), "policy", json!(policy)));
        assert_eq!(created.status, 201, "{:?}", created.body);
        let mut d = Driver::new(created.body["id"].as_str().unwrap(), &created.body["assignments"], &local);
        for _ in 0..8 {
            let e = d.next().unwrap();
            let r = s.post(&format!("/v1/sessions/{}/events", d.id), &e);
            d.answered(e, &r);
        }
        drivers.push((
            policy,
            d,
            s.get(&format!("/v1/sessions/{}", created.body["id"].as_str().unwrap())).body,
        ));
    }
    // one more session, deleted: it must not come back
    let gone = s.post("/v1/sessions", &with(body.clone(), "policy", json!("edf"))).body["id"].clone();
    assert_eq!(s.delete(&format!("/v1/sessions/{}", gone.as_str().unwrap())).status, 204);
    s.shutdown();

    let s = spawn(|c| c.store = url.clone());
    assert_eq!(s.get("/v1/maps/depot").status, 200, "the uploaded map is back");
    assert_eq!(s.get(&format!("/v1/sessions/{}", gone.as_str().unwrap())).status, 404);
    for (policy, mut d, before) in drivers {
        let path = format!("/v1/sessions/{}", d.id);
        // the last decision's latency is this process's own measurement: none yet after a restart
        let (mut now, mut before) = (s.get(&path).body, before);
        assert!(before["last_decision_ms"].as_f64().is_some() && now["last_decision_ms"].is_null());
        for v in [&mut now, &mut before] {
            v.as_object_mut().unwrap().remove("last_decision_ms");
        }
        assert_eq!(now, before, "{policy}: the session is as it was");
        // a retry of the last acknowledged event is answered from the log
        let (e, answer) = d.acknowledged.last().unwrap().clone();
        let again = s.post(&format!("{path}/events"), &e);
        assert_eq!((again.status, &again.body), (200, &answer), "{policy}");
        while let Some(e) = d.next() {
            let r = s.post(&format!("{path}/events"), &e);
            d.answered(e, &r);
        }
        let schedule = schedule_of(&s.get(&path).body);
        assert_eq!(schedule.robots, offline(&local, policy).robots, "{policy}: the offline episode");
    }
}

/// Posts `event` to session `id` on whichever server `base` names now, until one answers: a
/// client riding out a crash and a restart.
fn post_until_answered(base: &Mutex<String>, id: &str, event: &Value) -> Reply {
    let agent: ureq::Agent = ureq::Agent::config_builder()
        .http_status_as_error(false)
        .timeout_global(Some(Duration::from_secs(10)))
        .build()
        .into();
    let started = Instant::now();
    loop {
        let url = format!("{}/v1/sessions/{id}/events", base.lock().unwrap());
        match agent.post(&url).send_json(event) {
            Ok(r) => return reply(Ok(r)),
            Err(e) => {
                assert!(started.elapsed() < Duration::from_secs(120), "no server answered: {e}");
                std::thread::sleep(Duration::from_millis(20));
            }
        }
    }
}

#[test]
fn kill_9_under_load_loses_no_acknowledged_session_or_event() {
    let dir = tempfile::tempdir().unwrap();
    let serve = Serve { models: Some(&models()), store: sqlite(dir.path()), ..Default::default() };
    let server = serve.start();
    let base = Arc::new(Mutex::new(server.base.clone()));
    // the load: mrta loadtest's own sessions, on the same server
    let load = std::process::Command::new(env!("CARGO_BIN_EXE_mrta"))
        .args(["loadtest", "--http", &server.base, "--sessions", "8", "--rate", "150", "--duration", "60"])
        .args(["--warmup", "0", "--policy", "edf", "--map"])
        .arg(maps_dir().join("maze-100-c10.map"))
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let load = crate::helpers::KillOnDrop(load);
    crate::helpers::wait_until("the load is on", || {
        let metrics =
            ureq::get(&format!("{}/metrics", server.base)).call().unwrap().into_body().read_to_string();
        crate::helpers::metric(&metrics.unwrap(), "mrta_sessions") >= 8.0
    });
    // the clients whose every acknowledgement is checked
    let mut clients = Vec::new();
    for (n, policy) in ["edf", "e2an-basic", "edf"].into_iter().enumerate() {
        let (body, local) = crate::helpers::instance("maze-100-c10", 5, 40, 70 + n as u64);
        let created = reply(ureq::post(&format!("{}/v1/sessions", server.base)).send_json(with(
            body,
            "policy",
            json!(policy),
        )));
        assert_eq!(created.status, 201, "{:?}", created.body);
        let d = Driver::new(created.body["id"].as_str().unwrap(), &created.body["assignments"], &local);
        let d = Arc::new(Mutex::new(d));
        let (base, driver) = (base.clone(), d.clone());
        let thread = std::thread::spawn(move || {
            loop {
                let Some(e) = driver.lock().unwrap().next() else { break };
                let id = driver.lock().unwrap().id.clone();
                let r = post_until_answered(&base, &id, &e);
                driver.lock().unwrap().answered(e, &r);
                std::thread::sleep(Duration::from_millis(20));
            }
        });
        clients.push((policy, local, d, thread));
    }
    crate::helpers::wait_until("every client has a few events acknowledged", || {
        clients.iter().all(|(_, _, d, _)| d.lock().unwrap().acknowledged.len() >= 5)
    });
    server.kill();
    // what the clients were told before the crash
    let told: Vec<(String, Vec<(Value, Value)>)> = (clients.iter())
        .map(|(_, _, d, _)| {
            let d = d.lock().unwrap();
            (d.id.clone(), d.acknowledged.clone())
        })
        .collect();
    drop(load);
    let server = serve.start();
    *base.lock().unwrap() = server.base.clone();
    for (id, acknowledged) in &told {
        let view = reply(ureq::get(&format!("{}/v1/sessions/{id}", server.base)).call());
        assert_eq!(view.status, 200, "session {id} was acknowledged: {:?}", view.body);
        let schedule = schedule_of(&view.body);
        for (event, answer) in acknowledged {
            for a in answer["assignments"].as_array().unwrap().iter().filter(|a| a["task"].is_string()) {
                let robot = schedule.robots.iter().find(|r| r.id == a["robot"].as_str().unwrap()).unwrap();
                assert!(
                    robot.visits.iter().any(|v| v.task == a["task"].as_str().unwrap()),
                    "{event} was answered with {a}, which the restarted server lost"
                );
            }
        }
    }
    for ((policy, local, d, thread), (_, before)) in clients.into_iter().zip(&told) {
        thread.join().unwrap();
        let d = d.lock().unwrap();
        let (id, after) = (d.id.clone(), d.acknowledged.len());
        assert!(before.len() < after, "{policy}: the crash came in the middle of the episode");
        let view = reply(ureq::get(&format!("{}/v1/sessions/{id}", server.base)).call());
        assert_eq!(
            schedule_of(&view.body).robots,
            offline(&local, policy).robots,
            "{policy}: the offline episode"
        );
    }
}

/// A session's start as the store keeps it, on maze-100-c10.
fn start_record(id: &str) -> mrta_store::SessionRecord {
    let (body, _) = crate::helpers::instance("maze-100-c10", 2, 4, 1);
    let mut spec = body.clone();
    spec["map"] = spec.as_object_mut().unwrap().remove("map_id").unwrap();
    mrta_store::SessionRecord {
        id: id.into(),
        tenant: "acme".into(),
        map_id: "maze-100-c10".into(),
        map_revision: 7,
        policy: "edf".into(),
        model_sha256: None,
        seed: u64::MAX,
        spec: serde_json::from_value(spec).unwrap(),
        first: Vec::new(),
        created_ms: 0,
    }
}

fn event_record(seq: u64, id: Option<&str>) -> mrta_core::session::LogEntry {
    mrta_core::session::LogEntry {
        seq,
        event_id: id.map(str::to_string),
        event: mrta_core::fleet::Event::idle("r0", seq as f64),
        map_revision: u64::MAX,
        reply: Vec::new(),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_log_takes_each_sequence_number_and_event_id_once() {
    use mrta_store::{Appended, Store};
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(&sqlite(dir.path())).await.unwrap();
    store.create_session(&start_record("s-1")).await.unwrap();
    let event = event_record;
    assert_eq!(store.append("s-1", &event(1, Some("a"))).await.unwrap(), Appended::Done);
    assert_eq!(
        store.append("s-1", &event(1, Some("b"))).await.unwrap(),
        Appended::Conflict,
        "seq 1 is taken"
    );
    assert_eq!(store.append("s-1", &event(2, Some("a"))).await.unwrap(), Appended::Conflict, "id a is taken");
    assert_eq!(store.append("s-1", &event(2, None)).await.unwrap(), Appended::Done);
    assert_eq!(
        store.append("s-1", &event(3, None)).await.unwrap(),
        Appended::Done,
        "many events without an id"
    );
    let (kept, log) = store.session("s-1").await.unwrap().unwrap();
    assert_eq!((kept.seed, kept.map_revision), (u64::MAX, 7), "every bit of a u64 survives");
    assert_eq!(kept.tenant, "acme", "the owner is kept");
    assert_eq!(log, vec![event(1, Some("a")), event(2, None), event(3, None)]);
    assert!(store.delete_session("s-1").await.unwrap());
    assert_eq!(store.append("s-1", &event(4, None)).await.unwrap(), Appended::Gone);
    assert!(store.session("s-1").await.unwrap().is_none());
}

/// Writes sent at one moment share commits (group commit), and each still gets its own
/// outcome: of two appends with one sequence number exactly one is Done, an append to a
/// session deleted in the same burst is Gone, and the logs hold exactly what was Done. The
/// first burst shares its commit with a deletion (a transaction); the second holds appends
/// only, each to a sequence number of its own (one statement): a new one is Done, a taken one
/// Conflict, one to the deleted session Gone.
pub async fn concurrent_writes_keep_their_own_outcomes(url: &str) {
    use mrta_store::{Appended, Store};
    let store = std::sync::Arc::new(Store::open(url).await.unwrap());
    let ids: Vec<String> = (0..24).map(|i| format!("s-{i}")).collect();
    let mut creations = tokio::task::JoinSet::new();
    for id in &ids {
        let (store, id) = (store.clone(), id.clone());
        creations.spawn(async move { store.create_session(&start_record(&id)).await });
    }
    creations.join_all().await.into_iter().collect::<Result<Vec<()>, _>>().unwrap();
    // (session, seq, event id) for each append
    let burst = |appends: Vec<(String, u64, String)>| {
        let mut burst = tokio::task::JoinSet::new();
        for (id, seq, event_id) in appends {
            let store = store.clone();
            burst.spawn(async move {
                let outcome = store.append(&id, &event_record(seq, Some(&event_id))).await.unwrap();
                (id, event_id, outcome)
            });
        }
        burst
    };
    let first =
        burst(ids.iter().flat_map(|id| ["a", "b"].map(|w| (id.clone(), 1, format!("{id}-1{w}")))).collect());
    let (doomed, doomed_store) = (ids[0].clone(), store.clone());
    let deletion = tokio::spawn(async move { doomed_store.delete_session(&doomed).await.unwrap() });
    let first = first.join_all().await;
    assert!(deletion.await.unwrap(), "the session was stored");
    let second = burst(
        ids.iter()
            .flat_map(|id| [(id.clone(), 2, format!("{id}-2")), (id.clone(), 1, format!("{id}-1c"))])
            .collect(),
    )
    .join_all()
    .await;
    let outcome = |id: &str, event_id: &str| {
        second.iter().find(|(s, e, _)| s == id && e == event_id).map(|(_, _, o)| *o).unwrap()
    };
    for id in &ids[1..] {
        let done: Vec<&String> =
            first.iter().filter(|(s, _, o)| s == id && *o == Appended::Done).map(|(_, e, _)| e).collect();
        assert_eq!(done.len(), 1, "{id}: one of the two appends of seq 1 is done: {first:?}");
        assert!(
            first.iter().any(|(s, _, o)| s == id && *o == Appended::Conflict),
            "{id}: the other conflicts: {first:?}"
        );
        assert_eq!(outcome(id, &format!("{id}-2")), Appended::Done, "{id}: seq 2 is new");
        assert_eq!(outcome(id, &format!("{id}-1c")), Appended::Conflict, "{id}: seq 1 is taken");
        let (_, log) = store.session(id).await.unwrap().unwrap();
        let kept = vec![event_record(1, Some(done[0])), event_record(2, Some(&format!("{id}-2")))];
        assert_eq!(log, kept, "{id}: the log holds the appends that were done");
    }
    assert!(store.session(&ids[0]).await.unwrap().is_none(), "deleted");
    for event_id in [format!("{}-2", ids[0]), format!("{}-1c", ids[0])] {
        assert_eq!(outcome(&ids[0], &event_id), Appended::Gone, "{event_id}: an append after the deletion");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_writes_keep_their_own_outcomes_on_sqlite() {
    let dir = tempfile::tempdir().unwrap();
    concurrent_writes_keep_their_own_outcomes(&sqlite(dir.path())).await;
}

#[test]
fn an_idle_session_expires_from_the_store_too() {
    let dir = tempfile::tempdir().unwrap();
    let url = sqlite(dir.path());
    let s = spawn(|c| {
        c.store = url.clone();
        c.session_ttl_s = 1;
    });
    let (body, _) = crate::helpers::instance("maze-100-c10", 2, 6, 3);
    let created = s.post("/v1/sessions", &with(body, "policy", json!("edf")));
    let path = format!("/v1/sessions/{}", created.body["id"].as_str().unwrap());
    assert_eq!(s.get(&path).status, 200);
    crate::helpers::wait_until("the session expires", || s.get(&path).status == 404);
    s.shutdown();
    let s = spawn(|c| c.store = url.clone());
    assert_eq!(s.get(&path).status, 404, "expired means gone from the store, not only from memory");
}
