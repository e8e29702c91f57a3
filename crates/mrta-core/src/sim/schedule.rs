//! The schedule an episode produces, its reward, and an independent validator.

use serde::{Deserialize, Serialize};

use super::state::SimState;
use crate::problem::Instance;

/// One task in a robot's sequence.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScheduledVisit {
    pub task: String,
    pub arrive: f64,
    pub start: f64,
    pub finish: f64,
    pub on_time: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotPlan {
    pub id: String,
    pub visits: Vec<ScheduledVisit>,
}

/// Who did what and when, with the episode's score.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Schedule {
    pub policy: String,
    pub robots: Vec<RobotPlan>,
    /// Tasks no robot could serve (ids).
    pub unassigned: Vec<String>,
    /// Tasks finished by their deadline.
    pub success: usize,
    pub tasks: usize,
    pub success_rate: f64,
    /// The priorities of the tasks finished by their deadline over the sum of every task's
    /// priority (the success rate when every priority is 1).
    pub weighted_success_rate: f64,
    pub reward: f64,
}

/// The on-time tasks' share of the priorities, from whether each task was done on time.
fn weighted_rate(instance: &Instance, on_time: impl Iterator<Item = usize>) -> f64 {
    let done: f64 = on_time.map(|t| instance.tasks[t].priority).sum();
    done / instance.total_priority()
}

/// Reward of an episode (eq. 12-14), from each task's finish time (`None` = never assigned)
/// and each robot's final time.
///
/// If every task is done on time: `exp(-sum_r C_r / D_max)`, C_r the robot's final time.
/// Otherwise: `-sum over failed tasks of C_i / D_i`. A task never assigned (no robot could
/// serve it) counts as failed and adds -1, as if it finished at its deadline: which tasks are
/// unservable depends only on the instance, so this shifts every policy's reward equally.
pub fn reward(instance: &Instance, finish: &[Option<f64>], robot_end: &[f64]) -> f64 {
    let late = instance.tasks.iter().zip(finish).filter_map(|(t, f)| match *f {
        Some(f) if f <= t.deadline => None,
        Some(f) => Some(f / t.deadline),
        None => Some(1.0),
    });
    reward_from(instance, late, robot_end.iter().sum())
}

/// [`reward`] from the failed tasks' ratios `C_i / D_i` (1 for a task never assigned) and the
/// robots' final times summed.
pub(crate) fn reward_from(instance: &Instance, late: impl Iterator<Item = f64>, robot_end_sum: f64) -> f64 {
    let (mut failed, mut sum) = (false, 0.0);
    for ratio in late {
        (failed, sum) = (true, sum + ratio);
    }
    if failed { -sum } else { (-robot_end_sum / instance.max_deadline()).exp() }
}

impl Schedule {
    /// The schedule of a (finished or not) episode; pending tasks are listed as unassigned.
    pub fn from_state(state: &SimState<'_>, policy: &str) -> Self {
        let inst = state.instance();
        let mut finish = vec![None; inst.tasks.len()];
        let robots: Vec<RobotPlan> = state
            .visits()
            .iter()
            .zip(&inst.robots)
            .map(|(visits, robot)| RobotPlan {
                id: robot.id.clone(),
                visits: visits
                    .iter()
                    .map(|v| {
                        finish[v.task] = Some(v.finish);
                        ScheduledVisit {
                            task: inst.tasks[v.task].id.clone(),
                            arrive: v.arrive,
                            start: v.start,
                            finish: v.finish,
                            on_time: v.on_time,
                        }
                    })
                    .collect(),
            })
            .collect();
        let unassigned = (0..inst.tasks.len())
            .filter(|&t| state.is_pending(t))
            .map(|t| inst.tasks[t].id.clone())
            .collect();
        let on_time = || state.visits().iter().flatten().filter(|v| v.on_time).map(|v| v.task);
        let success = on_time().count();
        let robot_end: Vec<f64> = state.robots().iter().map(|r| r.time).collect();
        Self {
            policy: policy.to_string(),
            robots,
            unassigned,
            success,
            tasks: inst.tasks.len(),
            success_rate: success as f64 / inst.tasks.len() as f64,
            weighted_success_rate: weighted_rate(inst, on_time()),
            reward: reward(inst, &finish, &robot_end),
        }
    }

    /// Re-derives every time, flag and score from the instance alone and checks that each
    /// task is listed exactly once and only unservable tasks are unassigned. The error says
    /// what differs.
    pub fn validate(&self, inst: &Instance) -> Result<(), String> {
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * a.abs().max(b.abs()).max(1.0);
        let task_index: std::collections::HashMap<&str, usize> =
            inst.tasks.iter().enumerate().map(|(i, t)| (t.id.as_str(), i)).collect();
        let find = |id: &str| task_index.get(id).copied().ok_or_else(|| format!("unknown task {id:?}"));
        if self.robots.len() != inst.robots.len() {
            return Err(format!("{} robot plans for {} robots", self.robots.len(), inst.robots.len()));
        }
        let mut finish: Vec<Option<f64>> = vec![None; inst.tasks.len()];
        let mut listed = vec![false; inst.tasks.len()];
        let mut robot_end = Vec::with_capacity(inst.robots.len());
        let mut on_time_tasks = Vec::new();
        for (r, (plan, robot)) in self.robots.iter().zip(&inst.robots).enumerate() {
            if plan.id != robot.id {
                return Err(format!("robot plan {r} is for {:?}, expected {:?}", plan.id, robot.id));
            }
            let mut time = 0.0;
            let mut from: Option<usize> = None;
            for v in &plan.visits {
                let t = find(&v.task)?;
                if std::mem::replace(&mut listed[t], true) {
                    return Err(format!("task {:?} is listed twice", v.task));
                }
                let task = &inst.tasks[t];
                let d = match from {
                    None => inst.distances.robot_task.get(r, t),
                    Some(f) => inst.distances.task_task.get(f, t),
                }
                .ok_or_else(|| format!("robot {:?} cannot reach task {:?}", robot.id, v.task))?;
                if !task.allows(&robot.id) {
                    return Err(format!("robot {:?} is not in task {:?}'s robots list", robot.id, v.task));
                }
                let cap = robot.capacity[task.payload];
                if cap <= 0.0 {
                    return Err(format!("robot {:?} is not equipped for task {:?}", robot.id, v.task));
                }
                let arrive = time + d / inst.speed;
                let done = arrive + task.workload / cap;
                let on_time = done <= task.deadline;
                if !close(v.arrive, arrive)
                    || !close(v.start, arrive)
                    || !close(v.finish, done)
                    || v.on_time != on_time
                {
                    return Err(format!(
                        "robot {:?}, task {:?}: listed arrive {} start {} finish {} on_time {}, derived {arrive} {arrive} {done} {on_time}",
                        robot.id, v.task, v.arrive, v.start, v.finish, v.on_time
                    ));
                }
                if on_time {
                    on_time_tasks.push(t);
                }
                finish[t] = Some(done);
                time = done;
                from = Some(t);
            }
            robot_end.push(time);
        }
        for id in &self.unassigned {
            let t = find(id)?;
            if std::mem::replace(&mut listed[t], true) {
                return Err(format!("task {id:?} is listed twice"));
            }
            if let Some(r) = (0..inst.robots.len()).find(|&r| inst.can_serve(r, t)) {
                return Err(format!(
                    "task {id:?} is unassigned but robot {:?} could serve it",
                    inst.robots[r].id
                ));
            }
        }
        if let Some(t) = listed.iter().position(|&l| !l) {
            return Err(format!("task {:?} is neither visited nor unassigned", inst.tasks[t].id));
        }
        let success = on_time_tasks.len();
        let rate = success as f64 / inst.tasks.len() as f64;
        let weighted = weighted_rate(inst, on_time_tasks.into_iter());
        let score = reward(inst, &finish, &robot_end);
        if self.success != success
            || self.tasks != inst.tasks.len()
            || !close(self.success_rate, rate)
            || !close(self.weighted_success_rate, weighted)
            || !close(self.reward, score)
        {
            return Err(format!(
                "listed success {} of {} (rate {}, weighted {}, reward {}), derived {success} of {} (rate {rate}, weighted {weighted}, reward {score})",
                self.success,
                self.tasks,
                self.success_rate,
                self.weighted_success_rate,
                self.reward,
                inst.tasks.len()
            ));
        }
        Ok(())
    }
}
