//! Schedules from per-robot task sequences, as reference solvers (a MILP, a routing solver)
//! produce them: each robot does its sequence in order from time 0, robots may wait, and any
//! task no sequence lists is appended afterwards, earliest deadline first, to the equipped
//! robot that is free first (it can only add successes). The times come from the simulator's
//! own rules, so a plan is scored exactly like a policy's episode.

use std::collections::HashMap;

use super::schedule::Schedule;
use super::state::SimState;
use crate::problem::Instance;

/// Per-robot task ids, keyed by robot id (robots not named do nothing in the plan).
pub type Plans = HashMap<String, Vec<String>>;

/// The schedule of `plans` on `instance`, or what is wrong with the plans (an unknown id, a
/// task listed twice, a task its robot cannot do).
pub fn schedule_from_plans(instance: &Instance, plans: &Plans, label: &str) -> Result<Schedule, String> {
    let robot_index: HashMap<&str, usize> =
        instance.robots.iter().enumerate().map(|(i, r)| (r.id.as_str(), i)).collect();
    let task_index: HashMap<&str, usize> =
        instance.tasks.iter().enumerate().map(|(i, t)| (t.id.as_str(), i)).collect();
    let mut state = SimState::new(instance);
    let mut robots: Vec<(&String, &Vec<String>)> = plans.iter().collect();
    robots.sort();
    for (robot, tasks) in robots {
        let r =
            *robot_index.get(robot.as_str()).ok_or_else(|| format!("plan for unknown robot {robot:?}"))?;
        for id in tasks {
            let t = *task_index
                .get(id.as_str())
                .ok_or_else(|| format!("robot {robot:?}: plan lists unknown task {id:?}"))?;
            state.assign(r, t).map_err(|e| format!("robot {robot:?}, task {id:?}: {e}"))?;
        }
    }
    let mut left: Vec<usize> = (0..instance.tasks.len()).filter(|&t| state.is_pending(t)).collect();
    left.sort_by(|&a, &b| instance.tasks[a].deadline.total_cmp(&instance.tasks[b].deadline).then(a.cmp(&b)));
    for t in left {
        let free_first = (0..instance.robots.len())
            .filter(|&r| state.is_valid(r, t))
            .min_by(|&a, &b| state.robot(a).time.total_cmp(&state.robot(b).time).then(a.cmp(&b)));
        if let Some(r) = free_first {
            state.assign(r, t).map_err(|e| e.to_string())?;
        }
    }
    Ok(Schedule::from_state(&state, label))
}
