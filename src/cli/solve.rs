//! `mrta solve`: one policy on one instance, the schedule as JSON.

use std::path::PathBuf;

use clap::Args;
use mrta::map::DistanceCache;
use mrta::policy::run_episode;
use mrta::problem::load_instance;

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
    #[command(flatten)]
    model: ModelArgs,
}

pub fn run(a: &SolveArgs) -> Result {
    // one instance: its fields on every core
    let cache = DistanceCache::default().with_threads(mrta::cores::count());
    let instance = load_instance(&a.instance, &cache).map_err(bad)?;
    for w in instance.warnings() {
        eprintln!("warning: {w}");
    }
    let mut policy = a.model.build(&a.policy, a.seed, instance.payload_types)?;
    let schedule = run_episode(&instance, policy.as_mut()).map_err(internal)?;
    schedule.validate(&instance).map_err(|e| internal(format!("schedule failed validation: {e}")))?;
    print_json(&schedule)
}
