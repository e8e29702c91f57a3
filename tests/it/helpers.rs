//! Shared fixtures: maps and instances, the CLI, and a real server on 127.0.0.1:0 with a client.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::Arc;

use mrta_core::fleet::IdleReplay;
use mrta_core::map::{Connectivity, DistanceCache, Grid, RoutingMap, read_map};
use mrta_core::problem::{Instance, InstanceSpec, Preset, generate_instance};
use mrta_service::{App, ServiceConfig};
use serde_json::{Value, json};

/// The project's own maps folder.
pub fn maps_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("maps")
}

/// The real benchmark maps, or `None` (with a message) when the folder is absent.
pub fn bench_maps() -> Option<PathBuf> {
    let dir = std::env::var("MRTA_BENCH_MAPS")
        .map(PathBuf::from)
        .unwrap_or_else(|_| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/maps"));
    if dir.is_dir() {
        Some(dir)
    } else {
        skipped(&format!("benchmark maps not found at {} (set MRTA_BENCH_MAPS)", dir.display()));
        None
    }
}

/// Where skipped tests are listed, one line each; `make test` prints the list and its count.
pub fn skipped_list() -> PathBuf {
    PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("skipped-tests.txt")
}

/// Records that the current test skips (part of) its work for `reason`: said on stderr and
/// listed in [`skipped_list`], so no test passes silently. With `MRTA_REQUIRE_ALL_TESTS` set
/// (this project's `.ci/run` sets it) a skip fails.
pub fn skipped(reason: &str) {
    let test = std::thread::current().name().unwrap_or("?").to_string();
    let required = std::env::var_os("MRTA_REQUIRE_ALL_TESTS").is_some();
    assert!(!required, "{test} would skip, and MRTA_REQUIRE_ALL_TESTS is set: {reason}");
    eprintln!("SKIPPED {test}: {reason}");
    let line = format!("{test}: {reason}\n");
    let _ = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(skipped_list())
        .and_then(|mut f| std::io::Write::write_all(&mut f, line.as_bytes()));
}

pub fn shipped(name: &str) -> Grid {
    read_map(&maps_dir().join(name)).expect("shipped map parses")
}

pub fn routing(grid: Grid) -> RoutingMap {
    RoutingMap::new("test", Arc::new(grid), Connectivity::Eight)
}

/// A `basic` instance with `robots` and `tasks` on a shipped map.
pub fn basic_instance(map: &str, robots: usize, tasks: usize, seed: u64) -> Instance {
    let map = routing(shipped(map));
    let mut p = Preset::Basic.params();
    p.robots = robots;
    p.tasks = tasks;
    let spec = generate_instance(Preset::Basic, &p, map.grid(), "map.map", seed).expect("generates");
    Instance::new(spec, &map, &DistanceCache::default()).expect("valid")
}

/// An instance on an open grid from a JSON literal (map field ignored).
pub fn open_instance(width: u32, height: u32, json: serde_json::Value) -> Instance {
    let spec: InstanceSpec = serde_json::from_value(json).expect("spec parses");
    let map = routing(Grid::from_fn(width, height, |_| true));
    Instance::new(spec, &map, &DistanceCache::default()).expect("valid")
}

/// Runs the mrta binary.
pub fn mrta(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mrta")).args(args).output().expect("runs")
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A small `basic` set (3 robots, 20 tasks, 4 instances) on the bundled rooms map.
pub fn gen_set(dir: &Path, extra: &[&str]) {
    let map = maps_dir().join("rooms-100-r8.map");
    let out = dir.to_str().unwrap();
    let mut args = vec![
        "scenario",
        "gen",
        "--preset",
        "basic",
        "--map",
        map.to_str().unwrap(),
        "--robots",
        "3",
        "--tasks",
        "20",
        "--count",
        "4",
        "--seed",
        "9",
        "--out",
        out,
    ];
    args.extend_from_slice(extra);
    let o = mrta(&args);
    assert!(o.status.success(), "{}", stderr(&o));
}

/// Held by tests that count shed requests: the metrics are per process, shared by every
/// server a test starts.
pub static SHEDDING: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// The value of an unlabelled Prometheus counter or gauge in `text`.
pub fn metric(text: &str, name: &str) -> f64 {
    text.lines()
        .find_map(|l| l.strip_prefix(name)?.strip_prefix(' ')?.trim().parse().ok())
        .unwrap_or_else(|| panic!("no metric {name} in\n{text}"))
}

pub struct Server {
    pub base: String,
    pub grpc: String,
    pub agent: ureq::Agent,
    /// The server's core, to wait on what no request can ask (a transport's open connections).
    pub app: std::sync::Arc<App>,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

pub struct Reply {
    pub status: u16,
    pub body: Value,
    pub retry_after: Option<String>,
}

/// What sessions of a [`spawn`]ed server that name no policy get.
pub const SESSION_POLICY: &str = "e2an-basic";

pub fn spawn(tweak: impl FnOnce(&mut ServiceConfig)) -> Server {
    let mut config = ServiceConfig {
        maps_dir: maps_dir(),
        models_dir: PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models"),
        store: "memory".into(),
        // sessions that name no policy decide as the greedy model, which an offline episode
        // replays exactly (the shipped default, the plan, is tested as such in plan.rs)
        session_policy: Some(SESSION_POLICY.into()),
        ..Default::default()
    };
    tweak(&mut config);
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let (addr_tx, addr_rx) = std::sync::mpsc::channel();
    let thread = std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
        rt.block_on(async move {
            let app = App::open(config).await.expect("app starts");
            let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
            let grpc = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
            addr_tx.send((listener.local_addr().unwrap(), grpc.local_addr().unwrap(), app.clone())).unwrap();
            let listeners = mrta_service::Listeners { http: listener, grpc: Some(grpc), metrics: None };
            mrta_service::serve(listeners, app, async {
                let _ = stopped.await;
            })
            .await
            .unwrap();
        });
    });
    let (addr, grpc, app) = addr_rx.recv().unwrap();
    let agent = agent();
    Server {
        base: format!("http://{addr}"),
        grpc: format!("http://{grpc}"),
        agent,
        app,
        stop: Some(stop),
        thread: Some(thread),
    }
}

pub fn reply(r: Result<ureq::http::Response<ureq::Body>, ureq::Error>) -> Reply {
    let mut r = r.expect("the server answers");
    let status = r.status().as_u16();
    let retry_after = r.headers().get("retry-after").map(|v| v.to_str().unwrap().to_string());
    let text = r.body_mut().read_to_string().unwrap();
    let body = if text.is_empty() {
        Value::Null
    } else {
        serde_json::from_str(&text).unwrap_or(Value::String(text))
    };
    Reply { status, body, retry_after }
}

impl Server {
    pub fn get(&self, path: &str) -> Reply {
        reply(self.agent.get(&format!("{}{path}", self.base)).call())
    }

    pub fn post(&self, path: &str, body: &Value) -> Reply {
        let url = format!("{}{path}", self.base);
        reply(self.agent.post(&url).content_type("application/json").send(body.to_string()))
    }

    pub fn post_text(&self, path: &str, body: &str) -> Reply {
        let url = format!("{}{path}", self.base);
        reply(self.agent.post(&url).content_type("text/plain").send(body))
    }

    pub fn delete(&self, path: &str) -> Reply {
        reply(self.agent.delete(&format!("{}{path}", self.base)).call())
    }

    /// Stops accepting, drains what is in flight, and waits for the server to end.
    pub fn shutdown(mut self) {
        let _ = self.stop.take().map(|s| s.send(()));
        let _ = self.thread.take().map(|t| t.join());
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.stop.take().map(|s| s.send(()));
    }
}

/// A `basic` instance on a bundled map, as the API takes it, and the same instance locally.
pub fn instance(map: &str, robots: usize, tasks: usize, seed: u64) -> (Value, Instance) {
    let grid = shipped(&format!("{map}.map"));
    let mut p = Preset::Basic.params();
    (p.robots, p.tasks) = (robots, tasks);
    let spec = generate_instance(Preset::Basic, &p, &grid, map, seed).unwrap();
    let mut body = serde_json::to_value(&spec).unwrap();
    let obj = body.as_object_mut().unwrap();
    obj.remove("map");
    obj.insert("map_id".into(), json!(map));
    let local = Instance::new(spec, &routing(grid), &DistanceCache::default()).unwrap();
    (body, local)
}

pub fn with(mut body: Value, key: &str, value: Value) -> Value {
    body.as_object_mut().unwrap().insert(key.into(), value);
    body
}

pub fn error_of(r: &Reply) -> (&str, Option<&str>) {
    (r.body["error"]["code"].as_str().unwrap_or("?"), r.body["error"]["field"].as_str())
}

/// Drives a live session the way a fleet would: each robot reports idle when its task ends
/// ([`IdleReplay`]). With the reported times equal to the predicted ones it is the offline
/// episode of `local`. Returns the number of idle events sent.
pub fn drive(s: &Server, id: &str, first: &Value, local: &Instance) -> usize {
    let mut queue = idle_queue(local, first);
    let mut events = 0;
    while let Some((robot, time)) = queue.next_idle() {
        let r = s.post(
            &format!("/v1/sessions/{id}/events"),
            &json!({"type": "idle", "robot": robot, "time": time}),
        );
        assert_eq!(r.status, 200, "{:?}", r.body);
        events += 1;
        for a in r.body["assignments"].as_array().unwrap() {
            assert_eq!(a["time"].as_f64(), Some(time));
        }
        owe_idle(&mut queue, &r.body["assignments"]);
    }
    events
}

/// The idle reports `local`'s robots owe after a session's creation answered `first`.
pub fn idle_queue(local: &Instance, first: &Value) -> IdleReplay {
    let mut queue = IdleReplay::new(local.robots.iter().map(|r| r.id.clone()));
    owe_idle(&mut queue, first);
    queue
}

/// Each robot `assignments` (an answer's JSON) gives a task owes an idle report when it ends.
pub fn owe_idle(queue: &mut IdleReplay, assignments: &Value) {
    for a in assignments.as_array().unwrap().iter().filter(|a| a["task"].is_string()) {
        queue.assigned(a["robot"].as_str().unwrap(), a["finish"].as_f64());
    }
}

/// Waits until `done` holds (polling), failing with `what` after 30 s: tests wait on
/// conditions, never on guessed durations.
pub fn wait_until(what: &str, mut done: impl FnMut() -> bool) {
    let started = std::time::Instant::now();
    while !done() {
        assert!(started.elapsed() < std::time::Duration::from_secs(30), "timed out waiting until {what}");
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
}

impl Server {
    /// A gauge or counter of the server's `/metrics`.
    pub fn metric(&self, name: &str) -> f64 {
        metric(self.get("/metrics").body.as_str().unwrap(), name)
    }

    /// Waits until a request is being answered (it holds a concurrency slot).
    pub fn wait_for_request_in_flight(&self) {
        wait_until("a request is in flight", || self.metric("mrta_requests_in_flight") >= 1.0);
    }
}

/// A child process killed when the test lets go of it, passing or failing.
pub struct KillOnDrop(pub std::process::Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// An HTTP client that returns 4xx and 5xx answers instead of failing on them.
pub fn agent() -> ureq::Agent {
    ureq::Agent::config_builder().http_status_as_error(false).build().into()
}
