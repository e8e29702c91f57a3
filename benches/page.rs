//! How fast the operator page renders a big session in headless Chromium (docs/BENCHMARKS.md,
//! issue 19: 100 robots / 1,000 tasks under 1 s). A server runs in this process (memory store,
//! the bundled maps); per size, a session (edf), then 5 fresh page loads, each timed from
//! navigation to its first complete render (the API reads included), with the render's own
//! JavaScript time, and 5 events, each timed from posting to the page showing it.
//!
//! `cargo bench --bench page` (Chromium from MRTA_CHROMIUM, else /usr/bin/chromium).

use std::path::PathBuf;
use std::time::{Duration, Instant};

use chromiumoxide::{Browser, BrowserConfig, Page};
use mrta_core::map::{MapLimits, parse_map};
use mrta_core::problem::{Preset, generate_instance};
use mrta_service::{App, ServiceConfig};
use serde_json::{Value, json};
use tokio_stream::StreamExt;

const ROUNDS: usize = 5;

fn main() {
    let chromium =
        std::env::var_os("MRTA_CHROMIUM").map_or(PathBuf::from("/usr/bin/chromium"), PathBuf::from);
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    rt.block_on(async {
        let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
        let config = ServiceConfig {
            maps_dir: root.join("maps"),
            models_dir: root.join("models"),
            store: "memory".into(),
            ..Default::default()
        };
        let app = App::open(config).await.expect("the app starts");
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let base = format!("http://{}", listener.local_addr().unwrap());
        let listeners = mrta_service::Listeners { http: listener, grpc: None, metrics: None };
        tokio::spawn(mrta_service::serve(listeners, app, std::future::pending()));

        let profile = tempfile::tempdir().unwrap();
        let config = BrowserConfig::builder()
            .chrome_executable(chromium)
            .no_sandbox()
            .new_headless_mode()
            .user_data_dir(profile.path())
            .window_size(1400, 1100)
            .args(["--disable-gpu", "--disable-quic", "--disable-component-update"])
            .build()
            .unwrap();
        let (browser, mut handler) = Browser::launch(config).await.expect("Chromium starts");
        tokio::spawn(async move { while handler.next().await.is_some() {} });

        let client = api::Client::new(&base);
        for (robots, tasks) in [(7, 100), (100, 1000)] {
            let id = client.session(robots, tasks).await;
            let (mut loads, mut renders, mut events) = (Vec::new(), Vec::new(), Vec::new());
            for round in 0..ROUNDS {
                let page = browser.new_page("about:blank").await.unwrap();
                let started = Instant::now();
                page.goto(format!("{base}/ui/sessions/{id}")).await.unwrap();
                until(&page, "document.body.dataset.renders >= 1").await;
                loads.push(started.elapsed().as_secs_f64() * 1e3);
                renders.push(eval(&page, "Number(document.body.dataset.renderMs)").await.as_f64().unwrap());
                let seq = eval(&page, "Number(document.body.dataset.seq)").await.as_u64().unwrap();
                let started = Instant::now();
                client.add_task(&id, round).await;
                until(&page, &format!("document.body.dataset.seq == {}", seq + 1)).await;
                events.push(started.elapsed().as_secs_f64() * 1e3);
                page.close().await.unwrap();
            }
            println!(
                "{robots}/{tasks}: first render p50 {:.0} ms (max {:.0}), of it rendering {:.0} ms; an event on the page p50 {:.0} ms (max {:.0})",
                median(&loads),
                max(&loads),
                median(&renders),
                median(&events),
                max(&events)
            );
        }
    });
}

async fn eval(page: &Page, js: &str) -> Value {
    page.evaluate(js).await.unwrap().value().cloned().unwrap_or(Value::Null)
}

async fn until(page: &Page, condition: &str) {
    let started = Instant::now();
    while eval(page, &format!("Boolean({condition})")).await != json!(true) {
        assert!(started.elapsed() < Duration::from_secs(60), "never: {condition}");
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

fn median(v: &[f64]) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn max(v: &[f64]) -> f64 {
    v.iter().copied().fold(f64::MIN, f64::max)
}

/// The few API calls the bench makes, over a blocking client on the blocking pool.
mod api {
    use super::*;

    pub struct Client {
        base: String,
    }

    impl Client {
        pub fn new(base: &str) -> Self {
            Self { base: base.to_string() }
        }

        async fn post(&self, path: &str, body: Value) -> Value {
            let url = format!("{}{path}", self.base);
            tokio::task::spawn_blocking(move || {
                let mut r = ureq::post(&url).send_json(body).expect("the server answers");
                r.body_mut().read_json::<Value>().unwrap()
            })
            .await
            .unwrap()
        }

        /// A basic session of `robots` and `tasks` on the bundled maze, deciding with edf.
        pub async fn session(&self, robots: usize, tasks: usize) -> String {
            let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
            let text = std::fs::read_to_string(root.join("maps/maze-100-c10.map")).unwrap();
            let grid = parse_map(
                &text,
                std::path::Path::new("maze"),
                MapLimits { max_width: 1024, max_height: 1024 },
            )
            .unwrap();
            let mut p = Preset::Basic.params();
            (p.robots, p.tasks) = (robots, tasks);
            let spec = generate_instance(Preset::Basic, &p, &grid, "maze-100-c10", 1).unwrap();
            let mut body = serde_json::to_value(&spec).unwrap();
            let obj = body.as_object_mut().unwrap();
            obj.remove("map");
            obj.insert("map_id".into(), json!("maze-100-c10"));
            obj.insert("policy".into(), json!("edf"));
            let created = self.post("/v1/sessions", body).await;
            created["id"].as_str().unwrap_or_else(|| panic!("{created}")).to_string()
        }

        pub async fn add_task(&self, id: &str, n: usize) {
            let event = json!({"type": "task_added", "time": 1.0 + n as f64,
                "task": {"id": format!("bench-{n}"), "cell": [1, 1], "workload": 5.0, "payload": 0, "deadline": 5000.0}});
            self.post(&format!("/v1/sessions/{id}/events"), event).await;
        }
    }
}
