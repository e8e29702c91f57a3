//! One live fleet: an instance, the simulator's progress on it and the policy that decides,
//! driven by events. Every event is checked against the state before anything changes, so a
//! rejected event leaves the session as it was.

use std::collections::HashMap;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use super::ServiceError;
use super::maps::MapEntry;
use crate::map::{Cell, DistanceCache};
use crate::policy::Policy;
use crate::problem::Instance;
use crate::sim::{Location, Progress, Schedule, SimState};

/// A decision the service hands out: `task` is `None` when the robot has nothing left to do.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Assignment {
    pub robot: String,
    pub task: Option<String>,
    /// When the robot was told (its idle time).
    pub time: f64,
    /// Expected arrival at the task and finish, from the exact grid distance.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub arrive: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub finish: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub on_time: Option<bool>,
}

/// What a fleet tells a session.
#[derive(Debug, Clone, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum Event {
    /// `robot` is idle at `time`, at `cell` when given (else where the session expects it),
    /// and asks for its next task.
    Idle {
        robot: String,
        time: f64,
        #[serde(default)]
        cell: Option<Cell>,
    },
}

/// A robot as `GET /v1/sessions/{id}` shows it.
#[derive(Debug, Clone, Serialize)]
pub struct RobotView {
    pub id: String,
    pub cell: Cell,
    /// When it is next idle (its current task's expected finish).
    pub time: f64,
    pub active: bool,
    pub task: Option<String>,
}

/// The whole state of a session.
#[derive(Debug, Clone, Serialize)]
pub struct SessionView {
    pub id: String,
    pub map_id: String,
    pub policy: String,
    pub pending_tasks: usize,
    pub robots: Vec<RobotView>,
    pub schedule: Schedule,
}

pub struct Session {
    pub id: String,
    pub map: Arc<MapEntry>,
    pub policy_name: String,
    instance: Instance,
    progress: Option<Progress>,
    policy: Box<dyn Policy>,
    /// When each robot was last given a task: an idle report before that contradicts it.
    decided_at: Vec<f64>,
    robots: HashMap<String, usize>,
}

fn internal_state() -> ServiceError {
    ServiceError::Internal("session state missing (a previous decision failed)".into())
}

impl Session {
    /// A session on `instance`; every robot is idle at time 0 and gets its first task.
    pub fn start(
        id: String,
        map: Arc<MapEntry>,
        policy_name: String,
        instance: Instance,
        mut policy: Box<dyn Policy>,
    ) -> Result<(Self, Vec<Assignment>), ServiceError> {
        let robots = instance.robots.iter().enumerate().map(|(i, r)| (r.id.clone(), i)).collect();
        let mut state = SimState::new(&instance);
        let mut out = Vec::new();
        let mut decided_at = vec![0.0; instance.robots.len()];
        while let Some(r) = state.decision_robot() {
            if state.robot(r).time > 0.0 {
                break;
            }
            out.push(decide(&mut state, policy.as_mut(), r)?);
            decided_at[r] = 0.0;
        }
        let progress = Some(state.into_progress());
        let session = Self { id, map, policy_name, instance, progress, policy, decided_at, robots };
        Ok((session, out))
    }

    /// Applies `event`, returning the assignments it produced.
    pub fn apply(&mut self, event: Event, cache: &DistanceCache) -> Result<Vec<Assignment>, ServiceError> {
        match event {
            Event::Idle { robot, time, cell } => self.idle(&robot, time, cell, cache).map(|a| vec![a]),
        }
    }

    fn idle(
        &mut self,
        robot: &str,
        time: f64,
        cell: Option<Cell>,
        cache: &DistanceCache,
    ) -> Result<Assignment, ServiceError> {
        let r = *self
            .robots
            .get(robot)
            .ok_or_else(|| ServiceError::invalid("robot", format!("no robot {robot:?} in this session")))?;
        if !time.is_finite() || time < 0.0 {
            return Err(ServiceError::invalid("time", format!("must be a finite time >= 0, got {time}")));
        }
        if time < self.decided_at[r] {
            return Err(ServiceError::conflict(
                "time",
                format!(
                    "robot {robot:?} reports idle at {time}, before it was given its current task at {}",
                    self.decided_at[r]
                ),
            ));
        }
        let progress = self.progress.take().ok_or_else(internal_state)?;
        let state = SimState::resume(&self.instance, progress);
        let at = state.robot(r).at;
        let progress = state.into_progress();
        let here = match at {
            Location::Start => self.instance.robots[r].cell,
            Location::Task(t) => self.instance.tasks[t].cell,
        };
        let moved = cell.filter(|&c| c != here);
        if let Some(c) = moved {
            let grid = &self.map.grid;
            let problem = if !grid.contains(c) {
                Some(format!("[{}, {}] is outside the {}x{} map", c.x, c.y, grid.width(), grid.height()))
            } else if !grid.is_free(c) {
                Some(format!("[{}, {}] is blocked", c.x, c.y))
            } else {
                None
            };
            if let Some(message) = problem {
                self.progress = Some(progress);
                return Err(ServiceError::invalid("cell", message));
            }
        }
        // Checked: from here on the event is applied.
        let (progress, at) = match moved {
            Some(c) => {
                // the robot is somewhere new: its distances come from the task fields there
                let routing = self.map.routing(self.instance.connectivity);
                self.instance.robots[r].cell = c;
                let tasks: Vec<Cell> = self.instance.tasks.iter().map(|t| t.cell).collect();
                self.instance
                    .distances
                    .robot_task
                    .set_row(r, |t| cache.field(routing, tasks[t]).and_then(|f| f.get(c)));
                (progress.renewed(), Location::Start)
            }
            None => (progress, at),
        };
        let mut state = SimState::resume(&self.instance, progress);
        state.report_idle(r, time, at);
        let result = decide(&mut state, self.policy.as_mut(), r);
        if result.is_ok() {
            self.decided_at[r] = time;
        }
        self.progress = Some(state.into_progress());
        result
    }

    /// The state and the schedule so far.
    pub fn view(&self) -> Result<SessionView, ServiceError> {
        let progress = self.progress.clone().ok_or_else(internal_state)?;
        let state = SimState::resume(&self.instance, progress);
        let robots = (0..self.instance.robots.len())
            .map(|r| {
                let rs = state.robot(r);
                let (cell, task) = match rs.at {
                    Location::Start => (self.instance.robots[r].cell, None),
                    Location::Task(t) => {
                        (self.instance.tasks[t].cell, Some(self.instance.tasks[t].id.clone()))
                    }
                };
                RobotView {
                    id: self.instance.robots[r].id.clone(),
                    cell,
                    time: rs.time,
                    active: rs.active,
                    task,
                }
            })
            .collect();
        Ok(SessionView {
            id: self.id.clone(),
            map_id: self.map.id.clone(),
            policy: self.policy_name.clone(),
            pending_tasks: state.pending_count(),
            robots,
            schedule: Schedule::from_state(&state, &self.policy_name),
        })
    }
}

/// Robot `r` decides: the policy's task, assigned.
fn decide(state: &mut SimState<'_>, policy: &mut dyn Policy, r: usize) -> Result<Assignment, ServiceError> {
    let inst = state.instance();
    let time = state.robot(r).time;
    let robot = inst.robots[r].id.clone();
    if state.valid_tasks(r).next().is_none() {
        return Ok(Assignment { robot, task: None, time, arrive: None, finish: None, on_time: None });
    }
    let started = std::time::Instant::now();
    let choice = policy
        .choose(state, r)
        .map_err(|e| ServiceError::Internal(format!("policy {}: {e}", policy.name())))?;
    super::metrics::observe_decision(started.elapsed());
    let Some(t) = choice else {
        return Err(ServiceError::Internal(format!(
            "policy {} chose nothing for a robot with valid tasks",
            policy.name()
        )));
    };
    let visit = state.assign(r, t).map_err(|e| {
        ServiceError::Internal(format!("policy {} chose an invalid task: {e}", policy.name()))
    })?;
    Ok(Assignment {
        robot,
        task: Some(inst.tasks[t].id.clone()),
        time,
        arrive: Some(visit.arrive),
        finish: Some(visit.finish),
        on_time: Some(visit.on_time),
    })
}
