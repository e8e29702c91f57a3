//! A dispatcher at the operator page, in headless Chromium against a real server: the actions
//! (add, cancel, pin or restrict a task) change the session as the API would, a refusal shows
//! the server's own message, and the page's history (from the store) survives a reload and a
//! server restart on SQLite.

use std::time::Duration;

use chromiumoxide::Page;
use chromiumoxide::layout::Point;
use serde_json::{Value, json};

use crate::browser::{Chromium, chromium_path, eval, first_idle, runtime, session, wait_for};
use crate::helpers::{Server, spawn};

const WITHIN: Duration = Duration::from_secs(10);

/// A free cell of session `id`'s map with no task on it and no robot within 4 cells.
fn quiet_cell(s: &Server, id: &str) -> [u64; 2] {
    let map = s.get(&format!("/v1/sessions/{id}/map")).body;
    let view = s.get(&format!("/v1/sessions/{id}")).body;
    let cell = |v: &Value| [v[0].as_u64().unwrap(), v[1].as_u64().unwrap()];
    let taken: Vec<[u64; 2]> = view["tasks"].as_array().unwrap().iter().map(|t| cell(&t["cell"])).collect();
    let robots: Vec<[u64; 2]> = view["robots"].as_array().unwrap().iter().map(|r| cell(&r["cell"])).collect();
    let rows = map["rows"].as_array().unwrap();
    for (y, row) in rows.iter().enumerate().skip(2) {
        for (x, c) in row.as_str().unwrap().chars().enumerate().skip(2) {
            let here = [x as u64, y as u64];
            let near = |r: &[u64; 2]| r[0].abs_diff(here[0]) <= 4 && r[1].abs_diff(here[1]) <= 4;
            if c == '.' && !taken.contains(&here) && !robots.iter().any(near) {
                return here;
            }
        }
    }
    panic!("no quiet cell")
}

/// Where cell `[x, y]` of the map is on the screen (CSS pixels of the viewport).
async fn on_screen(page: &Page, [x, y]: [u64; 2]) -> Point {
    let js = "(() => { const b = document.getElementById('overlay').getBoundingClientRect(); \
              const v = document.getElementById('overlay').viewBox.baseVal; \
              return [b.left, b.top, b.width / v.width, b.height / v.height]; })()";
    let box_: Vec<f64> = serde_json::from_value(eval(page, js).await).unwrap();
    Point { x: box_[0] + (x as f64 + 0.5) * box_[2], y: box_[1] + (y as f64 + 0.5) * box_[3] }
}

/// Types `text` into the field `selector`, replacing what it held.
async fn fill(page: &Page, selector: &str, text: &str) {
    eval(page, &format!("document.querySelector('{selector}').value = ''")).await;
    page.find_element(selector).await.unwrap().click().await.unwrap().type_str(text).await.unwrap();
}

async fn click(page: &Page, selector: &str) {
    page.find_element(selector).await.unwrap().click().await.unwrap();
}

/// Session `id`'s task `task`, as the API shows it (null once it is gone).
fn task_of(s: &Server, id: &str, task: &str) -> Value {
    let view = s.get(&format!("/v1/sessions/{id}")).body;
    view["tasks"].as_array().unwrap().iter().find(|t| t["id"] == task).cloned().unwrap_or(Value::Null)
}

#[test]
fn a_dispatcher_adds_restricts_and_cancels_a_task_and_sees_a_refusal() {
    let Some(path) = chromium_path() else { return };
    let s = spawn(|_| {});
    let (id, _) = session(&s, 31);
    let cell = quiet_cell(&s, &id);
    runtime().block_on(async {
        let chromium = Chromium::launch(path, (1400, 1100)).await;
        let page = chromium.open(&format!("{}/ui/sessions/{id}", s.base)).await;
        wait_for(&page, "document.body.dataset.renders >= 1", WITHIN).await;

        // add: a click on the map gives the cell, the form the rest
        page.click(on_screen(&page, cell).await).await.unwrap();
        let picked = eval(
            &page,
            "[...new FormData(document.getElementById('add-task'))].map(([k, v]) => k + '=' + v).join(' ')",
        )
        .await;
        let picked = picked.as_str().unwrap();
        assert!(picked.contains(&format!("x={} y={}", cell[0], cell[1])), "{picked}");
        fill(&page, "#add-task [name=id]", "dock-7").await;
        fill(&page, "#add-task [name=deadline]", "1234").await;
        click(&page, "#add-task button[type=submit]").await;
        wait_for(&page, "document.querySelector('[data-task=\"dock-7\"]')", WITHIN).await;
        let added = task_of(&s, &id, "dock-7");
        assert_eq!(
            (&added["cell"], &added["deadline"], &added["workload"]),
            (&json!(cell), &json!(1234.0), &json!(10.0))
        );
        let done = eval(&page, "document.getElementById('act-done').textContent").await;
        assert!(done.as_str().unwrap().starts_with("Task dock-7 added"), "{done}");

        // the same id again: the server refuses, and the page shows its message
        fill(&page, "#add-task [name=id]", "dock-7").await;
        fill(&page, "#add-task [name=x]", &cell[0].to_string()).await;
        fill(&page, "#add-task [name=y]", &cell[1].to_string()).await;
        click(&page, "#add-task button[type=submit]").await;
        wait_for(&page, "document.getElementById('act-problem').textContent", WITHIN).await;
        let shown = eval(&page, "document.getElementById('act-problem').textContent").await;
        let again = json!({"type": "task_added", "time": 0.0,
            "task": {"id": "dock-7", "cell": cell, "workload": 10.0, "payload": 0, "deadline": 1234.0}});
        let refused = s.post(&format!("/v1/sessions/{id}/events"), &again);
        assert_eq!(refused.status, 409, "{:?}", refused.body);
        let message = refused.body["error"]["message"].as_str().unwrap();
        assert!(shown.as_str().unwrap().contains(message), "{shown} does not show {message:?}");

        // pick it on the map, restrict it to two robots, then pin it to one
        click(&page, "[data-task=\"dock-7\"]").await;
        wait_for(&page, "!document.getElementById('task-actions').hidden", WITHIN).await;
        let info = eval(&page, "document.getElementById('task-info').textContent").await;
        assert!(info.as_str().unwrap().starts_with("dock-7: pending"), "{info}");
        for robot in ["r1", "r4"] {
            click(&page, &format!("#robot-picks input[value={robot}]")).await;
        }
        fill(&page, "#priority", "3").await;
        click(&page, "#constrain-task").await;
        wait_for(&page, "document.getElementById('task-info').textContent.includes('only r1, r4')", WITHIN)
            .await;
        let restricted = task_of(&s, &id, "dock-7");
        assert_eq!((&restricted["robots"], &restricted["priority"]), (&json!(["r1", "r4"]), &json!(3.0)));
        click(&page, "#robot-picks input[value=r1]").await;
        click(&page, "#constrain-task").await;
        wait_for(&page, "document.getElementById('task-info').textContent.includes('only r4')", WITHIN).await;
        assert_eq!(task_of(&s, &id, "dock-7")["robots"], json!(["r4"]), "pinned to r4");

        // cancel it
        click(&page, "#cancel-task").await;
        wait_for(&page, "!document.querySelector('[data-task=\"dock-7\"]')", WITHIN).await;
        assert_eq!(task_of(&s, &id, "dock-7"), Value::Null);
        assert!(eval(&page, "document.getElementById('task-actions').hidden").await == json!(true));

        // each action is one event in the session's log, in the page's list
        let view = s.get(&format!("/v1/sessions/{id}")).body;
        assert_eq!(view["seq"], 4, "added, restricted, pinned, cancelled");
        wait_for(&page, "document.getElementById('events').children.length == 4", WITHIN).await;
        let errors = chromium.errors();
        assert!(errors.iter().all(|e| e.contains("409")), "only the refusal was an error: {errors:?}");
    });
}

/// The page's event list: each item's text.
async fn listed(page: &Page) -> Vec<String> {
    let js = "[...document.querySelectorAll('#events li')].map(li => li.textContent)";
    serde_json::from_value(eval(page, js).await).unwrap()
}

#[test]
fn the_page_shows_the_sessions_history_after_a_reload_and_a_restart() {
    let Some(path) = chromium_path() else { return };
    let dir = tempfile::tempdir().unwrap();
    let store = crate::store::sqlite(dir.path());
    let s = spawn(|c| c.store = store.clone());
    let (id, created) = session(&s, 32);
    // four robots report idle before anyone looks
    first_idle(&s, &id, &created, 4);
    let history = runtime().block_on(async {
        let chromium = Chromium::launch(path.clone(), (1400, 1100)).await;
        let page = chromium.open(&format!("{}/ui/sessions/{id}", s.base)).await;
        wait_for(&page, "document.getElementById('events').children.length == 4", WITHIN).await;
        let shown = listed(&page).await;
        let seqs: Vec<&str> = shown.iter().map(|t| t.split(' ').next().unwrap()).collect();
        assert_eq!(seqs, ["#4", "#3", "#2", "#1"], "newest first: {shown:?}");
        assert!(shown.iter().all(|t| t.contains(" idle")), "{shown:?}");
        // numbered once: by the event's seq, not by the list
        let marker =
            eval(&page, "getComputedStyle(document.querySelector('#events li')).listStyleType").await;
        assert_eq!(marker, json!("none"));

        // one more, live; then a reload shows all five
        let added = json!({"type": "task_added", "time": 1.0, "task": task_at(&s, &id)});
        assert_eq!(s.post(&format!("/v1/sessions/{id}/events"), &added).status, 200);
        wait_for(&page, "document.getElementById('events').children.length == 5", WITHIN).await;
        page.reload().await.unwrap();
        wait_for(&page, "document.getElementById('events').children.length == 5", WITHIN).await;
        assert_eq!(chromium.errors(), Vec::<String>::new());
        listed(&page).await
    });
    assert!(history[0].starts_with("#5 ") && history[0].contains("task late-order added"), "{history:?}");
    s.shutdown();

    // the server restarts on the same store: the page has the same history
    let s = spawn(|c| c.store = store.clone());
    runtime().block_on(async {
        let chromium = Chromium::launch(path, (1400, 1100)).await;
        let page = chromium.open(&format!("{}/ui/sessions/{id}", s.base)).await;
        wait_for(&page, "document.getElementById('events').children.length == 5", WITHIN).await;
        assert_eq!(listed(&page).await, history);
        assert_eq!(eval(&page, "document.body.dataset.seq").await, json!("5"));
        assert_eq!(chromium.errors(), Vec::<String>::new());
    });
}

/// A new task at a free cell of session `id`'s map.
fn task_at(s: &Server, id: &str) -> Value {
    let cell = quiet_cell(s, id);
    json!({"id": "late-order", "cell": cell, "workload": 5.0, "payload": 0, "deadline": 900.0})
}
