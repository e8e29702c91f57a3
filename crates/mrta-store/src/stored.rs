//! The log's records as the store writes them, apart from the domain's types: a domain field
//! can be renamed without breaking a stored log, and every version reads the logs earlier
//! versions wrote (`tests/fixtures/golden-log` holds one).
//!
//! Version 1 is the JSON the first stored logs were written in: an event is an object tagged
//! by `type`, with no version field. A later version adds `"v": 2` beside `type` and a
//! `StoredEvent::V2`; reading keeps every older variant.

use serde::{Deserialize, Serialize};

use mrta_core::fleet::{Assignment, Event};
use mrta_core::map::Cell;
use mrta_core::problem::{Robot, Task};

/// One event of a session's log, in the version it was written in.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum StoredEvent {
    V1(EventV1),
}

/// An event as version 1 writes it (tasks and robots in the instance file's shape).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum EventV1 {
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
        #[serde(default)]
        robots: Option<Vec<String>>,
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

impl From<&Event> for StoredEvent {
    fn from(e: &Event) -> Self {
        let e = e.clone();
        StoredEvent::V1(match e {
            Event::Idle { robot, time, cell, finished } => EventV1::Idle { robot, time, cell, finished },
            Event::TaskAdded { time, task } => EventV1::TaskAdded { time, task },
            Event::TaskCancelled { time, task } => EventV1::TaskCancelled { time, task },
            Event::RobotJoined { time, robot } => EventV1::RobotJoined { time, robot },
            Event::RobotLeft { time, robot } => EventV1::RobotLeft { time, robot },
            Event::CapacityChanged { time, robot, capacity } => {
                EventV1::CapacityChanged { time, robot, capacity }
            }
            Event::TaskConstraintsChanged { time, task, robots, priority } => {
                EventV1::TaskConstraintsChanged { time, task, robots, priority }
            }
            Event::CellsChanged { time, blocked, freed } => EventV1::CellsChanged { time, blocked, freed },
        })
    }
}

impl From<StoredEvent> for Event {
    fn from(e: StoredEvent) -> Self {
        match e {
            StoredEvent::V1(e) => match e {
                EventV1::Idle { robot, time, cell, finished } => Event::Idle { robot, time, cell, finished },
                EventV1::TaskAdded { time, task } => Event::TaskAdded { time, task },
                EventV1::TaskCancelled { time, task } => Event::TaskCancelled { time, task },
                EventV1::RobotJoined { time, robot } => Event::RobotJoined { time, robot },
                EventV1::RobotLeft { time, robot } => Event::RobotLeft { time, robot },
                EventV1::CapacityChanged { time, robot, capacity } => {
                    Event::CapacityChanged { time, robot, capacity }
                }
                EventV1::TaskConstraintsChanged { time, task, robots, priority } => {
                    Event::TaskConstraintsChanged { time, task, robots, priority }
                }
                EventV1::CellsChanged { time, blocked, freed } => {
                    Event::CellsChanged { time, blocked, freed }
                }
            },
        }
    }
}

/// An assignment of a stored reply (version 1: no version field).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StoredAssignment {
    pub robot: String,
    pub task: Option<String>,
    pub time: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arrive: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub finish: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub on_time: Option<bool>,
}

impl From<&Assignment> for StoredAssignment {
    fn from(a: &Assignment) -> Self {
        let a = a.clone();
        Self {
            robot: a.robot,
            task: a.task,
            time: a.time,
            arrive: a.arrive,
            finish: a.finish,
            on_time: a.on_time,
        }
    }
}

impl From<StoredAssignment> for Assignment {
    fn from(a: StoredAssignment) -> Self {
        Self {
            robot: a.robot,
            task: a.task,
            time: a.time,
            arrive: a.arrive,
            finish: a.finish,
            on_time: a.on_time,
        }
    }
}

/// A reply as stored.
pub fn stored_reply(reply: &[Assignment]) -> Vec<StoredAssignment> {
    reply.iter().map(StoredAssignment::from).collect()
}

/// A stored reply as the domain takes it.
pub fn reply(stored: Vec<StoredAssignment>) -> Vec<Assignment> {
    stored.into_iter().map(Assignment::from).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Version 1's text, as the first stored logs hold it, reads back as the same event.
    #[test]
    fn version_1_reads_as_written() {
        let text =
            r#"{"type":"task_constraints_changed","time":2.5,"task":"t1","robots":["r1"],"priority":3.0}"#;
        let stored: StoredEvent = serde_json::from_str(text).unwrap();
        let event = Event::from(stored.clone());
        let robots = Some(vec!["r1".to_string()]);
        assert_eq!(
            event,
            Event::TaskConstraintsChanged { time: 2.5, task: "t1".into(), robots, priority: 3.0 }
        );
        assert_eq!(serde_json::to_string(&StoredEvent::from(&event)).unwrap(), text);
        let idle: StoredEvent = serde_json::from_str(r#"{"type":"idle","robot":"r1","time":1.0}"#).unwrap();
        assert_eq!(Event::from(idle), Event::idle("r1", 1.0));
    }
}
