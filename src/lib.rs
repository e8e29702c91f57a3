//! mrta: multi-robot task allocation with spatiotemporal constraints on grid maps.
//!
//! Data flows one way: [`map`] (grids and exact distances) -> [`problem`] (validated
//! instances) -> [`sim`] (the asynchronous allocation MDP) -> [`policy`] (who does what next).

pub mod bench;
pub mod eval;
pub mod fleet;
pub mod graph;
pub mod loadtest;
pub mod map;
pub mod policy;
pub mod problem;
pub mod proto;
pub mod service;
pub mod sim;
pub mod telemetry;
