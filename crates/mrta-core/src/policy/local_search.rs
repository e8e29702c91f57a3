//! Local search on the per-robot task sequences of a schedule: half the moves ruin and recreate
//! ([`recreate`]: take out tasks near one another and put them back where they fit best), the
//! others relocate a task (to another place in its robot's sequence or to another robot's),
//! swap two tasks, or reverse a stretch of one sequence (2-opt). Each candidate is scored by
//! replaying the sequences in the simulator.
//! Late tasks are picked first half of the time, since moving them is what can turn them on
//! time. A move is kept when the schedule is at least as good (on-time tasks counted by
//! priority, then reward), so
//! the search walks plateaus; the best schedule seen is returned.

use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::problem::Instance;
use crate::sim::{Outcome, Schedule, SimState};

mod recreate;

/// The share of moves that ruin and recreate ([`recreate`]); the rest are the small moves,
/// which polish what it builds. Half and half did best of 0.2-1.0 on hard3-complex, at 200 ms
/// and at 1 s (BENCHMARKS).
const RECREATE_SHARE: f64 = 0.5;

/// What a search did.
#[derive(Debug, Clone, Copy, Default)]
pub struct LocalSearchStats {
    /// Candidates scored.
    pub tried: usize,
    /// Candidates better than the best before them.
    pub improved: usize,
}

/// Per-robot task sequences, by index, and their score.
#[derive(Clone)]
struct Sequences {
    robots: Vec<Vec<usize>>,
    /// The on-time tasks' priorities summed, then the reward.
    score: Outcome,
    late: Vec<usize>,
}

impl Sequences {
    /// Scores `robots` by replaying them after `base` (each robot goes on from where it is
    /// there); None if one robot cannot do one of its tasks.
    fn scored(base: &SimState<'_>, robots: Vec<Vec<usize>>) -> Option<Self> {
        let mut state = base.clone();
        let mut late = Vec::new();
        for (r, tasks) in robots.iter().enumerate() {
            for &t in tasks {
                if !state.assign(r, t).ok()?.on_time {
                    late.push(t);
                }
            }
        }
        Some(Self { robots, score: state.outcome(), late })
    }

    fn better_than(&self, other: &Self) -> bool {
        self.score.beats(other.score)
    }

    fn position(&self, task: usize) -> (usize, usize) {
        self.robots
            .iter()
            .enumerate()
            .find_map(|(r, seq)| seq.iter().position(|&t| t == task).map(|i| (r, i)))
            .expect("every scheduled task is in a sequence")
    }
}

/// Improves `start` (a schedule of `instance`) until `deadline`; None when nothing better was
/// found. `seed` drives the choice of moves.
pub fn improve(
    instance: &Instance,
    start: &Schedule,
    deadline: Instant,
    seed: u64,
) -> (Option<Schedule>, LocalSearchStats) {
    let index: std::collections::HashMap<&str, usize> =
        instance.tasks.iter().enumerate().map(|(i, t)| (t.id.as_str(), i)).collect();
    let robots: Vec<Vec<usize>> =
        start.robots.iter().map(|p| p.visits.iter().map(|v| index[v.task.as_str()]).collect()).collect();
    let base = SimState::new(instance);
    let (found, stats) = improve_from(&base, robots, (deadline, usize::MAX), seed);
    let Some(found) = found else { return (None, stats) };
    let mut state = base;
    for (r, tasks) in found.robots.iter().enumerate() {
        for &t in tasks {
            state.assign(r, t).expect("scored by the search");
        }
    }
    (Some(Schedule::from_state(&state, &start.policy)), stats)
}

/// Better sequences than `robots` (task indices per robot, done after `base`), what they come
/// to, and how the search went; None when nothing better was found by `deadline` or within
/// `moves` candidates, or when `robots` cannot be replayed. `seed` drives the moves.
pub fn improve_from(
    base: &SimState<'_>,
    robots: Vec<Vec<usize>>,
    (deadline, moves): (Instant, usize),
    seed: u64,
) -> (Option<Improved>, LocalSearchStats) {
    search(base, robots, (deadline, moves), seed, RECREATE_SHARE)
}

/// [`improve_from`] with `share` of the moves ruin and recreate.
fn search(
    base: &SimState<'_>,
    robots: Vec<Vec<usize>>,
    (deadline, moves): (Instant, usize),
    seed: u64,
    share: f64,
) -> (Option<Improved>, LocalSearchStats) {
    let mut stats = LocalSearchStats::default();
    let Some(mut current) = Sequences::scored(base, robots) else {
        return (None, stats);
    };
    let initial = current.score;
    let can = |r: usize, t: usize| base.is_valid(r, t) && base.robot(r).active;
    let mut best = current.clone();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let scheduled: usize = current.robots.iter().map(Vec::len).sum();
    while scheduled > 1 && stats.tried < moves && Instant::now() < deadline && !crate::cores::checkpoint() {
        let candidate = if rng.random_bool(share) {
            recreate::ruin_and_recreate(base, &current.robots, &current.late, &mut rng, &can)
        } else {
            neighbour(&current, &mut rng, &can)
        };
        let Some(candidate) = candidate else {
            continue;
        };
        stats.tried += 1;
        let Some(candidate) = Sequences::scored(base, candidate) else {
            continue;
        };
        if candidate.better_than(&best) {
            best = candidate.clone();
            stats.improved += 1;
        }
        if !current.better_than(&candidate) {
            current = candidate;
        }
    }
    if best.score == initial {
        return (None, stats);
    }
    (Some(Improved { robots: best.robots, outcome: best.score }), stats)
}

/// Sequences a search found, and what they come to.
#[derive(Debug, Clone)]
pub struct Improved {
    pub robots: Vec<Vec<usize>>,
    pub outcome: Outcome,
}

/// One random move from `s`: the new sequences, or None when the move drawn does not apply.
fn neighbour(
    s: &Sequences,
    rng: &mut ChaCha8Rng,
    can: &impl Fn(usize, usize) -> bool,
) -> Option<Vec<Vec<usize>>> {
    let task = if !s.late.is_empty() && rng.random_bool(0.5) {
        s.late[rng.random_range(0..s.late.len())]
    } else {
        let r = rng.random_range(0..s.robots.len());
        let seq = &s.robots[r];
        if seq.is_empty() {
            return None;
        }
        seq[rng.random_range(0..seq.len())]
    };
    let (r, i) = s.position(task);
    let mut robots = s.robots.clone();
    match rng.random_range(0..3) {
        // relocate
        0 => {
            let to = rng.random_range(0..robots.len());
            if !can(to, task) {
                return None;
            }
            robots[r].remove(i);
            let at = rng.random_range(0..=robots[to].len());
            robots[to].insert(at, task);
        }
        // swap with another task
        1 => {
            let other = rng.random_range(0..robots.len());
            if robots[other].is_empty() {
                return None;
            }
            let j = rng.random_range(0..robots[other].len());
            let t2 = robots[other][j];
            if t2 == task || !can(other, task) || !can(r, t2) {
                return None;
            }
            robots[r][i] = t2;
            robots[other][j] = task;
        }
        // 2-opt: reverse the stretch between this task and another of its robot
        _ => {
            let j = rng.random_range(0..robots[r].len());
            let (a, b) = (i.min(j), i.max(j));
            if a == b {
                return None;
            }
            robots[r][a..=b].reverse();
        }
    }
    Some(robots)
}

#[cfg(test)]
mod tests;
