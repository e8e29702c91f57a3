//! BiG-MRTA (Ghassemi and Chowdhury): a bipartite graph of robots and tasks whose edges are
//! the pairs that would finish on time, weighted by an incentive that falls with the finish
//! time; the maximum weighted matching decides, and the decision robot takes its match.

use pathfinding::kuhn_munkres::kuhn_munkres;
use pathfinding::matrix::Matrix;

use super::{Edf, Policy, PolicyError};
use crate::sim::SimState;

/// Incentives are scaled to integers for the Hungarian algorithm.
const SCALE: f64 = 1e8;
/// The largest incentive: far from overflow even summed over a million robots.
const MAX_INCENTIVE: f64 = 1e12;
/// How much a task's priority weighs in its incentive: `priority^0.15`. The matching is myopic:
/// at full weight (exponent 1) it takes a priority-5 task now that could have waited, and the
/// tight tasks it passes over are lost, so the weighted success rate falls (0.975 where
/// ignoring priorities gives 0.999); ignored, a scarce fleet spends itself on light tasks.
/// 0.15 was the best of 0 to 1 on six constrained sets (docs/BENCHMARKS.md).
const PRIORITY_EXPONENT: f64 = 0.15;

#[derive(Debug, Clone, Copy, Default)]
pub struct BigMrta;

impl BigMrta {
    /// Incentive of robot `r` doing task `t` now, when it would finish on time (else no edge,
    /// 0): `priority_t^0.15 * (D_max / D_t) * exp(-finish / D_max)`. It falls with the finish time,
    /// and the urgency factor makes the matching serve tight deadlines first; without it the
    /// matching behaves like `nearest` (see docs/RESULTS.md). The priority weighs a task, damped
    /// ([`PRIORITY_EXPONENT`]).
    fn incentive(state: &SimState<'_>, r: usize, t: usize, d_max: f64) -> i64 {
        let task = &state.instance().tasks[t];
        match state.finish_time(r, t) {
            Some(f) if state.is_valid(r, t) && f <= task.deadline => {
                // most tasks have priority 1: skip the power (R·T incentives a decision)
                let weight = if task.priority == 1.0 { 1.0 } else { task.priority.powf(PRIORITY_EXPONENT) };
                let value = weight * (-f / d_max).exp() * (d_max / task.deadline) * SCALE;
                value.round().clamp(1.0, MAX_INCENTIVE) as i64
            }
            _ => 0,
        }
    }
}

impl Policy for BigMrta {
    fn name(&self) -> &str {
        "bigmrta"
    }

    fn choose(&mut self, state: &SimState<'_>, robot: usize) -> Result<Option<usize>, PolicyError> {
        let d_max = state.instance().max_deadline();
        let robots: Vec<usize> =
            (0..state.robots().len()).filter(|&r| r == robot || state.robot(r).active).collect();
        let Some(me) = robots.iter().position(|&r| r == robot) else { return Ok(None) };
        // Only tasks that some robot could finish on time can be matched. Each incentive is
        // computed once, in `weights` (task-major), since the matching reads it several times.
        let mut tasks = Vec::new();
        let mut weights = Vec::new();
        for t in (0..state.instance().tasks.len()).filter(|&t| state.is_pending(t)) {
            let row = weights.len();
            weights.extend(robots.iter().map(|&r| Self::incentive(state, r, t, d_max)));
            if weights[row..].iter().any(|&w| w > 0) {
                tasks.push(t);
            } else {
                weights.truncate(row);
            }
        }
        let w = |i: usize, j: usize| weights[j * robots.len() + i];
        if !(0..tasks.len()).any(|j| w(me, j) > 0) {
            return Edf.choose(state, robot);
        }
        // kuhn_munkres needs rows <= columns: put the smaller side on the rows.
        let matched = if robots.len() <= tasks.len() {
            let m = Matrix::from_fn(robots.len(), tasks.len(), |(i, j)| w(i, j));
            let (_, assign) = kuhn_munkres(&m);
            Some(assign[me]).filter(|&j| w(me, j) > 0)
        } else {
            let m = Matrix::from_fn(tasks.len(), robots.len(), |(j, i)| w(i, j));
            let (_, assign) = kuhn_munkres(&m);
            assign.iter().position(|&i| i == me).filter(|&j| w(me, j) > 0)
        };
        match matched {
            Some(j) => Ok(Some(tasks[j])),
            None => Edf.choose(state, robot),
        }
    }
}
