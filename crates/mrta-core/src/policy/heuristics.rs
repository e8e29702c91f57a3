//! Hand rules: random, earliest deadline first, nearest.

use rand::SeedableRng;
use rand::seq::IteratorRandom;
use rand_chacha::ChaCha8Rng;

use super::{Policy, PolicyError, best_on_time_first, rank_on_time_first};
use crate::sim::SimState;

/// Uniform over the valid tasks (the paper's RD).
#[derive(Debug, Clone)]
pub struct RandomPolicy {
    rng: ChaCha8Rng,
}

impl RandomPolicy {
    pub fn new(seed: u64) -> Self {
        Self { rng: ChaCha8Rng::seed_from_u64(seed) }
    }
}

impl Policy for RandomPolicy {
    fn name(&self) -> &str {
        "random"
    }

    fn choose(&mut self, state: &SimState<'_>, robot: usize) -> Result<Option<usize>, PolicyError> {
        Ok(state.valid_tasks(robot).choose(&mut self.rng))
    }
}

/// Earliest deadline among the tasks the robot can still finish on time, else the earliest
/// deadline overall; equal deadlines go to the higher priority.
#[derive(Debug, Clone, Copy, Default)]
pub struct Edf;

impl Edf {
    /// The order EDF ranks task `t` by: its deadline, then its priority, highest first.
    fn key(state: &SimState<'_>, t: usize) -> (f64, f64) {
        let task = &state.instance().tasks[t];
        (task.deadline, -task.priority)
    }
}

impl Policy for Edf {
    fn name(&self) -> &str {
        "edf"
    }

    fn choose(&mut self, state: &SimState<'_>, robot: usize) -> Result<Option<usize>, PolicyError> {
        Ok(best_on_time_first(state, robot, |t| Self::key(state, t)))
    }

    fn rank(&mut self, state: &SimState<'_>, robot: usize, out: &mut Vec<usize>) -> Result<(), PolicyError> {
        rank_on_time_first(state, robot, |t| Self::key(state, t), out);
        Ok(())
    }
}

/// Shortest travel among the tasks the robot can still finish on time, else the shortest
/// travel overall.
#[derive(Debug, Clone, Copy, Default)]
pub struct Nearest;

impl Policy for Nearest {
    fn name(&self) -> &str {
        "nearest"
    }

    fn choose(&mut self, state: &SimState<'_>, robot: usize) -> Result<Option<usize>, PolicyError> {
        Ok(best_on_time_first(state, robot, |t| state.distance(robot, t).unwrap_or(f64::INFINITY)))
    }

    fn rank(&mut self, state: &SimState<'_>, robot: usize, out: &mut Vec<usize>) -> Result<(), PolicyError> {
        rank_on_time_first(state, robot, |t| state.distance(robot, t).unwrap_or(f64::INFINITY), out);
        Ok(())
    }
}
