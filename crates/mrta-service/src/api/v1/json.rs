//! The REST JSON of version 1's replies: the assignments an event or a new session is
//! answered, and what a watcher is sent.

use serde::{Deserialize, Serialize};

use mrta_core::fleet;

use super::Event;

/// A decision as a client is told it: `task` null when the robot has nothing to do.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Assignment {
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

impl From<&fleet::Assignment> for Assignment {
    fn from(a: &fleet::Assignment) -> Self {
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

impl From<Assignment> for fleet::Assignment {
    fn from(a: Assignment) -> Self {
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

/// A reply's assignments as the wire says them.
pub fn assignments(a: &[fleet::Assignment]) -> Vec<Assignment> {
    a.iter().map(Assignment::from).collect()
}

/// What creating a session answers.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SessionCreated {
    pub id: String,
    pub map_id: String,
    pub policy: String,
    pub assignments: Vec<Assignment>,
}

impl From<crate::SessionCreated> for SessionCreated {
    fn from(c: crate::SessionCreated) -> Self {
        let assignments = assignments(&c.assignments);
        Self { id: c.id, map_id: c.map_id, policy: c.policy, assignments }
    }
}

/// One accepted event, as a watcher of the session is sent it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Change {
    /// Its number in the session's log.
    pub seq: u64,
    pub event: Event,
    pub assignments: Vec<Assignment>,
}

impl From<&crate::Change> for Change {
    fn from(c: &crate::Change) -> Self {
        Self { seq: c.seq, event: c.event.clone().into(), assignments: assignments(&c.assignments) }
    }
}
