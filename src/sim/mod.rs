//! The allocation simulator: state, episodes and schedules.

mod plan;
mod schedule;
mod state;

pub use plan::{Plans, schedule_from_plans};
pub use schedule::{RobotPlan, Schedule, ScheduledVisit, reward};
pub use state::{Location, Progress, RobotState, SimError, SimState, Visit};

use crate::policy::{Policy, PolicyError};
use crate::problem::Instance;

/// A policy that broke the rules of the episode.
#[derive(Debug, thiserror::Error)]
pub enum EpisodeError {
    #[error("policy {policy} returned no task for robot {robot}, which has valid tasks")]
    NoChoice { policy: String, robot: usize },
    #[error("policy {policy}: {source}")]
    Invalid { policy: String, source: SimError },
    #[error("policy {policy}: {source}")]
    Failed { policy: String, source: PolicyError },
}

/// Runs one episode to the end: the decision robot asks `policy` for its next task until no
/// task is pending or no robot is active.
pub fn run_episode(instance: &Instance, policy: &mut dyn Policy) -> Result<Schedule, EpisodeError> {
    let mut state = SimState::new(instance);
    while let Some(r) = state.decision_robot() {
        let t = policy
            .choose(&state, r)
            .map_err(|source| EpisodeError::Failed { policy: policy.name().to_string(), source })?
            .ok_or_else(|| EpisodeError::NoChoice { policy: policy.name().to_string(), robot: r })?;
        state
            .assign(r, t)
            .map_err(|source| EpisodeError::Invalid { policy: policy.name().to_string(), source })?;
    }
    Ok(Schedule::from_state(&state, policy.name()))
}
