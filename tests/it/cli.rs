use std::path::{Path, PathBuf};
use std::process::Output;

use mrta_core::map::DistanceCache;
use mrta_core::problem::{Instance, load_instance, read_spec};
use mrta_core::sim::Schedule;

use crate::helpers::{gen_set, maps_dir, mrta, stderr};

/// Exit code 2 and a one-line message that contains `needle`.
fn assert_bad_input(o: &Output, needle: &str) {
    let err = stderr(o);
    assert_eq!(o.status.code(), Some(2), "stderr: {err}");
    assert_eq!(err.trim_end().lines().count(), 1, "one line: {err}");
    assert!(err.contains(needle), "{err:?} should mention {needle:?}");
}

#[test]
fn maps_show_reports_size_free_cells_and_components() {
    let o = mrta(&["maps", "show", maps_dir().join("random-100-d20.map").to_str().unwrap()]);
    assert!(o.status.success());
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("100 x 100 (10000 cells)"), "{text}");
    assert!(text.contains("free cells  8049"), "{text}");
    assert!(text.contains("components  17 (largest: 8030 cells)"), "{text}");
}

#[test]
fn bad_files_and_arguments_exit_2_with_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.map");
    std::fs::write(&bad, "type octile\nheight 2\nwidth 2\nmap\n..\n.x\n").unwrap();
    assert_bad_input(
        &mrta(&["maps", "show", bad.to_str().unwrap()]),
        "bad.map:6:2: unknown cell character 'x'",
    );
    assert_bad_input(&mrta(&["solve", "--policy", "edf", "/no/such.json"]), "/no/such.json: cannot read");
    let bad_json = dir.path().join("i.json");
    std::fs::write(&bad_json, "{\"map\": 3}").unwrap();
    assert_bad_input(&mrta(&["solve", "--policy", "edf", bad_json.to_str().unwrap()]), "i.json:1:");
    assert_bad_input(
        &mrta(&["eval", "--policy", "edf", dir.path().join("empty").to_str().unwrap()]),
        "cannot read folder",
    );
    let o = mrta(&[
        "maps",
        "gen",
        "maze",
        "--corridor",
        "0",
        "--out",
        dir.path().join("m.map").to_str().unwrap(),
    ]);
    assert_bad_input(&o, "corridor 0");
    // clap's own usage errors also exit 2
    assert_eq!(mrta(&["solve", "--policy", "simplex", "x.json"]).status.code(), Some(2));
    assert_eq!(mrta(&["maps", "fit", "x.map", "--fit", "100", "--out", "y.map"]).status.code(), Some(2));
}

#[test]
fn help_explains_every_command() {
    let o = mrta(&["--help"]);
    assert!(o.status.success());
    let text = String::from_utf8_lossy(&o.stdout);
    // the "Commands:" section, one "  NAME  description" line each (not the examples' text)
    let commands: Vec<(&str, &str)> = (text.lines())
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| l.starts_with("  "))
        .filter_map(|l| l.trim().split_once(' ').map(|(name, help)| (name, help.trim())))
        .collect();
    let names: Vec<&str> = commands.iter().map(|c| c.0).collect();
    assert_eq!(
        names,
        [
            "maps", "scenario", "solve", "serve", "health", "keys", "loadtest", "bench", "eval", "replay",
            "label", "help"
        ]
    );
    assert!(commands.iter().all(|(_, help)| !help.is_empty()), "{commands:?}");
    let o = mrta(&["scenario", "gen", "--help"]);
    assert!(String::from_utf8_lossy(&o.stdout).contains("--with-distances"));
}

#[test]
fn scenario_gen_then_solve_prints_a_valid_schedule() {
    let dir = tempfile::tempdir().unwrap();
    gen_set(dir.path(), &[]);
    let file = dir.path().join("instance-0002.json");
    assert!(dir.path().join("map.map").is_file());
    let o = mrta(&["solve", "--policy", "bigmrta", file.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let schedule: Schedule = serde_json::from_slice(&o.stdout).unwrap();
    let inst = load_instance(&file, &DistanceCache::default()).unwrap();
    schedule.validate(&inst).unwrap();
    assert_eq!(schedule.policy, "bigmrta");
    assert_eq!(schedule.tasks, 20);
}

#[test]
fn with_distances_fills_the_same_matrices_the_map_gives() {
    let (plain, full) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    gen_set(plain.path(), &[]);
    gen_set(full.path(), &["--with-distances"]);
    for i in 0..4 {
        let name = format!("instance-{i:04}.json");
        assert!(read_spec(&plain.path().join(&name)).unwrap().distances.is_none());
        assert!(read_spec(&full.path().join(&name)).unwrap().distances.is_some());
        let cache = DistanceCache::default();
        let a: Instance = load_instance(&plain.path().join(&name), &cache).unwrap();
        let b: Instance = load_instance(&full.path().join(&name), &cache).unwrap();
        assert_eq!(a.distances, b.distances, "{name}");
        assert_eq!(a.tasks, b.tasks, "same seed, same instance");
    }
}

#[test]
fn eval_summarises_and_writes_one_csv_row_per_instance() {
    let dir = tempfile::tempdir().unwrap();
    gen_set(dir.path(), &[]);
    let csv = dir.path().join("out.csv");
    let jsonl = dir.path().join("schedules.jsonl");
    let o = mrta(&[
        "eval",
        "--policy",
        "edf",
        dir.path().to_str().unwrap(),
        "--csv",
        csv.to_str().unwrap(),
        "--schedules",
        jsonl.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let summary: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(summary["policy"], "edf");
    assert_eq!(summary["instances"], 4);
    let rates = &summary["success_rate"];
    for k in ["median", "q1", "q3", "mean", "min", "max"] {
        let v = rates[k].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&v), "{k} = {v}");
    }
    assert!(rates["min"].as_f64() <= rates["q1"].as_f64() && rates["q3"].as_f64() <= rates["max"].as_f64());
    let text = std::fs::read_to_string(&csv).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 5);
    assert_eq!(lines[0], "instance,tasks,success,success_rate,weighted_success_rate,reward,unassigned,ms");
    assert!(lines[1].starts_with("instance-0000.json,20,"), "{}", lines[1]);
    // one schedule per instance, in file order, each valid
    let schedules = std::fs::read_to_string(&jsonl).unwrap();
    assert_eq!(schedules.lines().count(), 4);
    for (i, line) in schedules.lines().enumerate() {
        let s: Schedule = serde_json::from_str(line).unwrap();
        let file = dir.path().join(format!("instance-{i:04}.json"));
        s.validate(&load_instance(&file, &DistanceCache::default()).unwrap()).unwrap();
    }
    // the mean in the summary is the mean of the rows
    let mean: f64 =
        lines[1..].iter().map(|l| l.split(',').nth(3).unwrap().parse::<f64>().unwrap()).sum::<f64>() / 4.0;
    assert!((mean - rates["mean"].as_f64().unwrap()).abs() < 1e-12);
}

#[test]
fn label_follows_the_plans_given_and_records_the_teacher_s_choice_at_each_decision() {
    let dir = tempfile::tempdir().unwrap();
    gen_set(dir.path(), &[]);
    let (set, path) = (dir.path().to_str().unwrap(), |name: &str| dir.path().join(name));
    let o = mrta(&["eval", "--policy", "edf", set, "--schedules", path("edf.jsonl").to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let edf: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    // EDF's episodes as plans, one line per instance
    let schedules: Vec<Schedule> = (std::fs::read_to_string(path("edf.jsonl")).unwrap().lines())
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let plans: Vec<String> = (schedules.iter().enumerate())
        .map(|(i, s)| {
            let plans: serde_json::Map<String, serde_json::Value> = (s.robots.iter())
                .map(|r| (r.id.clone(), r.visits.iter().map(|v| v.task.clone()).collect()))
                .collect();
            serde_json::json!({"instance": format!("instance-{i:04}.json"), "plans": plans}).to_string()
        })
        .collect();
    std::fs::write(path("follow.jsonl"), plans.join("\n")).unwrap();
    let (follow, out) = (path("follow.jsonl"), path("labels.jsonl"));
    let args = [
        "label",
        set,
        "--follow",
        follow.to_str().unwrap(),
        "--teacher",
        "nearest",
        "--out",
        out.to_str().unwrap(),
    ];
    let o = mrta(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    let followed: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(followed["success_rate"], edf["success_rate"], "the episodes followed are EDF's");
    let lines: Vec<serde_json::Value> =
        (std::fs::read_to_string(&out).unwrap().lines()).map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines.len(), 4);
    let mut differ = 0;
    for (line, schedule) in lines.iter().zip(&schedules) {
        for robot in &schedule.robots {
            let labels = line["labels"][&robot.id].as_array().unwrap();
            assert_eq!(labels.len(), robot.visits.len(), "a label per decision of {}", robot.id);
            differ += labels.iter().zip(&robot.visits).filter(|(l, v)| l.as_str() != Some(&v.task)).count();
        }
    }
    assert!(differ > 0, "nearest labels EDF's states as EDF decided them everywhere?");
    // an instance the plans do not cover is named
    std::fs::write(path("follow.jsonl"), &plans[0]).unwrap();
    assert_bad_input(&mrta(&args), "no plan for instance-0001.json");
}

#[test]
fn maps_fit_writes_a_resampled_map() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("small.map");
    let o = mrta(&[
        "maps",
        "fit",
        maps_dir().join("maze-100-c10.map").to_str().unwrap(),
        "--fit",
        "50x40",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let g = mrta_core::map::read_map(&out).unwrap();
    assert_eq!((g.width(), g.height()), (50, 40));
}

/// Reads a little-endian .npy of f32 or i32: (shape, raw little-endian words).
fn read_npy(path: &Path) -> (Vec<usize>, Vec<[u8; 4]>) {
    let bytes = std::fs::read(path).unwrap();
    assert_eq!(&bytes[..8], b"\x93NUMPY\x01\x00");
    let len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    let header = std::str::from_utf8(&bytes[10..10 + len]).unwrap();
    assert_eq!((10 + len) % 64, 0, "header padded to 64 bytes");
    let shape = header.split("'shape': (").nth(1).unwrap().split(')').next().unwrap();
    let shape: Vec<usize> =
        shape.split(',').filter(|s| !s.trim().is_empty()).map(|s| s.trim().parse().unwrap()).collect();
    let data = bytes[10 + len..].chunks(4).map(|c| [c[0], c[1], c[2], c[3]]).collect();
    (shape, data)
}

#[test]
fn maps_distances_exports_the_all_pairs_table() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("table");
    let map = maps_dir().join("random-100-d20.map");
    let o =
        mrta(&["maps", "distances", map.to_str().unwrap(), "--fit", "30x30", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let grid = mrta_core::map::read_map(&out.join("map.map")).unwrap();
    let cells = mrta_core::map::Components::of(&grid).largest_cells(&grid);
    let (shape, xy) = read_npy(&out.join("cells.npy"));
    assert_eq!(shape, vec![cells.len(), 2]);
    let (shape, dist) = read_npy(&out.join("distances.npy"));
    assert_eq!(shape, vec![cells.len(), cells.len()]);
    let routing = crate::helpers::routing(grid);
    for (i, j) in [(0, 1), (3, cells.len() - 1), (cells.len() / 2, 7)] {
        let (x, y) = (i32::from_le_bytes(xy[2 * i]), i32::from_le_bytes(xy[2 * i + 1]));
        assert_eq!((x as u32, y as u32), (cells[i].x, cells[i].y));
        let want = routing.field(cells[i]).unwrap().get(cells[j]).unwrap();
        let got = f32::from_le_bytes(dist[i * cells.len() + j]) as f64;
        assert!((want - got).abs() < 1e-4, "{i} -> {j}: {got} vs {want}");
    }
}

#[test]
fn bench_decision_reports_latency_percentiles_and_memory() {
    let map = maps_dir().join("warehouse-100-s10.map");
    let o = mrta(&[
        "bench",
        "decision",
        "--policy",
        "edf",
        "--robots",
        "3",
        "--tasks",
        "15",
        "--episodes",
        "2",
        "--map",
        map.to_str().unwrap(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let b: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(
        (b["policy"].as_str(), b["robots"].as_u64(), b["tasks"].as_u64()),
        (Some("edf"), Some(3), Some(15))
    );
    assert_eq!(b["decisions"], 30, "one decision per task, two episodes");
    let (p50, p99, max) =
        (b["p50_ms"].as_f64().unwrap(), b["p99_ms"].as_f64().unwrap(), b["max_ms"].as_f64().unwrap());
    assert!(0.0 <= p50 && p50 <= p99 && p99 <= max, "{b}");
    assert!(b["peak_rss_mb"].as_f64().unwrap() > 1.0);
    assert_bad_input(&mrta(&["bench", "decision", "--tasks", "0"]), "at least 1");

    // a second policy timed in the same states: the episodes stay the first one's
    let paired = |against: &str| {
        let args = ["--policy", "edf", "--robots", "3", "--tasks", "15", "--episodes", "2", "--json"];
        mrta(
            &[&["bench", "decision", "--map", map.to_str().unwrap(), "--against", against][..], &args]
                .concat(),
        )
    };
    let o = paired("nearest");
    assert!(o.status.success(), "{}", stderr(&o));
    let b: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(b["decisions"], 30, "edf's episodes: {b}");
    let a = &b["against"];
    assert_eq!(a["policy"], "nearest", "{b}");
    let ratio = b["p50_ms"].as_f64().unwrap() / a["p50_ms"].as_f64().unwrap();
    assert!((a["p50_ratio"].as_f64().unwrap() - ratio).abs() < 1e-9, "{b}");
    assert!(a["p50_ms"].as_f64().unwrap() <= a["p99_ms"].as_f64().unwrap(), "{b}");
    assert_bad_input(&paired("no-such-policy"), "no-such-policy");

    // the payload preset, at its own default size
    let o =
        mrta(&["bench", "decision", "--preset", "payload", "--policy", "edf", "--episodes", "1", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let b: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!((b["robots"].as_u64(), b["tasks"].as_u64()), (Some(15), Some(100)), "{b}");
}

#[test]
fn bench_distances_times_cold_and_warm_matrices_on_a_fitted_map() {
    let map = maps_dir().join("maze-100-c10.map");
    let args = ["bench", "distances", "--map", map.to_str().unwrap(), "--fit", "200x150", "--robots", "3"];
    let o = mrta(&[&args[..], &["--tasks", "40", "--json"]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let b: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(
        (b["width"].as_u64(), b["height"].as_u64(), b["tasks"].as_u64()),
        (Some(200), Some(150), Some(40))
    );
    // one field per task, every one kept by the default cache: the warm run only reads them
    assert_eq!(b["fields_computed"], 40, "{b}");
    let (cold, warm) = (b["cold_ms"].as_f64().unwrap(), b["warm_ms"].as_f64().unwrap());
    assert!(cold > 0.0 && warm > 0.0 && warm < cold, "{b}");
    assert!(b["peak_rss_mb"].as_f64().unwrap() > 1.0, "{b}");
    let text = mrta(&args);
    assert!(String::from_utf8_lossy(&text.stdout).contains("cold_ms"), "{}", stderr(&text));
    assert_bad_input(&mrta(&["bench", "distances", "--connectivity", "6"]), "--connectivity 6");
    let o = mrta(&["bench", "distances", "--fit", "0x5"]);
    assert!(o.status.code() == Some(2) && stderr(&o).contains("'--fit <FIT>': size 0x5"), "{}", stderr(&o));
}

#[test]
fn every_policy_the_service_offers_is_a_cli_policy() {
    let dir = tempfile::tempdir().unwrap();
    let map = maps_dir().join("rooms-100-r8.map");
    let out = dir.path().to_str().unwrap();
    let args = ["scenario", "gen", "--preset", "payload", "--map", map.to_str().unwrap(), "--count", "1"];
    let o = mrta(&[&args[..], &["--robots", "6", "--tasks", "12", "--out", out]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let file = dir.path().join("instance-0000.json");
    let models = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models");
    let catalog = mrta_core::policy::Catalog::open(&models, mrta_core::policy::Device::Cpu, false);
    let payload: Vec<String> = (catalog.list().into_iter())
        .filter(|p| p.payload_types.is_none_or(|n| n == 6))
        .map(|p| p.name)
        .collect();
    assert!(payload.contains(&"e2an-payload".to_string()), "{payload:?}");
    for name in payload {
        let o = mrta(&["solve", "--policy", &name, file.to_str().unwrap()]);
        assert!(o.status.success(), "--policy {name}: {}", stderr(&o));
        let schedule: Schedule = serde_json::from_slice(&o.stdout).unwrap();
        if name == "rollout" {
            // its guide resolved to the bundled model that fits, every option spelled out
            assert_eq!(schedule.policy, "rollout:guide=e2an-payload,base=bigmrta,k=4");
        } else if name == "plan" {
            assert_eq!(schedule.policy, "plan:budget_ms=200,improve_ms=0", "every option spelled out");
        } else {
            assert_eq!(schedule.policy, name, "the schedule names the model from its card");
        }
    }
    assert_bad_input(&mrta(&["solve", "--policy", "e2an-nothing", file.to_str().unwrap()]), "e2an-nothing");
}

#[test]
fn scenario_presets_prints_what_the_trainer_reads() {
    let o = mrta(&["scenario", "presets", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let printed: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let file = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("training/mrta_train/presets.json");
    let committed: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(file).unwrap()).unwrap();
    assert_eq!(
        printed, committed,
        "regenerate: mrta scenario presets --json > training/mrta_train/presets.json"
    );
    assert_eq!(printed["presets"]["payload"]["payload_types"], 6);
}
