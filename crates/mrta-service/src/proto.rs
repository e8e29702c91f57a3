//! The gRPC contract (proto/mrta/v1/mrta.proto): the generated messages, client and server,
//! and the client-side request builders (the conversions are
//! [`crate::api::v1::grpc`]). The server (`service::grpc`), `mrta loadtest` and the
//! tests all use this one module.

pub mod codec;

tonic::include_proto!("mrta.v1");

/// The encoded file descriptor set, for server reflection.
pub const DESCRIPTOR: &[u8] = tonic::include_file_descriptor_set!("mrta_descriptor");

pub use crate::api::v1::grpc::solve_request;

/// `event` for session `session_id` as the stream carries it, with the client's `event_id`.
pub fn fleet_event(session_id: &str, event_id: Option<&str>, event: &mrta_core::fleet::Event) -> FleetEvent {
    FleetEvent {
        session_id: session_id.to_string(),
        event_id: event_id.map(String::from),
        event: Some(event.into()),
    }
}

/// `robot` of session `session_id` is idle at `time`, where the session expects it.
pub fn idle_event(session_id: &str, robot: &str, time: f64) -> FleetEvent {
    fleet_event(session_id, None, &mrta_core::fleet::Event::idle(robot, time))
}
