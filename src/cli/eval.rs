//! `mrta eval` (a policy over an instance folder) and `mrta replay` (a reference solver's plans
//! over one), both summarised by [`mrta_tools::eval::evaluate_set`].

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

use clap::Args;
use mrta_core::policy::{Budget, Policy, RolloutSpec, anytime_solve, run_episode, search_time};
use mrta_core::problem::instance_seed;
use mrta_core::sim::{Plans, schedule_from_plans};
use mrta_tools::eval::{EvalError, EvalSummary, SetOutputs, evaluate_set};

use super::{ModelArgs, POLICY_HELP, Result, bad, internal, print_json, progress};

/// Run one policy over every *.json instance in a folder and print a summary JSON.
#[derive(Args)]
pub struct EvalArgs {
    #[arg(long, help = POLICY_HELP)]
    policy: String,
    /// Folder of instance JSON files (as written by `mrta scenario gen`).
    dir: PathBuf,
    /// Also write one CSV row per instance to this file.
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Seed for policies that sample; instance i uses a seed derived from it and i.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Also write every schedule to this file, one JSON object per line, in file order.
    #[arg(long)]
    schedules: Option<PathBuf>,
    /// Memory bound of the distance-field cache shared by all instances, in MiB.
    #[arg(long, default_value_t = 256)]
    cache_mb: u64,
    /// Solve each instance anytime within this budget, as `mrta solve --budget-ms` does,
    /// rather than by one greedy episode.
    #[arg(long, value_parser = |s: &str| s.parse::<f64>().map_err(|e| e.to_string()).and_then(search_time))]
    budget_ms: Option<Duration>,
    #[command(flatten)]
    model: ModelArgs,
}

/// Score a reference solver's plans (per-robot task sequences, one JSON line per instance) on
/// an instance folder by the simulator's rules; prints the same summary as `eval`.
#[derive(Args)]
pub struct ReplayArgs {
    /// Folder of instance JSON files the plans were made for.
    dir: PathBuf,
    /// JSON lines: {"instance": "instance-0000.json", "plans": {"r0": ["t3", ...], ...}}.
    plans: PathBuf,
    /// Name of the method in the summary.
    #[arg(long, default_value = "plan")]
    label: String,
    /// Also write one CSV row per instance to this file.
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Also write every schedule to this file, one JSON object per line, in file order.
    #[arg(long)]
    schedules: Option<PathBuf>,
}

pub fn eval(a: &EvalArgs) -> Result {
    // A model or a rollout is deterministic, and a model costly to load: one for every instance,
    // made for the first one's payload types.
    let shared_policy = a.model.model_file(&a.policy).is_some() || RolloutSpec::parse(&a.policy).is_some();
    let mut shared: Option<Box<dyn Policy>> = None;
    let catalog = a.model.catalog();
    let out = SetOutputs { csv: a.csv.as_deref(), schedules: a.schedules.as_deref(), cache_mb: a.cache_mb };
    summarise(&a.dir, &a.policy, out, |i, _, instance| {
        let (seed, types) = (instance_seed(a.seed, i as u64), instance.payload_types);
        let mut fresh;
        let current: &mut dyn Policy = if shared_policy {
            if shared.is_none() {
                shared = Some(a.model.build_in(&catalog, &a.policy, a.seed, types)?);
            }
            shared.as_mut().expect("built above").as_mut()
        } else {
            fresh = a.model.build_in(&catalog, &a.policy, seed, types)?;
            fresh.as_mut()
        };
        match a.budget_ms {
            None => run_episode(instance, current).map_err(internal),
            Some(budget) => {
                let guide = || a.model.build_in(&catalog, &a.policy, seed, types);
                Ok(anytime_solve(instance, current, guide, Budget::from_now(budget))?.0)
            }
        }
    })
}

/// `mrta replay`: the plans of a reference solver, one JSON line per instance in file order
/// (`{"instance": NAME, "plans": {ROBOT: [TASK, ...]}}`), scored by the simulator's rules.
pub fn replay(a: &ReplayArgs) -> Result {
    let plans = &a.plans;
    let text =
        std::fs::read_to_string(plans).map_err(|e| bad(format!("{}: cannot read: {e}", plans.display())))?;
    #[derive(serde::Deserialize)]
    struct Line {
        instance: String,
        plans: Plans,
    }
    let lines: Vec<Line> = (text.lines().enumerate())
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(n, l)| serde_json::from_str(l).map_err(|e| bad(format!("{}:{}: {e}", plans.display(), n + 1))))
        .collect::<Result<_>>()?;
    let by_name: HashMap<&str, &Plans> = lines.iter().map(|l| (l.instance.as_str(), &l.plans)).collect();
    let out = SetOutputs { csv: a.csv.as_deref(), schedules: a.schedules.as_deref(), cache_mb: 256 };
    summarise(&a.dir, &a.label, out, |_, file, instance| {
        let name = file.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let plan = by_name
            .get(name.as_str())
            .ok_or_else(|| bad(format!("{}: no plan for {name}", plans.display())))?;
        schedule_from_plans(instance, plan, &a.label)
            .map_err(|e| bad(format!("{}: {name}: {e}", plans.display())))
    })
}

/// Evaluates the set with a progress bar, then prints the summary line and JSON.
fn summarise(
    dir: &Path,
    label: &str,
    out: SetOutputs<'_>,
    solve: impl FnMut(usize, &Path, &mrta_core::problem::Instance) -> Result<mrta_core::sim::Schedule>,
) -> Result {
    let files = mrta_tools::eval::instance_files(dir).map(|f| f.len()).unwrap_or(0);
    let bar = progress(files as u64, "instances");
    let summary = evaluate_set(dir, label, out, &|| bar.inc(1), solve);
    bar.finish_and_clear();
    let summary: EvalSummary = summary.map_err(|e| match e {
        EvalError::Solve(f) => f,
        EvalError::Schedule { .. } => internal(e),
        EvalError::Folder { .. }
        | EvalError::Empty { .. }
        | EvalError::Instance(_)
        | EvalError::Output { .. } => bad(e),
    })?;
    let s = &summary.success_rate;
    eprintln!(
        "{label}: success rate median {:.3} (IQR {:.3}-{:.3}), mean {:.4}, min {:.3} over {} instances",
        s.median, s.q1, s.q3, s.mean, s.min, summary.instances
    );
    print_json(&summary)
}
