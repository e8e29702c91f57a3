//! The gRPC contract (proto/mrta/v1/mrta.proto): the generated messages, client and server,
//! and the client-side request builders. The server (`service::grpc`), `mrta loadtest` and the
//! tests all use this one module.

pub mod codec;

tonic::include_proto!("mrta.v1");

/// The encoded file descriptor set, for server reflection.
pub const DESCRIPTOR: &[u8] = tonic::include_file_descriptor_set!("mrta_descriptor");

use mrta_core::map::Cell as GridCell;
use mrta_core::problem::InstanceSpec;

fn cell(c: GridCell) -> Option<Cell> {
    Some(Cell { x: c.x, y: c.y })
}

fn robot(r: &mrta_core::problem::Robot) -> Robot {
    Robot { id: r.id.clone(), cell: cell(r.cell), capacity: r.capacity.clone() }
}

fn task(t: &mrta_core::problem::Task) -> Task {
    Task {
        id: t.id.clone(),
        cell: cell(t.cell),
        workload: t.workload,
        payload: t.payload as u32,
        deadline: t.deadline,
        robots: t.robots.clone().unwrap_or_default(),
        priority: (t.priority != 1.0).then_some(t.priority),
    }
}

/// The gRPC request for an instance (its `map` field names the map id).
pub fn solve_request(spec: &InstanceSpec, policy: Option<&str>) -> SolveRequest {
    SolveRequest {
        map_id: spec.map.clone(),
        policy: policy.unwrap_or_default().to_string(),
        seed: 0,
        connectivity: u32::from(u8::from(spec.connectivity)),
        speed: spec.speed,
        payload_types: spec.payload_types as u32,
        budget_ms: None,
        robots: spec.robots.iter().map(robot).collect(),
        tasks: spec.tasks.iter().map(task).collect(),
    }
}

/// `event` for session `session_id` as the stream carries it, with the client's `event_id`.
/// A `task_constraints_changed` whose `robots` is an empty list says "any robot", as absent.
pub fn fleet_event(session_id: &str, event_id: Option<&str>, event: &mrta_core::fleet::Event) -> FleetEvent {
    use fleet_event::Event as P;
    use mrta_core::fleet::Event as E;
    let cells = |cs: &[GridCell]| cs.iter().filter_map(|&c| cell(c)).collect();
    let event = match event {
        E::Idle { robot, time, cell: at, finished } => P::Idle(Idle {
            robot: robot.clone(),
            time: *time,
            cell: at.and_then(cell),
            finished: finished.clone(),
        }),
        E::TaskAdded { time, task: t } => P::TaskAdded(TaskAdded { time: *time, task: Some(task(t)) }),
        E::TaskCancelled { time, task } => {
            P::TaskCancelled(TaskCancelled { time: *time, task: task.clone() })
        }
        E::RobotJoined { time, robot: r } => {
            P::RobotJoined(RobotJoined { time: *time, robot: Some(robot(r)) })
        }
        E::RobotLeft { time, robot } => P::RobotLeft(RobotLeft { time: *time, robot: robot.clone() }),
        E::CapacityChanged { time, robot, capacity } => P::CapacityChanged(CapacityChanged {
            time: *time,
            robot: robot.clone(),
            capacity: capacity.clone(),
        }),
        E::TaskConstraintsChanged { time, task, robots, priority } => {
            P::TaskConstraintsChanged(TaskConstraintsChanged {
                time: *time,
                task: task.clone(),
                robots: robots.clone().unwrap_or_default(),
                priority: Some(*priority),
            })
        }
        E::CellsChanged { time, blocked, freed } => {
            P::CellsChanged(CellsChanged { time: *time, blocked: cells(blocked), freed: cells(freed) })
        }
    };
    FleetEvent {
        session_id: session_id.to_string(),
        event_id: event_id.map(String::from),
        event: Some(event),
    }
}

/// `robot` of session `session_id` is idle at `time`, where the session expects it.
pub fn idle_event(session_id: &str, robot: &str, time: f64) -> FleetEvent {
    fleet_event(session_id, None, &mrta_core::fleet::Event::idle(robot, time))
}
