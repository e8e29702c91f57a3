//! Dynamic batching across sessions: decisions that meet run as one call of the node graph and
//! decide exactly as they would alone, in the library and in the real server.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use mrta_core::policy::{Batching, Device, OnnxModel, OnnxPolicy, run_episode};
use mrta_core::problem::Instance;
use mrta_core::sim::{Schedule, SimState};
use serde_json::json;

use crate::helpers::{basic_instance, drive, instance, spawn, with};

fn model_file() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models/e2an-basic.onnx")
}

fn load(batching: Batching) -> Arc<OnnxModel> {
    OnnxModel::load(&model_file(), Device::Cpu, false, batching).unwrap_or_else(|e| panic!("{e}"))
}

/// How far a batched decision's logits may be from its logits alone.
const LOGIT_TOLERANCE: f32 = 5e-5;

/// Greedy over the logits, as the policy chooses.
fn greedy(logits: &[f32], valid: &[bool]) -> Option<usize> {
    let mut best: Option<(usize, f32)> = None;
    for (t, (&l, &ok)) in logits.iter().zip(valid).enumerate() {
        if ok && best.is_none_or(|(_, b)| l > b) {
            best = Some((t, l));
        }
    }
    best.map(|(t, _)| t)
}

/// Every decision of the greedy episode of `inst`: its robot, its logits, and its choice.
type Steps = Vec<(usize, Vec<f32>, usize)>;

fn episode(policy: &mut OnnxPolicy, inst: &Instance) -> Steps {
    let mut state = SimState::new(inst);
    let mut steps = Vec::new();
    while let Some(robot) = state.decision_robot() {
        let (logits, f) = policy.logits(&state, robot).unwrap();
        // `decision_robot` gives only robots with a valid task
        let choice = greedy(&logits, &f.action_mask).expect("a valid task");
        state.assign(robot, choice).unwrap();
        steps.push((robot, logits, choice));
    }
    steps
}

#[test]
fn batched_decisions_give_the_logits_and_choices_of_unbatched_ones() {
    // the instances differ (seeds), so decisions meet at different numbers of pending tasks
    // and the batch pads the shorter ones
    let instances: Vec<Arc<Instance>> =
        (0..6).map(|seed| Arc::new(basic_instance("maze-100-c10.map", 7, 100, 40 + seed))).collect();
    let alone = load(Batching::default());
    let mut reference = OnnxPolicy::new(alone.clone());
    let want: Vec<Steps> = instances.iter().map(|inst| episode(&mut reference, inst)).collect();
    assert_eq!(alone.batch_stats().largest, 1, "by default each decision runs alone");
    for batching in [Batching { max: 8, max_delay_us: 0 }, Batching { max: 4, max_delay_us: 2_000 }] {
        let model = load(batching);
        let threads: Vec<_> = instances
            .iter()
            .map(|inst| {
                let (inst, model) = (inst.clone(), model.clone());
                std::thread::spawn(move || episode(&mut OnnxPolicy::new(model), &inst))
            })
            .collect();
        for (i, (thread, want)) in threads.into_iter().zip(&want).enumerate() {
            let got = thread.join().unwrap();
            assert_eq!(got.len(), want.len(), "instance {i}: decisions");
            for (step, (g, w)) in got.iter().zip(want).enumerate() {
                assert_eq!((g.0, g.2), (w.0, w.2), "instance {i} step {step}: robot and choice");
                // ONNX Runtime's kernels sum in another order for several decisions at once,
                // and the pointer's 10 tanh(u) scales that float32 rounding: up to 1.8e-5
                // measured, 5e-6 of the logits' range
                for (t, (a, b)) in g.1.iter().zip(&w.1).enumerate() {
                    let same = (a.is_infinite() && a == b) || (a - b).abs() <= LOGIT_TOLERANCE;
                    assert!(same, "instance {i} step {step} task {t}: batched {a}, alone {b}");
                }
            }
        }
        let stats = model.batch_stats();
        let total: usize = want.iter().map(Vec::len).sum();
        assert!(stats.decisions as usize <= total, "{stats:?}: every node-graph decision, at most once");
        assert!(stats.runs < stats.decisions, "{batching:?}: some decisions met in a batch ({stats:?})");
        assert!(stats.largest <= batching.max as u64, "{batching:?}: {stats:?}");
    }
}

#[test]
fn a_lone_decision_never_waits_for_a_batch_to_fill() {
    let delay = Duration::from_millis(100);
    let model = load(Batching { max: 8, max_delay_us: delay.as_micros() as u64 });
    let inst = basic_instance("maze-100-c10.map", 7, 100, 3);
    let started = Instant::now();
    let steps = episode(&mut OnnxPolicy::new(model.clone()), &inst);
    let stats = model.batch_stats();
    assert_eq!((stats.largest, stats.runs), (1, stats.decisions), "alone every time: {stats:?}");
    assert!(steps.len() >= 50);
    // waiting out the delay even once in ten decisions would take this long
    let waited = delay * (steps.len() as u32 / 10);
    assert!(started.elapsed() < waited, "{} decisions took {:?}", steps.len(), started.elapsed());
}

#[test]
fn concurrent_live_sessions_are_their_offline_episodes_with_batching_on() {
    let s = spawn(|c| c.batch = Batching { max: 8, max_delay_us: 500 });
    let sessions: Vec<_> = (0..4)
        .map(|seed| {
            let (body, local) = instance("warehouse-100-s10", 4, 40, 60 + seed);
            let created = s.post("/v1/sessions", &with(body, "policy", json!("e2an-basic")));
            assert_eq!(created.status, 201, "{:?}", created.body);
            (created.body, local)
        })
        .collect();
    let s = Arc::new(s);
    let threads: Vec<_> = sessions
        .into_iter()
        .map(|(created, local)| {
            let s = s.clone();
            std::thread::spawn(move || {
                let id = created["id"].as_str().unwrap();
                drive(&s, id, &created["assignments"], &local);
                let view = s.get(&format!("/v1/sessions/{id}"));
                let schedule: Schedule = serde_json::from_value(view.body["schedule"].clone()).unwrap();
                (schedule, local)
            })
        })
        .collect();
    let mut offline = OnnxPolicy::new(load(Batching::default()));
    for thread in threads {
        let (schedule, local) = thread.join().unwrap();
        schedule.validate(&local).unwrap();
        offline.reset();
        assert_eq!(schedule.robots, run_episode(&local, &mut offline).unwrap().robots);
    }
    let metrics = s.get("/metrics").body.as_str().unwrap().to_string();
    let runs = crate::helpers::metric(&metrics, "mrta_inference_batch_size_count");
    let queued = crate::helpers::metric(&metrics, "mrta_inference_queue_seconds_count");
    assert!(runs >= 1.0 && queued >= runs, "runs {runs}, decisions queued {queued}");
}
