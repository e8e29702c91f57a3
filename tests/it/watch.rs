//! A session's changes as server-sent events (`GET /v1/sessions/{id}/watch`): one message per
//! accepted event, nothing for a retry, a resync for a viewer that missed changes, and an end
//! when the session or the server goes.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::sync::mpsc;
use std::time::Duration;

use serde_json::{Value, json};

use crate::helpers::{Server, error_of, instance, spawn, with};

/// One server-sent event: its name, id and JSON data.
#[derive(Debug, Clone)]
pub struct Sent {
    pub event: String,
    pub id: Option<String>,
    pub data: Value,
}

/// An open `/watch` stream over a plain socket (so that dropping it closes the connection),
/// read on its own thread.
pub struct Watch {
    pub status: u16,
    pub content_type: String,
    messages: mpsc::Receiver<Sent>,
    socket: TcpStream,
}

impl Watch {
    pub fn open(base: &str, id: &str, headers: &[(&str, &str)]) -> Self {
        Self::connect(base, &format!("/v1/sessions/{id}/watch"), headers)
    }

    /// A stream that starts with the session's last `n` changes (`?history=n`).
    pub fn history(base: &str, id: &str, n: u64) -> Self {
        Self::connect(base, &format!("/v1/sessions/{id}/watch?history={n}"), &[])
    }

    fn connect(base: &str, path: &str, headers: &[(&str, &str)]) -> Self {
        let addr = base.strip_prefix("http://").unwrap();
        let mut socket = TcpStream::connect(addr).unwrap();
        let mut request = format!("GET {path} HTTP/1.1\r\nHost: {addr}\r\n");
        for (k, v) in headers {
            request += &format!("{k}: {v}\r\n");
        }
        socket.write_all(format!("{request}\r\n").as_bytes()).unwrap();
        let mut reader = BufReader::new(socket.try_clone().unwrap());
        let mut line = String::new();
        reader.read_line(&mut line).unwrap();
        let status = line.split(' ').nth(1).and_then(|s| s.parse().ok()).expect("a status line");
        let (mut content_type, mut chunked) = (String::new(), false);
        loop {
            line.clear();
            reader.read_line(&mut line).unwrap();
            let Some((k, v)) = line.trim_end().split_once(": ") else { break };
            match k.to_ascii_lowercase().as_str() {
                "content-type" => content_type = v.to_string(),
                "transfer-encoding" => chunked = v == "chunked",
                _ => {}
            }
        }
        let (tx, messages) = mpsc::channel();
        if chunked {
            std::thread::spawn(move || read_events(reader, tx));
        }
        Self { status, content_type, messages, socket }
    }

    /// The next message, within 10 s.
    pub fn next(&self) -> Sent {
        self.messages.recv_timeout(Duration::from_secs(10)).expect("a message within 10 s")
    }

    /// Whether the stream ended (within 10 s) with nothing more sent.
    pub fn ended(&self) -> bool {
        matches!(
            self.messages.recv_timeout(Duration::from_secs(10)),
            Err(mpsc::RecvTimeoutError::Disconnected)
        )
    }
}

impl Drop for Watch {
    fn drop(&mut self) {
        let _ = self.socket.shutdown(std::net::Shutdown::Both);
    }
}

/// Reads a chunked body of server-sent events until it ends, sending each event.
fn read_events(mut reader: BufReader<TcpStream>, tx: mpsc::Sender<Sent>) {
    let fresh = || Sent { event: "message".into(), id: None, data: Value::Null };
    let (mut sent, mut pending) = (fresh(), String::new());
    loop {
        let mut size = String::new();
        if reader.read_line(&mut size).unwrap_or(0) == 0 {
            return;
        }
        let Ok(n) = usize::from_str_radix(size.trim(), 16) else { return };
        if n == 0 {
            return;
        }
        let mut chunk = vec![0; n + 2];
        if reader.read_exact(&mut chunk).is_err() {
            return;
        }
        pending += &String::from_utf8_lossy(&chunk[..n]);
        while let Some(at) = pending.find('\n') {
            let line: String = pending.drain(..=at).collect();
            let line = line.trim_end_matches(['\r', '\n']);
            if line.is_empty() {
                let done = std::mem::replace(&mut sent, fresh());
                if done.data != Value::Null && tx.send(done).is_err() {
                    return;
                }
            } else if let Some(v) = line.strip_prefix("event: ") {
                sent.event = v.to_string();
            } else if let Some(v) = line.strip_prefix("id: ") {
                sent.id = Some(v.to_string());
            } else if let Some(v) = line.strip_prefix("data: ") {
                sent.data = serde_json::from_str(v).unwrap_or(Value::String(v.to_string()));
            }
        }
    }
}

fn session(s: &Server, seed: u64) -> (String, Value) {
    let (body, _) = instance("maze-100-c10", 3, 20, seed);
    let created = s.post("/v1/sessions", &with(body, "policy", json!("edf")));
    assert_eq!(created.status, 201, "{:?}", created.body);
    (created.body["id"].as_str().unwrap().to_string(), created.body["assignments"].clone())
}

/// The first robot's task finish, when it next reports idle.
fn idle_of(first: &Value) -> Value {
    let a = first.as_array().unwrap().iter().find(|a| a["task"].is_string()).unwrap();
    json!({"type": "idle", "robot": a["robot"], "time": a["finish"]})
}

#[test]
fn a_viewer_gets_each_accepted_event_once_with_its_assignments() {
    let s = spawn(|_| {});
    let (id, first) = session(&s, 5);
    let watch = Watch::open(&s.base, &id, &[]);
    assert_eq!(watch.status, 200);
    assert!(watch.content_type.starts_with("text/event-stream"), "{}", watch.content_type);
    let hello = watch.next();
    assert_eq!((hello.event.as_str(), &hello.data["seq"]), ("hello", &json!(0)), "{hello:?}");

    let idle = with(idle_of(&first), "event_id", json!("e-1"));
    let reply = s.post(&format!("/v1/sessions/{id}/events"), &idle);
    assert_eq!(reply.status, 200, "{:?}", reply.body);
    // a retry is answered from the record: viewers hear nothing of it
    assert_eq!(s.post(&format!("/v1/sessions/{id}/events"), &idle).body, reply.body);
    let added = json!({"type": "task_added", "time": 1.0,
        "task": {"id": "late-order", "cell": [1, 1], "workload": 5.0, "payload": 0, "deadline": 900.0}});
    let cancel = json!({"type": "task_cancelled", "time": 1.0, "task": "late-order"});
    let added_reply = s.post(&format!("/v1/sessions/{id}/events"), &added);
    assert_eq!(added_reply.status, 200, "{:?}", added_reply.body);

    let change = watch.next();
    assert_eq!((change.event.as_str(), change.id.as_deref()), ("change", Some("1")), "{change:?}");
    assert_eq!(change.data["seq"], 1);
    assert_eq!(change.data["event"]["robot"], idle["robot"]);
    assert_eq!(change.data["assignments"], reply.body["assignments"]);
    let change = watch.next();
    assert_eq!((change.event.as_str(), &change.data["seq"]), ("change", &json!(2)), "{change:?}");
    assert_eq!(change.data["event"]["task"]["id"], "late-order");
    assert_eq!(change.data["assignments"], added_reply.body["assignments"]);

    // a refused event is no change either
    let refused = s
        .post(&format!("/v1/sessions/{id}/events"), &json!({"type": "idle", "robot": "nobody", "time": 2.0}));
    assert_eq!(refused.status, 400, "{:?}", refused.body);
    if s.post(&format!("/v1/sessions/{id}/events"), &cancel).status == 200 {
        assert_eq!(watch.next().data["seq"], 3);
    }

    assert_eq!(s.delete(&format!("/v1/sessions/{id}")).status, 204);
    let gone = watch.next();
    assert_eq!(gone.event, "gone", "{gone:?}");
    assert!(watch.ended(), "the stream ends with the session");
}

#[test]
fn a_viewer_that_reconnects_behind_is_told_to_resync() {
    let s = spawn(|_| {});
    let (id, first) = session(&s, 6);
    assert_eq!(s.post(&format!("/v1/sessions/{id}/events"), &idle_of(&first)).status, 200);
    let behind = Watch::open(&s.base, &id, &[("Last-Event-ID", "0")]);
    assert_eq!(behind.next().data["seq"], 1);
    let resync = behind.next();
    assert_eq!(resync.event, "resync", "{resync:?}");
    assert!(resync.data["reason"].as_str().unwrap().contains("Last-Event-ID"), "{resync:?}");
    // up to date: no resync
    let current = Watch::open(&s.base, &id, &[("Last-Event-ID", "1")]);
    assert_eq!(current.next().event, "hello");
    let bad = Watch::open(&s.base, &id, &[("Last-Event-ID", "yesterday")]);
    assert_eq!(bad.status, 400);
}

#[test]
fn viewers_are_bounded_checked_and_end_with_the_server() {
    let s = spawn(|c| c.limits.viewers = 1);
    let (id, _) = session(&s, 7);
    let unknown = s.get("/v1/sessions/s-nosuchsession/watch");
    assert_eq!((unknown.status, error_of(&unknown).0), (404, "not_found"), "{:?}", unknown.body);
    let watch = Watch::open(&s.base, &id, &[]);
    assert_eq!(watch.next().event, "hello");
    let second = s.get(&format!("/v1/sessions/{id}/watch"));
    assert_eq!(second.status, 503, "{:?}", second.body);
    assert!(
        second.body["error"]["message"].as_str().unwrap().contains("limits.viewers"),
        "{:?}",
        second.body
    );
    assert!(second.retry_after.is_some());
    // a viewer that leaves frees its place
    drop(watch);
    let mut watch = None;
    crate::helpers::wait_until("the viewer's place is free", || {
        let w = Watch::open(&s.base, &id, &[]);
        let open = w.status == 200;
        watch = open.then_some(w);
        open
    });
    let watch = watch.unwrap();
    assert_eq!(watch.next().event, "hello");
    let started = std::time::Instant::now();
    s.shutdown();
    let closing = watch.next();
    assert_eq!(closing.event, "closing", "{closing:?}");
    assert!(started.elapsed() < Duration::from_secs(10), "shutdown waited on a viewer");
}

#[test]
fn a_stream_ends_when_its_time_is_up_and_a_reconnect_goes_on() {
    let s = spawn(|c| c.limits.watch_lifetime_s = 1);
    let (id, first) = session(&s, 8);
    let watch = Watch::open(&s.base, &id, &[]);
    assert_eq!(watch.next().event, "hello");
    let closing = watch.next();
    assert_eq!(closing.event, "closing", "{closing:?}");
    assert!(closing.data["reason"].as_str().unwrap().contains("limits.watch_lifetime_s"), "{closing:?}");
    assert!(watch.ended());
    // meanwhile an event: the reconnect says so
    assert_eq!(s.post(&format!("/v1/sessions/{id}/events"), &idle_of(&first)).status, 200);
    let again = Watch::open(&s.base, &id, &[("Last-Event-ID", "0")]);
    assert_eq!(again.next().data["seq"], 1);
    assert_eq!(again.next().event, "resync");
}

/// `n` new tasks posted to session `id`, one event each (task_added at time 1).
fn add_tasks(s: &Server, id: &str, n: usize, from: usize) {
    for k in from..from + n {
        let added = json!({"type": "task_added", "time": 1.0,
            "task": {"id": format!("extra-{k}"), "cell": [1, 1], "workload": 5.0, "payload": 0, "deadline": 900.0}});
        let reply = s.post(&format!("/v1/sessions/{id}/events"), &added);
        assert_eq!(reply.status, 200, "{:?}", reply.body);
    }
}

/// The changes a stream sends after its hello, until it has sent `n`.
fn changes(watch: &Watch, n: usize) -> Vec<u64> {
    (0..n)
        .map(|_| {
            let m = watch.next();
            assert_eq!(m.event, "change", "{m:?}");
            assert_eq!(m.id.as_deref(), Some(m.data["seq"].to_string().as_str()));
            m.data["seq"].as_u64().unwrap()
        })
        .collect()
}

#[test]
fn with_a_store_a_viewer_gets_its_history_and_what_it_missed_across_a_restart() {
    let dir = tempfile::tempdir().unwrap();
    let store = crate::store::sqlite(dir.path());
    let s = spawn(|c| c.store = store.clone());
    let (id, _) = session(&s, 9);
    add_tasks(&s, &id, 5, 0);
    // the last 3 of the log, then live ones
    let watch = Watch::history(&s.base, &id, 3);
    assert_eq!(watch.next().data["seq"], 5);
    assert_eq!(changes(&watch, 3), [3, 4, 5]);
    add_tasks(&s, &id, 1, 5);
    let live = watch.next().data;
    assert_eq!((&live["seq"], &live["event"]["task"]["id"]), (&json!(6), &json!("extra-5")));
    let all = Watch::history(&s.base, &id, 200);
    all.next();
    let sent: Vec<Sent> = (0..6).map(|_| all.next()).collect();
    assert_eq!(sent[5].data, live, "the log's change is the one sent live");
    for bad in ["201", "-1", "some"] {
        let refused = s.get(&format!("/v1/sessions/{id}/watch?history={bad}"));
        assert_eq!((refused.status, error_of(&refused).1), (400, Some("history")), "{:?}", refused.body);
    }
    drop((watch, all));
    s.shutdown();

    // restarted on the same store: the history is still there, and a viewer reconnecting
    // behind gets what it missed instead of a resync
    let s = spawn(|c| c.store = store.clone());
    let watch = Watch::history(&s.base, &id, 2);
    assert_eq!(watch.next().data["seq"], 6);
    assert_eq!(changes(&watch, 2), [5, 6]);
    grpc_history(&s, &id);
    let behind = Watch::open(&s.base, &id, &[("Last-Event-ID", "4")]);
    assert_eq!(behind.next().event, "hello");
    let replayed: Vec<Sent> = (0..2).map(|_| behind.next()).collect();
    assert_eq!(replayed[1].data, live, "replayed as it was sent live");
    assert_eq!(replayed[0].data["seq"], 5);
    // further behind than 200 changes: read the session again
    add_tasks(&s, &id, 200, 6);
    let far = Watch::open(&s.base, &id, &[("Last-Event-ID", "5")]);
    assert_eq!(far.next().data["seq"], 206);
    assert_eq!(far.next().event, "resync");
    let near = Watch::open(&s.base, &id, &[("Last-Event-ID", "6")]);
    near.next();
    assert_eq!(changes(&near, 200), (7..=206).collect::<Vec<u64>>());
}

/// gRPC's `Watch` sends the same history (session `id` has 6 changes).
fn grpc_history(s: &Server, id: &str) {
    use mrta_service::proto::{self as pb, session_change::Kind};
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    rt.block_on(async {
        let mut client = pb::allocator_client::AllocatorClient::connect(s.grpc.clone()).await.unwrap();
        let asked = pb::WatchRequest { session_id: id.to_string(), last_seq: None, history: 2 };
        let mut stream = client.watch(asked).await.unwrap().into_inner();
        let mut kinds = vec![];
        for _ in 0..3 {
            kinds.push(stream.message().await.unwrap().unwrap().kind.unwrap());
        }
        let [Kind::Hello(hello), Kind::Change(a), Kind::Change(b)] = &kinds[..] else { panic!("{kinds:?}") };
        assert_eq!((hello.seq, a.seq, b.seq), (6, 5, 6));
        let too_much = pb::WatchRequest { session_id: id.to_string(), last_seq: None, history: 201 };
        let refused = client.watch(too_much).await.unwrap_err();
        assert_eq!(refused.code(), tonic::Code::InvalidArgument, "{refused:?}");
        assert!(refused.message().contains("history"), "{refused:?}");
    });
}
