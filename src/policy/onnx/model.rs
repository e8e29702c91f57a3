//! A loaded model: its card and a pool of ONNX Runtime sessions that every policy using it
//! shares.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Condvar, Mutex};

use ort::session::Session;

use super::{Device, ModelCard, ModelError, read_card, runtime};
use crate::policy::PolicyError;

/// The two ONNX Runtime sessions of one model; `run` needs them exclusively.
pub(super) struct Graphs {
    pub nodes: Session,
    pub edges: Option<Session>,
}

/// A decision borrows one pair of sessions and gives it back, so a thousand live sessions of a
/// service need as many ONNX Runtime sessions as decisions run at once.
pub struct OnnxModel {
    file: PathBuf,
    device: Device,
    card: ModelCard,
    provider: &'static str,
    /// The node graph's input names, in its order (FFE models take fewer).
    pub(super) node_inputs: Vec<String>,
    pool: Mutex<Pool>,
    returned: Condvar,
}

/// Sessions not in use, and how many exist: at most one per core, since each runs on one
/// thread and more would only contend for the same cores.
struct Pool {
    idle: Vec<Graphs>,
    open: usize,
    max: usize,
}

impl std::fmt::Debug for OnnxModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OnnxModel").field("model", &self.card.name).field("provider", &self.provider).finish()
    }
}

/// The node graph's inputs this build knows how to feed, besides the card's edge terms.
const NODE_INPUTS: [&str; 6] = ["robot_x", "task_x", "edge_x", "edge_mask", "action_mask", "robot"];

impl OnnxModel {
    /// Loads `model` (with its card) for one inference thread per session on `device`.
    pub fn load(model: &Path, device: Device, strict: bool) -> Result<Arc<Self>, ModelError> {
        let card = read_card(model)?;
        let (graphs, provider) = Self::open(model, &card, device, strict)?;
        let node_inputs: Vec<String> = graphs.nodes.inputs().iter().map(|i| i.name().to_string()).collect();
        let fail = |message: String| ModelError::Load { file: model.to_path_buf(), message };
        if let Some(odd) =
            node_inputs.iter().find(|n| !NODE_INPUTS.contains(&n.as_str()) && !card.edge_terms.contains(n))
        {
            return Err(fail(format!(
                "unknown input {odd:?} (this build feeds {NODE_INPUTS:?} and the card's edge_terms)"
            )));
        }
        if graphs.nodes.outputs().is_empty() {
            return Err(fail("the node graph has no output (expected the logits)".into()));
        }
        if let Some(edges) = &graphs.edges {
            let outputs: Vec<&str> = edges.outputs().iter().map(|o| o.name()).collect();
            if outputs != card.edge_terms {
                return Err(fail(format!(
                    "the edge graph's outputs {outputs:?} are not the card's edge_terms"
                )));
            }
        }
        tracing::info!(model = %card.name, provider, edge_terms = card.edge_terms.len(), "model loaded");
        Ok(Arc::new(Self {
            file: model.to_path_buf(),
            device,
            card,
            provider,
            node_inputs,
            pool: Mutex::new(Pool {
                idle: vec![graphs],
                open: 1,
                max: std::thread::available_parallelism().map_or(1, |n| n.get()),
            }),
            returned: Condvar::new(),
        }))
    }

    fn open(
        model: &Path,
        card: &ModelCard,
        device: Device,
        strict: bool,
    ) -> Result<(Graphs, &'static str), ModelError> {
        let (nodes, provider) = open_session(model, device, strict)?;
        let edges = match &card.edge_graph {
            Some(name) => Some(open_session(&model.with_file_name(name), device, strict)?.0),
            None => None,
        };
        Ok((Graphs { nodes, edges }, provider))
    }

    /// A pair of sessions from the pool: an idle one, a new one while fewer than one per core
    /// exist, else the next one given back.
    pub(super) fn checkout(&self) -> Result<Graphs, PolicyError> {
        let mut pool = self.pool.lock().unwrap_or_else(|e| e.into_inner());
        loop {
            if let Some(g) = pool.idle.pop() {
                return Ok(g);
            }
            if pool.open < pool.max {
                pool.open += 1;
                drop(pool);
                // the first load succeeded on this device; a fallback to the CPU is not strict here
                let opened = Self::open(&self.file, &self.card, self.device, false);
                if opened.is_err() {
                    self.pool.lock().unwrap_or_else(|e| e.into_inner()).open -= 1;
                }
                return opened.map(|(g, _)| g).map_err(|e| PolicyError::Inference(e.to_string()));
            }
            pool = self.returned.wait(pool).unwrap_or_else(|e| e.into_inner());
        }
    }

    pub(super) fn checkin(&self, g: Graphs) {
        self.pool.lock().unwrap_or_else(|e| e.into_inner()).idle.push(g);
        self.returned.notify_one();
    }

    pub fn card(&self) -> &ModelCard {
        &self.card
    }

    /// The execution provider actually in use ("cpu" or "cuda").
    pub fn provider(&self) -> &'static str {
        self.provider
    }
}

/// One inference session on `device` with one intra-op thread.
fn open_session(file: &Path, device: Device, strict: bool) -> Result<(Session, &'static str), ModelError> {
    let env = runtime::environment()?;
    let load_err = |e: ort::Error| ModelError::Load { file: file.to_path_buf(), message: e.to_string() };
    let mut builder = Session::builder(env)
        .map_err(load_err)?
        .with_intra_threads(1)
        .map_err(|e| load_err(e.into()))?
        .with_inter_threads(1)
        .map_err(|e| load_err(e.into()))?;
    let provider = match device {
        Device::Cpu => "cpu",
        Device::Cuda => register_cuda(&mut builder, strict)?,
    };
    Ok((builder.commit_from_file(file).map_err(load_err)?, provider))
}

#[cfg(feature = "cuda")]
fn register_cuda(
    builder: &mut ort::session::builder::SessionBuilder,
    strict: bool,
) -> Result<&'static str, ModelError> {
    use ort::ep::ExecutionProvider;
    match ort::ep::CUDA::default().register(builder) {
        Ok(()) => Ok("cuda"),
        Err(e) if strict => Err(ModelError::CudaUnavailable(e.to_string())),
        Err(e) => {
            tracing::warn!(error = %e, "CUDA execution provider unavailable; running on CPU");
            Ok("cpu")
        }
    }
}

#[cfg(not(feature = "cuda"))]
fn register_cuda(
    _: &mut ort::session::builder::SessionBuilder,
    strict: bool,
) -> Result<&'static str, ModelError> {
    let why = "this binary was built without the `cuda` feature";
    if strict {
        return Err(ModelError::CudaUnavailable(why.into()));
    }
    tracing::warn!("{why}; running on CPU");
    Ok("cpu")
}
