//! The policy over a loaded model: greedy over its logits, with one episode's cached features
//! and edge terms. The edge graph runs only on the rows of robots that moved; the node graph
//! runs at every decision on the pending tasks (the packed order, `packing`), batched with
//! other sessions' decisions when they meet (`batch`).

use std::path::Path;
use std::sync::Arc;

use ort::session::Session;
use ort::value::TensorRef;

use super::batch::Batching;
use super::denormals::FlushToZero;
use super::inputs::{NodeInputs, malformed};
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
    /// The node graph's inputs, refilled at each decision.
    inputs: NodeInputs,
}

impl std::fmt::Debug for OnnxPolicy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OnnxPolicy").field("model", &self.model).finish()
    }
}

impl OnnxPolicy {
    /// Loads `model` (with its card) for one inference thread on `device`, batching as by
    /// default (a lone decision runs at once).
    pub fn load(model: &Path, device: Device, strict: bool) -> Result<Self, ModelError> {
        Ok(Self::new(OnnxModel::load(model, device, strict, Batching::default())?))
    }

    /// A policy over an already loaded model.
    pub fn new(model: Arc<OnnxModel>) -> Self {
        Self {
            model,
            graph: GraphState::default(),
            terms: Vec::new(),
            rows_x: Vec::new(),
            packing: Packing::default(),
            inputs: NodeInputs::default(),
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
    /// false), with the features it used. Reuses the episode's cached features and edge terms;
    /// the node graph may run in a batch with other policies' decisions on the same model.
    pub fn logits(
        &mut self,
        state: &SimState<'_>,
        robot: usize,
    ) -> Result<(Vec<f32>, &GraphFeatures), PolicyError> {
        let model = self.model.clone();
        let preparing = model.batcher.preparing();
        let p = state.instance().payload_types;
        let card = model.card();
        if let Some(want) = card.payload_types.filter(|&w| w != p) {
            return Err(PolicyError::Inference(format!(
                "model {} was trained for {want} payload type(s), the instance has {p}",
                card.name
            )));
        }
        self.graph.update(state, robot);
        self.repack();
        if let Some(edges) = &model.edges {
            let mut session = edges.take()?;
            let refreshed = self.refresh_terms(&mut session);
            edges.put(session);
            refreshed?;
        }
        let t = self.graph.features().tasks;
        if self.packing.live == 0 {
            return Ok((vec![f32::NEG_INFINITY; t], self.graph.features()));
        }
        self.fill_inputs(p)?;
        let inputs = std::mem::take(&mut self.inputs);
        let (inputs, packed) = model.batcher.run(preparing, &model.nodes, &model.node_inputs, inputs);
        self.inputs = inputs;
        let mut logits = vec![f32::NEG_INFINITY; t];
        for (&task, &l) in self.packing.order.iter().zip(&packed?) {
            logits[task] = l;
        }
        Ok((logits, self.graph.features()))
    }

    /// The node graph's inputs for the last graph update, in its order.
    fn fill_inputs(&mut self, p: usize) -> Result<(), PolicyError> {
        let (f, k) = (self.graph.features(), &self.packing);
        let (r, t, live) = (f.robots, f.tasks, k.live);
        let (fr, ft) = (robot_feature_count(p), crate::graph::task_feature_count(p));
        let n = &mut self.inputs;
        (n.shape, n.live) = ((r, t), live);
        for (i, name) in self.model.node_inputs.iter().enumerate() {
            let input = n.input(i);
            match name.as_str() {
                "robot_x" => input.values(&[r, fr], None).extend_from_slice(&f.robot_x),
                "task_x" => k.task_x(f, p, input.values(&[t, ft], None)),
                "edge_x" => k.edge_x(f, input.values(&[r, live, EDGE_FEATURES], Some(1))),
                "edge_mask" => k.edge_mask(f, input.values(&[r, live], Some(1))),
                "action_mask" => k.action_mask(f, input.values(&[t], None)),
                "robot" => input.values(&[], None).push(f.robot as i64),
                // `load` checked that every other input is an edge term
                term => {
                    let Some(c) = self.terms.iter().find(|c| c.name == term) else {
                        return Err(PolicyError::Inference(format!("edge term {term} was not computed")));
                    };
                    let out = match c.layout {
                        TermLayout::RobotMajor => input.values(&[c.channels, r, live], Some(2)),
                        TermLayout::TaskMajor => input.values(&[c.channels, live, r], Some(1)),
                    };
                    c.pack(live, (r, t), out);
                }
            }
        }
        Ok(())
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
    fn refresh_terms(&mut self, edges: &mut Session) -> Result<(), PolicyError> {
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
        let outputs = {
            let _ftz = FlushToZero::on();
            edges.run(ort::inputs![input]).map_err(err)?
        };
        let card = self.model.card();
        if self.terms.len() != card.edge_terms.len() {
            self.terms = (card.edge_terms.iter())
                .filter_map(|name| Some(Term::new(name, TermLayout::of(name)?)))
                .collect();
        }
        if outputs.len() != self.terms.len() {
            return Err(malformed(format!(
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

    /// Valid tasks by logit, highest first (the lowest index among equals, as `choose`).
    fn rank(&mut self, state: &SimState<'_>, robot: usize, out: &mut Vec<usize>) -> Result<(), PolicyError> {
        let (logits, features) = self.logits(state, robot)?;
        out.clear();
        out.extend((0..logits.len()).filter(|&t| features.action_mask[t]));
        out.sort_by(|&a, &b| logits[b].total_cmp(&logits[a]).then(a.cmp(&b)));
        Ok(())
    }
}
