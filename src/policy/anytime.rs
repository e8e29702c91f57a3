//! An anytime solve: the greedy schedule of a policy first, then the episodes of the cheap
//! heuristics, then rollouts guided by the policy over BiG-MRTA with more candidates each time
//! (2, 4, 8, ...), then local search on the best schedule's task sequences, the best schedule
//! kept, until the budget is spent. Never worse than the greedy schedule, since it is the first
//! one found. The heuristics' episodes (a few milliseconds each at 7/100) may run past the
//! budget, for at most one budget after the greedy pass: on a slow machine the model's greedy
//! pass alone can spend a 100 ms budget, and a search that then returned it would lose to
//! BiG-MRTA alone; on a huge instance they are given up there. A rollout still running when the budget
//! ends finishes as its base policy, so the search overruns by one base-policy episode at most.

use std::time::{Duration, Instant};

use serde::Serialize;

use super::{
    EpisodeError, Heuristic, Policy, Rollout, RolloutSpec, local_search, run_episode, run_episode_until,
};
use crate::problem::Instance;
use crate::sim::{Schedule, better_outcome};

/// The heuristics whose whole episodes the search tries after the greedy one: deterministic,
/// and each ahead on some cells (BiG-MRTA with few robots, EDF in the paper's setting).
const HEURISTIC_STARTS: [Heuristic; 2] = [Heuristic::Bigmrta, Heuristic::Edf];
/// The most candidates a rollout of the search tries per decision.
const MAX_K: usize = 64;
/// The share of the budget that rollouts may start in.
const ROLLOUT_SHARE: f64 = 0.5;
/// The longest search one may ask for, in milliseconds.
pub const MAX_SEARCH_MS: f64 = 60_000.0;

/// A search budget in milliseconds as a duration: above 0 and at most [`MAX_SEARCH_MS`].
pub fn search_time(ms: f64) -> Result<Duration, String> {
    if ms > 0.0 && ms <= MAX_SEARCH_MS {
        Ok(Duration::from_secs_f64(ms / 1e3))
    } else {
        Err(format!("budget_ms {ms}: must be above 0 and at most {MAX_SEARCH_MS}"))
    }
}

/// How the budget was spent: every schedule tried, in order, and which one won.
#[derive(Debug, Clone, Serialize)]
pub struct SearchReport {
    pub budget_ms: f64,
    pub spent_ms: f64,
    pub attempts: Vec<Attempt>,
    /// The index in `attempts` of the schedule returned.
    pub best: usize,
}

/// One schedule the search made.
#[derive(Debug, Clone, Serialize)]
pub struct Attempt {
    /// `greedy`, a heuristic's name (its episode), `rollout k=K` or `local search: N moves, M better`.
    pub method: String,
    pub success: usize,
    /// The search keeps the schedule with the most priority on time (then reward).
    pub weighted_success_rate: f64,
    pub reward: f64,
    /// When it was done, from the start of the search.
    pub at_ms: f64,
}

/// Whether `a` beats `b`: more priority done on time (more tasks, when every priority is 1),
/// then a higher reward.
fn better(a: &Schedule, b: &Schedule) -> bool {
    better_outcome((a.weighted_success_rate, a.reward), (b.weighted_success_rate, b.reward))
}

/// The best schedule found for `instance` within `budget`, starting from the greedy episode
/// of `policy`; `guide()` makes a fresh copy of that policy to guide each rollout. The
/// schedule keeps the policy's name, and says how it was found in the report.
pub fn anytime_solve<E: From<EpisodeError>>(
    instance: &Instance,
    policy: &mut dyn Policy,
    mut guide: impl FnMut() -> Result<Box<dyn Policy>, E>,
    budget: Duration,
) -> Result<(Schedule, SearchReport), E> {
    let started = Instant::now();
    let deadline = started + budget;
    // rollouts start in the first half of the budget; local search has the rest
    let rollouts_end = started + budget.mul_f64(ROLLOUT_SHARE);
    let ms = |at: Instant| at.duration_since(started).as_secs_f64() * 1e3;
    let mut best = run_episode(instance, policy)?;
    let attempt = |method: String, s: &Schedule| Attempt {
        method,
        success: s.success,
        weighted_success_rate: s.weighted_success_rate,
        reward: s.reward,
        at_ms: ms(Instant::now()),
    };
    let mut report = SearchReport {
        budget_ms: budget.as_secs_f64() * 1e3,
        spent_ms: 0.0,
        attempts: vec![attempt("greedy".into(), &best)],
        best: 0,
    };
    // past the budget, but for at most one budget after the greedy pass: given up there
    let floors_end = Instant::now().max(deadline) + budget;
    for heuristic in HEURISTIC_STARTS.into_iter().filter(|h| h.as_str() != policy.name()) {
        let Some(found) = run_episode_until(instance, heuristic.build(0).as_mut(), Some(floors_end))? else {
            break;
        };
        report.attempts.push(attempt(heuristic.to_string(), &found));
        if better(&found, &best) {
            best = found;
            report.best = report.attempts.len() - 1;
        }
    }
    let mut k = 2;
    while Instant::now() < rollouts_end && k <= MAX_K {
        let spec = RolloutSpec { guide: None, base: Heuristic::Bigmrta, k, budget_ms: None };
        let base = spec.base.build(0);
        let mut rollout = Rollout::new(spec.name(), guide()?, base, &spec).until(rollouts_end);
        let found = run_episode(instance, &mut rollout)?;
        report.attempts.push(attempt(format!("rollout k={k}"), &found));
        if better(&found, &best) {
            best = found;
            report.best = report.attempts.len() - 1;
        }
        k *= 2;
    }
    if Instant::now() < deadline {
        let (found, stats) = local_search::improve(instance, &best, deadline, 0);
        let method = format!("local search: {} moves, {} better", stats.tried, stats.improved);
        let found = found.unwrap_or_else(|| best.clone());
        report.attempts.push(attempt(method, &found));
        if better(&found, &best) {
            best = found;
            report.best = report.attempts.len() - 1;
        }
    }
    best.policy = policy.name().to_string();
    report.spent_ms = ms(Instant::now());
    Ok((best, report))
}
