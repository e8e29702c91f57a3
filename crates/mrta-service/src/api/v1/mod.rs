//! Version 1 of the API (`/v1/...` and `mrta.v1`): an event on both wires ([`event`]), the
//! REST JSON of replies ([`json`]), and the other protobuf conversions ([`grpc`]).

pub mod event;
pub mod grpc;
pub mod json;

pub use event::{Event, Received};
pub use json::{Assignment, Change, InstanceBody, SessionCreated, assignments};
