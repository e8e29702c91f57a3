//! mrta-tools: what the `mrta` binary offers beside the server, and the server does not link:
//! [`eval`] (a policy over a folder of instances), [`bench`] (decision latency, recovery,
//! distances) and [`loadtest`] (live sessions against a running server, over REST or gRPC).

pub mod bench;
pub mod eval;
pub mod loadtest;
