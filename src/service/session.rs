//! One live fleet: an instance, the simulator's progress on it and the policy that decides,
//! driven by events. Every event is checked against the state before anything changes, so a
//! rejected event leaves the session as it was.

use std::collections::HashMap;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use super::maps::MapEntry;
use super::{Limits, ServiceError};
use crate::map::{Cell, DistanceCache};
use crate::policy::Policy;
use crate::problem::{Instance, Robot, Task, check_capacity, check_robot, check_task};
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

/// What a fleet tells a session. Every event carries the fleet's clock (`time`); robots that
/// were waiting with nothing to do and get work from an event are told at that time.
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
    /// Cells of the session's map become blocked or free: the map gets a new revision, its
    /// distance fields are recomputed, and every session on it continues on the new one.
    CellsChanged {
        time: f64,
        #[serde(default)]
        blocked: Vec<Cell>,
        #[serde(default)]
        freed: Vec<Cell>,
    },
}

impl Event {
    pub fn time(&self) -> f64 {
        match *self {
            Event::Idle { time, .. }
            | Event::TaskAdded { time, .. }
            | Event::TaskCancelled { time, .. }
            | Event::RobotJoined { time, .. }
            | Event::RobotLeft { time, .. }
            | Event::CapacityChanged { time, .. }
            | Event::CellsChanged { time, .. } => time,
        }
    }
}

/// What a robot is doing, as the session sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RobotStatus {
    /// On a task, or done with it and not yet reported idle.
    Assigned,
    /// Told there is nothing to do; an event that brings work wakes it.
    Waiting,
    /// Left the fleet.
    Left,
}

/// A robot as `GET /v1/sessions/{id}` shows it.
#[derive(Debug, Clone, Serialize)]
pub struct RobotView {
    pub id: String,
    pub cell: Cell,
    /// When it is next idle (its current task's expected finish).
    pub time: f64,
    pub active: bool,
    pub status: RobotStatus,
    pub task: Option<String>,
}

/// The whole state of a session.
#[derive(Debug, Clone, Serialize)]
pub struct SessionView {
    pub id: String,
    pub map_id: String,
    /// The map revision the session's distances come from.
    pub map_revision: String,
    pub policy: String,
    pub pending_tasks: usize,
    pub robots: Vec<RobotView>,
    pub schedule: Schedule,
}

/// The session's bookkeeping of one robot, beside the simulator's.
#[derive(Debug, Clone, Copy)]
struct Member {
    /// When it was last given a task: an idle report before that contradicts it.
    decided_at: f64,
    status: RobotStatus,
}

pub struct Session {
    pub id: String,
    pub map: Arc<MapEntry>,
    pub policy_name: String,
    instance: Instance,
    progress: Option<Progress>,
    policy: Box<dyn Policy>,
    members: Vec<Member>,
    robots: HashMap<String, usize>,
    limits: Limits,
}

fn internal_state() -> ServiceError {
    ServiceError::Internal("session state missing (a previous decision failed)".into())
}

impl Session {
    /// A session on `instance`; every robot is idle at time 0 and gets its first task (or is
    /// told there is none).
    pub fn start(
        id: String,
        map: Arc<MapEntry>,
        policy_name: String,
        instance: Instance,
        mut policy: Box<dyn Policy>,
        limits: Limits,
    ) -> Result<(Self, Vec<Assignment>), ServiceError> {
        let robots = instance.robots.iter().enumerate().map(|(i, r)| (r.id.clone(), i)).collect();
        let mut state = SimState::new(&instance);
        let mut out = Vec::new();
        let mut members =
            vec![Member { decided_at: 0.0, status: RobotStatus::Assigned }; instance.robots.len()];
        let mut told = vec![false; instance.robots.len()];
        while let Some(r) = state.decision_robot() {
            if state.robot(r).time > 0.0 {
                break;
            }
            out.push(decide(&mut state, policy.as_mut(), r)?);
            told[r] = true;
        }
        // robots with nothing to do from the start are told so
        for (r, m) in members.iter_mut().enumerate() {
            if !told[r] {
                m.status = RobotStatus::Waiting;
                out.push(nothing_for(&instance.robots[r].id, 0.0));
            }
        }
        let progress = Some(state.into_progress());
        let session = Self { id, map, policy_name, instance, progress, policy, members, robots, limits };
        Ok((session, out))
    }

    /// Applies `event` on `map` (the registry's current revision of the session's map; the
    /// session moves to it first when it changed), returning the assignments it produced.
    pub fn apply(
        &mut self,
        event: Event,
        map: Arc<MapEntry>,
        cache: &DistanceCache,
    ) -> Result<Vec<Assignment>, ServiceError> {
        let rebased = map.revision() != self.map.revision();
        if rebased {
            self.rebase(map, cache);
        }
        let time = event.time();
        check_time(time)?;
        let wakes = matches!(event, Event::CellsChanged { .. } | Event::TaskAdded { .. });
        let mut out = match event {
            Event::Idle { robot, time, cell } => self.idle(&robot, time, cell, cache).map(|a| vec![a]),
            Event::TaskAdded { time, task } => self.add_task(time, task, cache),
            Event::TaskCancelled { task, .. } => self.cancel_task(&task, cache),
            Event::RobotJoined { time, robot } => self.join(time, robot, cache),
            Event::RobotLeft { time, robot } => self.leave(time, &robot),
            Event::CapacityChanged { time, robot, capacity } => self.set_capacity(time, &robot, capacity),
            // the map itself was changed by the caller (`check_cells` first) and rebased above
            Event::CellsChanged { time, .. } => self.wake(time),
        }?;
        if rebased && !wakes {
            // another session changed the map: robots with nothing to do may reach a task now
            out.extend(self.wake(time)?);
        }
        Ok(out)
    }

    /// Checks a `cells_changed` event before the caller changes the shared map: refuses to
    /// block a cell where a robot of this session stands or is heading.
    pub fn check_cells(&self, time: f64, blocked: &[Cell]) -> Result<(), ServiceError> {
        check_time(time)?;
        let progress = self.progress.as_ref().ok_or_else(internal_state)?;
        for (r, robot) in self.instance.robots.iter().enumerate() {
            if self.members[r].status == RobotStatus::Left {
                continue;
            }
            let here = self.cell_of(progress.robot(r).at, r);
            if let Some(i) = blocked.iter().position(|&c| c == here) {
                return Err(ServiceError::conflict(
                    format!("blocked[{i}]"),
                    format!("robot {:?} stands on or is heading to {here}", robot.id),
                ));
            }
        }
        Ok(())
    }

    fn cell_of(&self, at: Location, r: usize) -> Cell {
        match at {
            Location::Start => self.instance.robots[r].cell,
            Location::Task(t) => self.instance.tasks[t].cell,
        }
    }

    fn robot_index(&self, robot: &str) -> Result<usize, ServiceError> {
        self.robots
            .get(robot)
            .copied()
            .ok_or_else(|| ServiceError::invalid("robot", format!("no robot {robot:?} in this session")))
    }

    /// Robot `r` as a live member: present, and not reporting a time before its last task.
    fn member(&self, robot: &str, time: f64) -> Result<usize, ServiceError> {
        let r = self.robot_index(robot)?;
        if self.members[r].status == RobotStatus::Left {
            return Err(ServiceError::conflict(
                "robot",
                format!("robot {robot:?} has left the fleet (a robot_joined event brings it back)"),
            ));
        }
        if time < self.members[r].decided_at {
            return Err(ServiceError::conflict(
                "time",
                format!(
                    "robot {robot:?} reports {time}, before it was given its current task at {}",
                    self.members[r].decided_at
                ),
            ));
        }
        Ok(r)
    }

    fn checked_cell(&self, c: Cell) -> Result<(), ServiceError> {
        let grid = &self.map.grid;
        if !grid.contains(c) {
            Err(ServiceError::invalid(
                "cell",
                format!("[{}, {}] is outside the {}x{} map", c.x, c.y, grid.width(), grid.height()),
            ))
        } else if !grid.is_free(c) {
            Err(ServiceError::invalid("cell", format!("[{}, {}] is blocked", c.x, c.y)))
        } else {
            Ok(())
        }
    }

    fn idle(
        &mut self,
        robot: &str,
        time: f64,
        cell: Option<Cell>,
        cache: &DistanceCache,
    ) -> Result<Assignment, ServiceError> {
        let r = self.member(robot, time)?;
        let progress = self.progress.as_ref().ok_or_else(internal_state)?;
        let at = progress.robot(r).at;
        let moved = cell.filter(|&c| c != self.cell_of(at, r));
        if let Some(c) = moved {
            self.checked_cell(c)?;
        }
        // Checked: from here on the event is applied.
        let at = match moved {
            Some(c) => {
                // the robot is somewhere new: its row comes from the task fields there
                let routing = self.map.routing(self.instance.connectivity);
                let tasks: Vec<Cell> = self.instance.tasks.iter().map(|t| t.cell).collect();
                self.instance.robots[r].cell = c;
                (self.instance.distances.robot_task)
                    .set_row(r, |t| cache.field(routing, tasks[t]).and_then(|f| f.get(c)));
                self.renew();
                Location::Start
            }
            None => at,
        };
        self.decide_idle(r, time, at)
    }

    /// Robot `r`, idle at `time` and `at`, gets its next task (or is told there is none).
    fn decide_idle(&mut self, r: usize, time: f64, at: Location) -> Result<Assignment, ServiceError> {
        let progress = self.progress.take().ok_or_else(internal_state)?;
        let mut state = SimState::resume(&self.instance, progress);
        state.report_idle(r, time, at);
        let result = decide(&mut state, self.policy.as_mut(), r);
        self.progress = Some(state.into_progress());
        let a = result?;
        self.members[r] = Member { decided_at: time, status: status_of(&a) };
        Ok(a)
    }

    fn add_task(
        &mut self,
        time: f64,
        task: Task,
        cache: &DistanceCache,
    ) -> Result<Vec<Assignment>, ServiceError> {
        check_task("task", &task, &self.map.grid, self.instance.payload_types)?;
        if self.instance.tasks.iter().any(|t| t.id == task.id) {
            return Err(ServiceError::Duplicate { what: "task", id: task.id });
        }
        self.check_limit("tasks", self.instance.tasks.len() + 1, self.limits.tasks)?;
        self.instance.tasks.push(task);
        self.with_progress(|p| p.push_task())?;
        self.refresh_distances(cache);
        self.wake(time)
    }

    fn cancel_task(&mut self, task: &str, cache: &DistanceCache) -> Result<Vec<Assignment>, ServiceError> {
        let t = (self.instance.tasks.iter().position(|x| x.id == task))
            .ok_or_else(|| ServiceError::NotFound { what: "task", id: task.to_string() })?;
        let progress = self.progress.as_ref().ok_or_else(internal_state)?;
        if !progress.is_pending(t) {
            return Err(ServiceError::conflict(
                "task",
                format!("task {task:?} is already assigned; only a pending task can be cancelled"),
            ));
        }
        if self.instance.tasks.len() == 1 {
            return Err(ServiceError::conflict("task", "a session keeps at least one task"));
        }
        self.instance.tasks.remove(t);
        self.with_progress(|p| p.remove_task(t))?;
        self.refresh_distances(cache);
        Ok(Vec::new())
    }

    fn join(
        &mut self,
        time: f64,
        robot: Robot,
        cache: &DistanceCache,
    ) -> Result<Vec<Assignment>, ServiceError> {
        check_robot("robot", &robot, &self.map.grid, self.instance.payload_types)?;
        let r = match self.robots.get(&robot.id).copied() {
            Some(r) if self.members[r].status != RobotStatus::Left => {
                return Err(ServiceError::Duplicate { what: "robot", id: robot.id });
            }
            Some(r) => {
                // back again: where it is now, with what it carries now
                self.instance.robots[r] = robot;
                r
            }
            None => {
                self.check_limit("robots", self.instance.robots.len() + 1, self.limits.robots)?;
                let r = self.instance.robots.len();
                self.robots.insert(robot.id.clone(), r);
                self.instance.robots.push(robot);
                self.members.push(Member { decided_at: time, status: RobotStatus::Waiting });
                self.with_progress(|p| p.push_robot(time))?;
                r
            }
        };
        self.refresh_distances(cache);
        self.decide_idle(r, time, Location::Start).map(|a| vec![a])
    }

    fn leave(&mut self, time: f64, robot: &str) -> Result<Vec<Assignment>, ServiceError> {
        let r = self.member(robot, time)?;
        let released = self.with_progress(|p| p.retire(r, time))?;
        self.members[r].status = RobotStatus::Left;
        if released.is_some() {
            // the task it will not finish is pending again: a waiting robot may take it
            self.wake(time)
        } else {
            Ok(Vec::new())
        }
    }

    fn set_capacity(
        &mut self,
        time: f64,
        robot: &str,
        capacity: Vec<f64>,
    ) -> Result<Vec<Assignment>, ServiceError> {
        let r = self.member(robot, time)?;
        check_capacity("capacity", &capacity, self.instance.payload_types)?;
        self.instance.robots[r].capacity = capacity;
        // features depend on capacities: policies start their caches over
        self.renew();
        self.wake(time)
    }

    /// Moves to `map`, a new revision of the session's map: every distance from its fields.
    fn rebase(&mut self, map: Arc<MapEntry>, cache: &DistanceCache) {
        tracing::info!(revision = %format!("{:016x}", map.revision()), "session moves to a new map revision");
        self.map = map;
        self.refresh_distances(cache);
    }

    /// Recomputes the distance matrices from the cached fields of the current map revision and
    /// starts the policies' per-episode caches over (the graph is rebuilt at the next decision).
    fn refresh_distances(&mut self, cache: &DistanceCache) {
        let routing = self.map.routing(self.instance.connectivity);
        let robots: Vec<Cell> = self.instance.robots.iter().map(|r| r.cell).collect();
        let tasks: Vec<Cell> = self.instance.tasks.iter().map(|t| t.cell).collect();
        self.instance.distances = cache.matrices(routing, &robots, &tasks);
        self.renew();
    }

    /// A new episode id for the same progress: the instance changed under it.
    fn renew(&mut self) {
        self.progress = self.progress.take().map(Progress::renewed);
    }

    fn with_progress<T>(&mut self, f: impl FnOnce(&mut Progress) -> T) -> Result<T, ServiceError> {
        self.progress.as_mut().map(f).ok_or_else(internal_state)
    }

    fn check_limit(&self, what: &str, n: usize, limit: usize) -> Result<(), ServiceError> {
        if n > limit {
            return Err(ServiceError::TooLarge {
                message: format!("{what}: {n} {what}, at most {limit} per session (limits.{what})"),
            });
        }
        Ok(())
    }

    /// Waiting robots with work again (earliest first) decide, told at `time` or when they
    /// became idle, whichever is later.
    fn wake(&mut self, time: f64) -> Result<Vec<Assignment>, ServiceError> {
        let progress = self.progress.take().ok_or_else(internal_state)?;
        let mut state = SimState::resume(&self.instance, progress);
        let mut waiting: Vec<usize> =
            (0..self.members.len()).filter(|&r| self.members[r].status == RobotStatus::Waiting).collect();
        waiting.sort_by(|&a, &b| state.robot(a).time.total_cmp(&state.robot(b).time).then(a.cmp(&b)));
        let mut out = Vec::new();
        let mut result = Ok(());
        for r in waiting {
            if state.valid_tasks(r).next().is_none() {
                continue;
            }
            let rs = state.robot(r).clone();
            state.report_idle(r, time.max(rs.time), rs.at);
            match decide(&mut state, self.policy.as_mut(), r) {
                Ok(a) => {
                    self.members[r] = Member { decided_at: a.time, status: status_of(&a) };
                    out.push(a);
                }
                Err(e) => {
                    result = Err(e);
                    break;
                }
            }
        }
        self.progress = Some(state.into_progress());
        result.map(|()| out)
    }

    /// The state and the schedule so far.
    pub fn view(&self) -> Result<SessionView, ServiceError> {
        let progress = self.progress.clone().ok_or_else(internal_state)?;
        let state = SimState::resume(&self.instance, progress);
        let robots = (0..self.instance.robots.len())
            .map(|r| {
                let rs = state.robot(r);
                let task = match rs.at {
                    Location::Start => None,
                    Location::Task(t) => Some(self.instance.tasks[t].id.clone()),
                };
                RobotView {
                    id: self.instance.robots[r].id.clone(),
                    cell: self.cell_of(rs.at, r),
                    time: rs.time,
                    active: rs.active,
                    status: self.members[r].status,
                    task,
                }
            })
            .collect();
        Ok(SessionView {
            id: self.id.clone(),
            map_id: self.map.id.clone(),
            map_revision: format!("{:016x}", self.map.revision()),
            policy: self.policy_name.clone(),
            pending_tasks: state.pending_count(),
            robots,
            schedule: Schedule::from_state(&state, &self.policy_name),
        })
    }
}

fn check_time(time: f64) -> Result<(), ServiceError> {
    if time.is_finite() && time >= 0.0 {
        Ok(())
    } else {
        Err(ServiceError::invalid("time", format!("must be a finite time >= 0, got {time}")))
    }
}

fn status_of(a: &Assignment) -> RobotStatus {
    if a.task.is_some() { RobotStatus::Assigned } else { RobotStatus::Waiting }
}

fn nothing_for(robot: &str, time: f64) -> Assignment {
    Assignment { robot: robot.to_string(), task: None, time, arrive: None, finish: None, on_time: None }
}

/// Robot `r` decides: the policy's task, assigned.
fn decide(state: &mut SimState<'_>, policy: &mut dyn Policy, r: usize) -> Result<Assignment, ServiceError> {
    let inst = state.instance();
    let time = state.robot(r).time;
    let robot = inst.robots[r].id.clone();
    if state.valid_tasks(r).next().is_none() {
        return Ok(nothing_for(&robot, time));
    }
    let span = tracing::info_span!("decision", robot = %robot, latency_us = tracing::field::Empty);
    let _enter = span.enter();
    let started = std::time::Instant::now();
    let choice = policy
        .choose(state, r)
        .map_err(|e| ServiceError::Internal(format!("policy {}: {e}", policy.name())))?;
    super::metrics::observe_decision(started.elapsed());
    span.record("latency_us", started.elapsed().as_micros() as u64);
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
