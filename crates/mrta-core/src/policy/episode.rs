//! The decision step every caller shares, and whole episodes built from it: offline runs
//! (`run_episode`) and live fleets (`crate::fleet`) decide through the same function.

use std::time::{Duration, Instant};

use super::{Policy, PolicyError};
use crate::problem::Instance;
use crate::sim::{Schedule, SimError, SimState, Visit};

/// A policy that broke the rules of the episode.
#[derive(Debug, thiserror::Error)]
pub enum EpisodeError {
    #[error("policy {policy} returned no task for robot {robot}, which has valid tasks")]
    NoChoice { policy: String, robot: usize },
    #[error("policy {policy}: {source}")]
    Invalid { policy: String, source: SimError },
    #[error("policy {policy}: {source}")]
    Failed { policy: String, source: PolicyError },
    /// Its requester gave up before the episode ended ([`crate::cancel`]).
    #[error("cancelled before the episode ended")]
    Cancelled,
}

/// Robot `r` decides: the policy's task, assigned. `None` when `r` has no valid task (the
/// policy is not asked). Every episode decides through here, so this is where one stops when
/// its requester gives up (`Cancelled`), and where it shares its core with queued jobs.
pub fn decide(
    state: &mut SimState<'_>,
    policy: &mut dyn Policy,
    r: usize,
) -> Result<Option<Visit>, EpisodeError> {
    if crate::cores::checkpoint() {
        return Err(EpisodeError::Cancelled);
    }
    if state.valid_tasks(r).next().is_none() {
        return Ok(None);
    }
    let t = (policy.choose(state, r))
        .map_err(|source| match source {
            PolicyError::Cancelled => EpisodeError::Cancelled,
            source => EpisodeError::Failed { policy: policy.name().to_string(), source },
        })?
        .ok_or_else(|| EpisodeError::NoChoice { policy: policy.name().to_string(), robot: r })?;
    let visit = state
        .assign(r, t)
        .map_err(|source| EpisodeError::Invalid { policy: policy.name().to_string(), source })?;
    Ok(Some(visit))
}

/// Runs one episode to the end: the decision robot asks `policy` for its next task until no
/// task is pending or no robot is active.
pub fn run_episode(instance: &Instance, policy: &mut dyn Policy) -> Result<Schedule, EpisodeError> {
    Ok(run_episode_until(instance, policy, None)?.expect("an episode without a deadline ends"))
}

/// [`run_episode`], given up (`None`) when `deadline` passes before the episode ends, or
/// when the next decision, as slow as the slowest one so far, would end past it.
pub fn run_episode_until(
    instance: &Instance,
    policy: &mut dyn Policy,
    deadline: Option<Instant>,
) -> Result<Option<Schedule>, EpisodeError> {
    let played = play_until(SimState::new(instance), policy, deadline)?;
    Ok(played.map(|state| Schedule::from_state(&state, policy.name())))
}

/// Plays `state` on to the end of its episode with `policy`: the end state, or `None` when
/// `deadline` passes first, or when the next decision, as slow as the slowest one so far,
/// would end past it.
pub(crate) fn play_until<'a>(
    mut state: SimState<'a>,
    policy: &mut dyn Policy,
    deadline: Option<Instant>,
) -> Result<Option<SimState<'a>>, EpisodeError> {
    let mut slowest = Duration::ZERO;
    // `decision_robot` only returns robots with a valid task, so each step assigns one
    while let Some(r) = state.decision_robot() {
        let now = Instant::now();
        if deadline.is_some_and(|d| now + slowest >= d) {
            return Ok(None);
        }
        decide(&mut state, policy, r)?;
        slowest = slowest.max(now.elapsed());
    }
    Ok(Some(state))
}
