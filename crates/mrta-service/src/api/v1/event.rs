//! An event of version 1, on both wires: the JSON `POST /v1/sessions/{id}/events` takes (and
//! the watch stream shows), and the protobuf `FleetEvent` the gRPC stream carries, each with
//! its conversions to and from the domain's [`fleet::Event`]. A new kind of event gets its
//! wire shapes here, in one place.

use serde::{Deserialize, Serialize};

use mrta_core::fleet;
use mrta_core::map::Cell;
use mrta_core::problem::{Robot, Task};

use super::grpc::{allowed, robot, task};
use crate::ServiceError;
use crate::proto as pb;

/// An event as `POST /v1/sessions/{id}/events` takes it (and the watch stream shows it). Its
/// tasks and robots have the instance file's shape, which instance bodies, the CLI and the
/// trainer share.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum Event {
    Idle {
        robot: String,
        time: f64,
        #[serde(default)]
        cell: Option<Cell>,
        #[serde(default)]
        finished: Option<String>,
    },
    TaskAdded {
        time: f64,
        task: Task,
    },
    TaskCancelled {
        time: f64,
        task: String,
    },
    RobotJoined {
        time: f64,
        robot: Robot,
    },
    RobotLeft {
        time: f64,
        robot: String,
    },
    CapacityChanged {
        time: f64,
        robot: String,
        capacity: Vec<f64>,
    },
    TaskConstraintsChanged {
        time: f64,
        task: String,
        /// Absent: any robot equipped for the task.
        #[serde(default)]
        robots: Option<Vec<String>>,
        /// Absent: 1.
        #[serde(default = "one")]
        priority: f64,
    },
    CellsChanged {
        time: f64,
        #[serde(default)]
        blocked: Vec<Cell>,
        #[serde(default)]
        freed: Vec<Cell>,
    },
}

fn one() -> f64 {
    1.0
}

impl From<Event> for fleet::Event {
    fn from(e: Event) -> Self {
        use fleet::Event as D;
        match e {
            Event::Idle { robot, time, cell, finished } => D::Idle { robot, time, cell, finished },
            Event::TaskAdded { time, task } => D::TaskAdded { time, task },
            Event::TaskCancelled { time, task } => D::TaskCancelled { time, task },
            Event::RobotJoined { time, robot } => D::RobotJoined { time, robot },
            Event::RobotLeft { time, robot } => D::RobotLeft { time, robot },
            Event::CapacityChanged { time, robot, capacity } => D::CapacityChanged { time, robot, capacity },
            Event::TaskConstraintsChanged { time, task, robots, priority } => {
                D::TaskConstraintsChanged { time, task, robots, priority }
            }
            Event::CellsChanged { time, blocked, freed } => D::CellsChanged { time, blocked, freed },
        }
    }
}

impl From<fleet::Event> for Event {
    fn from(e: fleet::Event) -> Self {
        use fleet::Event as D;
        match e {
            D::Idle { robot, time, cell, finished } => Event::Idle { robot, time, cell, finished },
            D::TaskAdded { time, task } => Event::TaskAdded { time, task },
            D::TaskCancelled { time, task } => Event::TaskCancelled { time, task },
            D::RobotJoined { time, robot } => Event::RobotJoined { time, robot },
            D::RobotLeft { time, robot } => Event::RobotLeft { time, robot },
            D::CapacityChanged { time, robot, capacity } => Event::CapacityChanged { time, robot, capacity },
            D::TaskConstraintsChanged { time, task, robots, priority } => {
                Event::TaskConstraintsChanged { time, task, robots, priority }
            }
            D::CellsChanged { time, blocked, freed } => Event::CellsChanged { time, blocked, freed },
        }
    }
}

/// A streamed event as the core takes it: for session `session_id`, with the client's id.
pub struct Received {
    pub session_id: String,
    pub event_id: Option<String>,
    pub event: fleet::Event,
}

impl TryFrom<pb::FleetEvent> for Received {
    type Error = ServiceError;

    fn try_from(e: pb::FleetEvent) -> Result<Self, ServiceError> {
        let missing = || ServiceError::invalid("event", "missing: one of the FleetEvent kinds");
        let event = e.event.ok_or_else(missing)?.try_into()?;
        Ok(Self { session_id: e.session_id, event_id: e.event_id, event })
    }
}

impl TryFrom<pb::fleet_event::Event> for fleet::Event {
    type Error = ServiceError;

    fn try_from(e: pb::fleet_event::Event) -> Result<Self, ServiceError> {
        use fleet::Event as D;
        use pb::fleet_event::Event as P;
        let cells = |cs: Vec<pb::Cell>| cs.into_iter().map(Cell::from).collect();
        Ok(match e {
            P::Idle(i) => {
                let cell = i.cell.map(Cell::from);
                D::Idle { robot: i.robot, time: i.time, cell, finished: i.finished }
            }
            P::TaskAdded(a) => {
                let t = a.task.ok_or_else(|| ServiceError::invalid("task", "missing"))?;
                D::TaskAdded { time: a.time, task: task(t, "task")? }
            }
            P::TaskCancelled(c) => D::TaskCancelled { time: c.time, task: c.task },
            P::RobotJoined(j) => {
                let r = j.robot.ok_or_else(|| ServiceError::invalid("robot", "missing"))?;
                D::RobotJoined { time: j.time, robot: robot(r, "robot")? }
            }
            P::RobotLeft(l) => D::RobotLeft { time: l.time, robot: l.robot },
            P::CapacityChanged(c) => {
                D::CapacityChanged { time: c.time, robot: c.robot, capacity: c.capacity }
            }
            P::CellsChanged(c) => {
                D::CellsChanged { time: c.time, blocked: cells(c.blocked), freed: cells(c.freed) }
            }
            P::TaskConstraintsChanged(c) => D::TaskConstraintsChanged {
                time: c.time,
                task: c.task,
                robots: allowed(c.robots),
                priority: c.priority.unwrap_or(1.0),
            },
        })
    }
}

/// A `task_constraints_changed` whose `robots` is an empty list says "any robot", as absent.
impl From<&fleet::Event> for pb::fleet_event::Event {
    fn from(e: &fleet::Event) -> Self {
        use fleet::Event as D;
        use pb::fleet_event::Event as P;
        let cells = |cs: &[Cell]| cs.iter().map(|&c| c.into()).collect();
        match e {
            D::Idle { robot, time, cell, finished } => P::Idle(pb::Idle {
                robot: robot.clone(),
                time: *time,
                cell: cell.map(pb::Cell::from),
                finished: finished.clone(),
            }),
            D::TaskAdded { time, task } => {
                P::TaskAdded(pb::TaskAdded { time: *time, task: Some(task.into()) })
            }
            D::TaskCancelled { time, task } => {
                P::TaskCancelled(pb::TaskCancelled { time: *time, task: task.clone() })
            }
            D::RobotJoined { time, robot } => {
                P::RobotJoined(pb::RobotJoined { time: *time, robot: Some(robot.into()) })
            }
            D::RobotLeft { time, robot } => P::RobotLeft(pb::RobotLeft { time: *time, robot: robot.clone() }),
            D::CapacityChanged { time, robot, capacity } => P::CapacityChanged(pb::CapacityChanged {
                time: *time,
                robot: robot.clone(),
                capacity: capacity.clone(),
            }),
            D::TaskConstraintsChanged { time, task, robots, priority } => {
                P::TaskConstraintsChanged(pb::TaskConstraintsChanged {
                    time: *time,
                    task: task.clone(),
                    robots: robots.clone().unwrap_or_default(),
                    priority: Some(*priority),
                })
            }
            D::CellsChanged { time, blocked, freed } => P::CellsChanged(pb::CellsChanged {
                time: *time,
                blocked: cells(blocked),
                freed: cells(freed),
            }),
        }
    }
}
