//! What a fleet is told (events), what it answers (assignments), and why it refuses.

use crate::map::Cell;
use crate::policy::EpisodeError;
use crate::problem::{InstanceError, Robot, Task};

/// A decision handed to a robot: `task` is `None` when the robot has nothing left to do.
/// (Its JSON is the service's `api::v1` and the store's record, not this type's.)
#[derive(Debug, Clone, PartialEq)]
pub struct Assignment {
    pub robot: String,
    pub task: Option<String>,
    /// When the robot was told (its idle time).
    pub time: f64,
    /// Expected arrival at the task and finish, from the exact grid distance.
    pub arrive: Option<f64>,
    pub finish: Option<f64>,
    pub on_time: Option<bool>,
}

impl Assignment {
    /// `robot` is told, at `time`, that there is nothing for it.
    pub fn nothing(robot: &str, time: f64) -> Self {
        Self { robot: robot.to_string(), task: None, time, arrive: None, finish: None, on_time: None }
    }
}

/// What a fleet reports. Every event carries the fleet's clock (`time`); robots that were
/// waiting with nothing to do and get work from an event are told at that time. The wire
/// shapes (REST JSON, protobuf) are the service's `api::v1`, the stored one the store's
/// `StoredEvent`: this type can change without breaking a client or a stored log.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// `robot` is idle at `time`, later than it was given its current task, at `cell` when
    /// given (else where the fleet expects it), and asks for its next task.
    Idle {
        robot: String,
        time: f64,
        cell: Option<Cell>,
        /// The task the robot finished, when the fleet says: another than its current one
        /// makes the report stale.
        finished: Option<String>,
    },
    /// A new task joins the pending ones.
    TaskAdded { time: f64, task: Task },
    /// A pending task is withdrawn (one already assigned cannot be).
    TaskCancelled { time: f64, task: String },
    /// A robot joins the fleet idle at its cell (or one that left comes back) and gets a task.
    RobotJoined { time: f64, robot: Robot },
    /// A robot leaves; a task it would finish after `time` goes back to pending.
    RobotLeft { time: f64, robot: String },
    /// A robot's capacity per payload type changes (payload switched, degraded); its current
    /// task keeps its times, the next ones use the new capacity.
    CapacityChanged { time: f64, robot: String, capacity: Vec<f64> },
    /// A pending task's constraints are set anew: `robots` (absent: any robot equipped for it)
    /// and `priority` (absent: 1) replace what the task had. A robot already on its way keeps
    /// its task: only a pending task can be changed.
    TaskConstraintsChanged { time: f64, task: String, robots: Option<Vec<String>>, priority: f64 },
    /// Cells of the fleet's map become blocked or free: the map gets a new revision (made by
    /// whoever owns the map, after [`crate::fleet::Fleet::check_cells`]) and the fleet
    /// continues on it.
    CellsChanged { time: f64, blocked: Vec<Cell>, freed: Vec<Cell> },
}

impl Event {
    /// `robot` is idle at `time` where the fleet expects it, naming no task.
    pub fn idle(robot: impl Into<String>, time: f64) -> Self {
        Event::Idle { robot: robot.into(), time, cell: None, finished: None }
    }

    /// Every kind of event, by the name the wire contracts and the page use for it.
    pub const KINDS: [&'static str; 8] = [
        "idle",
        "task_added",
        "task_cancelled",
        "robot_joined",
        "robot_left",
        "capacity_changed",
        "task_constraints_changed",
        "cells_changed",
    ];

    /// This event's kind, one of [`Event::KINDS`].
    pub fn kind(&self) -> &'static str {
        let i = match self {
            Event::Idle { .. } => 0,
            Event::TaskAdded { .. } => 1,
            Event::TaskCancelled { .. } => 2,
            Event::RobotJoined { .. } => 3,
            Event::RobotLeft { .. } => 4,
            Event::CapacityChanged { .. } => 5,
            Event::TaskConstraintsChanged { .. } => 6,
            Event::CellsChanged { .. } => 7,
        };
        Self::KINDS[i]
    }

    pub fn time(&self) -> f64 {
        match *self {
            Event::Idle { time, .. }
            | Event::TaskAdded { time, .. }
            | Event::TaskCancelled { time, .. }
            | Event::RobotJoined { time, .. }
            | Event::RobotLeft { time, .. }
            | Event::CapacityChanged { time, .. }
            | Event::TaskConstraintsChanged { time, .. }
            | Event::CellsChanged { time, .. } => time,
        }
    }
}

/// What a robot is doing, as the fleet sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RobotStatus {
    /// On a task, or done with it and not yet reported idle.
    Assigned,
    /// Told there is nothing to do; an event that brings work wakes it.
    Waiting,
    /// Left the fleet.
    Left,
}

/// One robot of the fleet now.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotView {
    pub id: String,
    /// Where it is (waiting) or is heading (the cell of its current task).
    pub cell: Cell,
    /// Where it set out from for its current task: the cell it reported, or the task it did
    /// before (where it waits, when waiting). Its route starts here.
    pub from: Cell,
    /// When it set out (was told its current task), or was told there is nothing for it.
    pub since: f64,
    /// When it is next idle (its current task's expected finish).
    pub time: f64,
    pub active: bool,
    pub status: RobotStatus,
    pub task: Option<String>,
}

/// Why a fleet refused an event (it changed nothing), or why a decision failed.
#[derive(Debug, thiserror::Error)]
pub enum FleetError {
    /// The event is malformed or names something impossible (a blocked cell, a bad capacity).
    #[error("{message}")]
    Invalid { field: String, message: String },
    /// The event contradicts the fleet's state (a robot that left, a time in the past).
    #[error("{message}")]
    Conflict { field: String, message: String },
    #[error("{what} {id:?} not found")]
    NotFound { what: &'static str, id: String },
    #[error("{what} {id:?} already exists")]
    Duplicate { what: &'static str, id: String },
    /// The fleet would outgrow its limits.
    #[error("{what}: {count} {what}, at most {limit}")]
    TooLarge { what: &'static str, count: usize, limit: usize },
    /// An idle report that is not news: at or before the moment the robot was last told its
    /// task, or naming another task than its current one (a retry, a duplicate, a report out of
    /// order). `current` is what the robot was last told.
    #[error("{message}")]
    Stale { message: String, current: Assignment },
    /// The policy failed or broke the rules: not the client's mistake.
    #[error(transparent)]
    Policy(#[from] EpisodeError),
}

impl FleetError {
    pub(crate) fn invalid(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self::Invalid { field: field.into(), message: message.into() }
    }

    pub(crate) fn conflict(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self::Conflict { field: field.into(), message: message.into() }
    }
}

impl From<InstanceError> for FleetError {
    /// The checks of robots, tasks and capacities only ever return `Invalid`; its message
    /// names the field, as an instance's errors do.
    fn from(e: InstanceError) -> Self {
        match &e {
            InstanceError::Invalid { field, message } => {
                let message = format!("{field}: {message}");
                Self::Invalid { field: field.clone(), message }
            }
            // reading files and maps is not what the checks of an event do
            InstanceError::Io { .. }
            | InstanceError::Json { .. }
            | InstanceError::Map(_)
            | InstanceError::Cancelled => Self::Invalid { field: "event".into(), message: e.to_string() },
        }
    }
}
