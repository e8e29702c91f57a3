//! The REST JSON of version 1 (beside an event's, [`super::event`]): the instance body of a
//! solve or a new session, the assignments a client is answered, and what a watcher is sent.

use serde::{Deserialize, Serialize};

use mrta_core::fleet;
use mrta_core::policy::Budget;
use mrta_core::problem::InstanceSpec;

use super::Event;
use crate::ServiceError;
use crate::core::calls::InstanceCall;
use crate::error::path_error;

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

/// The body of `POST /v1/solve` and `POST /v1/sessions`: the instance JSON with `map_id` in
/// place of `map`, and optionally the policy and the seed of policies that sample.
#[derive(Deserialize)]
pub struct InstanceBody {
    map_id: Option<String>,
    pub policy: Option<String>,
    #[serde(default)]
    pub seed: u64,
    /// `POST /v1/solve` only: search this long for a better schedule.
    pub budget_ms: Option<f64>,
    /// The instance's own fields, checked as an [`InstanceSpec`] once the map is known.
    #[serde(flatten)]
    instance: serde_json::Map<String, serde_json::Value>,
}

/// The instance's own fields an instance body takes (the instance file's, but `map` and
/// `distances`), beside the request's own ([`InstanceBody`]).
const INSTANCE_FIELDS: [&str; 5] = ["connectivity", "speed", "payload_types", "robots", "tasks"];
const REQUEST_FIELDS: [&str; 4] = ["map_id", "policy", "seed", "budget_ms"];

impl InstanceBody {
    /// The map the body names; a field it may not carry is refused by name.
    pub fn map_id(&self) -> Result<String, ServiceError> {
        let map_id = (self.map_id.clone())
            .ok_or_else(|| ServiceError::invalid("map_id", "missing: the id of a registered map"))?;
        if let Some(key) = self.instance.keys().find(|k| !INSTANCE_FIELDS.contains(&k.as_str())) {
            let why = match key.as_str() {
                "map" => "not used here: name the map by `map_id`".to_string(),
                "distances" => "not used here: the service computes exact distances on the map".to_string(),
                _ => {
                    let fields = [REQUEST_FIELDS.as_slice(), INSTANCE_FIELDS.as_slice()].concat();
                    format!("unknown field, expected one of {}", fields.join(", "))
                }
            };
            return Err(ServiceError::invalid(key.clone(), why));
        }
        Ok(map_id)
    }

    /// The request on map `map_id` (from [`InstanceBody::map_id`]), the instance's fields
    /// checked, naming the path of one that is wrong (`tasks[3].deadline`).
    pub fn into_call(mut self, map_id: String, search: Option<Budget>) -> Result<InstanceCall, ServiceError> {
        self.instance.insert("map".into(), serde_json::Value::String(map_id.clone()));
        let spec: InstanceSpec =
            serde_path_to_error::deserialize(serde_json::Value::Object(self.instance)).map_err(path_error)?;
        Ok(InstanceCall { map_id, policy: self.policy, seed: self.seed, spec, search })
    }
}
