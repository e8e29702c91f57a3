//! mrta-core: multi-robot task allocation with spatiotemporal constraints on grid maps, with
//! no server in it (no async runtime, no transport, no database), so it can be embedded on a
//! robot or in another service.
//!
//! Data flows one way, and no module imports from a later one: [`cancel`] (stopping work
//! nobody waits for) [`cores`] (lending a job's core while it waits) and [`histogram`]
//! (metrics any layer records) -> [`map`] (grids and exact distances) -> [`problem`]
//! (validated instances) -> [`sim`] (the asynchronous allocation MDP) -> [`graph`] (the
//! model's features) -> [`policy`] (who does what next) -> [`fleet`] (a live fleet driven by
//! events) -> [`session`] (a fleet with its log position, event ids and clock). The crates
//! above this one (`mrta-store`, `mrta-service`, `mrta-tools`) use it; Cargo keeps it from
//! using them.

pub mod cancel;
pub mod cores;
pub mod fleet;
pub mod graph;
pub mod histogram;
pub mod map;
pub mod policy;
pub mod problem;
pub mod session;
pub mod sim;
