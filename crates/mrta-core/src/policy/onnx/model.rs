//! A loaded model: its card, pools of ONNX Runtime sessions for its two graphs, and the queue
//! that batches its decisions; every policy using it shares them.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Condvar, Mutex};

use ort::session::Session;

use super::batch::{BatchStats, Batcher, Batching};
use super::{Device, ModelCard, ModelError, read_card, runtime};
use crate::policy::PolicyError;

/// A decision builds its inputs, runs the edge graph on an edge session of its own, and queues
/// the node graph's inputs with the [`Batcher`], which runs them (alone, or with other
/// sessions' decisions) on a node session. So a thousand live sessions of a service need only
/// as many ONNX Runtime sessions as runs happen at once.
pub struct OnnxModel {
    card: ModelCard,
    provider: &'static str,
    /// The node graph's input names, in its order (FFE models take fewer).
    pub(super) node_inputs: Vec<String>,
    pub(super) nodes: Sessions,
    pub(super) edges: Option<Sessions>,
    pub(super) batcher: Batcher,
}

impl std::fmt::Debug for OnnxModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OnnxModel").field("model", &self.card.name).field("provider", &self.provider).finish()
    }
}

/// The node graph's inputs this build knows how to feed, besides the card's edge terms.
const NODE_INPUTS: [&str; 6] = ["robot_x", "task_x", "edge_x", "edge_mask", "action_mask", "robot"];

impl OnnxModel {
    /// Loads `model` (with its card) for one inference thread per session on `device`, its
    /// decisions batched as `batching` says.
    pub fn load(
        model: &Path,
        device: Device,
        strict: bool,
        batching: Batching,
    ) -> Result<Arc<Self>, ModelError> {
        let card = read_card(model)?;
        let cores = crate::cores::count();
        // Batches form only while every node session is busy: with one per core, the jobs
        // running them would hold every core and no decision could build its inputs to queue.
        // So with batching on, half the cores run batches and the rest build the next ones.
        let node_sessions = if batching.max > 1 { (cores / 2).max(1) } else { cores };
        let (nodes, provider) = Sessions::first(model, device, strict, node_sessions)?;
        let edges = match &card.edge_graph {
            Some(name) => Some(Sessions::first(&model.with_file_name(name), device, strict, cores)?.0),
            None => None,
        };
        let fail = |message: String| ModelError::Load { file: model.to_path_buf(), message };
        let (node_inputs, node_outputs) = nodes.names();
        if let Some(odd) =
            node_inputs.iter().find(|n| !NODE_INPUTS.contains(&n.as_str()) && !card.edge_terms.contains(n))
        {
            return Err(fail(format!(
                "unknown input {odd:?} (this build feeds {NODE_INPUTS:?} and the card's edge_terms)"
            )));
        }
        if node_outputs.is_empty() {
            return Err(fail("the node graph has no output (expected the logits)".into()));
        }
        if let Some(edges) = &edges {
            let outputs = edges.names().1;
            if outputs != card.edge_terms {
                return Err(fail(format!(
                    "the edge graph's outputs {outputs:?} are not the card's edge_terms"
                )));
            }
        }
        tracing::info!(model = %card.name, provider, edge_terms = card.edge_terms.len(), batch_max = batching.max, "model loaded");
        Ok(Arc::new(Self { card, provider, node_inputs, nodes, edges, batcher: Batcher::new(batching) }))
    }

    pub fn card(&self) -> &ModelCard {
        &self.card
    }

    /// The execution provider actually in use ("cpu" or "cuda").
    pub fn provider(&self) -> &'static str {
        self.provider
    }

    /// How its decisions were batched so far.
    pub fn batch_stats(&self) -> BatchStats {
        self.batcher.stats()
    }
}

/// The ONNX Runtime sessions of one graph file: the idle ones, and how many exist (at most one
/// per core, since each runs on one thread and more would only contend for the same cores).
pub(super) struct Sessions {
    file: PathBuf,
    device: Device,
    pool: Mutex<Pool>,
    returned: Condvar,
}

struct Pool {
    idle: Vec<Session>,
    open: usize,
    max: usize,
}

impl Pool {
    /// An idle session, or leave to open one more while under `max`.
    fn claim(&mut self) -> Option<Slot> {
        if let Some(s) = self.idle.pop() {
            return Some(Slot::Idle(s));
        }
        (self.open < self.max).then(|| {
            self.open += 1;
            Slot::New
        })
    }
}

/// A session to use: an idle one, or leave to open one more.
pub(super) enum Slot {
    Idle(Session),
    New,
}

impl Sessions {
    /// The pool of `file`, with its first session open (which checks that the file loads), of
    /// at most `max` sessions.
    fn first(
        file: &Path,
        device: Device,
        strict: bool,
        max: usize,
    ) -> Result<(Self, &'static str), ModelError> {
        let (session, provider) = open_session(file, device, strict)?;
        let pool = Pool { idle: vec![session], open: 1, max };
        Ok((
            Self { file: file.to_path_buf(), device, pool: Mutex::new(pool), returned: Condvar::new() },
            provider,
        ))
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Pool> {
        self.pool.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The graph's input and output names.
    fn names(&self) -> (Vec<String>, Vec<String>) {
        let pool = self.lock();
        let s = &pool.idle[0];
        (
            s.inputs().iter().map(|i| i.name().to_string()).collect(),
            s.outputs().iter().map(|o| o.name().to_string()).collect(),
        )
    }

    /// An idle session, or leave to open one while fewer than one per core exist; `None` when
    /// every session is in use.
    pub fn try_take(&self) -> Option<Slot> {
        self.lock().claim()
    }

    /// The session of `slot`, opening it if it is new.
    pub fn open(&self, slot: Slot) -> Result<Session, PolicyError> {
        match slot {
            Slot::Idle(s) => Ok(s),
            Slot::New => {
                // the first session loaded on this device; a fallback to the CPU is not strict here
                let opened = open_session(&self.file, self.device, false);
                if opened.is_err() {
                    self.lock().open -= 1;
                }
                opened.map(|(s, _)| s).map_err(|e| PolicyError::Inference(e.to_string()))
            }
        }
    }

    /// A session, waiting (the core lent) for one to be given back when all are in use.
    pub fn take(&self) -> Result<Session, PolicyError> {
        let mut pool = self.lock();
        loop {
            if let Some(slot) = pool.claim() {
                drop(pool);
                return self.open(slot);
            }
            pool = crate::cores::lend_while(|| self.returned.wait(pool).unwrap_or_else(|e| e.into_inner()));
        }
    }

    pub fn put(&self, s: Session) {
        self.lock().idle.push(s);
        self.returned.notify_one();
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
