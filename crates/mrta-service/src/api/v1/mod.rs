//! Version 1 of the API (`/v1/...` and `mrta.v1`): an event on both wires ([`event`]), the
//! REST JSON of the other requests and replies ([`json`]) and of the reads ([`views`]), and
//! the other protobuf conversions ([`grpc`]).

pub mod event;
pub mod grpc;
pub mod json;
pub mod views;

pub use event::{Event, Received};
pub use json::{Assignment, Change, InstanceBody, SessionCreated, assignments};
