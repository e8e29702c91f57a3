//! The plan policy: a whole schedule for the fleet, searched once and then followed. Its first
//! decision (a session's creation, or the first after a restore) searches within `budget_ms`
//! from the state it is asked in: the episodes of EDF, nearest and BiG-MRTA from there and,
//! when it fits, a rollout's, the best kept, then local search on its task sequences. Each
//! decision after it answers the robot's next planned task, after repairing the plan against
//! the state (`meet.rs`): tasks no longer pending (handed out, cancelled) leave it, tasks it
//! does not hold (added, or a robot's that left or cannot take them now) go where they cost
//! least, and a robot it leaves idle while there is work for it takes what it does best to take
//! on. With `improve_ms`, each decision first searches that long: a rollout with more
//! candidates than any before it, when it fits, then local search. Between events,
//! [`Policy::improve`] runs the same search on the fleet as it is (the service does, on spare
//! time). Plans are compared as the fleet will follow them. The plan is kept by task and robot
//! ids, so it survives events that renumber them.
//!
//! Its options are part of its name: `plan` (the defaults) or `plan:budget_ms=500,improve_ms=10`.

use std::collections::HashMap;
use std::time::{Duration, Instant};

use super::episode::play_until;
use super::local_search::improve_from;
use super::{EpisodeError, Heuristic, Policy, PolicyError, Rollout, RolloutSpec};
use crate::sim::{Outcome, SimState};

mod meet;
use meet::{followed, indexed, repair, take_over};

/// The name of the plan policy, and the prefix of a name with options.
pub const PLAN: &str = "plan";

/// The first search's budget by default, in milliseconds.
const DEFAULT_BUDGET_MS: f64 = 200.0;
/// The longest budget a name may ask for, first search or per decision.
const MAX_MS: f64 = 60_000.0;
/// The episodes the first search tries, cheapest first.
const STARTS: [Heuristic; 3] = [Heuristic::Edf, Heuristic::Nearest, Heuristic::Bigmrta];
/// Candidates per decision of the first search's rollout.
const ROLLOUT_K: usize = 6;
/// The most candidates of a later search's rollout (each tries twice the last one's).
const MAX_ROLLOUT_K: usize = 48;

/// The options of a plan policy, as its name spells them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanSpec {
    /// The first search's time (at a session's creation, or its first decision after a restore).
    pub budget_ms: f64,
    /// Local search before each later decision, in milliseconds (0: none).
    pub improve_ms: f64,
}

impl Default for PlanSpec {
    fn default() -> Self {
        Self { budget_ms: DEFAULT_BUDGET_MS, improve_ms: 0.0 }
    }
}

impl PlanSpec {
    /// `Some` when `name` names a plan policy: its options, or what is wrong with them.
    pub fn parse(name: &str) -> Option<Result<Self, String>> {
        super::options_of(name, PLAN).map(|options| Self::with_options(options?))
    }

    fn with_options(options: Vec<(&str, &str)>) -> Result<Self, String> {
        let mut spec = Self::default();
        for (key, value) in options {
            let ms = || {
                value.parse::<f64>().ok().filter(|ms| (0.0..=MAX_MS).contains(ms)).ok_or_else(|| {
                    format!(
                        "plan option {key}={value:?}: must be a number of milliseconds from 0 to {MAX_MS}"
                    )
                })
            };
            match key {
                "budget_ms" => spec.budget_ms = ms()?,
                "improve_ms" => spec.improve_ms = ms()?,
                _ => return Err(format!("plan option {key:?} is not known (budget_ms and improve_ms are)")),
            }
        }
        Ok(spec)
    }

    /// The name that spells every option, the form a session records.
    pub fn name(&self) -> String {
        format!("{PLAN}:budget_ms={},improve_ms={}", self.budget_ms, self.improve_ms)
    }
}

/// The plan policy (see the module's documentation).
#[derive(Clone)]
pub struct Plan {
    name: String,
    spec: PlanSpec,
    /// Each robot's planned tasks, in order, by id, and the episode they are for
    /// ([`SimState::episode`]); `None` until the first decision.
    sequences: Option<(u64, HashMap<String, Vec<String>>)>,
    /// What the plan comes to, as of the last decision or improvement.
    predicted: Option<PlanReport>,
    /// The fleet's time at the last decision.
    at: f64,
    /// Candidates of the widest rollout a search played for this plan.
    rollout_k: usize,
    seed: u64,
}

/// What a plan comes to, as of its last decision or improvement.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct PlanReport {
    /// The share of the session's tasks (by priority) done on time, or planned to be.
    pub predicted_on_time: f64,
    /// Pending tasks in the plan.
    pub tasks: usize,
    /// The fleet's time at the decision whose state a search last changed the plan from (its
    /// first search, a decision's or one between events after it).
    pub improved_at: f64,
    /// How long searches have worked on the plan, in milliseconds.
    pub searched_ms: f64,
    /// The searches that changed it (the first counts).
    pub improvements: u64,
}

/// Task indices per robot index: the plan as the state at hand numbers it.
type Indexed = Vec<Vec<usize>>;

impl Plan {
    pub fn new(spec: PlanSpec, seed: u64) -> Self {
        Self {
            name: spec.name(),
            spec,
            sequences: None,
            predicted: None,
            at: 0.0,
            rollout_k: ROLLOUT_K,
            seed,
        }
    }

    /// The plan after `state`: searched afresh the first time, else the kept one repaired and,
    /// with `improve_ms`, improved.
    fn current_plan(&mut self, state: &SimState<'_>, robot: usize) -> Result<Indexed, PolicyError> {
        let started = Instant::now();
        // a state of another episode (the next instance of an evaluation) is planned afresh
        self.at = state.robot(robot).time;
        let (plan, search, changed) = match self.kept(state) {
            Some(kept) => {
                let repaired = repair(state, &kept);
                let changed = repaired != kept;
                (repaired, self.spec.improve_ms, changed)
            }
            None => {
                (self.predicted, self.rollout_k) = (None, ROLLOUT_K);
                (first_plan(state, started + ms(self.spec.budget_ms))?, self.spec.budget_ms, true)
            }
        };
        let first = self.predicted.is_none();
        let found = (search > 0.0).then(|| self.search(state, plan.clone(), started + ms(search))).flatten();
        let (plan, predicted) = match found {
            Some((better, o)) => (better, Some(o)),
            None => {
                let predicted = changed.then(|| followed(state, &plan)).flatten();
                (plan, predicted)
            }
        };
        self.report(state, &plan, first, started, predicted);
        Ok(plan)
    }

    /// The kept plan in `state`'s numbering, if it is for `state`'s episode.
    fn kept(&self, state: &SimState<'_>) -> Option<Indexed> {
        match &self.sequences {
            Some((episode, kept)) if *episode == state.episode() => Some(indexed(state, kept)),
            _ => None,
        }
    }

    /// `plan` improved until `until`, if a search found better as followed (the searches
    /// score each robot's sequence on its own, and a plan that leaves a robot idle while
    /// others still have work it could take is not what the fleet does: [`followed`]): a
    /// rollout with more candidates than any before it, when it fits the time, then local
    /// search on the better of the two.
    fn search(&mut self, state: &SimState<'_>, plan: Indexed, until: Instant) -> Option<(Indexed, Outcome)> {
        self.seed = self.seed.wrapping_add(1);
        let now = followed(state, &plan)?;
        let mut best = (plan, now);
        if let Some(wider) = self.wider_rollout(state, until)
            && let Some(o) = followed(state, &wider)
            && o.beats(best.1)
        {
            best = (wider, o);
        }
        if let (Some(better), _) = improve_from(state, best.0.clone(), (until, usize::MAX), self.seed)
            && let Some(o) = followed(state, &better.robots)
            && o.beats(best.1)
        {
            best = (better.robots, o);
        }
        if !best.1.beats(now) {
            return None;
        }
        if let Some(report) = &mut self.predicted {
            report.improved_at = self.at;
            report.improvements += 1;
        }
        Some(best)
    }

    /// The plan of a rollout from `state` with twice the candidates of the last (up to
    /// [`MAX_ROLLOUT_K`]), if its estimate fits before `until` and it finishes by then.
    fn wider_rollout(&mut self, state: &SimState<'_>, until: Instant) -> Option<Indexed> {
        let k = self.rollout_k * 2;
        if k > MAX_ROLLOUT_K {
            return None;
        }
        let began = Instant::now();
        episode_from(state, Heuristic::Bigmrta.build(0).as_mut(), Some(until)).ok()??;
        if !rollout_fits(began.elapsed(), k, state.pending_count(), until) {
            return None;
        }
        let played = rollout_from(state, k, (until, until)).ok()??;
        self.rollout_k = k;
        Some(plan_after(state, &played))
    }

    /// The report of `plan` after `state`: its pending tasks, the search time since `started`,
    /// and, when the plan changed, what it comes to followed (`predicted`; a plan only
    /// followed comes to what it came to). A `first` plan gets a report of its own.
    fn report(
        &mut self,
        state: &SimState<'_>,
        plan: &Indexed,
        first: bool,
        started: Instant,
        predicted: Option<Outcome>,
    ) {
        if self.predicted.is_none() && predicted.is_none() {
            return;
        }
        let report = self.predicted.get_or_insert(PlanReport {
            predicted_on_time: 1.0,
            tasks: 0,
            improved_at: self.at,
            searched_ms: 0.0,
            improvements: u64::from(first),
        });
        report.tasks = plan.iter().map(Vec::len).sum();
        report.searched_ms += started.elapsed().as_secs_f64() * 1e3;
        if let Some(o) = predicted {
            let total: f64 = state.instance().tasks.iter().map(|t| t.priority).sum();
            report.predicted_on_time = if total > 0.0 { o.on_time / total } else { 1.0 };
        }
    }

    /// Keeps `plan` for `state`'s episode, by ids.
    fn keep(&mut self, state: &SimState<'_>, plan: &Indexed) {
        let instance = state.instance();
        let ids = |seq: &Vec<usize>| seq.iter().map(|&t| instance.tasks[t].id.clone()).collect();
        let sequences = instance.robots.iter().zip(plan).map(|(r, seq)| (r.id.clone(), ids(seq))).collect();
        self.sequences = Some((state.episode(), sequences));
    }
}

fn ms(ms: f64) -> Duration {
    Duration::from_secs_f64(ms / 1e3)
}

impl Policy for Plan {
    fn name(&self) -> &str {
        &self.name
    }

    fn fork(&self) -> Option<Box<dyn Policy>> {
        Some(Box::new(self.clone()))
    }

    fn planned(&self) -> Option<PlanReport> {
        self.predicted
    }

    fn choose(&mut self, state: &SimState<'_>, robot: usize) -> Result<Option<usize>, PolicyError> {
        let mut plan = self.current_plan(state, robot)?;
        let next = match plan[robot].first() {
            Some(&t) if state.is_valid(robot, t) => Some(t),
            // nothing planned for it that it can take (a search found it best idle, but a
            // robot with work it can do must take some): the task it does best to take on
            _ => match take_over(state, &plan, robot) {
                Some(t) => Some(t),
                None => super::Nearest.choose(state, robot)?,
            },
        };
        if let Some(t) = next {
            plan.iter_mut().for_each(|seq| seq.retain(|&x| x != t));
        }
        if let Some(report) = &mut self.predicted {
            report.tasks = plan.iter().map(Vec::len).sum();
        }
        self.keep(state, &plan);
        Ok(next)
    }

    /// Local search on the kept plan from `state` (the fleet between events) until `until`.
    fn improve(&mut self, state: &SimState<'_>, until: Instant) -> bool {
        let Some(kept) = self.kept(state) else { return false };
        let started = Instant::now();
        let plan = repair(state, &kept);
        let repaired = plan != kept;
        let (plan, predicted, found) = match self.search(state, plan.clone(), until) {
            Some((better, o)) => (better, Some(o), true),
            None => (plan.clone(), repaired.then(|| followed(state, &plan)).flatten(), false),
        };
        self.report(state, &plan, false, started, predicted);
        self.keep(state, &plan);
        found
    }
}

/// The best of the starting episodes from `state`, as the tasks each robot does after it: the
/// heuristics' (EDF's always runs to its end: there must be a plan; the others are given up at
/// `deadline`), then a rollout over BiG-MRTA ranked by nearest (the best guide on scarce
/// fleets), when BiG-MRTA's episode says it fits in the first half of the budget.
fn first_plan(state: &SimState<'_>, deadline: Instant) -> Result<Indexed, PolicyError> {
    let started = Instant::now();
    let rollouts_end = started + (deadline.saturating_duration_since(started)) / 2;
    let mut best: Option<(Outcome, Indexed)> = None;
    let mut keep = |sim: SimState<'_>| {
        let found = sim.outcome();
        if best.as_ref().is_none_or(|(b, _)| found.beats(*b)) {
            best = Some((found, plan_after(state, &sim)));
        }
    };
    let mut base_took = None;
    for (i, heuristic) in STARTS.into_iter().enumerate() {
        let began = Instant::now();
        let until = (i > 0).then_some(deadline);
        if let Some(sim) = episode_from(state, heuristic.build(0).as_mut(), until)? {
            keep(sim);
            if heuristic == Heuristic::Bigmrta {
                base_took = Some(began.elapsed());
            }
        }
    }
    if base_took.is_some_and(|took| rollout_fits(took, ROLLOUT_K, state.pending_count(), rollouts_end))
        && let Some(sim) = rollout_from(state, ROLLOUT_K, (rollouts_end, deadline))?
    {
        keep(sim);
    }
    Ok(best.map(|(_, plan)| plan).unwrap_or_default())
}

/// Whether a rollout with `k` candidates over `pending` tasks fits before `until`, when
/// BiG-MRTA's episode took `base_took`: each decision plays about k of its episodes, half of
/// one each on average.
fn rollout_fits(base_took: Duration, k: usize, pending: usize, until: Instant) -> bool {
    Instant::now() + base_took * k as u32 * pending as u32 / 2 < until
}

/// A rollout's episode from `state` over BiG-MRTA ranked by nearest (the best guide on
/// scarce fleets) with `k` candidates, its lookahead given up at `lookahead` (it decides as
/// its base then) and the episode at `until` (None).
fn rollout_from<'a>(
    state: &SimState<'a>,
    k: usize,
    (lookahead, until): (Instant, Instant),
) -> Result<Option<SimState<'a>>, PolicyError> {
    let spec = RolloutSpec { guide: Some("nearest".into()), k, ..RolloutSpec::default() };
    let (guide, base) = (Heuristic::Nearest.build(0), Heuristic::Bigmrta.build(0));
    let mut rollout = Rollout::new(spec.name(), guide, base, &spec).until(lookahead);
    episode_from(state, &mut rollout, Some(until))
}

/// The tasks each robot does in `played` after `state`: an episode played on from it, as a plan.
fn plan_after(state: &SimState<'_>, played: &SimState<'_>) -> Indexed {
    let done = state.visits().iter().map(Vec::len);
    played.visits().iter().zip(done).map(|(v, n)| v[n..].iter().map(|v| v.task).collect()).collect()
}

/// `policy`'s episode on from `state` ([`play_until`]), its errors as a policy's.
fn episode_from<'a>(
    state: &SimState<'a>,
    policy: &mut dyn Policy,
    deadline: Option<Instant>,
) -> Result<Option<SimState<'a>>, PolicyError> {
    play_until(state.clone(), policy, deadline).map_err(|e| match e {
        EpisodeError::Cancelled => PolicyError::Cancelled,
        e => PolicyError::Inference(format!("plan: {e}")),
    })
}

#[cfg(test)]
mod tests;
