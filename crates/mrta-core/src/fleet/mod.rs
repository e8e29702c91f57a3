//! A live fleet: an instance and the simulator's progress on it, driven by typed events.
//!
//! [`Fleet`] owns both and changes them together, so they never disagree. Every event is
//! checked against the state before anything changes: a refused event leaves the fleet as it
//! was (it may only move the fleet to the map's current revision, which is no event's doing).
//! Decisions go through [`crate::policy::decide`], the step offline episodes use, so a fleet
//! driven by idle events at the times the simulator predicts is the offline episode. No I/O,
//! and time is the fleet's clock, never the machine's (which only times decisions for the
//! trace): the same events give the same assignments.

mod changes;
mod event;
mod forecast;
mod replay;
mod restore;
mod route;

pub use event::{Assignment, Event, FleetError, RobotStatus, RobotView};
pub use forecast::{Forecast, RobotForecast, TaskForecast};
pub use replay::IdleReplay;
pub use restore::{Logged, RestoreError};
pub use route::RobotRoute;

use std::collections::HashMap;
use std::sync::Arc;

use crate::map::{Cell, DistanceCache, RoutingMap};
use crate::policy::{Policy, decide};
use crate::problem::Instance;
use crate::sim::{Location, Progress, Schedule, SimState};

/// How large a fleet may grow through events.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FleetLimits {
    pub robots: usize,
    pub tasks: usize,
}

/// The fleet's bookkeeping of one robot, beside the simulator's.
#[derive(Debug, Clone)]
struct Member {
    /// What it was last told (its current task, or that there was none) and when: an idle
    /// report at or before that moment, or naming another task, is stale.
    told: Assignment,
    status: RobotStatus,
}

impl Member {
    fn new(a: Assignment) -> Self {
        let status = if a.task.is_some() { RobotStatus::Assigned } else { RobotStatus::Waiting };
        Self { told: a, status }
    }
}

/// One live fleet on one map revision.
#[derive(Debug, Clone)]
pub struct Fleet {
    instance: Instance,
    progress: Progress,
    routing: Arc<RoutingMap>,
    members: Vec<Member>,
    robots: HashMap<String, usize>,
    limits: FleetLimits,
    /// The map changed under the fleet and waiting robots have not been woken since: the next
    /// accepted event wakes them (a refused one leaves this set).
    rewake: bool,
}

type Result<T> = std::result::Result<T, FleetError>;

impl Fleet {
    /// A fleet on `instance` (checked on `routing`); every robot is idle at time 0 and gets
    /// its first task from `policy`, or is told there is none.
    pub fn start(
        instance: Instance,
        routing: Arc<RoutingMap>,
        limits: FleetLimits,
        policy: &mut dyn Policy,
    ) -> Result<(Self, Vec<Assignment>)> {
        let robots = instance.robots.iter().enumerate().map(|(i, r)| (r.id.clone(), i)).collect();
        let mut fleet = Self {
            progress: SimState::new(&instance).into_progress(),
            members: (instance.robots.iter()).map(|r| Member::new(Assignment::nothing(&r.id, 0.0))).collect(),
            instance,
            routing,
            robots,
            limits,
            rewake: false,
        };
        let mut out = simulate(&fleet.instance, &mut fleet.progress, |state| {
            let mut out = Vec::new();
            while let Some(r) = state.decision_robot() {
                if state.robot(r).time > 0.0 {
                    break;
                }
                let a = assign(state, policy, r)?;
                fleet.members[r] = Member::new(a.clone());
                out.push(a);
            }
            Ok::<_, FleetError>(out)
        })?;
        // robots with nothing to do from the start are told so
        for m in &fleet.members {
            if m.status == RobotStatus::Waiting {
                out.push(m.told.clone());
            }
        }
        Ok((fleet, out))
    }

    pub fn instance(&self) -> &Instance {
        &self.instance
    }

    /// The grid the fleet runs on now.
    pub fn grid(&self) -> &Arc<crate::map::Grid> {
        self.routing.grid()
    }

    /// The map revision the fleet's distances come from.
    pub fn revision(&self) -> u64 {
        self.routing.revision()
    }

    /// Applies `event` on `routing` (the current revision of the fleet's map: the fleet moves
    /// to it first when it changed), returning the assignments it produced.
    pub fn apply(
        &mut self,
        event: Event,
        routing: Arc<RoutingMap>,
        cache: &DistanceCache,
        policy: &mut dyn Policy,
    ) -> Result<Vec<Assignment>> {
        if routing.revision() != self.routing.revision() {
            tracing::info!(revision = %format!("{:016x}", routing.revision()), "fleet moves to a new map revision");
            self.routing = routing;
            self.refresh_distances(cache);
            self.rewake = true;
        }
        let time = event.time();
        check_time(time)?;
        let wakes = matches!(
            event,
            Event::CellsChanged { .. } | Event::TaskAdded { .. } | Event::TaskConstraintsChanged { .. }
        );
        let mut out = match event {
            Event::Idle { robot, time, cell, finished } => {
                self.idle(&robot, time, (cell, finished.as_deref()), cache, policy).map(|a| vec![a])
            }
            Event::TaskAdded { time, task } => self.add_task(time, task, cache, policy),
            Event::TaskCancelled { task, .. } => self.cancel_task(&task, cache),
            Event::RobotJoined { time, robot } => self.join(time, robot, cache, policy),
            Event::RobotLeft { time, robot } => self.leave(time, &robot, policy),
            Event::CapacityChanged { time, robot, capacity } => {
                self.set_capacity(time, &robot, capacity, policy)
            }
            Event::TaskConstraintsChanged { time, task, robots, priority } => {
                self.constrain_task(time, &task, (robots, priority), policy)
            }
            // the map itself was changed by its owner (`check_cells` first) and rebased above
            Event::CellsChanged { time, .. } => self.wake(time, policy),
        }?;
        // the map changed: robots heading where they cannot go now are re-planned at once
        let stranded = if self.rewake { self.release_stranded(time) } else { Vec::new() };
        if self.rewake && (!wakes || !stranded.is_empty()) {
            // robots with nothing to do may reach a task now
            out.extend(self.wake(time, policy)?);
        }
        for r in stranded {
            // no task within reach: it is told so
            if !out.iter().any(|a| a.robot == self.instance.robots[r].id) {
                out.push(self.members[r].told.clone());
            }
        }
        self.rewake = false;
        Ok(out)
    }

    /// Checks a `cells_changed` event before the map's owner changes the map: refuses to
    /// block a cell where a robot of this fleet stands or is heading.
    pub fn check_cells(&self, time: f64, blocked: &[Cell]) -> Result<()> {
        check_time(time)?;
        for (r, robot) in self.instance.robots.iter().enumerate() {
            if self.members[r].status == RobotStatus::Left {
                continue;
            }
            let here = self.cell_of(self.progress.robot(r).at, r);
            if let Some(i) = blocked.iter().position(|&c| c == here) {
                return Err(FleetError::conflict(
                    format!("blocked[{i}]"),
                    format!("robot {:?} stands on or is heading to {here}", robot.id),
                ));
            }
        }
        Ok(())
    }

    /// Every robot now: where it is or is heading, and what it does.
    pub fn robots(&self) -> Vec<RobotView> {
        (0..self.instance.robots.len())
            .map(|r| {
                let rs = self.progress.robot(r);
                let task = match rs.at {
                    Location::Start => None,
                    Location::Task(t) => Some(self.instance.tasks[t].id.clone()),
                };
                RobotView {
                    id: self.instance.robots[r].id.clone(),
                    cell: self.cell_of(rs.at, r),
                    from: self.cell_of(rs.from, r),
                    since: self.members[r].told.time,
                    time: rs.time,
                    active: rs.active,
                    status: self.members[r].status,
                    task,
                }
            })
            .collect()
    }

    /// Whether the fleet has nothing left to do for now: every robot was told there is no
    /// task for it (or left), so no pending task is one any robot can take. An event that
    /// brings work (a task, a robot, a freed cell) may start it again.
    pub fn is_done(&self) -> bool {
        self.members.iter().all(|m| m.status != RobotStatus::Assigned)
    }

    pub fn pending_count(&self) -> usize {
        self.progress.pending_count()
    }

    /// The tasks handed out so far that finish on time and late, by their predicted finish.
    pub fn handed_out(&self) -> (usize, usize) {
        let on_time = self.progress.visits().iter().flatten().filter(|v| v.on_time).count();
        let all: usize = self.progress.visits().iter().map(Vec::len).sum();
        (on_time, all - on_time)
    }

    /// The schedule so far, labelled with `policy`.
    pub fn schedule(&self, policy: &str) -> Schedule {
        Schedule::from_state(&self.state(), policy)
    }

    /// A copy of the state, for reading.
    fn state(&self) -> SimState<'_> {
        SimState::resume(&self.instance, self.progress.clone())
    }

    fn cell_of(&self, at: Location, r: usize) -> Cell {
        match at {
            Location::Start => self.instance.robots[r].cell,
            Location::Task(t) => self.instance.tasks[t].cell,
        }
    }

    fn robot_index(&self, robot: &str) -> Result<usize> {
        (self.robots.get(robot).copied())
            .ok_or_else(|| FleetError::invalid("robot", format!("no robot {robot:?} in this session")))
    }

    /// Robot `robot` as a member that has not left the fleet.
    fn present(&self, robot: &str) -> Result<usize> {
        let r = self.robot_index(robot)?;
        if self.members[r].status == RobotStatus::Left {
            return Err(FleetError::conflict(
                "robot",
                format!("robot {robot:?} has left the fleet (a robot_joined event brings it back)"),
            ));
        }
        Ok(r)
    }

    /// Robot `r` as a live member: present, and not reporting a time before its last task.
    fn member(&self, robot: &str, time: f64) -> Result<usize> {
        let r = self.present(robot)?;
        let told = self.members[r].told.time;
        if time < told {
            return Err(FleetError::conflict(
                "time",
                format!("robot {robot:?} reports {time}, before it was given its current task at {told}"),
            ));
        }
        Ok(r)
    }

    /// Robot `r`'s idle report is news: later than the moment it was last told something (a
    /// task always takes time, so a report at or before it is a duplicate or out of order), and
    /// naming, when it names one, the task it was given.
    fn check_fresh(&self, r: usize, time: f64, finished: Option<&str>) -> Result<()> {
        let told = &self.members[r].told;
        let stale = |message: String| FleetError::Stale { message, current: told.clone() };
        if time <= told.time {
            return Err(stale(format!(
                "robot {:?} reports idle at {time}, not after it was last told its task at {} \
                 (a repeat, or a report out of order)",
                told.robot, told.time
            )));
        }
        if let Some(done) = finished
            && told.task.as_deref() != Some(done)
        {
            let current = told.task.as_deref().map_or("none".to_string(), |t| format!("{t:?}"));
            return Err(stale(format!(
                "robot {:?} reports finishing {done:?}, but its current task is {current}",
                told.robot
            )));
        }
        Ok(())
    }

    fn checked_cell(&self, c: Cell) -> Result<()> {
        let grid = self.routing.grid();
        if !grid.contains(c) {
            Err(FleetError::invalid(
                "cell",
                format!("[{}, {}] is outside the {}x{} map", c.x, c.y, grid.width(), grid.height()),
            ))
        } else if !grid.is_free(c) {
            Err(FleetError::invalid("cell", format!("[{}, {}] is blocked", c.x, c.y)))
        } else {
            Ok(())
        }
    }

    fn idle(
        &mut self,
        robot: &str,
        time: f64,
        report: (Option<Cell>, Option<&str>),
        cache: &DistanceCache,
        policy: &mut dyn Policy,
    ) -> Result<Assignment> {
        let (cell, finished) = report;
        let r = self.present(robot)?;
        self.check_fresh(r, time, finished)?;
        let at = self.progress.robot(r).at;
        let moved = cell.filter(|&c| c != self.cell_of(at, r));
        if let Some(c) = moved {
            self.checked_cell(c)?;
        }
        // Checked: from here on the event is applied. The task it was on is done, now.
        if self.members[r].status == RobotStatus::Assigned
            && let Some(v) = self.progress.visits()[r].last()
        {
            let deadline = self.instance.tasks[v.task].deadline;
            self.progress.finish_visit(r, time, deadline);
        }
        let at = match moved {
            Some(c) => {
                // the robot is somewhere new: its row comes from the task fields there
                let tasks: Vec<Cell> = self.instance.tasks.iter().map(|t| t.cell).collect();
                self.instance.robots[r].cell = c;
                let routing = &self.routing;
                (self.instance.distances.robot_task)
                    .set_row(r, |t| cache.field(routing, tasks[t]).and_then(|f| f.get(c)));
                self.renew();
                Location::Start
            }
            None => at,
        };
        self.decide_idle(r, time, at, policy)
    }

    /// Robot `r`, idle at `time` and `at`, gets its next task (or is told there is none).
    fn decide_idle(
        &mut self,
        r: usize,
        time: f64,
        at: Location,
        policy: &mut dyn Policy,
    ) -> Result<Assignment> {
        let a = simulate(&self.instance, &mut self.progress, |state| {
            state.report_idle(r, time, at);
            assign(state, policy, r)
        })?;
        self.members[r] = Member::new(a.clone());
        Ok(a)
    }

    /// Waiting robots with work again (earliest first) decide, told at `time` or when they
    /// became idle, whichever is later.
    fn wake(&mut self, time: f64, policy: &mut dyn Policy) -> Result<Vec<Assignment>> {
        simulate(&self.instance, &mut self.progress, |state| {
            let mut waiting: Vec<usize> =
                (0..self.members.len()).filter(|&r| self.members[r].status == RobotStatus::Waiting).collect();
            waiting.sort_by(|&a, &b| state.robot(a).time.total_cmp(&state.robot(b).time).then(a.cmp(&b)));
            let mut out = Vec::new();
            for r in waiting {
                if state.valid_tasks(r).next().is_none() {
                    continue;
                }
                let rs = state.robot(r).clone();
                state.report_idle(r, time.max(rs.time), rs.at);
                let a = assign(state, policy, r)?;
                self.members[r] = Member::new(a.clone());
                out.push(a);
            }
            Ok(out)
        })
    }
}

/// Runs `f` on the simulator's state of `progress` over `instance`, and keeps what it did
/// whatever `f` answers (the state lends the progress it owns only for the call).
fn simulate<T>(instance: &Instance, progress: &mut Progress, f: impl FnOnce(&mut SimState<'_>) -> T) -> T {
    let mut state = SimState::resume(instance, std::mem::take(progress));
    let out = f(&mut state);
    *progress = state.into_progress();
    out
}

fn check_time(time: f64) -> Result<()> {
    let (lo, hi) = crate::problem::bounds::TIME;
    if (lo..=hi).contains(&time) {
        Ok(())
    } else {
        Err(FleetError::invalid("time", format!("must be a time in [{lo}, {hi:e}], got {time}")))
    }
}

/// Robot `r` decides through the shared step, and is told the result.
fn assign(state: &mut SimState<'_>, policy: &mut dyn Policy, r: usize) -> Result<Assignment> {
    let time = state.robot(r).time;
    let inst = state.instance();
    let robot = &inst.robots[r].id;
    if state.valid_tasks(r).next().is_none() {
        return Ok(Assignment::nothing(robot, time));
    }
    let latency_us = tracing::field::Empty;
    let span = tracing::info_span!("decision", robot = %robot, policy = %policy.name(), latency_us);
    let _enter = span.enter();
    let started = std::time::Instant::now();
    let visit = decide(state, policy, r)?;
    span.record("latency_us", started.elapsed().as_micros() as u64);
    Ok(match visit {
        Some(v) => Assignment {
            robot: robot.clone(),
            task: Some(inst.tasks[v.task].id.clone()),
            time,
            arrive: Some(v.arrive),
            finish: Some(v.finish),
            on_time: Some(v.on_time),
        },
        None => Assignment::nothing(robot, time),
    })
}

#[cfg(test)]
pub(crate) mod tests;
