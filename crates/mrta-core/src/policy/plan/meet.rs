//! How a plan meets the fleet's state: the kept plan in the state's numbering, repaired when
//! tasks came or went, a robot it leaves idle given work, and what the plan comes to, scored
//! robot by robot (as the searches score it) or followed as the fleet will.

use std::collections::{HashMap, HashSet};

use super::Indexed;
use crate::sim::{Outcome, SimState};

/// Candidates [`take_over`] weighs at most (the nearest first), so a decision stays cheap.
const TAKE_OVER_CANDIDATES: usize = 16;

/// For `robot`, idle with nothing planned: the pending task whose move to it, first, leaves
/// the plan best (from another robot's sequence, or one the plan does not hold).
pub(super) fn take_over(state: &SimState<'_>, plan: &Indexed, robot: usize) -> Option<usize> {
    let mut candidates: Vec<usize> = state.valid_tasks(robot).collect();
    let distance = |t: usize| state.distance(robot, t).unwrap_or(f64::INFINITY);
    candidates.sort_by(|&a, &b| distance(a).total_cmp(&distance(b)).then(a.cmp(&b)));
    candidates.truncate(TAKE_OVER_CANDIDATES);
    let mut best: Option<(Outcome, usize)> = None;
    for t in candidates {
        let mut moved = plan.clone();
        moved.iter_mut().for_each(|seq| seq.retain(|&x| x != t));
        moved[robot].insert(0, t);
        if let Some(found) = outcome(state, &moved)
            && best.is_none_or(|(b, _)| found.beats(b))
        {
            best = Some((found, t));
        }
    }
    best.map(|(_, t)| t)
}

/// What the fleet does following `plan` from `state`, robots deciding in its order (the
/// earliest idle first): each its next planned task, or with none it can take, the one it
/// does best to take on ([`take_over`]), as [`super::Plan`] answers them. None when a robot
/// cannot do a task of its sequence.
pub(super) fn followed(state: &SimState<'_>, plan: &Indexed) -> Option<Outcome> {
    let mut sim = state.clone();
    let mut plan = plan.clone();
    let mut next = vec![0; plan.len()];
    while let Some(r) = sim.decision_robot() {
        // tasks before `next[r]` are done, or taken over by another robot
        while next[r] < plan[r].len() && !sim.is_pending(plan[r][next[r]]) {
            next[r] += 1;
        }
        let t = match plan[r].get(next[r]) {
            Some(&t) if sim.is_valid(r, t) => t,
            _ => {
                // the plan as a live decision holds it here: what is left of it, pending
                let pending = |seq: &[usize]| seq.iter().copied().filter(|&t| sim.is_pending(t)).collect();
                let rest: Indexed =
                    plan.iter().zip(&next).map(|(seq, &i)| pending(&seq[i.min(seq.len())..])).collect();
                let t = take_over(&sim, &rest, r).or_else(|| sim.valid_tasks(r).next())?;
                plan[r].insert(next[r], t);
                t
            }
        };
        next[r] += 1;
        sim.assign(r, t).ok()?;
    }
    Some(sim.outcome())
}

/// The kept plan in the state's numbering: tasks gone or no longer pending dropped.
pub(super) fn indexed(state: &SimState<'_>, kept: &HashMap<String, Vec<String>>) -> Indexed {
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
pub(super) fn repair(state: &SimState<'_>, plan: &Indexed) -> Indexed {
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
