//! The rollout policy: never worse than its base policy, the same live as offline, and named
//! with its options in the catalog and the API.

use mrta_core::policy::{Catalog, Device, run_episode};
use serde_json::json;

use crate::helpers::{basic_instance, drive, error_of, instance, spawn, with};

fn catalog() -> Catalog {
    Catalog::open(std::path::Path::new("models"), Device::Cpu, false)
}

#[test]
fn a_rollout_is_never_worse_than_its_base_policy_and_sometimes_better() {
    let catalog = catalog();
    let mut gained = 0;
    for seed in 0..6 {
        let inst = basic_instance("maze-100-c10.map", 3, 40, 900 + seed);
        for base in ["edf", "nearest", "bigmrta"] {
            let (_, mut alone) = catalog.build(Some(base), 0).unwrap();
            let want = run_episode(&inst, alone.as_mut()).unwrap();
            let name = format!("rollout:guide=nearest,base={base},k=3");
            let (_, mut rollout) = catalog.build(Some(&name), 0).unwrap();
            let got = run_episode(&inst, rollout.as_mut()).unwrap();
            got.validate(&inst).unwrap();
            assert_eq!(got.policy, name);
            assert!(
                got.success >= want.success,
                "seed {seed}, {name}: {} on time, {base} alone {}",
                got.success,
                want.success
            );
            gained += usize::from(got.success > want.success);
        }
    }
    assert!(gained > 0, "the rollout never did better than its base policy");
}

#[test]
fn a_model_as_the_base_makes_the_rollout_never_worse_than_the_model_alone() {
    // a model decides from the state alone, so it is as sequentially consistent as a heuristic
    let catalog = catalog();
    for seed in 0..2 {
        let inst = basic_instance("maze-100-c10.map", 3, 30, 950 + seed);
        let (_, mut alone) = catalog.build(Some("e2an-scarce-fast"), 0).unwrap();
        let want = run_episode(&inst, alone.as_mut()).unwrap();
        let name = "rollout:guide=nearest,base=e2an-scarce-fast,k=2";
        let chosen = catalog.choose(Some(name), 1).unwrap();
        assert_eq!(chosen, name, "a model base is kept as named");
        let (_, mut rollout) = catalog.build(Some(name), 0).unwrap();
        let got = run_episode(&inst, rollout.as_mut()).unwrap();
        got.validate(&inst).unwrap();
        assert!(
            got.success >= want.success,
            "seed {seed}: {} on time, the model alone {}",
            got.success,
            want.success
        );
    }
    let err = catalog.choose(Some("rollout:base=e2an-payload"), 1).unwrap_err().to_string();
    assert!(err.contains("e2an-payload"), "a base trained for other payload types is refused: {err}");
}

#[test]
fn with_one_candidate_a_rollout_is_its_base_policy() {
    let catalog = catalog();
    let inst = basic_instance("warehouse-100-s10.map", 4, 30, 5);
    let (_, mut base) = catalog.build(Some("bigmrta"), 0).unwrap();
    let (_, mut rollout) = catalog.build(Some("rollout:guide=edf,base=bigmrta,k=1"), 0).unwrap();
    let (a, b) = (run_episode(&inst, base.as_mut()).unwrap(), run_episode(&inst, rollout.as_mut()).unwrap());
    assert_eq!(a.robots, b.robots);
}

#[test]
fn a_live_rollout_session_decides_as_the_offline_episode() {
    let s = spawn(|_| {});
    let (body, local) = instance("warehouse-100-s10", 4, 30, 17);
    let created = s.post("/v1/sessions", &with(body, "policy", json!("rollout:k=3")));
    assert_eq!(created.status, 201, "{:?}", created.body);
    let id = created.body["id"].as_str().unwrap();
    let view = s.get(&format!("/v1/sessions/{id}"));
    // the guide resolved to the bundled model that fits, every option spelled out
    let name = "rollout:guide=e2an-basic,base=bigmrta,k=3";
    assert_eq!(view.body["policy"], name, "{:?}", view.body);
    drive(&s, id, &created.body["assignments"], &local);
    let view = s.get(&format!("/v1/sessions/{id}"));
    let live: mrta_core::sim::Schedule = serde_json::from_value(view.body["schedule"].clone()).unwrap();
    let (_, mut offline) = catalog().build(Some(name), 0).unwrap();
    assert_eq!(live.robots, run_episode(&local, offline.as_mut()).unwrap().robots);
}

#[test]
fn the_api_lists_the_rollout_with_its_options_and_names_a_bad_one() {
    let s = spawn(|_| {});
    let listed = s.get("/v1/policies");
    let rollout =
        listed.body["policies"].as_array().unwrap().iter().find(|p| p["name"] == "rollout").cloned();
    let rollout = rollout.expect("rollout listed");
    assert_eq!(rollout["kind"], "rollout");
    for option in ["guide", "base", "k", "budget_ms"] {
        assert!(rollout["options"][option]["help"].is_string(), "{option}: {rollout}");
    }
    let (body, _) = instance("warehouse-100-s10", 2, 10, 1);
    for (policy, says) in
        [("rollout:k=0", "k=\"0\""), ("rollout:base=random", "base"), ("rollout:guide=nope", "nope")]
    {
        let r = s.post("/v1/sessions", &with(body.clone(), "policy", json!(policy)));
        assert!(r.status == 400 || r.status == 404, "{policy}: {} {:?}", r.status, r.body);
        let message = r.body["error"]["message"].as_str().unwrap_or_default();
        assert!(message.contains(says), "{policy}: {message}");
        if r.status == 400 {
            assert_eq!(error_of(&r).1, Some("policy"), "{policy}: {:?}", r.body);
        }
    }
}

#[test]
fn a_solve_with_a_budget_is_never_worse_than_greedy_and_says_how_it_spent_it() {
    let s = spawn(|_| {});
    let (body, local) = instance("maze-100-c10", 3, 60, 33);
    let body = with(body, "policy", json!("edf"));
    let greedy = s.post("/v1/solve", &body);
    assert_eq!(greedy.status, 200, "{:?}", greedy.body);
    assert!(greedy.body.get("search").is_none(), "no budget, no search");
    let searched = s.post("/v1/solve", &with(body.clone(), "budget_ms", json!(300)));
    assert_eq!(searched.status, 200, "{:?}", searched.body);
    let schedule: mrta_core::sim::Schedule = serde_json::from_value(searched.body.clone()).unwrap();
    schedule.validate(&local).unwrap();
    assert_eq!(schedule.policy, "edf");
    let search = &searched.body["search"];
    let attempts = search["attempts"].as_array().unwrap();
    assert_eq!(attempts[0]["method"], "greedy");
    assert_eq!(attempts[0]["success"], greedy.body["success"]);
    assert!(attempts.len() >= 3, "300 ms leaves time for a rollout and local search: {search}");
    let last = attempts.last().unwrap()["method"].as_str().unwrap();
    assert!(last.starts_with("local search: "), "the search ends with local search: {search}");
    let best = &attempts[search["best"].as_u64().unwrap() as usize];
    assert_eq!(best["success"], searched.body["success"]);
    assert!(attempts.iter().all(|a| a["success"].as_u64() <= best["success"].as_u64()), "{search}");
    assert!(schedule.success >= greedy.body["success"].as_u64().unwrap() as usize);

    // 40 s is within the 60 s a search may take, but past the request's 30 s timeout
    for bad in [json!(0), json!(-5), json!(1e9), json!("soon"), json!(40_000)] {
        let r = s.post("/v1/solve", &with(body.clone(), "budget_ms", bad.clone()));
        assert_eq!((r.status, error_of(&r).1), (400, Some("budget_ms")), "{bad}: {:?}", r.body);
    }
    let r = s.post("/v1/sessions", &with(body, "budget_ms", json!(100)));
    assert_eq!((r.status, error_of(&r).1), (400, Some("budget_ms")), "{:?}", r.body);
}

#[test]
fn local_search_improves_a_poor_schedule_and_keeps_it_valid() {
    use mrta_core::policy::local_search::improve;
    let inst = basic_instance("maze-100-c10.map", 3, 40, 77);
    let (_, mut random) = catalog().build(Some("random"), 3).unwrap();
    let start = run_episode(&inst, random.as_mut()).unwrap();
    let deadline = std::time::Instant::now() + std::time::Duration::from_millis(200);
    let (found, stats) = improve(&inst, &start, deadline, 0);
    let found = found.expect("a random schedule can be improved");
    found.validate(&inst).unwrap();
    assert_eq!(found.policy, start.policy);
    assert!(found.success > start.success, "{} on time, from {}", found.success, start.success);
    assert!(stats.improved > 0 && stats.tried >= stats.improved, "{stats:?}");
    // every task the start scheduled is still scheduled, once
    let tasks = |s: &mrta_core::sim::Schedule| {
        let mut t: Vec<String> =
            s.robots.iter().flat_map(|r| r.visits.iter().map(|v| v.task.clone())).collect();
        t.sort();
        t
    };
    assert_eq!(tasks(&found), tasks(&start));
}

#[test]
fn mrta_solve_and_eval_with_a_budget_search() {
    let dir = tempfile::tempdir().unwrap();
    let map = crate::helpers::maps_dir().join("maze-100-c10.map");
    let out = dir.path().to_str().unwrap();
    let args = ["scenario", "gen", "--preset", "basic", "--map", map.to_str().unwrap(), "--count", "1"];
    let o = crate::helpers::mrta(&[&args[..], &["--robots", "3", "--tasks", "50", "--out", out]].concat());
    assert!(o.status.success(), "{}", crate::helpers::stderr(&o));
    let file = dir.path().join("instance-0000.json");
    let o = crate::helpers::mrta(&["solve", "--policy", "edf", "--budget-ms", "200", file.to_str().unwrap()]);
    assert!(o.status.success(), "{}", crate::helpers::stderr(&o));
    let reply: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(reply["search"]["attempts"][0]["method"], "greedy", "{reply}");
    assert_eq!(reply["search"]["budget_ms"], 200.0);
    let o = crate::helpers::mrta(&["solve", "--policy", "edf", "--budget-ms", "0", file.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}", crate::helpers::stderr(&o));
    // `mrta eval --budget-ms` solves each instance so, and is never worse than the greedy eval
    let mean = |extra: &[&str]| {
        let o = crate::helpers::mrta(&[&["eval", "--policy", "edf", out][..], extra].concat());
        assert!(o.status.success(), "{}", crate::helpers::stderr(&o));
        let summary: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        summary["success_rate"]["mean"].as_f64().unwrap()
    };
    let (greedy, searched) = (mean(&[]), mean(&["--budget-ms", "150"]));
    assert!(searched >= greedy, "eval --budget-ms {searched}, greedy {greedy}");
    let o = crate::helpers::mrta(&["eval", "--policy", "edf", out, "--budget-ms", "soon"]);
    assert_eq!(o.status.code(), Some(2), "{}", crate::helpers::stderr(&o));
}

/// A policy as slow as a model on a slow machine: EDF, a millisecond a decision.
struct SlowEdf;

impl mrta_core::policy::Policy for SlowEdf {
    fn name(&self) -> &str {
        "slow-edf"
    }

    fn choose(
        &mut self,
        state: &mrta_core::sim::SimState<'_>,
        robot: usize,
    ) -> Result<Option<usize>, mrta_core::policy::PolicyError> {
        std::thread::sleep(std::time::Duration::from_millis(1));
        mrta_core::policy::Edf.choose(state, robot)
    }
}

#[test]
fn a_budget_the_greedy_pass_cannot_fit_answers_with_the_heuristics_and_cancels_it() {
    // On a slow machine the model's greedy pass can take longer than the whole budget: the
    // search plays EDF and BiG-MRTA first (milliseconds), gives the greedy pass up when the
    // budget ends and answers with the better of the two.
    use mrta_core::policy::{BigMrta, Budget, Edf, EpisodeError, Policy, RandomPolicy, anytime_solve};
    // the guide is a fresh copy of the policy: the greedy pass runs on one
    let slow = || Ok::<_, EpisodeError>(Box::new(SlowEdf) as Box<dyn Policy>);
    let guide = || Ok::<_, EpisodeError>(Box::new(Edf) as Box<dyn Policy>);
    let budget = || Budget::from_now(std::time::Duration::from_millis(20)); // greedy: 60 ms or more
    for seed in 0..3 {
        let inst = basic_instance("maze-100-c10.map", 3, 60, 500 + seed);
        let (got, report) = anytime_solve(&inst, &mut SlowEdf, slow, budget()).unwrap();
        got.validate(&inst).unwrap();
        assert_eq!(got.policy, "slow-edf");
        let methods: Vec<&str> = report.attempts.iter().map(|a| a.method.as_str()).collect();
        // local search may have the moment the greedy pass gave back
        assert_eq!(methods[..2], ["edf", "bigmrta"], "seed {seed}");
        assert!(methods[2..].iter().all(|m| m.starts_with("local search")), "seed {seed}: {methods:?}");
        let cancelled: Vec<&str> = report.cancelled.iter().map(|c| c.method.as_str()).collect();
        assert_eq!(cancelled, ["greedy"], "seed {seed}");
        assert!(report.attempts.iter().all(|a| a.ms >= 0.0 && a.at_ms >= a.ms), "{report:?}");
        for mut alone in [Box::new(BigMrta) as Box<dyn Policy>, Box::new(Edf)] {
            let want = run_episode(&inst, alone.as_mut()).unwrap();
            assert!(
                got.success >= want.success,
                "seed {seed}: {} on time, {} {}",
                got.success,
                alone.name(),
                want.success
            );
        }
    }
    // a heuristic's own search does not play it twice: its episode is the greedy one
    let inst = basic_instance("maze-100-c10.map", 3, 60, 500);
    let (_, report) = anytime_solve(&inst, &mut Edf, guide, budget()).unwrap();
    let methods: Vec<&str> = report.attempts.iter().take(2).map(|a| a.method.as_str()).collect();
    assert_eq!(methods, ["greedy", "bigmrta"]);
    // on an instance whose BiG-MRTA and greedy episodes take far longer than the budget, both
    // are given up at its end: the search answers with EDF's episode, the floor
    let big = basic_instance("maze-100-c10.map", 12, 600, 9);
    let tiny = Budget::from_now(std::time::Duration::from_nanos(1));
    let (got, report) = anytime_solve(&big, &mut RandomPolicy::new(1), guide, tiny).unwrap();
    let methods: Vec<&str> = report.attempts.iter().map(|a| a.method.as_str()).collect();
    assert_eq!(methods, ["edf"]);
    let cancelled: Vec<&str> = report.cancelled.iter().map(|c| c.method.as_str()).collect();
    assert_eq!(cancelled, ["bigmrta", "greedy"]);
    assert_eq!((got.success, got.policy.as_str()), (report.attempts[0].success, "random"));
}
