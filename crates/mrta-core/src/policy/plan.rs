//! The plan policy: a whole schedule for the fleet, searched once and then followed. Its first
//! decision (a session's creation, or the first after a restore) searches within `budget_ms`
//! from the state it is asked in: the episodes of EDF, nearest and BiG-MRTA from there and,
//! when it fits, a rollout's, the best kept, then local search on its task sequences. Each decision after it answers the
//! robot's next planned task, after repairing the plan against the state: tasks no longer
//! pending (handed out, cancelled) leave it, tasks it does not hold (added, or a robot's that
//! left or cannot take them now) go where they cost least, and, with `improve_ms`, local search
//! improves it for that long. The plan is kept by task and robot ids, so it survives events
//! that renumber them.
//!
//! Its options are part of its name: `plan` (the defaults) or `plan:budget_ms=500,improve_ms=10`.

use std::collections::{HashMap, HashSet};
use std::time::{Duration, Instant};

use super::episode::play_until;
use super::local_search::improve_from;
use super::{EpisodeError, Heuristic, Policy, PolicyError, Rollout, RolloutSpec};
use crate::sim::{Outcome, SimState};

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
    /// What the plan comes to, as of the last decision.
    predicted: Option<PlanReport>,
    seed: u64,
}

/// What a plan comes to, as of its last decision.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct PlanReport {
    /// The share of the session's tasks (by priority) done on time, or planned to be.
    pub predicted_on_time: f64,
    /// Pending tasks in the plan.
    pub tasks: usize,
    /// The fleet's time at the decision whose search last changed the plan (its first search,
    /// or an improvement).
    pub improved_at: f64,
}

/// Task indices per robot index: the plan as the state at hand numbers it.
type Indexed = Vec<Vec<usize>>;

impl Plan {
    pub fn new(spec: PlanSpec, seed: u64) -> Self {
        Self { name: spec.name(), spec, sequences: None, predicted: None, seed }
    }

    /// The plan after `state`: searched afresh the first time, else the kept one repaired and,
    /// with `improve_ms`, improved.
    fn current_plan(&mut self, state: &SimState<'_>, robot: usize) -> Result<Indexed, PolicyError> {
        let started = Instant::now();
        // a state of another episode (the next instance of an evaluation) is planned afresh
        let now = state.robot(robot).time;
        let last = self.predicted.map(|p| p.improved_at);
        let (mut plan, search, mut improved_at) = match self.sequences.take() {
            Some((episode, kept)) if episode == state.episode() => {
                (repair(state, &indexed(state, &kept)), self.spec.improve_ms, last.unwrap_or(now))
            }
            _ => (first_plan(state, started + ms(self.spec.budget_ms))?, self.spec.budget_ms, now),
        };
        if search > 0.0 {
            self.seed = self.seed.wrapping_add(1);
            let deadline = started + ms(search);
            if let (Some(better), _) = improve_from(state, plan.clone(), (deadline, usize::MAX), self.seed) {
                plan = better.robots;
                improved_at = now;
            }
        }
        let total: f64 = state.instance().tasks.iter().map(|t| t.priority).sum();
        self.predicted = outcome(state, &plan).map(|o| PlanReport {
            predicted_on_time: if total > 0.0 { o.on_time / total } else { 1.0 },
            // counted once the decision's task has left it (`choose`)
            tasks: 0,
            improved_at,
        });
        Ok(plan)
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
            // nothing planned for it that it can take: the nearest it can, taken from whoever
            // had it (the next repair re-plans around it)
            _ => super::Nearest.choose(state, robot)?,
        };
        if let Some(t) = next {
            plan.iter_mut().for_each(|seq| seq.retain(|&x| x != t));
        }
        if let Some(report) = &mut self.predicted {
            report.tasks = plan.iter().map(Vec::len).sum();
        }
        let instance = state.instance();
        let ids = |seq: &Vec<usize>| seq.iter().map(|&t| instance.tasks[t].id.clone()).collect();
        let sequences = instance.robots.iter().zip(&plan).map(|(r, seq)| (r.id.clone(), ids(seq))).collect();
        self.sequences = Some((state.episode(), sequences));
        Ok(next)
    }
}

/// The best of the starting episodes from `state`, as the tasks each robot does after it: the
/// heuristics' (EDF's always runs to its end: there must be a plan; the others are given up at
/// `deadline`), then a rollout over BiG-MRTA ranked by nearest (the best guide on scarce
/// fleets), when BiG-MRTA's episode says it fits in the first half of the budget.
fn first_plan(state: &SimState<'_>, deadline: Instant) -> Result<Indexed, PolicyError> {
    let started = Instant::now();
    let rollouts_end = started + (deadline.saturating_duration_since(started)) / 2;
    let done: Vec<usize> = state.visits().iter().map(Vec::len).collect();
    let mut best: Option<(Outcome, Indexed)> = None;
    let mut keep = |sim: SimState<'_>| {
        let found = sim.outcome();
        if best.as_ref().is_none_or(|(b, _)| found.beats(*b)) {
            let plan = sim.visits().iter().zip(&done).map(|(v, &n)| v[n..].iter().map(|v| v.task).collect());
            best = Some((found, plan.collect()));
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
    // a rollout decision plays about k of BiG-MRTA's episodes, half of one each on average
    let decisions = state.pending_count() as u32;
    let fits =
        base_took.is_some_and(|took| Instant::now() + took * ROLLOUT_K as u32 * decisions / 2 < rollouts_end);
    if fits {
        let spec = RolloutSpec {
            guide: Some("nearest".into()),
            base: Heuristic::Bigmrta,
            k: ROLLOUT_K,
            budget_ms: None,
        };
        let (guide, base) = (Heuristic::Nearest.build(0), Heuristic::Bigmrta.build(0));
        let mut rollout = Rollout::new(spec.name(), guide, base, &spec).until(rollouts_end);
        if let Some(sim) = episode_from(state, &mut rollout, Some(deadline))? {
            keep(sim);
        }
    }
    Ok(best.map(|(_, plan)| plan).unwrap_or_default())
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

/// The kept plan in the state's numbering: tasks gone or no longer pending dropped.
fn indexed(state: &SimState<'_>, kept: &HashMap<String, Vec<String>>) -> Indexed {
    let instance = state.instance();
    let task: HashMap<&str, usize> =
        instance.tasks.iter().enumerate().map(|(i, t)| (t.id.as_str(), i)).collect();
    let of = |r: &crate::problem::Robot| kept.get(&r.id).map(Vec::as_slice).unwrap_or_default();
    (instance.robots.iter())
        .map(|r| {
            of(r)
                .iter()
                .filter_map(|id| task.get(id.as_str()).copied())
                .filter(|&t| state.is_pending(t))
                .collect()
        })
        .collect()
}

/// `plan` made whole for `state`: each robot keeps the tasks it can still do, and every other
/// pending task goes where the plan comes out best (earliest deadline first), if anywhere.
fn repair(state: &SimState<'_>, plan: &Indexed) -> Indexed {
    let can = |r: usize, t: usize| state.robot(r).active && state.is_valid(r, t);
    let mut plan: Indexed = plan
        .iter()
        .enumerate()
        .map(|(r, seq)| seq.iter().copied().filter(|&t| can(r, t)).collect())
        .collect();
    let planned: HashSet<usize> = plan.iter().flatten().copied().collect();
    let tasks = &state.instance().tasks;
    let mut missing: Vec<usize> =
        (0..tasks.len()).filter(|&t| state.is_pending(t) && !planned.contains(&t)).collect();
    missing.sort_by(|&a, &b| tasks[a].deadline.total_cmp(&tasks[b].deadline).then(a.cmp(&b)));
    for t in missing {
        let mut best: Option<(Outcome, usize, usize)> = None;
        for r in (0..plan.len()).filter(|&r| can(r, t)) {
            for at in 0..=plan[r].len() {
                plan[r].insert(at, t);
                if let Some(found) = outcome(state, &plan)
                    && best.is_none_or(|(b, _, _)| found.beats(b))
                {
                    best = Some((found, r, at));
                }
                plan[r].remove(at);
            }
        }
        if let Some((_, r, at)) = best {
            plan[r].insert(at, t);
        }
    }
    plan
}

/// What `plan` comes to after `state`; None when a robot cannot do a task of its sequence.
fn outcome(state: &SimState<'_>, plan: &Indexed) -> Option<Outcome> {
    let mut sim = state.clone();
    for (r, seq) in plan.iter().enumerate() {
        for &t in seq {
            sim.assign(r, t).ok()?;
        }
    }
    Some(sim.outcome())
}

#[cfg(test)]
mod tests;
