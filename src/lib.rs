//! mrta: multi-robot task allocation with spatiotemporal constraints on grid maps.
//!
//! Data flows one way, and no module imports from a later one: [`cancel`] (stopping work
//! nobody waits for) [`cores`] (lending a job's core while it waits) and [`histogram`]
//! (metrics any layer records) -> [`map`] (grids and exact distances) -> [`problem`] (validated instances) -> [`sim`] (the asynchronous allocation MDP)
//! -> [`graph`] (the model's features) -> [`policy`] (who does what next) -> [`fleet`] (a live
//! fleet driven by events) -> [`proto`] (the gRPC contract) -> [`service`] (REST and gRPC).
//! [`eval`], [`bench`], [`loadtest`] and [`telemetry`] use them; the `mrta` binary is a thin
//! CLI over the same functions.

pub mod bench;
pub mod cancel;
pub mod cores;
pub mod eval;
pub mod fleet;
pub mod graph;
pub mod histogram;
pub mod loadtest;
pub mod map;
pub mod policy;
pub mod problem;
pub mod proto;
pub mod service;
pub mod sim;
pub mod store;
pub mod telemetry;
