//! Policies: given the state and the decision robot, pick its next task.
//!
//! The heuristics and the ONNX models (E2AN and the learned baselines) implement one trait;
//! [`Catalog`] finds either by name. [`decide`] is the one decision step of offline episodes
//! and live fleets alike.

mod anytime;
mod bigmrta;
mod catalog;
mod episode;
mod heuristics;
mod label;
pub mod local_search;
pub mod onnx;
mod plan;
mod rollout;

pub use anytime::{Attempt, Budget, Cancelled, MAX_SEARCH_MS, SearchReport, anytime_solve, search_time};
pub use bigmrta::BigMrta;
pub use catalog::{Catalog, CatalogError, PolicyInfo};
pub use episode::{EpisodeError, decide, run_episode, run_episode_until};
pub use heuristics::{Edf, Nearest, RandomPolicy};
pub use label::{Labels, label_episode};
pub use onnx::{Batching, Device, ModelError, OnnxModel, OnnxPolicy};
pub use plan::{PLAN, Plan, PlanReport, PlanSpec};
pub use rollout::{ROLLOUT, Rollout, RolloutSpec};

use crate::sim::SimState;

/// Picks the next task of the decision robot. The task must be valid for that robot
/// (pending, payload-compatible, reachable); `None` only when it has no valid task.
pub trait Policy: Send {
    fn name(&self) -> &str;
    fn choose(&mut self, state: &SimState<'_>, robot: usize) -> Result<Option<usize>, PolicyError>;

    /// Valid tasks of the decision robot, best first, into `out` (cleared first): the
    /// candidates a rollout guided by this policy tries. The first is what `choose` picks;
    /// by default it is the only one.
    fn rank(&mut self, state: &SimState<'_>, robot: usize, out: &mut Vec<usize>) -> Result<(), PolicyError> {
        out.clear();
        out.extend(self.choose(state, robot)?);
        Ok(())
    }

    /// A copy that decides from here on as this one would, what it keeps included (a plan),
    /// to play a forecast; `None` (the default) when a fresh policy of the same name does.
    fn fork(&self) -> Option<Box<dyn Policy>> {
        None
    }

    /// What the plan it keeps comes to, for a policy that keeps one.
    fn planned(&self) -> Option<PlanReport> {
        None
    }

    /// Works until `until` on choosing better from `state` on (a plan's local search between
    /// events); whether what it keeps changed. By default there is nothing to improve.
    fn improve(&mut self, _state: &SimState<'_>, _until: std::time::Instant) -> bool {
        false
    }
}

/// A policy that could not decide.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PolicyError {
    #[error("inference failed: {0}")]
    Inference(String),
    /// Its requester gave up ([`crate::cancel`]).
    #[error("cancelled")]
    Cancelled,
}

/// The bundled model the service and `--policy e2an` use unless told otherwise.
pub const DEFAULT_MODEL: &str = "models/e2an-basic.onnx";

/// The hand-written policies, which need no model.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Heuristic {
    /// Uniform over valid tasks (the paper's RD), seeded.
    Random,
    /// Earliest deadline among tasks still finishable on time, else earliest deadline.
    Edf,
    /// Shortest travel among tasks finishable on time, else shortest travel.
    Nearest,
    /// BiG-MRTA: maximum weighted bipartite matching of robots and on-time tasks.
    Bigmrta,
}

impl Heuristic {
    pub const ALL: [Heuristic; 4] =
        [Heuristic::Random, Heuristic::Edf, Heuristic::Nearest, Heuristic::Bigmrta];

    pub fn as_str(self) -> &'static str {
        match self {
            Heuristic::Random => "random",
            Heuristic::Edf => "edf",
            Heuristic::Nearest => "nearest",
            Heuristic::Bigmrta => "bigmrta",
        }
    }

    /// The heuristic called `name`, if one is.
    pub fn named(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|h| h.as_str() == name)
    }

    /// A fresh policy; `seed` drives the ones that sample.
    pub fn build(self, seed: u64) -> Box<dyn Policy> {
        match self {
            Heuristic::Random => Box::new(RandomPolicy::new(seed)),
            Heuristic::Edf => Box::new(Edf),
            Heuristic::Nearest => Box::new(Nearest),
            Heuristic::Bigmrta => Box::new(BigMrta),
        }
    }
}

impl std::fmt::Display for Heuristic {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The `KEY=VALUE` options of a policy named `family` or `family:OPTIONS`, in order; `None`
/// when `name` is another policy's.
pub(crate) fn options_of<'a>(name: &'a str, family: &str) -> Option<Result<Vec<(&'a str, &'a str)>, String>> {
    let options = match name.strip_prefix(family)? {
        "" => "",
        rest => rest.strip_prefix(':')?,
    };
    let pair =
        |o: &'a str| o.split_once('=').ok_or_else(|| format!("{family} option {o:?} is not KEY=VALUE"));
    Some(options.split(',').filter(|o| !o.is_empty()).map(pair).collect())
}

/// The order of [`best_on_time_first`], every valid task: on time first, then by `key`, then
/// by index.
pub(crate) fn rank_on_time_first<K: PartialOrd>(
    state: &SimState<'_>,
    robot: usize,
    key: impl Fn(usize) -> K,
    out: &mut Vec<usize>,
) {
    out.clear();
    out.extend(state.valid_tasks(robot));
    out.sort_by(|&a, &b| {
        let rank = |t| (!state.on_time(robot, t), key(t));
        rank(a).partial_cmp(&rank(b)).unwrap_or(std::cmp::Ordering::Equal).then(a.cmp(&b))
    });
}

/// The valid task minimising `key`, preferring tasks `robot` can finish on time; ties go to
/// the lowest index. The shared rule of EDF and nearest.
pub(crate) fn best_on_time_first<K: PartialOrd>(
    state: &SimState<'_>,
    robot: usize,
    key: impl Fn(usize) -> K,
) -> Option<usize> {
    let mut best: Option<(bool, K, usize)> = None;
    for t in state.valid_tasks(robot) {
        let cand = (!state.on_time(robot, t), key(t), t);
        // Order: on-time first, then key, then index (`valid_tasks` is in index order, so
        // strict comparison keeps the lowest index among equals).
        if best.as_ref().is_none_or(|b| (cand.0, &cand.1) < (b.0, &b.1)) {
            best = Some(cand);
        }
    }
    best.map(|b| b.2)
}
