//! A session's forecast: the rest of the episode as its own policy would play it, without
//! changing the session; driven at the predicted times, the session does exactly that.

use serde_json::{Value, json};

use crate::helpers::{drive, error_of, instance, spawn, with};

/// (robot, task, finish) of every visit of a schedule or of a forecast's tasks.
fn visits(schedule: &Value) -> Vec<(String, String, f64)> {
    let mut out: Vec<(String, String, f64)> = schedule["robots"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|r| {
            let robot = r["id"].as_str().unwrap().to_string();
            r["visits"].as_array().unwrap().iter().map(move |v| {
                (robot.clone(), v["task"].as_str().unwrap().to_string(), v["finish"].as_f64().unwrap())
            })
        })
        .collect();
    out.sort_by(|a, b| a.1.cmp(&b.1));
    out
}

#[test]
fn a_forecast_predicts_the_episode_and_changes_nothing() {
    let s = spawn(|_| {});
    for policy in ["edf", "e2an-basic"] {
        let (body, local) = instance("maze-100-c10", 3, 30, 41);
        let created = s.post("/v1/sessions", &with(body, "policy", json!(policy)));
        assert_eq!(created.status, 201, "{:?}", created.body);
        let id = created.body["id"].as_str().unwrap();
        let before = s.get(&format!("/v1/sessions/{id}"));
        let forecast = s.get(&format!("/v1/sessions/{id}/forecast"));
        assert_eq!(forecast.status, 200, "{:?}", forecast.body);
        let f = &forecast.body;
        assert_eq!(f["policy"], policy);
        assert_eq!(
            s.get(&format!("/v1/sessions/{id}")).body,
            before.body,
            "{policy}: the forecast changed the session"
        );

        // the first tasks are current; every other task is forecast, once
        let first = created.body["assignments"].as_array().unwrap();
        let assigned = first.iter().filter(|a| a["task"].is_string()).count();
        let tasks = f["tasks"].as_array().unwrap();
        assert_eq!(tasks.len() + assigned + f["unassigned"].as_array().unwrap().len(), local.tasks.len());
        assert_eq!(f["on_time"].as_u64().unwrap() + f["late"].as_u64().unwrap(), tasks.len() as u64);
        for t in tasks {
            let slack = t["deadline"].as_f64().unwrap() - t["finish"].as_f64().unwrap();
            assert!((t["slack"].as_f64().unwrap() - slack).abs() < 1e-9, "{t}");
            assert_eq!(t["on_time"].as_bool().unwrap(), slack >= 0.0, "{t}");
        }
        let robots = f["robots"].as_array().unwrap();
        assert_eq!(robots.len(), local.robots.len());
        let sequenced: usize = robots.iter().map(|r| r["sequence"].as_array().unwrap().len()).sum();
        assert_eq!(sequenced, tasks.len());

        // driven at the predicted times, the session does what the forecast said
        drive(&s, id, &created.body["assignments"], &local);
        let done = s.get(&format!("/v1/sessions/{id}"));
        let happened = visits(&done.body["schedule"]);
        let mut predicted: Vec<(String, String, f64)> = (first.iter().filter(|a| a["task"].is_string()))
            .map(|a| {
                (
                    a["robot"].as_str().unwrap().into(),
                    a["task"].as_str().unwrap().into(),
                    a["finish"].as_f64().unwrap(),
                )
            })
            .chain(tasks.iter().map(|t| {
                (
                    t["robot"].as_str().unwrap().into(),
                    t["task"].as_str().unwrap().into(),
                    t["finish"].as_f64().unwrap(),
                )
            }))
            .collect();
        predicted.sort_by(|a, b| a.1.cmp(&b.1));
        assert_eq!(happened, predicted, "{policy}: the episode went another way than forecast");
        // at the end nothing is left to forecast
        let last = s.get(&format!("/v1/sessions/{id}/forecast"));
        assert_eq!(last.body["tasks"], json!([]), "{:?}", last.body);
    }
    let missing = s.get("/v1/sessions/s-nosuchsession/forecast");
    assert_eq!((missing.status, error_of(&missing).0), (404, "not_found"), "{:?}", missing.body);
}

#[test]
fn each_robot_on_a_task_has_a_shortest_route_to_it() {
    let s = spawn(|_| {});
    let (body, local) = instance("maze-100-c10", 3, 30, 43);
    let created = s.post("/v1/sessions", &with(body, "policy", json!("edf")));
    let id = created.body["id"].as_str().unwrap();
    let routes = s.get(&format!("/v1/sessions/{id}/routes"));
    assert_eq!(routes.status, 200, "{:?}", routes.body);
    let routes = routes.body["robots"].as_array().unwrap();
    let assigned =
        created.body["assignments"].as_array().unwrap().iter().filter(|a| a["task"].is_string()).count();
    assert_eq!(routes.len(), assigned);
    for r in routes {
        let robot = local.robots.iter().position(|x| x.id == r["robot"]).unwrap();
        let task = local.tasks.iter().position(|x| x.id == r["task"]).unwrap();
        let cells: Vec<(i64, i64)> = (r["route"].as_array().unwrap().iter())
            .map(|c| (c[0].as_i64().unwrap(), c[1].as_i64().unwrap()))
            .collect();
        let at = |c: mrta_core::map::Cell| (c.x as i64, c.y as i64);
        assert_eq!(cells.first(), Some(&at(local.robots[robot].cell)), "{r}");
        assert_eq!(cells.last(), Some(&at(local.tasks[task].cell)), "{r}");
        // one step at a time, and as long as the exact distance
        let mut length = 0.0;
        for w in cells.windows(2) {
            let (dx, dy) = ((w[1].0 - w[0].0).abs(), (w[1].1 - w[0].1).abs());
            assert!(dx <= 1 && dy <= 1 && dx + dy > 0, "{r}: a jump from {:?} to {:?}", w[0], w[1]);
            length += if dx + dy == 2 { std::f64::consts::SQRT_2 } else { 1.0 };
        }
        let want = local.distances.robot_task.get(robot, task).unwrap();
        assert!((length - want).abs() < 1e-6, "{r}: {length} cells long, the distance is {want}");
    }
    let missing = s.get("/v1/sessions/s-nosuchsession/routes");
    assert_eq!(missing.status, 404);
}

#[test]
fn a_forecast_is_kept_until_the_next_event_and_no_longer() {
    let s = spawn(|_| {});
    let (body, _) = instance("maze-100-c10", 3, 30, 43);
    let created = s.post("/v1/sessions", &with(body, "policy", json!("edf")));
    let id = created.body["id"].as_str().unwrap();
    let path = format!("/v1/sessions/{id}/forecast");
    let first = s.get(&path).body;
    assert_eq!(s.get(&path).body, first, "the same state, the same forecast");
    // the first robot to finish reports idle: the task it gets leaves the forecast
    let a = created.body["assignments"].as_array().unwrap().iter().find(|a| a["task"].is_string()).unwrap();
    let idle = json!({"type": "idle", "robot": a["robot"], "time": a["finish"]});
    let reply = s.post(&format!("/v1/sessions/{id}/events"), &idle);
    assert_eq!(reply.status, 200, "{:?}", reply.body);
    let given = reply.body["assignments"][0]["task"].as_str().unwrap();
    let tasks = |f: &Value| {
        f["tasks"]
            .as_array()
            .unwrap()
            .iter()
            .map(|t| t["task"].as_str().unwrap().to_string())
            .collect::<Vec<_>>()
    };
    assert!(tasks(&first).contains(&given.to_string()));
    let after = s.get(&path).body;
    assert!(!tasks(&after).contains(&given.to_string()), "{given} is current now, not forecast");
    assert_eq!(tasks(&after).len() + 1, tasks(&first).len());
}
