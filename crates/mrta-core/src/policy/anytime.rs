//! An anytime solve: the episodes of the cheap heuristics first (EDF, then BiG-MRTA), then
//! the greedy episode of the policy, then rollouts guided by the policy over BiG-MRTA with more
//! candidates each time (2, 4, 8, ...), then local search on the best schedule's task
//! sequences, the best schedule kept, until the budget is spent. The budget counts from when
//! the caller says (a request's arrival), and every step after the first gives up at its end,
//! between two decisions: the answer comes within the budget plus one decision. The first
//! step, EDF's episode, always runs to its end, so there is a schedule to answer with. Never
//! worse than the greedy schedule when that fits the budget.

use std::time::{Duration, Instant};

use super::{
    EpisodeError, Heuristic, Policy, Rollout, RolloutSpec, local_search, run_episode, run_episode_until,
};
use crate::problem::Instance;
use crate::sim::{Outcome, Schedule};

/// The heuristics whose whole episodes the search tries first: deterministic, cheap, and
/// each ahead on some cells (BiG-MRTA with few robots, EDF in the paper's setting). EDF, the
/// cheapest, is the floor: it always runs to its end.
const HEURISTIC_STARTS: [Heuristic; 2] = [Heuristic::Edf, Heuristic::Bigmrta];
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

/// A search budget and the moment it counts from: the search answers by `started + budget`.
#[derive(Debug, Clone, Copy)]
pub struct Budget {
    pub started: Instant,
    pub budget: Duration,
}

impl Budget {
    /// `budget` from now.
    pub fn from_now(budget: Duration) -> Self {
        Self { started: Instant::now(), budget }
    }

    pub fn deadline(&self) -> Instant {
        self.started + self.budget
    }
}

/// How the budget was spent: every schedule tried, in order, and which one won.
#[derive(Debug, Clone)]
pub struct SearchReport {
    pub budget_ms: f64,
    /// From when the budget started counting (a request's arrival) to the answer.
    pub spent_ms: f64,
    pub attempts: Vec<Attempt>,
    /// The index in `attempts` of the schedule returned.
    pub best: usize,
    /// Episodes given up when the budget ran out, with the time they had taken.
    pub cancelled: Vec<Cancelled>,
}

/// One schedule the search made.
#[derive(Debug, Clone)]
pub struct Attempt {
    /// `greedy` (the policy's own episode), a heuristic's name (its episode), `rollout k=K`
    /// or `local search: N moves, M better`.
    pub method: String,
    pub success: usize,
    /// The search keeps the schedule with the most priority on time (then reward).
    pub weighted_success_rate: f64,
    pub reward: f64,
    /// When it was done, from the start of the budget.
    pub at_ms: f64,
    /// How long it took.
    pub ms: f64,
}

/// An episode the search started and gave up at the end of the budget.
#[derive(Debug, Clone)]
pub struct Cancelled {
    pub method: String,
    pub ms: f64,
}

/// The search so far: the best schedule and how it got there.
struct Search {
    budget: Budget,
    best: Schedule,
    report: SearchReport,
}

impl Search {
    /// A search whose first schedule, `found` by `method` from `began`, is the floor.
    fn new(budget: Budget, method: String, began: Instant, found: Schedule) -> Self {
        let report = SearchReport {
            budget_ms: budget.budget.as_secs_f64() * 1e3,
            spent_ms: 0.0,
            attempts: Vec::new(),
            best: 0,
            cancelled: Vec::new(),
        };
        let mut search = Self { budget, best: found.clone(), report };
        search.tried(method, began, Some(found));
        search
    }

    /// Records what an episode begun at `began` gave (`None`: given up), keeping it if best.
    fn tried(&mut self, method: String, began: Instant, found: Option<Schedule>) {
        let now = Instant::now();
        let ms = now.duration_since(began).as_secs_f64() * 1e3;
        let Some(found) = found else {
            self.report.cancelled.push(Cancelled { method, ms });
            return;
        };
        self.report.attempts.push(Attempt {
            method,
            success: found.success,
            weighted_success_rate: found.weighted_success_rate,
            reward: found.reward,
            at_ms: now.duration_since(self.budget.started).as_secs_f64() * 1e3,
            ms,
        });
        if self.report.attempts.len() == 1 || better(&found, &self.best) {
            self.best = found;
            self.report.best = self.report.attempts.len() - 1;
        }
    }
}

/// Whether `a` beats `b`: more priority done on time (more tasks, when every priority is 1),
/// then a higher reward.
fn better(a: &Schedule, b: &Schedule) -> bool {
    let outcome = |s: &Schedule| Outcome { on_time: s.weighted_success_rate, reward: s.reward };
    outcome(a).beats(outcome(b))
}

/// The best schedule found for `instance` within `budget`: the heuristics' episodes, the
/// greedy episode of `policy`, then the search; `guide()` makes a fresh copy of that policy to
/// guide each rollout. The schedule keeps the policy's name, and says how it was found in the
/// report.
pub fn anytime_solve<E: From<EpisodeError>>(
    instance: &Instance,
    policy: &mut dyn Policy,
    mut guide: impl FnMut() -> Result<Box<dyn Policy>, E>,
    budget: Budget,
) -> Result<(Schedule, SearchReport), E> {
    let deadline = budget.deadline();
    // rollouts start in the first half of the budget; local search has the rest
    let rollouts_end = budget.started + budget.budget.mul_f64(ROLLOUT_SHARE);
    let name = policy.name().to_string();
    let is_policy = |h: Heuristic| h.as_str() == name;
    let method = |h: Heuristic| if is_policy(h) { "greedy".to_string() } else { h.to_string() };
    let [floor, next] = HEURISTIC_STARTS;
    // the floor runs to its end, whatever the budget
    let began = Instant::now();
    let found = if is_policy(floor) {
        run_episode(instance, policy)?
    } else {
        run_episode(instance, floor.build(0).as_mut())?
    };
    let floor_took = began.elapsed();
    let mut search = Search::new(budget, method(floor), began, found);
    // BiG-MRTA's decisions each cost more than EDF's whole episode on large instances: it
    // starts only with twice the floor's time left, or its first decision alone would overrun
    let began = Instant::now();
    let found = if began + floor_took * 2 > deadline {
        None
    } else if is_policy(next) {
        run_episode_until(instance, policy, Some(deadline))?
    } else {
        run_episode_until(instance, next.build(0).as_mut(), Some(deadline))?
    };
    search.tried(method(next), began, found);
    if !HEURISTIC_STARTS.into_iter().any(is_policy) {
        let began = Instant::now();
        let found = greedy_until(instance, guide()?, deadline)?;
        search.tried("greedy".into(), began, found);
    }
    let mut k = 2;
    while Instant::now() < rollouts_end && k <= MAX_K {
        let spec = RolloutSpec { k, ..RolloutSpec::default() };
        let base = Heuristic::Bigmrta.build(0);
        let mut rollout = Rollout::new(spec.name(), guide()?, base, &spec).until(rollouts_end);
        let began = Instant::now();
        let found = run_episode_until(instance, &mut rollout, Some(deadline))?;
        search.tried(format!("rollout k={k}"), began, found);
        k *= 2;
    }
    if Instant::now() < deadline {
        let began = Instant::now();
        let (found, stats) = local_search::improve(instance, &search.best, deadline, 0);
        let method = format!("local search: {} moves, {} better", stats.tried, stats.improved);
        let found = found.unwrap_or_else(|| search.best.clone());
        search.tried(method, began, Some(found));
    }
    let Search { mut best, mut report, .. } = search;
    best.policy = name;
    report.spent_ms = budget.started.elapsed().as_secs_f64() * 1e3;
    Ok((best, report))
}

/// The greedy episode of `policy` on a thread of its own, waited for until `deadline` (`None`
/// past it). A model's decision cannot stop halfway, and its first one builds the whole graph
/// (a third of a second at 100 robots and 1,000 tasks here), so the search answers at the
/// deadline and the thread ends by itself after the decision it is in.
fn greedy_until(
    instance: &Instance,
    mut policy: Box<dyn Policy>,
    deadline: Instant,
) -> Result<Option<Schedule>, EpisodeError> {
    let instance = instance.clone();
    let flag = crate::cancel::current();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let mut run = || run_episode_until(&instance, policy.as_mut(), Some(deadline));
        let _ = tx.send(match flag {
            Some(flag) => crate::cancel::scope(flag, run),
            None => run(),
        });
    });
    rx.recv_timeout(deadline.saturating_duration_since(Instant::now())).unwrap_or(Ok(None))
}
