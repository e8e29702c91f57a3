//! Policies: given the state and the decision robot, pick its next task.
//!
//! Heuristics live here; the learned E2AN policy implements the same trait.

mod bigmrta;
mod heuristics;
pub mod onnx;

pub use bigmrta::BigMrta;
pub use heuristics::{Edf, Nearest, RandomPolicy};
pub use onnx::{Device, E2anModel, E2anPolicy, ModelError};

use crate::sim::SimState;

/// Picks the next task of the decision robot. The task must be valid for that robot
/// (pending, payload-compatible, reachable); `None` only when it has no valid task.
pub trait Policy: Send {
    fn name(&self) -> &str;
    fn choose(&mut self, state: &SimState<'_>, robot: usize) -> Result<Option<usize>, PolicyError>;
}

/// A policy that could not decide.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PolicyError {
    #[error("inference failed: {0}")]
    Inference(String),
}

/// The bundled model `--policy e2an` uses unless told otherwise.
pub const DEFAULT_MODEL: &str = "models/e2an-basic.onnx";

/// The policies the CLI and the service can name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PolicyName {
    /// Uniform over valid tasks (the paper's RD), seeded.
    Random,
    /// Earliest deadline among tasks still finishable on time, else earliest deadline.
    Edf,
    /// Shortest travel among tasks finishable on time, else shortest travel.
    Nearest,
    /// BiG-MRTA: maximum weighted bipartite matching of robots and on-time tasks.
    Bigmrta,
    /// The learned E2AN policy (an ONNX model, `--model`, default models/e2an-basic.onnx).
    E2an,
}

impl PolicyName {
    /// The hand rules, which need no model.
    pub const HEURISTICS: [PolicyName; 4] =
        [PolicyName::Random, PolicyName::Edf, PolicyName::Nearest, PolicyName::Bigmrta];

    pub fn as_str(self) -> &'static str {
        match self {
            PolicyName::Random => "random",
            PolicyName::Edf => "edf",
            PolicyName::Nearest => "nearest",
            PolicyName::Bigmrta => "bigmrta",
            PolicyName::E2an => "e2an",
        }
    }

    /// A fresh policy; `seed` drives the ones that sample. `e2an` loads the bundled model
    /// ([`DEFAULT_MODEL`], relative to the working directory) on the CPU; see
    /// [`E2anPolicy::load`] for another model or device.
    pub fn build(self, seed: u64) -> Result<Box<dyn Policy>, ModelError> {
        Ok(match self {
            PolicyName::Random => Box::new(RandomPolicy::new(seed)),
            PolicyName::Edf => Box::new(Edf),
            PolicyName::Nearest => Box::new(Nearest),
            PolicyName::Bigmrta => Box::new(BigMrta),
            PolicyName::E2an => {
                Box::new(E2anPolicy::load(std::path::Path::new(DEFAULT_MODEL), Device::Cpu, false)?)
            }
        })
    }
}

impl std::fmt::Display for PolicyName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The valid task minimising `key`, preferring tasks `robot` can finish on time; ties go to
/// the lowest index. The shared rule of EDF and nearest.
pub(crate) fn best_on_time_first(
    state: &SimState<'_>,
    robot: usize,
    key: impl Fn(usize) -> f64,
) -> Option<usize> {
    let mut best: Option<(bool, f64, usize)> = None;
    for t in state.valid_tasks(robot) {
        let cand = (!state.on_time(robot, t), key(t), t);
        // Order: on-time first, then key, then index (`valid_tasks` is in index order, so
        // strict comparison keeps the lowest index among equals).
        if best.is_none_or(|b| (cand.0, cand.1) < (b.0, b.1)) {
            best = Some(cand);
        }
    }
    best.map(|b| b.2)
}
