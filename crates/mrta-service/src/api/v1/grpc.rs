//! The protobuf messages of version 1 (`proto/mrta/v1/mrta.proto`) and the domain, both ways:
//! what the server decodes (naming the field a message lacks) and encodes, and what a client
//! (`mrta loadtest`, the tests) builds its requests from.

use mrta_core::fleet::{self, Forecast};
use mrta_core::map::{Cell, Connectivity};
use mrta_core::policy::SearchReport;
use mrta_core::problem::{InstanceSpec, Robot, Task};
use mrta_core::sim::Schedule;

use crate::core::calls::InstanceCall;
use crate::proto as pb;
use crate::{Note, ServiceError};

use super::views;

fn cell(c: Option<pb::Cell>, field: String) -> Result<Cell, ServiceError> {
    c.map(Cell::from).ok_or_else(|| ServiceError::invalid(field, "missing"))
}

impl From<pb::Cell> for Cell {
    fn from(c: pb::Cell) -> Self {
        Cell::new(c.x, c.y)
    }
}

impl From<Cell> for pb::Cell {
    fn from(c: Cell) -> Self {
        pb::Cell { x: c.x, y: c.y }
    }
}

pub(super) fn robot(r: pb::Robot, field: &str) -> Result<Robot, ServiceError> {
    Ok(Robot { id: r.id, cell: cell(r.cell, format!("{field}.cell"))?, capacity: r.capacity })
}

impl From<&Robot> for pb::Robot {
    fn from(r: &Robot) -> Self {
        pb::Robot { id: r.id.clone(), cell: Some(r.cell.into()), capacity: r.capacity.clone() }
    }
}

pub(super) fn task(t: pb::Task, field: &str) -> Result<Task, ServiceError> {
    Ok(Task {
        id: t.id,
        cell: cell(t.cell, format!("{field}.cell"))?,
        workload: t.workload,
        payload: t.payload as usize,
        deadline: t.deadline,
        robots: allowed(t.robots),
        priority: t.priority.unwrap_or(1.0),
    })
}

impl From<&Task> for pb::Task {
    fn from(t: &Task) -> Self {
        pb::Task {
            id: t.id.clone(),
            cell: Some(t.cell.into()),
            workload: t.workload,
            payload: t.payload as u32,
            deadline: t.deadline,
            robots: t.robots.clone().unwrap_or_default(),
            priority: (t.priority != 1.0).then_some(t.priority),
        }
    }
}

/// A task's `robots` list as the JSON says it: proto3 cannot tell an empty list from none, and
/// an empty list means any robot.
pub(super) fn allowed(robots: Vec<String>) -> Option<Vec<String>> {
    (!robots.is_empty()).then_some(robots)
}

/// A `Solve` or `CreateSession` request as the instance JSON would say it (no search budget:
/// the handler knows when the request arrived).
impl TryFrom<pb::SolveRequest> for InstanceCall {
    type Error = ServiceError;

    fn try_from(r: pb::SolveRequest) -> Result<Self, ServiceError> {
        let connectivity = match r.connectivity {
            0 | 8 => Connectivity::Eight,
            4 => Connectivity::Four,
            other => {
                return Err(ServiceError::invalid("connectivity", format!("must be 4 or 8, got {other}")));
            }
        };
        let robots = (r.robots.into_iter().enumerate())
            .map(|(i, rb)| robot(rb, &format!("robots[{i}]")))
            .collect::<Result<Vec<_>, ServiceError>>()?;
        let tasks = (r.tasks.into_iter().enumerate())
            .map(|(i, t)| task(t, &format!("tasks[{i}]")))
            .collect::<Result<Vec<_>, ServiceError>>()?;
        let spec = InstanceSpec {
            map: r.map_id.clone(),
            connectivity,
            speed: r.speed,
            payload_types: r.payload_types as usize,
            robots,
            tasks,
            distances: None,
        };
        let policy = (!r.policy.is_empty()).then_some(r.policy);
        Ok(Self { map_id: r.map_id, policy, seed: r.seed, spec, search: None })
    }
}

/// The gRPC request for an instance (its `map` field names the map id).
pub fn solve_request(spec: &InstanceSpec, policy: Option<&str>) -> pb::SolveRequest {
    pb::SolveRequest {
        map_id: spec.map.clone(),
        policy: policy.unwrap_or_default().to_string(),
        seed: 0,
        connectivity: u32::from(u8::from(spec.connectivity)),
        speed: spec.speed,
        payload_types: spec.payload_types as u32,
        budget_ms: None,
        robots: spec.robots.iter().map(pb::Robot::from).collect(),
        tasks: spec.tasks.iter().map(pb::Task::from).collect(),
    }
}

impl From<&fleet::Assignment> for pb::Assignment {
    fn from(a: &fleet::Assignment) -> Self {
        let a = a.clone();
        pb::Assignment {
            robot: a.robot,
            task: a.task,
            time: a.time,
            arrive: a.arrive,
            finish: a.finish,
            on_time: a.on_time,
        }
    }
}

/// A reply's assignments as the stream says them.
pub fn assignments(a: &[fleet::Assignment]) -> Vec<pb::Assignment> {
    a.iter().map(pb::Assignment::from).collect()
}

impl From<Schedule> for pb::Schedule {
    fn from(s: Schedule) -> Self {
        let visit = |v: mrta_core::sim::ScheduledVisit| pb::Visit {
            task: v.task,
            arrive: v.arrive,
            start: v.start,
            finish: v.finish,
            on_time: v.on_time,
        };
        let plan = |p: mrta_core::sim::RobotPlan| pb::RobotPlan {
            id: p.id,
            visits: p.visits.into_iter().map(visit).collect(),
        };
        pb::Schedule {
            policy: s.policy,
            robots: s.robots.into_iter().map(plan).collect(),
            unassigned: s.unassigned,
            success: s.success as u64,
            tasks: s.tasks as u64,
            success_rate: s.success_rate,
            weighted_success_rate: s.weighted_success_rate,
            reward: s.reward,
            search: None,
        }
    }
}

impl From<SearchReport> for pb::SearchReport {
    fn from(r: SearchReport) -> Self {
        let attempt = |a: mrta_core::policy::Attempt| pb::Attempt {
            method: a.method,
            success: a.success as u64,
            reward: a.reward,
            at_ms: a.at_ms,
            weighted_success_rate: a.weighted_success_rate,
            ms: a.ms,
        };
        pb::SearchReport {
            budget_ms: r.budget_ms,
            spent_ms: r.spent_ms,
            attempts: r.attempts.into_iter().map(attempt).collect(),
            best: r.best as u32,
            cancelled: (r.cancelled.into_iter())
                .map(|c| pb::Cancelled { method: c.method, ms: c.ms })
                .collect(),
        }
    }
}

impl From<Forecast> for pb::SessionForecast {
    fn from(f: Forecast) -> Self {
        pb::SessionForecast {
            policy: f.policy,
            tasks: (f.tasks.into_iter())
                .map(|t| pb::TaskForecast {
                    task: t.task,
                    robot: t.robot,
                    arrive: t.arrive,
                    finish: t.finish,
                    deadline: t.deadline,
                    on_time: t.on_time,
                    slack: t.slack,
                })
                .collect(),
            robots: (f.robots.into_iter())
                .map(|r| pb::RobotForecast {
                    robot: r.robot,
                    current: r.current,
                    sequence: r.sequence,
                    free_at: r.free_at,
                })
                .collect(),
            on_time: f.on_time as u64,
            late: f.late as u64,
            unassigned: f.unassigned,
        }
    }
}

// The reads, from their REST shapes (`views`), which already say the domain as the wire does.

impl From<views::MapInfo> for pb::MapInfo {
    fn from(m: views::MapInfo) -> Self {
        let copy_of = m.copy_of.map(|c| pb::CopyOf {
            id: c.id,
            revision: c.revision,
            blocked: c.blocked.into_iter().map(Into::into).collect(),
            freed: c.freed.into_iter().map(Into::into).collect(),
        });
        pb::MapInfo {
            id: m.id,
            revision: m.revision,
            width: m.width,
            height: m.height,
            free_cells: m.free_cells as u64,
            source: m.source.to_string(),
            copy_of,
        }
    }
}

impl From<views::PolicyInfo> for pb::Policy {
    fn from(p: views::PolicyInfo) -> Self {
        let options = (p.options.as_ref().and_then(|o| o.as_object()).into_iter().flatten())
            .map(|(name, o)| {
                let default = Some(&o["default"]).filter(|d| !d.is_null()).map(|d| d.to_string());
                let help = o["help"].as_str().unwrap_or_default().to_string();
                (name.clone(), pb::PolicyOption { default, help })
            })
            .collect();
        pb::Policy {
            name: p.name,
            kind: p.kind.to_string(),
            payload_types: p.payload_types.map(|n| n as u32),
            validation_success_rate: p.validation_success_rate,
            options,
        }
    }
}

impl From<views::SessionSummary> for pb::SessionSummary {
    fn from(s: views::SessionSummary) -> Self {
        pb::SessionSummary {
            id: s.id,
            map_id: s.map_id,
            policy: s.policy,
            time: s.time,
            seq: s.seq,
            robots: s.robots as u64,
            tasks: s.tasks as u64,
            pending: s.pending as u64,
            on_time: s.on_time as u64,
            late: s.late as u64,
        }
    }
}

impl From<views::SessionView> for pb::SessionState {
    fn from(v: views::SessionView) -> Self {
        let robot = |r: views::RobotView| pb::RobotState {
            id: r.id,
            cell: Some(r.cell.into()),
            from: Some(r.from.into()),
            since: r.since,
            time: r.time,
            active: r.active,
            status: match r.status {
                views::RobotStatus::Assigned => "assigned",
                views::RobotStatus::Waiting => "waiting",
                views::RobotStatus::Left => "left",
            }
            .to_string(),
            task: r.task,
        };
        pb::SessionState {
            id: v.id,
            map_id: v.map_id,
            map_revision: v.map_revision,
            policy: v.policy,
            time: v.time,
            seq: v.seq,
            last_decision_ms: v.last_decision_ms,
            pending_tasks: v.pending_tasks as u64,
            done: v.done,
            robots: v.robots.into_iter().map(robot).collect(),
            tasks: v.tasks.iter().map(pb::Task::from).collect(),
            schedule: Some(v.schedule.into()),
            plan: v.plan.map(Into::into),
        }
    }
}

impl From<mrta_core::policy::PlanReport> for pb::PlanReport {
    fn from(p: mrta_core::policy::PlanReport) -> Self {
        pb::PlanReport {
            predicted_on_time: p.predicted_on_time,
            tasks: p.tasks as u64,
            improved_at: p.improved_at,
            searched_ms: p.searched_ms,
            improvements: p.improvements,
        }
    }
}

impl From<views::Routes> for pb::SessionRoutes {
    fn from(r: views::Routes) -> Self {
        let route = |r: views::RobotRoute| pb::RobotRoute {
            robot: r.robot,
            task: r.task,
            route: r.route.into_iter().map(Into::into).collect(),
        };
        pb::SessionRoutes { robots: r.robots.into_iter().map(route).collect() }
    }
}

impl From<views::SessionMap> for pb::SessionGrid {
    fn from(m: views::SessionMap) -> Self {
        pb::SessionGrid {
            map_id: m.map_id,
            revision: m.revision,
            width: m.width,
            height: m.height,
            rows: m.rows,
            blocked_by_events: m.blocked_by_events.into_iter().map(Into::into).collect(),
        }
    }
}

/// A note of session `id`'s watch, as `Watch` streams it.
pub fn session_change(id: &str, note: Note) -> pb::SessionChange {
    use pb::session_change::Kind;
    let note_of = |reason: &str| pb::WatchNote { reason: reason.to_string() };
    let kind = match note {
        Note::Hello { session, seq } => Kind::Hello(pb::WatchHello { session_id: session, seq }),
        Note::Change(c) => Kind::Change(pb::WatchChange {
            seq: c.seq,
            event: Some(pb::FleetEvent {
                session_id: id.to_string(),
                event_id: None,
                event: Some((&c.event).into()),
            }),
            assignments: assignments(&c.assignments),
        }),
        Note::Plan(p) => Kind::Plan(pb::WatchPlan { seq: p.seq, plan: Some(p.report.into()) }),
        Note::Resync(reason) => Kind::Resync(note_of(reason)),
        Note::Gone => Kind::Gone(note_of("the session was deleted or expired")),
        Note::Closing(reason) => Kind::Closing(note_of(reason)),
    };
    pb::SessionChange { kind: Some(kind) }
}
