//! The rest of a fleet's episode as a policy would play it from now, on a copy of the state:
//! the fleet itself is unchanged. Robots keep their current tasks; every pending task gets the
//! robot expected to take it and its predicted finish.

use super::{Fleet, FleetError};
use crate::policy::{Policy, decide};
use crate::sim::Location;

/// What the fleet is expected to do from now.
#[derive(Debug, Clone, PartialEq)]
pub struct Forecast {
    pub policy: String,
    /// Every pending task a robot is expected to take, by predicted finish.
    pub tasks: Vec<TaskForecast>,
    /// Every robot: its current task and then the pending tasks it is expected to take.
    pub robots: Vec<RobotForecast>,
    /// Pending tasks expected on time, and late.
    pub on_time: usize,
    pub late: usize,
    /// Pending tasks no robot is expected to take (none can serve them now).
    pub unassigned: Vec<String>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct TaskForecast {
    pub task: String,
    pub robot: String,
    pub arrive: f64,
    pub finish: f64,
    pub deadline: f64,
    pub on_time: bool,
    /// Deadline minus predicted finish: negative when late.
    pub slack: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct RobotForecast {
    pub robot: String,
    /// The task it is on now (or last did), if any.
    pub current: Option<String>,
    /// The pending tasks it is expected to take, in order.
    pub sequence: Vec<String>,
    /// When it is expected to be done with all of them.
    pub free_at: f64,
}

impl Fleet {
    /// Lets `policy` improve what it keeps for the fleet as it is now, until `until` (a plan's
    /// search between events); whether it changed. Like a forecast, on a copy of the state.
    pub fn improve(&self, policy: &mut dyn Policy, until: std::time::Instant) -> bool {
        policy.improve(&self.state(), until)
    }

    /// The rest of the episode as `policy` would decide it from the current state. `policy`
    /// should be a fresh copy of the fleet's own, so no state it keeps is shared with the live
    /// decisions.
    pub fn forecast(&self, policy: &mut dyn Policy) -> Result<Forecast, FleetError> {
        let mut state = self.state();
        let done: Vec<usize> = state.visits().iter().map(Vec::len).collect();
        while let Some(r) = state.decision_robot() {
            decide(&mut state, policy, r)?;
        }
        let inst = &self.instance;
        let mut tasks = Vec::new();
        let robots = (state.visits().iter().zip(&done).enumerate())
            .map(|(r, (visits, &before))| {
                let ahead = &visits[before..];
                for v in ahead {
                    let task = &inst.tasks[v.task];
                    tasks.push(TaskForecast {
                        task: task.id.clone(),
                        robot: inst.robots[r].id.clone(),
                        arrive: v.arrive,
                        finish: v.finish,
                        deadline: task.deadline,
                        on_time: v.on_time,
                        slack: task.deadline - v.finish,
                    });
                }
                let current = match self.progress.robot(r).at {
                    Location::Start => None,
                    Location::Task(t) => Some(inst.tasks[t].id.clone()),
                };
                RobotForecast {
                    robot: inst.robots[r].id.clone(),
                    current,
                    sequence: ahead.iter().map(|v| inst.tasks[v.task].id.clone()).collect(),
                    free_at: state.robot(r).time,
                }
            })
            .collect();
        tasks.sort_by(|a, b| a.finish.total_cmp(&b.finish).then_with(|| a.task.cmp(&b.task)));
        let on_time = tasks.iter().filter(|t| t.on_time).count();
        let unassigned =
            (0..inst.tasks.len()).filter(|&t| state.is_pending(t)).map(|t| inst.tasks[t].id.clone());
        Ok(Forecast {
            policy: policy.name().to_string(),
            late: tasks.len() - on_time,
            on_time,
            tasks,
            robots,
            unassigned: unassigned.collect(),
        })
    }
}
