//! `mrta loadtest` against a real server: the capacity search and the session-creation mix.

use serde_json::Value;

use std::process::Command;

use crate::helpers::{maps_dir, mrta, spawn};

/// `mrta loadtest --find-max` against `base` with short probes of `seconds`; its JSON.
fn find_max(base: &str, seconds: &str, extra: &[&str]) -> Value {
    let map = maps_dir().join("maze-100-c10.map");
    let mut args = vec!["loadtest", "--http", base, "--map", map.to_str().unwrap(), "--policy", "edf"];
    args.extend(["--sessions", "4", "--rate", "20", "--duration", seconds, "--warmup", "0.2", "--json"]);
    args.extend(["--find-max", "--search-s", "20", "--runs", "1"]);
    args.extend(extra);
    let o = mrta(&args);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    // one progress line per probe
    let c: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(
        stderr.lines().filter(|l| l.starts_with("probe at ")).count(),
        c["probes"].as_array().unwrap().len()
    );
    c
}

#[test]
fn find_max_ramps_within_its_probes_and_counts_the_creation_mix() {
    let s = spawn(|_| {});
    let c = find_max(&s.base, "1.2", &["--slo-p99-ms", "500", "--max-probes", "3", "--create-rate", "4"]);
    let probes = c["probes"].as_array().unwrap();
    assert_eq!(probes.len(), 3, "{c}");
    // 20 events a second are well within this server; each pass doubles the next rate (a
    // probe slowed by the other tests running beside this one may fail: then it halves)
    assert_eq!((probes[0]["rate"].as_f64(), &probes[0]["pass"]), (Some(20.0), &Value::Bool(true)), "{c}");
    for w in probes.windows(2) {
        let (rate, next) = (w[0]["rate"].as_f64().unwrap(), w[1]["rate"].as_f64().unwrap());
        assert!(next != rate && (w[0]["pass"] == true) == (next > rate), "{c}");
    }
    let best = probes.iter().filter(|p| p["pass"] == true).map(|p| p["rate"].as_f64().unwrap());
    assert_eq!(c["max_rate"].as_f64(), best.reduce(f64::max), "{c}");
    assert!(c["p99_ms"].as_f64().unwrap() > 0.0 && c["p99_ms"].as_f64().unwrap() <= 500.0, "{c}");
    for p in probes {
        // four workers' sessions and about four creations a second beside them, timed
        let r = &p["report"];
        assert!(r["sessions_created"].as_u64().unwrap() >= 6, "{r}");
        assert!(r["create_p50_ms"].as_f64().unwrap() > 0.0, "{r}");
    }
}

#[test]
fn find_max_stops_below_the_rate_a_quota_refuses() {
    // the tenant may send 30 events a second: past it, 429s fail the probe (at 40/s a probe
    // of 2 s sends 80 events, 10 more than the bucket's 10 + 2 x 30; at 20/s, 40)
    let s = spawn(|c| {
        c.quotas.events_per_s = 30.0;
        c.quotas.events_burst = 10.0;
    });
    let c = find_max(&s.base, "2", &["--slo-p99-ms", "500", "--max-probes", "4"]);
    let max = c["max_rate"].as_f64().unwrap();
    assert!((20.0..40.0).contains(&max), "{c}");
    let failed = c["failed_at"].as_f64().unwrap();
    assert!(failed > max, "{c}");
    let refused = c["probes"].as_array().unwrap().iter().find(|p| p["rate"] == failed).unwrap();
    assert!(refused["why"].as_str().unwrap().contains("quota_exceeded"), "{refused}");
}

#[test]
fn a_warm_up_as_long_as_the_run_is_refused_before_any_request() {
    // no server: the arguments are checked first
    let o = mrta(&["loadtest", "--http", "http://127.0.0.1:9", "--duration", "2", "--warmup", "2"]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("--warmup 2: must be at least 0 and shorter than --duration 2"), "{stderr}");
}

#[test]
fn a_load_test_gates_ci_by_its_exit_code_and_runs_from_any_folder() {
    let s = spawn(|_| {});
    let elsewhere = tempfile::tempdir().unwrap();
    // the bundled map by its id (the default), from a folder that is not the repository
    let run = |extra: &[&str]| {
        let mut args =
            vec!["loadtest", "--http", &s.base, "--policy", "edf", "--sessions", "2", "--rate", "20"];
        args.extend(["--warmup", "0.3"]);
        args.extend(extra);
        let o = Command::new(env!("CARGO_BIN_EXE_mrta"))
            .args(&args)
            .current_dir(elsewhere.path())
            .output()
            .unwrap();
        (
            o.status.code(),
            String::from_utf8_lossy(&o.stdout).into_owned(),
            String::from_utf8_lossy(&o.stderr).into_owned(),
        )
    };
    let (code, out, err) =
        run(&["--duration", "1.5", "--threshold", "error_rate<=0", "--threshold", "p99_ms<=5000"]);
    assert_eq!(code, Some(0), "{out}{err}");
    assert!(
        out.contains("threshold error_rate<=0: ok") && out.contains("threshold p99_ms<=5000: ok"),
        "{out}"
    );
    assert!(!out.contains("session creation"), "nothing timed, no line: {out}");
    let (code, out, err) = run(&["--duration", "1.5", "--threshold", "p99_ms<=0.0001"]);
    assert_eq!(code, Some(1), "{out}{err}");
    assert!(
        out.contains("threshold p99_ms<=0.0001: FAIL")
            && err.contains("thresholds missed: p99_ms<=0.0001 was"),
        "{err}"
    );
    let (code, _, err) = run(&["--threshold", "p99<=5"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("unknown metric") && err.contains("p99_ms"), "{err}");
    let (code, _, err) = run(&["--map", "atlantis"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("--map atlantis") && err.contains("maze-100-c10"),
        "it lists the bundled maps: {err}"
    );
    // the search: each probe's runs kept, and a rate under the one expected fails the gate
    let search =
        ["--find-max", "--duration", "1", "--max-probes", "1", "--runs", "3", "--slo-p99-ms", "5000"];
    let (code, out, err) = run(&[&search[..], &["--expect-min-rate", "1000000", "--json"]].concat());
    assert_eq!(code, Some(1), "{out}{err}");
    assert!(err.contains("under --expect-min-rate 1000000"), "{err}");
    let c: Value = serde_json::from_str(&out).unwrap();
    let probe = &c["probes"][0];
    assert_eq!(probe["runs"].as_array().unwrap().len(), 3, "{c}");
    let spread = probe["p99_spread_ms"].as_array().unwrap();
    assert!(
        spread[0].as_f64() <= probe["report"]["p99_ms"].as_f64()
            && probe["report"]["p99_ms"].as_f64() <= spread[1].as_f64(),
        "{c}"
    );
    let (code, _, err) = run(&[&search[..], &["--expect-min-rate", "1"]].concat());
    assert_eq!(code, Some(0), "{err}");
}

#[test]
fn a_grpc_load_test_deletes_each_session_it_is_done_with() {
    // sessions of 3 tasks run out within the run, so each worker makes many; the tenant may
    // hold 4 at once: each one kept would soon be refused
    let s = spawn(|c| c.quotas.sessions = 4);
    let o = mrta(&[
        "loadtest",
        "--http",
        &s.base,
        "--grpc",
        &s.grpc,
        "--policy",
        "edf",
        "--sessions",
        "2",
        "--robots",
        "2",
        "--tasks",
        "3",
        "--rate",
        "200",
        "--duration",
        "2",
        "--warmup",
        "0.2",
        "--json",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    let report: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(report["sessions_created"].as_u64().unwrap() > 8, "{report}");
    assert_eq!(report["errors"], 0, "{report}");
    assert_eq!(s.get("/v1/sessions").body["sessions"], serde_json::json!([]), "none left behind");
}

/// Played in scaled real time, a load test reports each finished session's share of tasks on
/// time by instance; with a policy that the clock cannot change (edf), live is exactly what
/// `mrta eval` does offline on `mrta scenario gen`'s instances of the same map, size and seed.
#[test]
fn a_clocked_load_test_reports_the_share_on_time_that_eval_finds_offline() {
    let s = spawn(|_| {});
    let size = ["--robots", "3", "--tasks", "20", "--seed", "7"];
    let mut args = vec!["loadtest", "--http", &s.base, "--policy", "edf", "--sessions", "2", "--json"];
    args.extend(["--clock-ms-per-unit", "0.5", "--duration", "6", "--warmup", "0"]);
    args.extend(size);
    let o = mrta(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let report: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(report["errors"], 0, "{report}");
    let live = report["on_time"]["instances"].as_array().unwrap();
    assert!(live.len() >= 8, "every instance (2 sessions x 4) ran to its end: {report}");

    let set = tempfile::tempdir().unwrap();
    let map = maps_dir().join("maze-100-c10.map");
    let mut generate = vec!["scenario", "gen", "--preset", "basic", "--map", map.to_str().unwrap()];
    generate.extend(["--count", "8", "--out", set.path().to_str().unwrap()]);
    generate.extend(size);
    assert!(mrta(&generate).status.success());
    let csv = set.path().join("edf.csv");
    let eval = ["eval", "--policy", "edf", set.path().to_str().unwrap(), "--csv", csv.to_str().unwrap()];
    assert!(mrta(&eval).status.success());
    let offline: Vec<f64> = std::fs::read_to_string(&csv)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(4).unwrap().parse().unwrap())
        .collect();
    let mut expected = 0.0;
    for x in live {
        let k = x["instance"].as_u64().unwrap() as usize;
        assert_eq!(x["on_time"].as_f64(), Some(offline[k]), "instance {k}: live {x}, offline {}", offline[k]);
        expected += offline[k] / live.len() as f64;
    }
    assert!((report["on_time"]["mean"].as_f64().unwrap() - expected).abs() < 1e-9, "{report}");
}
