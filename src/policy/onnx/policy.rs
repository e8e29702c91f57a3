//! The policy over a loaded model: greedy over its logits, with one episode's cached features
//! and edge terms. The edge graph runs only on the rows of robots that moved; the node graph
//! runs at every decision on the pending tasks (the packed order, `packing`).

use std::borrow::Cow;
use std::path::Path;
use std::sync::Arc;

use ort::session::{Session, SessionInputValue};
use ort::value::TensorRef;

use super::model::Graphs;
use super::packing::{Packing, Term, TermLayout};
use super::{Device, ModelCard, ModelError, OnnxModel};
use crate::graph::{EDGE_FEATURES, GraphFeatures, GraphState, robot_feature_count};
use crate::policy::{Policy, PolicyError};
use crate::sim::SimState;

/// Any ONNX model of the project as a policy. Cheap to create: the model and its sessions are
/// shared.
pub struct OnnxPolicy {
    model: Arc<OnnxModel>,
    graph: GraphState,
    /// The edge terms of the current episode, in the card's order.
    terms: Vec<Term>,
    /// Scratch for the changed rows: their edge attributes.
    rows_x: Vec<f32>,
    packing: Packing,
}

impl std::fmt::Debug for OnnxPolicy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OnnxPolicy").field("model", &self.model).finish()
    }
}

fn inference(e: ort::Error) -> PolicyError {
    PolicyError::Inference(e.to_string())
}

impl OnnxPolicy {
    /// Loads `model` (with its card) for one inference thread on `device`.
    pub fn load(model: &Path, device: Device, strict: bool) -> Result<Self, ModelError> {
        Ok(Self::new(OnnxModel::load(model, device, strict)?))
    }

    /// A policy over an already loaded model.
    pub fn new(model: Arc<OnnxModel>) -> Self {
        Self {
            model,
            graph: GraphState::default(),
            terms: Vec::new(),
            rows_x: Vec::new(),
            packing: Packing::default(),
        }
    }

    pub fn card(&self) -> &ModelCard {
        self.model.card()
    }

    /// The execution provider actually in use ("cpu" or "cuda").
    pub fn provider(&self) -> &'static str {
        self.model.provider()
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
        let card = self.model.card();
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
        k.pack_nodes(f, p);
        for term in &mut self.terms {
            term.pack(live, (r, t));
        }

        let (fr, ft) = (robot_feature_count(p), crate::graph::task_feature_count(p));
        let robot = [f.robot as i64];
        let mut inputs: Vec<(Cow<'_, str>, SessionInputValue<'_>)> =
            Vec::with_capacity(self.model.node_inputs.len());
        for name in &self.model.node_inputs {
            let value: SessionInputValue<'_> = match name.as_str() {
                "robot_x" => {
                    TensorRef::from_array_view(([1, r, fr], &f.robot_x[..])).map_err(inference)?.into()
                }
                "task_x" => {
                    TensorRef::from_array_view(([1, t, ft], &k.task_x[..])).map_err(inference)?.into()
                }
                "edge_x" => TensorRef::from_array_view(([1, r, live, EDGE_FEATURES], &k.edge_x[..]))
                    .map_err(inference)?
                    .into(),
                "edge_mask" => {
                    TensorRef::from_array_view(([1, r, live], &k.edge_mask[..])).map_err(inference)?.into()
                }
                "action_mask" => {
                    TensorRef::from_array_view(([1, t], &k.action_mask[..])).map_err(inference)?.into()
                }
                "robot" => TensorRef::from_array_view(([1], &robot[..])).map_err(inference)?.into(),
                // `load` checked that every other input is an edge term
                term => {
                    let Some(c) = self.terms.iter().find(|c| c.name == term) else {
                        return Err(PolicyError::Inference(format!("edge term {term} was not computed")));
                    };
                    let shape = match c.layout {
                        TermLayout::RobotMajor => [1, c.channels, r, live],
                        TermLayout::TaskMajor => [1, c.channels, live, r],
                    };
                    TensorRef::from_array_view((shape, &c.packed[..])).map_err(inference)?.into()
                }
            };
            inputs.push((Cow::Borrowed(name.as_str()), value));
        }
        let outputs = graphs.nodes.run(inputs).map_err(inference)?;
        let first = outputs.values().next().ok_or_else(|| malformed("the node graph gave no output"))?;
        let (_, packed) = first.try_extract_tensor::<f32>().map_err(inference)?;
        if packed.len() != t {
            return Err(malformed(&format!("the node graph gave {} logits for {t} tasks", packed.len())));
        }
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
    /// first) after a rebuild, else each task that stopped being pending leaves the live part.
    fn repack(&mut self) {
        let (f, pending) = (self.graph.features(), self.graph.pending());
        let shape = (f.robots, f.tasks);
        let k = &mut self.packing;
        if self.graph.rebuilt() || k.order.len() != shape.1 {
            k.reorder(pending);
            return;
        }
        for &task in self.graph.removed_tasks() {
            k.remove(task, &mut self.terms, shape);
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
        let card = self.model.card();
        if self.terms.len() != card.edge_terms.len() {
            self.terms = (card.edge_terms.iter())
                .filter_map(|name| Some(Term::new(name, TermLayout::of(name)?)))
                .collect();
        }
        if outputs.len() != self.terms.len() {
            return Err(malformed(&format!(
                "the edge graph gave {} outputs for {} edge terms",
                outputs.len(),
                self.terms.len()
            )));
        }
        let n = rows.len();
        for (term, (_, value)) in self.terms.iter_mut().zip(outputs.iter()) {
            let (shape, out) = value.try_extract_tensor::<f32>().map_err(err)?;
            let c = usize::try_from(shape.get(1).copied().unwrap_or(0)).unwrap_or(0);
            if out.len() != c * n * n_t || c == 0 {
                return Err(PolicyError::Inference(format!(
                    "edge graph output {} has shape {shape:?}, expected [1, C, ..] for {n} robot rows and {n_t} tasks",
                    term.name
                )));
            }
            term.store_rows(out, c, rows, (n_r, n_t), &self.packing);
        }
        Ok(())
    }
}

fn malformed(what: &str) -> PolicyError {
    PolicyError::Inference(format!("malformed model output: {what}"))
}

impl Policy for OnnxPolicy {
    /// The model's name, from its card.
    fn name(&self) -> &str {
        &self.model.card().name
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
