//! The E2AN policy in Rust against the sidecar's golden vectors: same features, same logits.

use std::path::PathBuf;

use mrta_core::graph::{GraphFeatures, SPEC_VERSION};
use mrta_core::map::DistanceCache;
use mrta_core::policy::{Device, ModelError, OnnxPolicy};
use mrta_core::problem::load_instance;
use mrta_core::sim::SimState;

use crate::helpers::{gen_set, mrta};

fn model() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models/e2an-basic.onnx")
}

fn close(name: &str, got: &[f32], want: &[f64], tol: f64) {
    assert_eq!(got.len(), want.len(), "{name}: length");
    for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
        assert!((f64::from(g) - w).abs() <= tol, "{name}[{i}]: rust {g}, python {w}");
    }
}

fn flat(v: &serde_json::Value) -> Vec<f64> {
    match v {
        serde_json::Value::Array(items) => items.iter().flat_map(flat).collect(),
        serde_json::Value::Bool(b) => vec![f64::from(u8::from(*b))],
        serde_json::Value::Null => vec![f64::NEG_INFINITY],
        other => vec![other.as_f64().expect("number")],
    }
}

#[test]
fn features_and_logits_match_the_golden_vectors() {
    let golden_dir = model().with_file_name("e2an-basic-golden");
    let golden: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(golden_dir.join("golden.json")).unwrap()).unwrap();
    assert_eq!(golden["feature_spec_version"], SPEC_VERSION);
    let mut policy = OnnxPolicy::load(&model(), Device::Cpu, false).unwrap_or_else(|e| panic!("{e}"));
    let cache = DistanceCache::default();
    let cases = golden["cases"].as_array().unwrap();
    assert!(cases.len() >= 4);
    for case in cases {
        let inst = load_instance(&golden_dir.join(case["instance"].as_str().unwrap()), &cache).unwrap();
        let mut state = SimState::new(&inst);
        for step in case["history"].as_array().unwrap() {
            let r = state.decision_robot().unwrap();
            assert_eq!(r as u64, step[0].as_u64().unwrap(), "same decision robot");
            state.assign(r, step[1].as_u64().unwrap() as usize).unwrap();
        }
        let robot = state.decision_robot().unwrap();
        assert_eq!(robot as u64, case["robot"].as_u64().unwrap());
        let (logits, f) = policy.logits(&state, robot).unwrap();
        assert_eq!(
            *f,
            GraphFeatures::build(&state, robot),
            "the policy's cached features are the fresh ones"
        );
        close("robot_x", &f.robot_x, &flat(&case["robot_x"]), 1e-5);
        close("task_x", &f.task_x, &flat(&case["task_x"]), 1e-5);
        close("edge_x", &f.edge_x, &flat(&case["edge_x"]), 1e-5);
        let mask = |m: &[bool]| m.iter().map(|&b| f32::from(u8::from(b))).collect::<Vec<_>>();
        close("edge_mask", &mask(&f.edge_mask), &flat(&case["edge_mask"]), 0.0);
        close("action_mask", &mask(&f.action_mask), &flat(&case["action_mask"]), 0.0);
        let want = flat(&case["logits"]);
        for (i, (&g, &w)) in logits.iter().zip(&want).enumerate() {
            if w.is_finite() {
                assert!((f64::from(g) - w).abs() <= 1e-4, "logit {i}: rust {g}, python {w}");
            } else {
                assert!(g == f32::NEG_INFINITY, "logit {i} should be masked");
            }
        }
    }
}

/// Every decision of whole episodes: the policy's incremental features and logits (edge graph
/// run on the moved robots' rows only) against features built from scratch and a policy whose
/// cache was just dropped.
#[test]
fn incremental_inference_equals_inference_from_scratch() {
    let dir = tempfile::tempdir().unwrap();
    let map = model().with_file_name("e2an-basic-golden").join("hard5-rooms.map");
    let out = dir.path().to_str().unwrap();
    let args = ["--robots", "5", "--tasks", "40", "--count", "2", "--seed", "3", "--out", out];
    let o = mrta(
        &[&["scenario", "gen", "--preset", "basic", "--map", map.to_str().unwrap()][..], &args].concat(),
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let cache = DistanceCache::default();
    let mut incremental = OnnxPolicy::load(&model(), Device::Cpu, false).unwrap();
    let mut fresh = OnnxPolicy::load(&model(), Device::Cpu, false).unwrap();
    for i in 0..2 {
        let inst = load_instance(&dir.path().join(format!("instance-000{i}.json")), &cache).unwrap();
        let mut state = SimState::new(&inst);
        let mut decisions = 0;
        while let Some(robot) = state.decision_robot() {
            let (got, f) = incremental.logits(&state, robot).unwrap();
            assert_eq!(*f, GraphFeatures::build(&state, robot), "decision {decisions}");
            fresh.reset();
            let (want, _) = fresh.logits(&state, robot).unwrap();
            for (t, (&g, &w)) in got.iter().zip(&want).enumerate() {
                assert!(g == w || (g - w).abs() <= 1e-4, "decision {decisions}, task {t}: {g} vs {w}");
            }
            let task =
                (0..got.len()).filter(|&t| got[t].is_finite()).max_by(|&a, &b| got[a].total_cmp(&got[b]));
            state.assign(robot, task.unwrap()).unwrap();
            decisions += 1;
        }
        assert!(decisions >= 30, "a whole episode: {decisions} decisions");
    }
}

#[test]
fn a_model_with_another_feature_version_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let copy = dir.path().join("old.onnx");
    std::fs::copy(model(), &copy).unwrap();
    std::fs::copy(model().with_extension("edges.onnx"), copy.with_extension("edges.onnx")).unwrap();
    let mut card: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(model().with_extension("json")).unwrap()).unwrap();
    card["feature_spec_version"] = 0.into();
    std::fs::write(copy.with_extension("json"), card.to_string()).unwrap();
    let err = OnnxPolicy::load(&copy, Device::Cpu, false).unwrap_err();
    assert!(matches!(err, ModelError::SpecVersion { found: 0, .. }), "{err}");
    assert!(err.to_string().contains("feature spec version 0"), "{err}");
    std::fs::remove_file(copy.with_extension("json")).unwrap();
    let err = OnnxPolicy::load(&copy, Device::Cpu, false).unwrap_err();
    assert!(err.to_string().contains("old.json: model card: cannot read"), "{err}");
}

#[test]
fn strict_cuda_without_the_feature_fails_clearly() {
    if cfg!(feature = "cuda") {
        return crate::helpers::skipped("a build with the cuda feature has the provider: nothing to refuse");
    }
    let err = OnnxPolicy::load(&model(), Device::Cuda, true).unwrap_err();
    assert!(err.to_string().contains("without the `cuda` feature"), "{err}");
    // without --strict it falls back to the CPU
    let p = OnnxPolicy::load(&model(), Device::Cuda, false).unwrap();
    assert_eq!(p.provider(), "cpu");
}

#[test]
fn e2an_runs_through_the_cli_like_any_policy() {
    let dir = tempfile::tempdir().unwrap();
    gen_set(dir.path(), &[]);
    let out = dir.path().to_str().unwrap();
    let o = mrta(&["eval", "--policy", "e2an", out]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let summary: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(summary["policy"], "e2an");
    let o = mrta(&[
        "solve",
        "--policy",
        "e2an",
        "--model",
        "/no/model.onnx",
        &format!("{out}/instance-0000.json"),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("/no/model.json: model card: cannot read"));
}

/// `tests/fixtures/malformed-logits.onnx` (made with the `onnx` package's helper API: one
/// Constant node) takes `task_x` and answers two logits whatever the number of tasks.
#[test]
fn a_model_with_malformed_outputs_is_an_error_not_a_panic() {
    let file = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/malformed-logits.onnx");
    let mut policy = OnnxPolicy::load(&file, Device::Cpu, false).unwrap();
    let inst = crate::helpers::basic_instance("maze-100-c10.map", 3, 10, 1);
    let state = SimState::new(&inst);
    let err = mrta_core::policy::Policy::choose(&mut policy, &state, 0).unwrap_err();
    assert!(
        err.to_string()
            .contains("malformed model output: the node graph gave 2 logits for 1 decision(s) of 10 tasks"),
        "{err}"
    );
    let err = mrta_core::policy::run_episode(&inst, &mut policy).unwrap_err();
    assert!(matches!(err, mrta_core::policy::EpisodeError::Failed { .. }), "{err}");
}
