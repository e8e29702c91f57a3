//! The operator page in a real browser: headless Chromium (Debian's `chromium`; `.ci/run`
//! installs it) driven over the DevTools protocol (chromiumoxide), against a real server.
//! Without Chromium the tests skip, saying so (CI fails on a skip).

use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use chromiumoxide::cdp::browser_protocol::log::{EnableParams, EventEntryAdded, LogEntryLevel};
use chromiumoxide::cdp::js_protocol::runtime::{
    ConsoleApiCalledType, EventConsoleApiCalled, EventExceptionThrown,
};
use chromiumoxide::handler::viewport::Viewport;
use chromiumoxide::page::ScreenshotParams;
use chromiumoxide::{Browser, BrowserConfig, Page};
use serde_json::{Value, json};
use tokio_stream::StreamExt;

use crate::helpers::{Server, instance, mrta, skipped, spawn, stderr, with};

/// The Chromium to drive: `MRTA_CHROMIUM`, else Debian's.
pub fn chromium_path() -> Option<PathBuf> {
    let path = std::env::var_os("MRTA_CHROMIUM").map_or(PathBuf::from("/usr/bin/chromium"), PathBuf::from);
    if path.exists() {
        Some(path)
    } else {
        skipped(&format!(
            "browser: no Chromium at {} (apt-get install chromium, or set MRTA_CHROMIUM)",
            path.display()
        ));
        None
    }
}

/// A headless Chromium with a profile of its own, and the messages its pages logged as errors.
pub struct Chromium {
    browser: Browser,
    _profile: tempfile::TempDir,
    pub errors: Arc<Mutex<Vec<String>>>,
}

impl Chromium {
    pub async fn launch(path: PathBuf, (width, height): (u32, u32)) -> Self {
        let profile = tempfile::tempdir().unwrap();
        let viewport = Viewport { width, height, ..Viewport::default() };
        let config = BrowserConfig::builder()
            .chrome_executable(path)
            .no_sandbox()
            .new_headless_mode()
            .user_data_dir(profile.path())
            .window_size(width, height)
            .viewport(viewport)
            // this machine's network is closed: no background traffic, no GPU
            .args(["--disable-gpu", "--disable-quic", "--disable-component-update", "--no-first-run"])
            .launch_timeout(Duration::from_secs(60))
            .build()
            .unwrap();
        let (browser, mut handler) = Browser::launch(config).await.expect("Chromium starts");
        tokio::spawn(async move { while handler.next().await.is_some() {} });
        Self { browser, _profile: profile, errors: Arc::default() }
    }

    /// A page at `url`, its console errors, uncaught exceptions and error log entries (failed
    /// loads, refused by the content security policy) collected into `errors`.
    pub async fn open(&self, url: &str) -> Page {
        let page = self.browser.new_page("about:blank").await.unwrap();
        page.execute(EnableParams::default()).await.unwrap();
        let mut console = page.event_listener::<EventConsoleApiCalled>().await.unwrap();
        let mut thrown = page.event_listener::<EventExceptionThrown>().await.unwrap();
        let mut logged = page.event_listener::<EventEntryAdded>().await.unwrap();
        let errors = self.errors.clone();
        tokio::spawn(async move {
            loop {
                let error = tokio::select! {
                    Some(e) = console.next() => (e.r#type == ConsoleApiCalledType::Error)
                        .then(|| format!("console.error: {:?}", e.args.iter().map(|a| a.value.clone()).collect::<Vec<_>>())),
                    Some(e) = thrown.next() => Some(format!("uncaught: {:?}", e.exception_details)),
                    Some(e) = logged.next() => (e.entry.level == LogEntryLevel::Error)
                        .then(|| format!("log: {} ({:?})", e.entry.text, e.entry.url)),
                    else => break,
                };
                if let Some(error) = error {
                    errors.lock().unwrap().push(error);
                }
            }
        });
        page.goto(url).await.unwrap();
        page
    }

    pub fn errors(&self) -> Vec<String> {
        self.errors.lock().unwrap().clone()
    }
}

/// `expression` in the page, as JSON.
pub async fn eval(page: &Page, expression: &str) -> Value {
    let result = page.evaluate(expression).await.unwrap_or_else(|e| panic!("{expression}: {e}"));
    result.value().cloned().unwrap_or(Value::Null)
}

/// Waits until `condition` (JavaScript) holds in the page, for at most `within`; how long it took.
pub async fn wait_for(page: &Page, condition: &str, within: Duration) -> Duration {
    let started = Instant::now();
    loop {
        if eval(page, &format!("Boolean({condition})")).await == json!(true) {
            return started.elapsed();
        }
        assert!(started.elapsed() < within, "not within {within:?}: {condition}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// The ids that elements matching `selector` carry in attribute `attr`, sorted.
async fn ids(page: &Page, selector: &str, attr: &str) -> Vec<String> {
    let js =
        format!("[...document.querySelectorAll('{selector}')].map(e => e.getAttribute('{attr}')).sort()");
    serde_json::from_value(eval(page, &js).await).unwrap()
}

/// A 7-robot / 100-task session (edf) and its state.
pub fn session(s: &Server, seed: u64) -> (String, Value) {
    let (body, _) = instance("maze-100-c10", 7, 100, seed);
    let created = s.post("/v1/sessions", &with(body, "policy", json!("edf")));
    assert_eq!(created.status, 201, "{:?}", created.body);
    let id = created.body["id"].as_str().unwrap().to_string();
    (id, created.body)
}

/// The first `n` robots to finish their first tasks report idle then, in order.
pub fn first_idle(s: &Server, id: &str, created: &Value, n: usize) {
    let mut first: Vec<&Value> =
        created["assignments"].as_array().unwrap().iter().filter(|a| a["task"].is_string()).collect();
    first.sort_by(|a, b| a["finish"].as_f64().partial_cmp(&b["finish"].as_f64()).unwrap());
    for a in first.iter().take(n) {
        let idle = json!({"type": "idle", "robot": a["robot"], "time": a["finish"]});
        assert_eq!(s.post(&format!("/v1/sessions/{id}/events"), &idle).status, 200);
    }
}

pub fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap()
}

#[test]
fn the_page_shows_every_robot_and_pending_task_and_follows_each_event() {
    let Some(path) = chromium_path() else { return };
    let s = spawn(|_| {});
    let (id, created) = session(&s, 21);
    runtime().block_on(async {
        let chromium = Chromium::launch(path, (1400, 1100)).await;
        // the list shows the session, linking to its page
        let list = chromium.open(&format!("{}/ui/", s.base)).await;
        wait_for(&list, &format!("document.querySelector('[data-session=\"{id}\"] a')"), Duration::from_secs(20)).await;

        let page = chromium.open(&format!("{}/ui/sessions/{id}", s.base)).await;
        wait_for(&page, "document.body.dataset.renders >= 1", Duration::from_secs(20)).await;
        let view = s.get(&format!("/v1/sessions/{id}")).body;
        let robots: Vec<String> = {
            let mut r: Vec<String> = view["robots"].as_array().unwrap().iter().map(|r| r["id"].as_str().unwrap().into()).collect();
            r.sort();
            r
        };
        assert_eq!(ids(&page, "[data-robot]", "data-robot").await, robots);
        let handed: Vec<&str> = created["assignments"].as_array().unwrap().iter().filter_map(|a| a["task"].as_str()).collect();
        let mut pending: Vec<String> = view["tasks"].as_array().unwrap().iter().map(|t| t["id"].as_str().unwrap().to_string()).filter(|t| !handed.contains(&t.as_str())).collect();
        pending.sort();
        assert_eq!(ids(&page, "[data-task][data-state=pending]", "data-task").await, pending);
        assert_eq!(eval(&page, "document.getElementById('policy').textContent").await, json!("edf"));

        // an event posted to the session is on the page within 2 s: a new task, then a robot
        // reporting idle takes one (the page follows the watch stream, it does not poll)
        let rush = json!({"type": "task_added", "time": 1.0,
            "task": {"id": "rush-order", "cell": view["tasks"][0]["cell"], "workload": 5.0, "payload": 0, "deadline": 2000.0}});
        let posted = Instant::now();
        assert_eq!(s.post(&format!("/v1/sessions/{id}/events"), &rush).status, 200);
        let took = wait_for(&page, "document.querySelector('[data-task=\"rush-order\"]')", Duration::from_secs(2)).await;
        eprintln!("a new task was on the page {:?} after it was posted ({took:?} of waiting)", posted.elapsed());
        let first = created["assignments"].as_array().unwrap().iter().find(|a| a["task"].is_string()).unwrap();
        let idle = json!({"type": "idle", "robot": first["robot"], "time": first["finish"]});
        let reply = s.post(&format!("/v1/sessions/{id}/events"), &idle);
        assert_eq!(reply.status, 200, "{:?}", reply.body);
        let next = reply.body["assignments"][0]["task"].as_str().unwrap();
        wait_for(&page, "document.body.dataset.seq == 2", Duration::from_secs(2)).await;
        let state = eval(&page, &format!("document.querySelector('[data-task=\"{next}\"]').dataset.state")).await;
        assert_eq!(state, json!("assigned"), "{next} is shown handed out");
        let logged = eval(&page, "document.getElementById('events').children.length").await;
        assert_eq!(logged, json!(2), "both events are in the page's list");

        // deleted: the page says so
        assert_eq!(s.delete(&format!("/v1/sessions/{id}")).status, 204);
        wait_for(&page, "!document.getElementById('gone').hidden", Duration::from_secs(10)).await;
        assert_eq!(chromium.errors(), Vec::<String>::new(), "the pages logged errors");
    });
}

/// A plan session's page shows a plan landed between events without waiting for the next
/// event: the watch stream's `plan` note makes it read the session again.
#[test]
fn the_page_shows_a_plan_improved_between_events() {
    let Some(path) = chromium_path() else { return };
    // owed search for as long as the test may wait: at idle priority it may get little CPU here
    let s = spawn(|c| c.improve.session_ms = 600_000);
    let (body, _) = instance("maze-100-c10", 3, 60, 46);
    let created = s.post("/v1/sessions", &with(body, "policy", json!("plan:budget_ms=2")));
    assert_eq!(created.status, 201, "{:?}", created.body);
    let id = created.body["id"].as_str().unwrap().to_string();
    runtime().block_on(async {
        let chromium = Chromium::launch(path, (1400, 1100)).await;
        let page = chromium.open(&format!("{}/ui/sessions/{id}", s.base)).await;
        wait_for(&page, "document.body.dataset.renders >= 1", Duration::from_secs(20)).await;
        let improved = "Number(document.getElementById('plan-box').dataset.improvements) >= 2";
        wait_for(&page, improved, Duration::from_secs(30)).await;
        assert_eq!(eval(&page, "document.body.dataset.seq").await, json!("0"), "no event came");
        let shown = eval(&page, "document.getElementById('plan-box').dataset.improvements").await;
        let now = s.get(&format!("/v1/sessions/{id}")).body["plan"]["improvements"].as_u64().unwrap();
        assert!(shown.as_str().unwrap().parse::<u64>().unwrap() <= now, "{shown} shown, {now} now");
        assert_eq!(chromium.errors(), Vec::<String>::new(), "the page logged errors");
    });
}

#[test]
fn with_keys_the_page_asks_for_the_key_and_never_puts_it_in_a_url() {
    let Some(path) = chromium_path() else { return };
    let dir = tempfile::tempdir().unwrap();
    let keys = dir.path().join("keys.toml");
    let out = mrta(&["keys", "new", "--tenant", "depot", "--file", keys.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
    let key = String::from_utf8(out.stdout).unwrap().lines().last().unwrap().to_string();
    let s = spawn(|c| c.keys_file = Some(keys.clone()));
    let (body, _) = instance("maze-100-c10", 3, 20, 22);
    let url = format!("{}/v1/sessions", s.base);
    let created = crate::helpers::reply(
        s.agent.post(&url).header("authorization", &format!("Bearer {key}")).send_json(with(
            body,
            "policy",
            json!("edf"),
        )),
    );
    assert_eq!(created.status, 201, "{:?}", created.body);
    let id = created.body["id"].as_str().unwrap().to_string();
    runtime().block_on(async {
        let chromium = Chromium::launch(path, (1200, 900)).await;
        let page = chromium.open(&format!("{}/ui/", s.base)).await;
        wait_for(&page, "document.getElementById('key')?.open", Duration::from_secs(20)).await;
        let input = page.find_element("#key input").await.unwrap();
        input.click().await.unwrap().type_str(&key).await.unwrap().press_key("Enter").await.unwrap();
        wait_for(
            &page,
            &format!("document.querySelector('[data-session=\"{id}\"]')"),
            Duration::from_secs(20),
        )
        .await;
        // the session's page reads the key from this browser session: no prompt again
        page.goto(format!("{}/ui/sessions/{id}", s.base)).await.unwrap();
        wait_for(&page, "document.body.dataset.renders >= 1", Duration::from_secs(20)).await;
        assert_eq!(eval(&page, "Boolean(document.getElementById('key')?.open)").await, json!(false));
        let urls =
            eval(&page, "[location.href, ...performance.getEntries().map(e => e.name)].join(' ')").await;
        let urls = urls.as_str().unwrap();
        assert!(urls.contains("/v1/sessions/") && !urls.contains(&key), "a key in a URL: {urls}");
        assert_eq!(eval(&page, "sessionStorage.length").await, json!(1));
        assert_eq!(
            eval(&page, "localStorage.length").await,
            json!(0),
            "the key is kept for the session only"
        );
        // the 401s before the key was given are the only errors the browser logged
        let errors = chromium.errors();
        assert!(errors.iter().all(|e| e.contains("401")), "{errors:?}");
    });
}

/// The screenshot in the README: a 7/100 session a few events in (on SQLite, so the page
/// lists them from the store), one task picked. Written to
/// target/tmp/operator-view.png; with MRTA_SCREENSHOT_OUT set, there too (the README's copy is
/// made with `MRTA_SCREENSHOT_OUT=docs/figures/operator-view.png`).
#[test]
fn a_screenshot_of_a_seven_robot_session() {
    let Some(path) = chromium_path() else { return };
    let dir = tempfile::tempdir().unwrap();
    let s = spawn(|c| c.store = crate::store::sqlite(dir.path()));
    let (id, created) = session(&s, 23);
    // a few robots report idle, so the page has history, routes and a live forecast
    first_idle(&s, &id, &created, 4);
    let png = runtime().block_on(async {
        let chromium = Chromium::launch(path, (1400, 1000)).await;
        let page = chromium.open(&format!("{}/ui/sessions/{id}", s.base)).await;
        wait_for(&page, "document.body.dataset.seq == 4", Duration::from_secs(20)).await;
        wait_for(&page, "document.getElementById('events').children.length == 4", Duration::from_secs(20))
            .await;
        let cell = eval(&page, "document.querySelector('[data-task]').getAttribute('cx')").await;
        assert!(cell.is_string(), "tasks are drawn");
        let pending =
            eval(&page, "document.querySelector('[data-task][data-state=pending]').dataset.task").await;
        page.find_element(&format!("[data-task=\"{}\"]", pending.as_str().unwrap()))
            .await
            .unwrap()
            .click()
            .await
            .unwrap();
        wait_for(&page, "!document.getElementById('task-actions').hidden", Duration::from_secs(20)).await;
        let png = page.screenshot(ScreenshotParams::builder().full_page(true).build()).await.unwrap();
        assert_eq!(chromium.errors(), Vec::<String>::new());
        png
    });
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "a PNG");
    assert!(png.len() > 20_000, "a page with something on it: {} bytes", png.len());
    let out = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("operator-view.png");
    std::fs::write(&out, &png).unwrap();
    if let Some(docs) = std::env::var_os("MRTA_SCREENSHOT_OUT") {
        std::fs::write(docs, &png).unwrap();
    }
}
