//! ONNX models as policies (E2AN, its ablations FFE and FFD, the learned baselines CapAM and
//! CAM), run through onnxruntime (`ort`).
//!
//! A model is two graphs (docs/graph-features.md, "Model graphs"): `NAME.edges.onnx` turns edge
//! attributes into per-edge terms, `NAME.onnx` takes the node features and those terms to the
//! logits; models without an edge encoder have only the second. One file per concern:
//! [`runtime`] finds and loads the ONNX Runtime library, [`card`] reads the model card,
//! [`model`] loads a model and pools its sessions, `packing` keeps the cached edge terms in the
//! packed task order, `inputs` holds the node graph's inputs and stacks them into batches, `denormals`
//! flushes denormal floats to zero while a graph runs,
//! [`batch`] runs decisions of different sessions together, and [`policy`] decides.

mod batch;
mod card;
mod denormals;
mod inputs;
mod model;
mod packing;
mod policy;
pub mod runtime;

pub use batch::{BATCH_QUEUE, BATCH_SIZES, BatchStats, Batching};
pub use card::{ModelCard, read_card};
pub use model::OnnxModel;
pub use policy::OnnxPolicy;
pub use runtime::RuntimeError;

use std::path::PathBuf;

/// Where inference runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Device {
    #[default]
    Cpu,
    /// The CUDA execution provider (needs the `cuda` cargo feature and a CUDA build of ONNX
    /// Runtime); falls back to CPU with a warning unless strict.
    Cuda,
}

impl Device {
    pub fn as_str(self) -> &'static str {
        match self {
            Device::Cpu => "cpu",
            Device::Cuda => "cuda",
        }
    }
}

/// Why a model could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error(transparent)]
    Runtime(#[from] RuntimeError),
    #[error("{file}: model card: {message}")]
    Card { file: PathBuf, message: String },
    #[error(
        "{file}: feature spec version {found}, but this build computes version {expected} \
         (retrain or export the model with a matching trainer)"
    )]
    SpecVersion { file: PathBuf, found: u32, expected: u32 },
    #[error("{file}: cannot load model: {message}")]
    Load { file: PathBuf, message: String },
    #[error("--device cuda --strict: the CUDA execution provider could not be registered: {0}")]
    CudaUnavailable(String),
}
