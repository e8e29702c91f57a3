//! `mrta solve`: one policy on one instance, the schedule as JSON.

use std::path::PathBuf;
use std::time::Duration;

use clap::Args;
use mrta_core::map::DistanceCache;
use mrta_core::policy::{Budget, anytime_solve, run_episode, search_time};
use mrta_core::problem::load_instance;

use super::{ModelArgs, POLICY_HELP, Result, bad, internal, print_json};

/// Run one policy on one instance and print the schedule JSON.
#[derive(Args)]
pub struct SolveArgs {
    #[arg(long, help = POLICY_HELP)]
    policy: String,
    /// Instance JSON file.
    instance: PathBuf,
    /// Seed for policies that sample (random).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Search this long for a better schedule than the policy's greedy one (rollouts guided
    /// by it over bigmrta, more candidates each time, then local search on the task
    /// sequences), and print how the time was spent under "search".
    #[arg(long, value_parser = |s: &str| s.parse::<f64>().map_err(|e| e.to_string()).and_then(search_time))]
    budget_ms: Option<Duration>,
    #[command(flatten)]
    model: ModelArgs,
}

pub fn run(a: &SolveArgs) -> Result {
    // one instance: its fields on every core
    let cache = DistanceCache::default().with_threads(mrta_core::cores::count());
    let instance = load_instance(&a.instance, &cache).map_err(bad)?;
    for w in instance.warnings() {
        eprintln!("warning: {w}");
    }
    let (types, catalog) = (instance.payload_types, a.model.catalog());
    let mut policy = a.model.build_in(&catalog, &a.policy, a.seed, types)?;
    let Some(budget) = a.budget_ms else {
        let schedule = run_episode(&instance, policy.as_mut()).map_err(internal)?;
        schedule.validate(&instance).map_err(|e| internal(format!("schedule failed validation: {e}")))?;
        return print_json(&schedule);
    };
    // every guide from the same catalog, so a model is loaded once for the whole search
    let guide = || a.model.build_in(&catalog, &a.policy, a.seed, types);
    let (schedule, search) = anytime_solve(&instance, policy.as_mut(), guide, Budget::from_now(budget))?;
    schedule.validate(&instance).map_err(|e| internal(format!("schedule failed validation: {e}")))?;
    let mut out = serde_json::to_value(&schedule).map_err(internal)?;
    out["search"] =
        serde_json::to_value(mrta_service::api::v1::views::SearchReport::from(search)).map_err(internal)?;
    print_json(&out)
}
