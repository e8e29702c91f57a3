//! The events that change the fleet itself (tasks, robots, capacities) rather than hand out
//! work: each checks everything first, then edits the instance and the progress together.

use super::{Assignment, Fleet, FleetError, Member, Result, RobotStatus};
use crate::map::{Cell, DistanceCache};
use crate::policy::Policy;
use crate::problem::{Robot, Task, bounds, check_allowed, check_capacity, check_robot, check_task, within};
use crate::sim::Location;

impl Fleet {
    pub(super) fn add_task(
        &mut self,
        time: f64,
        task: Task,
        cache: &DistanceCache,
        policy: &mut dyn Policy,
    ) -> Result<Vec<Assignment>> {
        check_task("task", &task, self.routing.grid(), self.instance.payload_types)?;
        check_allowed("task.robots", task.robots.as_deref(), |id| self.robots.contains_key(id))?;
        if self.instance.tasks.iter().any(|t| t.id == task.id) {
            return Err(FleetError::Duplicate { what: "task", id: task.id });
        }
        self.check_limit("tasks", self.instance.tasks.len() + 1, self.limits.tasks)?;
        self.instance.tasks.push(task);
        self.progress.push_task();
        self.refresh_distances(cache);
        self.wake(time, policy)
    }

    /// Sets pending task `task`'s `robots` list and priority; robots waiting with nothing to
    /// do may now take it.
    pub(super) fn constrain_task(
        &mut self,
        time: f64,
        task: &str,
        (robots, priority): (Option<Vec<String>>, f64),
        policy: &mut dyn Policy,
    ) -> Result<Vec<Assignment>> {
        let t = self.pending_task(task, "changed")?;
        within("priority", priority, bounds::PRIORITY)?;
        check_allowed("robots", robots.as_deref(), |id| self.robots.contains_key(id))?;
        let edited = &mut self.instance.tasks[t];
        (edited.robots, edited.priority) = (robots, priority);
        // the edge set changed: policies start their caches over
        self.renew();
        self.wake(time, policy)
    }

    /// The index of `task`, refused unless it is pending (`what` says what was tried).
    fn pending_task(&self, task: &str, what: &str) -> Result<usize> {
        let t = (self.instance.tasks.iter().position(|x| x.id == task))
            .ok_or_else(|| FleetError::NotFound { what: "task", id: task.to_string() })?;
        if !self.progress.is_pending(t) {
            let on = (0..self.members.len()).find(|&r| {
                self.members[r].status == RobotStatus::Assigned
                    && self.members[r].told.task.as_deref() == Some(task)
            });
            let state = match on {
                Some(r) => format!("robot {:?} is on it", self.instance.robots[r].id),
                None => "it is done".to_string(),
            };
            return Err(FleetError::conflict(
                "task",
                format!("task {task:?} is not pending ({state}); only a pending task can be {what}"),
            ));
        }
        Ok(t)
    }

    pub(super) fn cancel_task(&mut self, task: &str, cache: &DistanceCache) -> Result<Vec<Assignment>> {
        let t = self.pending_task(task, "cancelled")?;
        if self.instance.tasks.len() == 1 {
            return Err(FleetError::conflict("task", "a session keeps at least one task"));
        }
        self.instance.tasks.remove(t);
        self.progress.remove_task(t);
        self.refresh_distances(cache);
        Ok(Vec::new())
    }

    pub(super) fn join(
        &mut self,
        time: f64,
        robot: Robot,
        cache: &DistanceCache,
        policy: &mut dyn Policy,
    ) -> Result<Vec<Assignment>> {
        check_robot("robot", &robot, self.routing.grid(), self.instance.payload_types)?;
        let r = match self.robots.get(&robot.id).copied() {
            Some(r) if self.members[r].status != RobotStatus::Left => {
                return Err(FleetError::Duplicate { what: "robot", id: robot.id });
            }
            Some(r) if time < self.members[r].told.time => {
                let left = self.members[r].told.time;
                return Err(FleetError::conflict(
                    "time",
                    format!("robot {:?} comes back at {time}, before it left at {left}", robot.id),
                ));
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
                self.members.push(Member::new(Assignment::nothing(&robot.id, time)));
                self.instance.robots.push(robot);
                self.progress.push_robot(time);
                r
            }
        };
        self.refresh_distances(cache);
        self.decide_idle(r, time, Location::Start, policy).map(|a| vec![a])
    }

    pub(super) fn leave(
        &mut self,
        time: f64,
        robot: &str,
        policy: &mut dyn Policy,
    ) -> Result<Vec<Assignment>> {
        let r = self.member(robot, time)?;
        // only a robot on a task has one to give back: a waiting one's last task is done
        let released = match self.members[r].status {
            RobotStatus::Assigned => self.progress.retire(r, time),
            _ => {
                self.progress.retire_idle(r);
                None
            }
        };
        // a robot that comes back later reports a time after this
        self.members[r] = Member { told: Assignment::nothing(robot, time), status: RobotStatus::Left };
        if released.is_some() {
            // the task it will not finish is pending again: a waiting robot may take it
            self.wake(time, policy)
        } else {
            Ok(Vec::new())
        }
    }

    pub(super) fn set_capacity(
        &mut self,
        time: f64,
        robot: &str,
        capacity: Vec<f64>,
        policy: &mut dyn Policy,
    ) -> Result<Vec<Assignment>> {
        let r = self.member(robot, time)?;
        check_capacity("capacity", &capacity, self.instance.payload_types)?;
        self.instance.robots[r].capacity = capacity;
        // features depend on capacities: policies start their caches over
        self.renew();
        self.wake(time, policy)
    }

    /// Recomputes the distance matrices from the cached fields of the current map revision and
    /// starts the policies' per-episode caches over (the graph is rebuilt at the next decision).
    pub(super) fn refresh_distances(&mut self, cache: &DistanceCache) {
        let robots: Vec<Cell> = self.instance.robots.iter().map(|r| r.cell).collect();
        let tasks: Vec<Cell> = self.instance.tasks.iter().map(|t| t.cell).collect();
        self.instance.distances = cache.matrices(&self.routing, &robots, &tasks);
        self.renew();
    }

    /// Robots on their way to a task the current map makes unreachable (its cell blocked, or
    /// walled off from where the robot set out: its reported cell, or the task it did before):
    /// the task is pending again and the robot waits at `time` (or when it set out, if later)
    /// where it set out from (the service knows cells, not positions between them), told that
    /// it has nothing, until the wake that follows gives it work it can reach. A robot waiting
    /// after reporting its task done is not on its way anywhere.
    pub(super) fn release_stranded(&mut self, time: f64) -> Vec<usize> {
        let mut released = Vec::new();
        for r in 0..self.instance.robots.len() {
            if self.members[r].status != RobotStatus::Assigned {
                continue;
            }
            let time = time.max(self.members[r].told.time);
            let Some(t) = self.progress.heading_to(r, time) else { continue };
            let d = &self.instance.distances;
            let reachable = match self.progress.origin(r) {
                Location::Start => d.robot_task.get(r, t),
                Location::Task(p) => d.task_task.get(p, t),
            };
            if reachable.is_some() {
                continue;
            }
            let robot = &self.instance.robots[r].id;
            tracing::info!(robot = %robot, task = %self.instance.tasks[t].id, "its task is unreachable on the new map: re-planned");
            self.progress.release(r, time, true);
            self.members[r] = Member::new(Assignment::nothing(robot, time));
            released.push(r);
        }
        released
    }

    /// A new episode id for the same progress: the instance changed under it.
    pub(super) fn renew(&mut self) {
        self.progress.renew();
    }

    pub(super) fn check_limit(&self, what: &'static str, count: usize, limit: usize) -> Result<()> {
        if count > limit {
            return Err(FleetError::TooLarge { what, count, limit });
        }
        Ok(())
    }
}
