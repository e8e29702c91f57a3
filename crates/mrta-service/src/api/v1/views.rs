//! The REST JSON of version 1's reads: a session's state, its list entry, its grid, its
//! robots' routes and forecast, a map, and a solve's search report. The domain's types
//! (`fleet::RobotView`, `fleet::Forecast`, `policy::SearchReport`, ...) carry no serde; these
//! are their wire shapes. Tasks, cells and schedules keep the instance and schedule files'
//! shapes, which the CLI and the trainer share.

use serde::Serialize;

use mrta_core::fleet;
use mrta_core::map::Cell;
use mrta_core::policy;
use mrta_core::problem::Task;
use mrta_core::sim::Schedule;

/// The whole state of a session, as `GET /v1/sessions/{id}` shows it.
#[derive(Debug, Clone, Serialize)]
pub struct SessionView {
    pub id: String,
    pub map_id: String,
    /// The map revision the session's distances come from.
    pub map_revision: String,
    pub policy: String,
    /// The latest time an accepted event carried (the fleet's clock; 0 before any).
    pub time: f64,
    /// How many events the session accepted.
    pub seq: u64,
    /// How long the policy took over its last decision, in this process (none yet: null).
    pub last_decision_ms: Option<f64>,
    /// What the session's plan comes to, for a policy that keeps one (`plan`), in this process.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub plan: Option<mrta_core::policy::PlanReport>,
    pub pending_tasks: usize,
    /// Nothing left to do now: every robot was told there is no task for it (or left).
    pub done: bool,
    pub robots: Vec<RobotView>,
    /// Every task of the session (cancelled ones leave).
    pub tasks: Vec<Task>,
    pub schedule: Schedule,
}

/// One session in a list (`GET /v1/sessions`): what it runs and how it goes so far. On time
/// and late count the tasks handed out, by their predicted finish; pending, the rest (the
/// forecast tells which of those no robot can serve).
#[derive(Debug, Clone, Serialize)]
pub struct SessionSummary {
    pub id: String,
    pub map_id: String,
    pub policy: String,
    pub time: f64,
    pub seq: u64,
    pub robots: usize,
    pub tasks: usize,
    pub pending: usize,
    pub on_time: usize,
    pub late: usize,
}

/// The grid a session runs on now (`GET /v1/sessions/{id}/map`), for drawing it.
#[derive(Debug, Clone, Serialize)]
pub struct SessionMap {
    pub map_id: String,
    pub revision: String,
    pub width: u32,
    pub height: u32,
    /// One string per row, top to bottom: `.` free, `@` blocked.
    pub rows: Vec<String>,
    /// Cells this session's `cells_changed` events blocked (and did not free since).
    pub blocked_by_events: Vec<Cell>,
}

/// Every robot's current route (`GET /v1/sessions/{id}/routes`): robots on a task only.
#[derive(Debug, Clone, Serialize)]
pub struct Routes {
    pub robots: Vec<RobotRoute>,
}

/// What the API says about a map.
#[derive(Debug, Clone, Serialize)]
pub struct MapInfo {
    pub id: String,
    pub revision: String,
    pub width: u32,
    pub height: u32,
    pub free_cells: usize,
    /// "bundled" (from the maps folder), "uploaded", or "copy": the tenant's changed copy of
    /// a bundled map, which its sessions and requests use until `DELETE /v1/maps/{id}`.
    pub source: &'static str,
    /// A copy's bundled map, and the cells changed since.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub copy_of: Option<CopyOf>,
}

/// The bundled map a tenant's copy came from, and the cells its events changed.
#[derive(Debug, Clone, Serialize)]
pub struct CopyOf {
    pub id: String,
    pub revision: String,
    pub blocked: Vec<Cell>,
    pub freed: Vec<Cell>,
}

#[derive(Debug, Clone, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RobotStatus {
    Assigned,
    Waiting,
    Left,
}

/// One robot of a session now.
#[derive(Debug, Clone, Serialize)]
pub struct RobotView {
    pub id: String,
    pub cell: Cell,
    pub from: Cell,
    pub since: f64,
    pub time: f64,
    pub active: bool,
    pub status: RobotStatus,
    pub task: Option<String>,
}

impl From<fleet::RobotView> for RobotView {
    fn from(r: fleet::RobotView) -> Self {
        let status = match r.status {
            fleet::RobotStatus::Assigned => RobotStatus::Assigned,
            fleet::RobotStatus::Waiting => RobotStatus::Waiting,
            fleet::RobotStatus::Left => RobotStatus::Left,
        };
        let fleet::RobotView { id, cell, from, since, time, active, task, .. } = r;
        Self { id, cell, from, since, time, active, status, task }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct RobotRoute {
    pub robot: String,
    pub task: String,
    /// The cells from where it set out to the task's, both included.
    pub route: Vec<Cell>,
}

impl From<fleet::RobotRoute> for RobotRoute {
    fn from(r: fleet::RobotRoute) -> Self {
        Self { robot: r.robot, task: r.task, route: r.route }
    }
}

/// What a session's fleet is expected to do from now (`GET /v1/sessions/{id}/forecast`).
#[derive(Debug, Clone, Serialize)]
pub struct Forecast {
    pub policy: String,
    pub tasks: Vec<TaskForecast>,
    pub robots: Vec<RobotForecast>,
    pub on_time: usize,
    pub late: usize,
    pub unassigned: Vec<String>,
}

#[derive(Debug, Clone, Serialize)]
pub struct TaskForecast {
    pub task: String,
    pub robot: String,
    pub arrive: f64,
    pub finish: f64,
    pub deadline: f64,
    pub on_time: bool,
    pub slack: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct RobotForecast {
    pub robot: String,
    pub current: Option<String>,
    pub sequence: Vec<String>,
    pub free_at: f64,
}

impl From<fleet::Forecast> for Forecast {
    fn from(f: fleet::Forecast) -> Self {
        let task = |t: fleet::TaskForecast| TaskForecast {
            task: t.task,
            robot: t.robot,
            arrive: t.arrive,
            finish: t.finish,
            deadline: t.deadline,
            on_time: t.on_time,
            slack: t.slack,
        };
        let robot = |r: fleet::RobotForecast| RobotForecast {
            robot: r.robot,
            current: r.current,
            sequence: r.sequence,
            free_at: r.free_at,
        };
        Self {
            policy: f.policy,
            tasks: f.tasks.into_iter().map(task).collect(),
            robots: f.robots.into_iter().map(robot).collect(),
            on_time: f.on_time,
            late: f.late,
            unassigned: f.unassigned,
        }
    }
}

/// How a solve's search budget was spent (`search` of `POST /v1/solve`'s answer).
#[derive(Debug, Clone, Serialize)]
pub struct SearchReport {
    pub budget_ms: f64,
    pub spent_ms: f64,
    pub attempts: Vec<Attempt>,
    pub best: usize,
    pub cancelled: Vec<Cancelled>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Attempt {
    pub method: String,
    pub success: usize,
    pub weighted_success_rate: f64,
    pub reward: f64,
    pub at_ms: f64,
    pub ms: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct Cancelled {
    pub method: String,
    pub ms: f64,
}

impl From<policy::SearchReport> for SearchReport {
    fn from(r: policy::SearchReport) -> Self {
        let attempt = |a: policy::Attempt| Attempt {
            method: a.method,
            success: a.success,
            weighted_success_rate: a.weighted_success_rate,
            reward: a.reward,
            at_ms: a.at_ms,
            ms: a.ms,
        };
        Self {
            budget_ms: r.budget_ms,
            spent_ms: r.spent_ms,
            attempts: r.attempts.into_iter().map(attempt).collect(),
            best: r.best,
            cancelled: (r.cancelled.into_iter()).map(|c| Cancelled { method: c.method, ms: c.ms }).collect(),
        }
    }
}

/// A policy as `GET /v1/policies` lists it.
#[derive(Debug, Clone, Serialize)]
pub struct PolicyInfo {
    pub name: String,
    /// "heuristic", "model", "rollout" or "plan".
    pub kind: &'static str,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub payload_types: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub validation_success_rate: Option<f64>,
    /// The options a name may add after a colon, with their defaults (the rollout and plan
    /// policies).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub options: Option<serde_json::Value>,
}

impl From<policy::PolicyInfo> for PolicyInfo {
    fn from(p: policy::PolicyInfo) -> Self {
        let policy::PolicyInfo { name, kind, payload_types, validation_success_rate, options } = p;
        Self { name, kind, payload_types, validation_success_rate, options }
    }
}
