//! Each robot's current route on the grid: from where it set out to its current task, on the
//! fleet's map revision, along decreasing distance in the task's field.

use super::{Fleet, RobotStatus};
use crate::map::{Cell, DistanceCache};
use crate::sim::Location;

#[derive(Debug, Clone, PartialEq)]
pub struct RobotRoute {
    pub robot: String,
    pub task: String,
    /// The cells from where it set out to the task's, both included.
    pub route: Vec<Cell>,
}

impl Fleet {
    /// The route of every robot on a task (fields from `cache`, computed if missing).
    pub fn routes(&self, cache: &DistanceCache) -> Vec<RobotRoute> {
        (0..self.instance.robots.len())
            .filter(|&r| self.members[r].status == RobotStatus::Assigned)
            .filter_map(|r| {
                let Location::Task(t) = self.progress.robot(r).at else { return None };
                let from = self.cell_of(self.progress.origin(r), r);
                let task = &self.instance.tasks[t];
                let route = self.routing.route(&*cache.field(&self.routing, task.cell)?, from)?;
                Some(RobotRoute { robot: self.instance.robots[r].id.clone(), task: task.id.clone(), route })
            })
            .collect()
    }
}
