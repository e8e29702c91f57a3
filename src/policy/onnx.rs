//! The learned E2AN policy: an ONNX model from `models/` run through onnxruntime (`ort`).
//!
//! The ONNX Runtime shared library is loaded at run time (`load-dynamic`): from
//! `ORT_DYLIB_PATH`, else from the virtual environments `make test` and `make run` install
//! (`training/.venv` or `.ort-venv`, `.../site-packages/onnxruntime/capi/libonnxruntime.so.*`).
//!
//! A model is two graphs (docs/graph-features.md, "Model graphs"): `NAME.edges.onnx` turns edge
//! attributes into per-edge terms, `NAME.onnx` takes the node features and those terms to the
//! logits. The policy keeps the episode's features and edge terms between decisions and runs
//! the edge graph only on the rows of robots that moved. Each term tensor is `[1, C, R, T]`
//! (a name with `_rt_`) or `[1, C, T, R]` (`_tr_`).
//!
//! Tasks are fed in a packed order: the pending ones first, and the edge tensors cover only
//! those (`P` columns). Tasks that are no longer pending have no edges, so the model gives the
//! same logits (a sidecar test checks it) for work that shrinks as the episode goes on. When a
//! task stops being pending it swaps places with the last pending one.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use std::borrow::Cow;

use ort::session::{Session, SessionInputValue};
use ort::value::TensorRef;
use serde::Deserialize;

use super::{Policy, PolicyError};
use crate::graph::{EDGE_FEATURES, GraphFeatures, GraphState, SPEC_VERSION};
use crate::sim::SimState;

/// Where inference runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Device {
    #[default]
    Cpu,
    /// The CUDA execution provider (needs the `cuda` cargo feature and a CUDA build of ONNX
    /// Runtime); falls back to CPU with a warning unless strict.
    Cuda,
}

/// What a model card beside `NAME.onnx` (as `NAME.json`) must say.
#[derive(Debug, Clone, Deserialize)]
pub struct ModelCard {
    pub name: String,
    pub feature_spec_version: u32,
    /// Payload types the model was trained for (its robot and task feature widths).
    #[serde(default)]
    pub payload_types: Option<usize>,
    /// The edge graph beside the model, when its encoder uses edges.
    #[serde(default)]
    pub edge_graph: Option<String>,
    /// The edge graph's outputs, which the node graph takes as inputs.
    #[serde(default)]
    pub edge_terms: Vec<String>,
    #[serde(default)]
    pub validation_success_rate: Option<f64>,
}

/// Why a model could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error(
        "ONNX Runtime library not found ({tried}). Set ORT_DYLIB_PATH to libonnxruntime.so.1.31.1 \
         (`pip install onnxruntime==1.31.1` puts it in site-packages/onnxruntime/capi/), or run \
         `make test` once, which installs it in training/.venv"
    )]
    RuntimeMissing { tried: String },
    #[error("ONNX Runtime: {0}")]
    Runtime(String),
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

static ENVIRONMENT: OnceLock<Result<ort::environment::Environment, String>> = OnceLock::new();

/// Candidate paths of the ONNX Runtime library, in order.
fn runtime_candidates() -> Vec<PathBuf> {
    let mut out = Vec::new();
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH") {
        out.push(PathBuf::from(p));
        return out;
    }
    let mut roots = vec![PathBuf::from(env!("CARGO_MANIFEST_DIR"))];
    if let Ok(cwd) = std::env::current_dir() {
        roots.push(cwd);
    }
    for root in roots {
        for venv in ["training/.venv", ".ort-venv"] {
            let Ok(pythons) = std::fs::read_dir(root.join(venv).join("lib")) else { continue };
            for py in pythons.flatten() {
                let capi = py.path().join("site-packages/onnxruntime/capi");
                if let Ok(files) = std::fs::read_dir(&capi) {
                    let mut libs: Vec<PathBuf> = files
                        .flatten()
                        .map(|f| f.path())
                        .filter(|p| {
                            p.file_name()
                                .is_some_and(|n| n.to_string_lossy().starts_with("libonnxruntime.so"))
                        })
                        .collect();
                    libs.sort();
                    out.extend(libs);
                }
            }
        }
    }
    out
}

fn environment() -> Result<&'static ort::environment::Environment, ModelError> {
    let env = ENVIRONMENT.get_or_init(|| {
        let candidates = runtime_candidates();
        let Some(path) = candidates.iter().find(|p| p.is_file()) else {
            let tried = if candidates.is_empty() {
                "ORT_DYLIB_PATH is unset and neither training/.venv nor .ort-venv has onnxruntime".to_string()
            } else {
                candidates.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
            };
            return Err(format!("missing: {tried}"));
        };
        tracing::info!(library = %path.display(), "loading ONNX Runtime");
        ort::init_from(path).map_err(|e| e.to_string())?.with_name("mrta").build().map_err(|e| e.to_string())
    });
    match env {
        Ok(env) => Ok(env),
        Err(e) if e.starts_with("missing: ") => {
            Err(ModelError::RuntimeMissing { tried: e.trim_start_matches("missing: ").to_string() })
        }
        Err(e) => Err(ModelError::Runtime(e.clone())),
    }
}

/// Reads and checks the card beside `model` (`NAME.onnx` -> `NAME.json`).
pub fn read_card(model: &Path) -> Result<ModelCard, ModelError> {
    let file = model.with_extension("json");
    let text = std::fs::read_to_string(&file)
        .map_err(|e| ModelError::Card { file: file.clone(), message: format!("cannot read: {e}") })?;
    let card: ModelCard = serde_json::from_str(&text)
        .map_err(|e| ModelError::Card { file: file.clone(), message: e.to_string() })?;
    if card.feature_spec_version != SPEC_VERSION {
        return Err(ModelError::SpecVersion {
            file,
            found: card.feature_spec_version,
            expected: SPEC_VERSION,
        });
    }
    if card.edge_graph.is_some() == card.edge_terms.is_empty() {
        let message = format!(
            "edge_graph ({:?}) and edge_terms ({:?}) disagree: a model has both or neither",
            card.edge_graph, card.edge_terms
        );
        return Err(ModelError::Card { file, message });
    }
    if let Some(odd) = card.edge_terms.iter().find(|n| TermLayout::of(n).is_none()) {
        let message = format!("edge term {odd:?}: its name must contain _rt_ or _tr_ (its layout)");
        return Err(ModelError::Card { file, message });
    }
    Ok(card)
}

/// How a cached edge-term tensor is laid out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum TermLayout {
    /// [C, R, T]
    RobotMajor,
    /// [C, T, R]
    TaskMajor,
}

impl TermLayout {
    fn of(name: &str) -> Option<Self> {
        if name.contains("_rt_") {
            Some(Self::RobotMajor)
        } else if name.contains("_tr_") {
            Some(Self::TaskMajor)
        } else {
            None
        }
    }
}

/// One edge-term tensor of the current episode, tasks in packed order.
#[derive(Debug, Clone)]
struct Term {
    name: String,
    layout: TermLayout,
    channels: usize,
    /// [C, R, T] or [C, T, R]
    data: Vec<f32>,
    /// The node graph's input: the first `live` packed tasks only.
    packed: Vec<f32>,
}

/// The packed task order of the current episode and the node graph's other packed inputs.
#[derive(Debug, Default)]
struct Packing {
    /// Packed position -> task; the first `live` are the pending tasks.
    order: Vec<usize>,
    /// Task -> packed position.
    pos: Vec<usize>,
    live: usize,
    task_x: Vec<f32>,
    action_mask: Vec<bool>,
    edge_x: Vec<f32>,
    edge_mask: Vec<bool>,
}

/// The two ONNX Runtime sessions of one model; `run` needs them exclusively.
struct Graphs {
    nodes: Session,
    edges: Option<Session>,
}

/// A loaded model: its card and a pool of ONNX Runtime sessions that every policy using it
/// shares. A decision borrows one pair of sessions and gives it back, so a thousand live
/// sessions of a service need as many ONNX Runtime sessions as decisions run at once.
pub struct E2anModel {
    file: PathBuf,
    device: Device,
    card: ModelCard,
    provider: &'static str,
    /// The node graph's input names, in its order (FFE models take fewer).
    node_inputs: Vec<String>,
    pool: std::sync::Mutex<Pool>,
    returned: std::sync::Condvar,
}

/// Sessions not in use, and how many exist: at most one per core, since each runs on one
/// thread and more would only contend for the same cores.
struct Pool {
    idle: Vec<Graphs>,
    open: usize,
    max: usize,
}

impl std::fmt::Debug for E2anModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("E2anModel").field("model", &self.card.name).field("provider", &self.provider).finish()
    }
}

impl E2anModel {
    /// Loads `model` (with its card) for one inference thread per session on `device`.
    pub fn load(model: &Path, device: Device, strict: bool) -> Result<std::sync::Arc<Self>, ModelError> {
        let card = read_card(model)?;
        let (graphs, provider) = Self::open(model, &card, device, strict)?;
        let node_inputs: Vec<String> = graphs.nodes.inputs().iter().map(|i| i.name().to_string()).collect();
        let fail = |message: String| ModelError::Load { file: model.to_path_buf(), message };
        let known = ["robot_x", "task_x", "edge_x", "edge_mask", "action_mask", "robot"];
        if let Some(odd) =
            node_inputs.iter().find(|n| !known.contains(&n.as_str()) && !card.edge_terms.contains(n))
        {
            return Err(fail(format!(
                "unknown input {odd:?} (this build feeds {known:?} and the card's edge_terms)"
            )));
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
        Ok(std::sync::Arc::new(Self {
            file: model.to_path_buf(),
            device,
            card,
            provider,
            node_inputs,
            pool: std::sync::Mutex::new(Pool {
                idle: vec![graphs],
                open: 1,
                max: std::thread::available_parallelism().map_or(1, |n| n.get()),
            }),
            returned: std::sync::Condvar::new(),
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
    fn checkout(&self) -> Result<Graphs, PolicyError> {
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

    fn checkin(&self, g: Graphs) {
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

/// The E2AN policy: greedy over the model's logits, with one episode's cached features and
/// edge terms. Cheap to create: the model and its sessions are shared.
pub struct E2anPolicy {
    model: std::sync::Arc<E2anModel>,
    graph: GraphState,
    /// The edge terms of the current episode, in the card's order.
    terms: Vec<Term>,
    /// Scratch for the changed rows: their edge attributes.
    rows_x: Vec<f32>,
    packing: Packing,
}

impl std::fmt::Debug for E2anPolicy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("E2anPolicy").field("model", &self.model).finish()
    }
}

impl E2anPolicy {
    /// Loads `model` (with its card) for one inference thread on `device`.
    pub fn load(model: &Path, device: Device, strict: bool) -> Result<Self, ModelError> {
        Ok(Self::new(E2anModel::load(model, device, strict)?))
    }

    /// A policy over an already loaded model.
    pub fn new(model: std::sync::Arc<E2anModel>) -> Self {
        Self {
            model,
            graph: GraphState::default(),
            terms: Vec::new(),
            rows_x: Vec::new(),
            packing: Packing::default(),
        }
    }

    pub fn card(&self) -> &ModelCard {
        &self.model.card
    }

    /// The execution provider actually in use ("cpu" or "cuda").
    pub fn provider(&self) -> &'static str {
        self.model.provider
    }

    /// Masked logits for `state` with `robot` deciding (`-inf` where the action mask is
    /// false), with the features it used. Reuses the episode's cached features and edge terms.
    pub fn logits(
        &mut self,
        state: &SimState<'_>,
        robot: usize,
    ) -> Result<(Vec<f32>, &GraphFeatures), PolicyError> {
        let model = self.model.clone();
        let mut graphs = model.checkout()?;
        let logits = self.logits_with(&mut graphs, state, robot);
        model.checkin(graphs);
        Ok((logits?, self.graph.features()))
    }

    /// `logits` on borrowed sessions.
    fn logits_with(
        &mut self,
        graphs: &mut Graphs,
        state: &SimState<'_>,
        robot: usize,
    ) -> Result<Vec<f32>, PolicyError> {
        let p = state.instance().payload_types;
        let card = &self.model.card;
        if let Some(want) = card.payload_types.filter(|&w| w != p) {
            return Err(PolicyError::Inference(format!(
                "model {} was trained for {want} payload type(s), the instance has {p}",
                card.name
            )));
        }
        self.graph.update(state, robot);
        self.repack();
        self.refresh_terms(graphs.edges.as_mut())?;
        let (f, k) = (self.graph.features(), &mut self.packing);
        let (r, t, live) = (f.robots, f.tasks, k.live);
        if live == 0 {
            return Ok(vec![f32::NEG_INFINITY; t]);
        }
        // The packed node inputs.
        let (fr, ft) = (crate::graph::robot_feature_count(p), crate::graph::task_feature_count(p));
        k.task_x.clear();
        k.action_mask.clear();
        for &task in &k.order {
            k.task_x.extend_from_slice(&f.task_x[task * ft..(task + 1) * ft]);
            k.action_mask.push(f.action_mask[task]);
        }
        k.edge_x.clear();
        k.edge_mask.clear();
        for row in 0..r {
            for &task in &k.order[..live] {
                let i = row * t + task;
                k.edge_x.extend_from_slice(&f.edge_x[i * EDGE_FEATURES..(i + 1) * EDGE_FEATURES]);
                k.edge_mask.push(f.edge_mask[i]);
            }
        }
        for term in &mut self.terms {
            term.packed.clear();
            for ch in 0..term.channels {
                match term.layout {
                    TermLayout::RobotMajor => {
                        for row in 0..r {
                            let at = (ch * r + row) * t;
                            term.packed.extend_from_slice(&term.data[at..at + live]);
                        }
                    }
                    TermLayout::TaskMajor => {
                        let at = ch * t * r;
                        term.packed.extend_from_slice(&term.data[at..at + live * r]);
                    }
                }
            }
        }

        let err = |e: ort::Error| PolicyError::Inference(e.to_string());
        let robot = [f.robot as i64];
        let mut inputs: Vec<(Cow<'_, str>, SessionInputValue<'_>)> =
            Vec::with_capacity(self.model.node_inputs.len());
        for name in &self.model.node_inputs {
            let value: SessionInputValue<'_> = match name.as_str() {
                "robot_x" => TensorRef::from_array_view(([1, r, fr], &f.robot_x[..])).map_err(err)?.into(),
                "task_x" => TensorRef::from_array_view(([1, t, ft], &k.task_x[..])).map_err(err)?.into(),
                "edge_x" => TensorRef::from_array_view(([1, r, live, EDGE_FEATURES], &k.edge_x[..]))
                    .map_err(err)?
                    .into(),
                "edge_mask" => {
                    TensorRef::from_array_view(([1, r, live], &k.edge_mask[..])).map_err(err)?.into()
                }
                "action_mask" => {
                    TensorRef::from_array_view(([1, t], &k.action_mask[..])).map_err(err)?.into()
                }
                "robot" => TensorRef::from_array_view(([1], &robot[..])).map_err(err)?.into(),
                // `load` checked that every other input is an edge term
                term => {
                    let Some(c) = self.terms.iter().find(|c| c.name == term) else {
                        return Err(PolicyError::Inference(format!("edge term {term} was not computed")));
                    };
                    let shape = match c.layout {
                        TermLayout::RobotMajor => [1, c.channels, r, live],
                        TermLayout::TaskMajor => [1, c.channels, live, r],
                    };
                    TensorRef::from_array_view((shape, &c.packed[..])).map_err(err)?.into()
                }
            };
            inputs.push((Cow::Borrowed(name.as_str()), value));
        }
        let outputs = graphs.nodes.run(inputs).map_err(err)?;
        let (_, packed) = outputs[0].try_extract_tensor::<f32>().map_err(err)?;
        let mut logits = vec![f32::NEG_INFINITY; t];
        for (&task, &l) in k.order.iter().zip(packed) {
            logits[task] = l;
        }
        Ok(logits)
    }

    /// Forgets the cached episode: the next decision rebuilds every feature and edge term.
    pub fn reset(&mut self) {
        self.graph = GraphState::default();
    }

    /// Brings the packed order up to the last graph update: a fresh order (pending tasks
    /// first) after a rebuild, else each task that stopped being pending swaps places with the
    /// last pending one, in the cached edge terms too.
    fn repack(&mut self) {
        let (f, pending) = (self.graph.features(), self.graph.pending());
        let (n_r, n_t) = (f.robots, f.tasks);
        let k = &mut self.packing;
        if self.graph.rebuilt() || k.order.len() != n_t {
            k.order = (0..n_t).filter(|&t| pending[t]).chain((0..n_t).filter(|&t| !pending[t])).collect();
            k.live = pending.iter().filter(|&&p| p).count();
            k.pos = vec![0; n_t];
            for (i, &task) in k.order.iter().enumerate() {
                k.pos[task] = i;
            }
            return;
        }
        for &task in self.graph.removed_tasks() {
            let (i, last) = (k.pos[task], k.live.saturating_sub(1));
            if i >= k.live {
                continue;
            }
            k.order.swap(i, last);
            k.pos[k.order[i]] = i;
            k.pos[k.order[last]] = last;
            k.live -= 1;
            for term in &mut self.terms {
                for ch in 0..term.channels {
                    match term.layout {
                        TermLayout::RobotMajor => {
                            for row in 0..n_r {
                                term.data.swap((ch * n_r + row) * n_t + i, (ch * n_r + row) * n_t + last);
                            }
                        }
                        TermLayout::TaskMajor => {
                            for row in 0..n_r {
                                term.data.swap((ch * n_t + i) * n_r + row, (ch * n_t + last) * n_r + row);
                            }
                        }
                    }
                }
            }
        }
    }

    /// Runs the edge graph on the rows the last graph update changed and stores their terms
    /// (for the pending tasks, in packed order).
    fn refresh_terms(&mut self, edges: Option<&mut Session>) -> Result<(), PolicyError> {
        let Some(edges) = edges else { return Ok(()) };
        let (f, rows) = (self.graph.features(), self.graph.changed_rows());
        let (n_r, n_t) = (f.robots, f.tasks);
        if rows.is_empty() {
            return Ok(());
        }
        let row_len = n_t * EDGE_FEATURES;
        self.rows_x.clear();
        for &r in rows {
            self.rows_x.extend_from_slice(&f.edge_x[r * row_len..(r + 1) * row_len]);
        }
        let err = |e: ort::Error| PolicyError::Inference(format!("edge graph: {e}"));
        let input = TensorRef::from_array_view(([1, rows.len(), n_t, EDGE_FEATURES], &self.rows_x[..]))
            .map_err(err)?;
        let outputs = edges.run(ort::inputs![input]).map_err(err)?;
        if self.terms.len() != self.model.card.edge_terms.len() {
            self.terms = (self.model.card.edge_terms.iter())
                .filter_map(|name| {
                    let layout = TermLayout::of(name)?;
                    Some(Term {
                        name: name.clone(),
                        layout,
                        channels: 0,
                        data: Vec::new(),
                        packed: Vec::new(),
                    })
                })
                .collect();
        }
        let (n, k) = (rows.len(), &self.packing);
        for (i, term) in self.terms.iter_mut().enumerate() {
            let (shape, out) = outputs[i].try_extract_tensor::<f32>().map_err(err)?;
            let c = usize::try_from(shape.get(1).copied().unwrap_or(0)).unwrap_or(0);
            if out.len() != c * n * n_t || c == 0 {
                return Err(PolicyError::Inference(format!(
                    "edge graph output {} has shape {shape:?}, expected [1, C, ..] for {n} robot rows and {n_t} tasks",
                    term.name
                )));
            }
            if term.channels != c || term.data.len() != c * n_r * n_t {
                term.channels = c;
                term.data = vec![0.0; c * n_r * n_t];
            }
            for ch in 0..c {
                for (j, &r) in rows.iter().enumerate() {
                    for (at, &task) in k.order[..k.live].iter().enumerate() {
                        match term.layout {
                            // out [C, n, T] -> data [C, R, T]
                            TermLayout::RobotMajor => {
                                term.data[(ch * n_r + r) * n_t + at] = out[(ch * n + j) * n_t + task];
                            }
                            // out [C, T, n] -> data [C, T, R]
                            TermLayout::TaskMajor => {
                                term.data[(ch * n_t + at) * n_r + r] = out[(ch * n_t + task) * n + j];
                            }
                        }
                    }
                }
            }
        }
        Ok(())
    }
}

/// One inference session on `device` with one intra-op thread.
fn open_session(file: &Path, device: Device, strict: bool) -> Result<(Session, &'static str), ModelError> {
    let env = environment()?;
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

impl Policy for E2anPolicy {
    fn name(&self) -> &str {
        "e2an"
    }

    fn choose(&mut self, state: &SimState<'_>, robot: usize) -> Result<Option<usize>, PolicyError> {
        let (logits, features) = self.logits(state, robot)?;
        // Greedy: the highest logit among valid tasks, the lowest index among equals.
        let mut best: Option<(usize, f32)> = None;
        for (t, (&l, &valid)) in logits.iter().zip(&features.action_mask).enumerate() {
            if valid && best.is_none_or(|(_, b)| l > b) {
                best = Some((t, l));
            }
        }
        Ok(best.map(|(t, _)| t))
    }
}
