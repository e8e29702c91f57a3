//! `mrta eval` (a policy over an instance folder), `mrta replay` (a reference solver's plans
//! over one) and `mrta label` (a teacher's choices along given plans, for imitation
//! learning), all summarised by [`mrta_tools::eval::evaluate_set`].

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

use clap::Args;
use mrta_core::policy::{
    Budget, Policy, RolloutSpec, anytime_solve, label_episode, run_episode, search_time,
};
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

/// Follow each instance's plans (per-robot task sequences, as `mrta replay` reads them) and
/// record at every decision what a teacher policy would choose there, for imitation learning
/// (DAgger): one JSON line per instance, `{"instance": NAME, "labels": {ROBOT: [TASK or null,
/// ...]}}`, a label per decision of each robot in its order. A robot whose plan has no valid
/// next task goes on with EDF's choice. Prints the summary of the episodes followed.
#[derive(Args)]
pub struct LabelArgs {
    /// Folder of instance JSON files the plans were made for.
    dir: PathBuf,
    /// JSON lines: {"instance": "instance-0000.json", "plans": {"r0": ["t3", ...], ...}}.
    #[arg(long)]
    follow: PathBuf,
    /// The teacher: any policy `mrta eval --policy` takes.
    #[arg(long, help = POLICY_HELP)]
    teacher: String,
    /// Where the labels go, one JSON line per instance in file order.
    #[arg(long)]
    out: PathBuf,
    /// Seed for teachers that sample; instance i uses a seed derived from it and i.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[command(flatten)]
    model: ModelArgs,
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
    let by_name = read_plans(&a.plans)?;
    let out = SetOutputs { csv: a.csv.as_deref(), schedules: a.schedules.as_deref(), cache_mb: 256 };
    summarise(&a.dir, &a.label, out, |_, file, instance| {
        let plan = plans_for(&by_name, &a.plans, file)?;
        schedule_from_plans(instance, plan, &a.label).map_err(|e| bad(format!("{}: {e}", a.plans.display())))
    })
}

/// `mrta label`: the teacher's labels along each instance's plans, written as they come.
pub fn label(a: &LabelArgs) -> Result {
    use std::io::Write;
    let by_name = read_plans(&a.follow)?;
    let catalog = a.model.catalog();
    let file =
        std::fs::File::create(&a.out).map_err(|e| bad(format!("{}: cannot write: {e}", a.out.display())))?;
    let mut w = std::io::BufWriter::new(file);
    let out = SetOutputs { csv: None, schedules: None, cache_mb: 256 };
    summarise(&a.dir, "follow", out, |i, file, instance| {
        let plan = plans_for(&by_name, &a.follow, file)?;
        let mut teacher = a.model.build_in(
            &catalog,
            &a.teacher,
            instance_seed(a.seed, i as u64),
            instance.payload_types,
        )?;
        let (schedule, labels) = label_episode(instance, plan, teacher.as_mut())
            .map_err(|e| bad(format!("{}: {}: {e}", a.follow.display(), file_name(file))))?;
        let line = serde_json::json!({ "instance": file_name(file), "labels": labels });
        writeln!(w, "{line}")
            .and_then(|()| w.flush())
            .map_err(|e| internal(format!("{}: {e}", a.out.display())))?;
        Ok(schedule)
    })
}

/// A plans file (`mrta replay`'s and `mrta label`'s input) by instance file name.
fn read_plans(path: &Path) -> Result<HashMap<String, Plans>> {
    let text =
        std::fs::read_to_string(path).map_err(|e| bad(format!("{}: cannot read: {e}", path.display())))?;
    #[derive(serde::Deserialize)]
    struct Line {
        instance: String,
        plans: Plans,
    }
    (text.lines().enumerate())
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(n, l)| {
            let line: Line =
                serde_json::from_str(l).map_err(|e| bad(format!("{}:{}: {e}", path.display(), n + 1)))?;
            Ok((line.instance, line.plans))
        })
        .collect()
}

/// The plans for instance `file`, or an error naming the plans file.
fn plans_for<'a>(by_name: &'a HashMap<String, Plans>, plans: &Path, file: &Path) -> Result<&'a Plans> {
    let name = file_name(file);
    by_name.get(name.as_str()).ok_or_else(|| bad(format!("{}: no plan for {name}", plans.display())))
}

fn file_name(file: &Path) -> String {
    file.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()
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
