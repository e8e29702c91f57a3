//! `mrta bench decision`: per-decision latency of a policy over whole episodes, and the
//! process's peak resident memory; `mrta bench recovery` (recovery.rs): a restarted server's
//! first answer for every stored session; `mrta bench distances` (distances.rs): one
//! instance's distance matrices, cold and warm; `mrta bench flood` (flood.rs): a running
//! server's answers to a normal client beside one peer's idle connections.

mod distances;
mod flood;
mod recovery;

pub use distances::{DistanceBench, DistanceCase, bench_distances};
pub use flood::{FloodRow, FloodSpec, bench_flood};
pub use recovery::{RecoveryBench, bench_recovery};

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use serde::Serialize;

use mrta_core::map::{Grid, write_map};
use mrta_core::policy::{Policy, PolicyError};
use mrta_core::problem::Instance;
use mrta_core::sim::SimState;

/// Latency figures of one benchmark run, in milliseconds.
#[derive(Debug, Clone, Serialize)]
pub struct DecisionBench {
    pub policy: String,
    pub robots: usize,
    pub tasks: usize,
    pub episodes: usize,
    pub decisions: usize,
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub mean_ms: f64,
    pub max_ms: f64,
    /// Peak resident set of the whole process (VmHWM), when the OS reports it.
    pub peak_rss_mb: Option<f64>,
    /// The sidecar's PyTorch model (eager, CPU, same thread count) on the same states, when
    /// its environment and the model's weights are present.
    pub torch_p50_ms: Option<f64>,
    pub torch_p99_ms: Option<f64>,
    /// torch_p50_ms / p50_ms.
    pub torch_ratio: Option<f64>,
    /// Why there is no PyTorch figure, when there is none.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub torch_skipped: Option<String>,
    /// A second policy timed in the same states (`mrta bench decision --against`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub against: Option<AgainstBench>,
    /// Every episode's [robot, task] decisions, in order (for replaying the same states).
    #[serde(skip)]
    pub decision_log: Vec<Vec<[usize; 2]>>,
}

/// The second policy of a paired run: its latency in the states the first one reached.
#[derive(Debug, Clone, Serialize)]
pub struct AgainstBench {
    pub policy: String,
    pub p50_ms: f64,
    pub p99_ms: f64,
    /// The first policy's p50 over this one's: both measured decision by decision in one
    /// run, so the machine's load shifts both alike.
    pub p50_ratio: f64,
}

/// Times every decision (the policy's `choose`: features, model run, mask) of a full episode
/// on each instance; the state update is not timed. With `against`, that policy is timed in
/// each same state too, the two runs in alternating order, and the episode follows `policy`.
pub fn bench_decisions(
    policy: &mut dyn Policy,
    mut against: Option<&mut (dyn Policy + 'static)>,
    instances: &[Instance],
) -> Result<DecisionBench, PolicyError> {
    let (mut times, mut other_times) = (Vec::new(), Vec::new());
    let mut decision_log = Vec::new();
    for inst in instances {
        let mut state = SimState::new(inst);
        let mut log = Vec::new();
        while let Some(r) = state.decision_robot() {
            let mut other = |state: &SimState| -> Result<(), PolicyError> {
                if let Some(a) = against.as_deref_mut() {
                    let start = Instant::now();
                    a.choose(state, r)?;
                    other_times.push(start.elapsed().as_secs_f64() * 1e3);
                }
                Ok(())
            };
            let second = times.len() % 2 == 1;
            if !second {
                other(&state)?;
            }
            let start = Instant::now();
            let choice = policy.choose(&state, r)?;
            times.push(start.elapsed().as_secs_f64() * 1e3);
            if second {
                other(&state)?;
            }
            let Some(t) = choice else { break };
            if state.assign(r, t).is_err() {
                break;
            }
            log.push([r, t]);
        }
        decision_log.push(log);
    }
    let at = |times: &[f64], p: f64| percentile(times, p).unwrap_or(0.0);
    let (p50_ms, p99_ms) = (at(&times, 0.5), at(&times, 0.99));
    let against = against.map(|a| {
        let p50 = at(&other_times, 0.5);
        AgainstBench {
            policy: a.name().to_string(),
            p50_ms: p50,
            p99_ms: at(&other_times, 0.99),
            p50_ratio: p50_ms / p50,
        }
    });
    let (robots, tasks) = instances.first().map_or((0, 0), |i| (i.robots.len(), i.tasks.len()));
    Ok(DecisionBench {
        policy: policy.name().to_string(),
        robots,
        tasks,
        episodes: instances.len(),
        decisions: times.len(),
        p50_ms,
        p99_ms,
        mean_ms: times.iter().sum::<f64>() / times.len().max(1) as f64,
        max_ms: times.iter().copied().fold(0.0, f64::max),
        peak_rss_mb: peak_rss_mb(),
        torch_p50_ms: None,
        torch_p99_ms: None,
        torch_ratio: None,
        torch_skipped: None,
        against,
        decision_log,
    })
}

/// The `p` quantile (0 to 1) of `times`, nearest rank; `None` for none.
fn percentile(times: &[f64], p: f64) -> Option<f64> {
    let mut sorted = times.to_vec();
    sorted.sort_by(f64::total_cmp);
    sorted.get(((sorted.len() as f64 - 1.0) * p).round() as usize).copied()
}

/// The sidecar's Python, if its environment is installed (`MRTA_PYTHON` overrides).
fn sidecar_python() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("MRTA_PYTHON") {
        return Some(PathBuf::from(p));
    }
    let roots =
        [std::env::current_dir().ok(), Some(PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../..")))];
    roots.into_iter().flatten().map(|r| r.join("training/.venv/bin/python")).find(|p| p.is_file())
}

/// Times the PyTorch model behind `model` (its weights `NAME.pt`) on the states `b` went
/// through, by replaying its decisions in the sidecar (`python -m mrta_train.bench`), and fills
/// `b.torch_*`. Nothing to compare with (no sidecar environment, no weights) is not an error:
/// `b.torch_skipped` says why.
pub fn compare_with_torch(b: &mut DecisionBench, model: &Path, instances: &[Instance], grid: &Grid) {
    if let Err(why) = try_torch(b, model, instances, grid) {
        b.torch_skipped = Some(why);
    }
}

fn try_torch(b: &mut DecisionBench, model: &Path, instances: &[Instance], grid: &Grid) -> Result<(), String> {
    let weights = model.with_extension("pt");
    if !weights.is_file() {
        return Err(format!("{}: no PyTorch weights beside the model", weights.display()));
    }
    let python =
        sidecar_python().ok_or("no sidecar environment (training/.venv; `make test` installs it)")?;
    let dir = tempfile::tempdir().map_err(|e| format!("temporary folder: {e}"))?;
    let io = |e: std::io::Error| format!("{}: {e}", dir.path().display());
    write_map(&dir.path().join("map.map"), grid).map_err(|e| e.to_string())?;
    for (i, inst) in instances.iter().enumerate() {
        let mut spec = inst.to_spec(true);
        spec.map = "map.map".into();
        let json = serde_json::to_string(&spec).map_err(|e| e.to_string())?;
        std::fs::write(dir.path().join(format!("instance-{i:04}.json")), json).map_err(io)?;
    }
    let decisions = dir.path().join("decisions.json");
    std::fs::write(&decisions, serde_json::to_string(&b.decision_log).map_err(|e| e.to_string())?)
        .map_err(io)?;
    let out = Command::new(&python)
        .args(["-m", "mrta_train.bench", "--threads", "1", "--weights"])
        .arg(&weights)
        .arg("--decisions")
        .arg(&decisions)
        .arg(dir.path())
        .output()
        .map_err(|e| format!("{}: {e}", python.display()))?;
    if !out.status.success() {
        return Err(format!("mrta_train.bench failed: {}", String::from_utf8_lossy(&out.stderr).trim()));
    }
    let v: serde_json::Value =
        serde_json::from_slice(&out.stdout).map_err(|e| format!("mrta_train.bench: {e}"))?;
    let (p50, p99) = (v["p50_ms"].as_f64(), v["p99_ms"].as_f64());
    b.torch_p50_ms = p50;
    b.torch_p99_ms = p99;
    b.torch_ratio = p50.map(|t| t / b.p50_ms);
    Ok(())
}

/// VmHWM from /proc/self/status, in MiB (Linux only).
pub fn peak_rss_mb() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}
