//! The model card beside every model (`NAME.onnx` -> `NAME.json`): what the model is and what
//! this build must feed it.

use std::path::Path;

use serde::Deserialize;

use super::ModelError;
use super::packing::TermLayout;
use crate::graph::SPEC_VERSION;

/// What a model card must say.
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
