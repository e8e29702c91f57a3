//! The allocation simulator: state, progress and schedules. Episodes, which need a policy, are
//! run in [`crate::policy`] (data flows one way: the simulator knows no policy).

mod plan;
mod schedule;
mod state;

pub use plan::{Plans, schedule_from_plans};
pub use schedule::{RobotPlan, Schedule, ScheduledVisit, reward};
pub use state::{Location, Outcome, Progress, RobotState, SimError, SimState, Visit};
