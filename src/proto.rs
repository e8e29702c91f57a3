//! The gRPC contract (proto/mrta/v1/mrta.proto): the generated messages, client and server,
//! and the client-side request builders. The server (`service::grpc`), `mrta loadtest` and the
//! tests all use this one module.

pub mod codec;

tonic::include_proto!("mrta.v1");

/// The encoded file descriptor set, for server reflection.
pub const DESCRIPTOR: &[u8] = tonic::include_file_descriptor_set!("mrta_descriptor");

use crate::map::Cell as GridCell;
use crate::problem::InstanceSpec;

fn cell(c: GridCell) -> Option<Cell> {
    Some(Cell { x: c.x, y: c.y })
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
        robots: (spec.robots.iter())
            .map(|r| Robot { id: r.id.clone(), cell: cell(r.cell), capacity: r.capacity.clone() })
            .collect(),
        tasks: (spec.tasks.iter())
            .map(|t| Task {
                id: t.id.clone(),
                cell: cell(t.cell),
                workload: t.workload,
                payload: t.payload as u32,
                deadline: t.deadline,
                robots: t.robots.clone().unwrap_or_default(),
                priority: (t.priority != 1.0).then_some(t.priority),
            })
            .collect(),
    }
}

/// `robot` of session `session_id` is idle at `time`, where the session expects it.
pub fn idle_event(session_id: &str, robot: &str, time: f64) -> FleetEvent {
    let idle = Idle { robot: robot.to_string(), time, cell: None, finished: None };
    let event = Some(fleet_event::Event::Idle(idle));
    FleetEvent { session_id: session_id.to_string(), event_id: None, event }
}
