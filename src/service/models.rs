//! Policies the service offers by name: the heuristics, and every model in the models folder
//! with a valid card (`NAME.onnx` + `NAME.json`). The folder is read at each lookup, so a model
//! the trainer publishes (write, then rename) is offered without a restart; a session keeps the
//! model it was created with, loaded into memory. A model is loaded once per version of its file
//! and shared by every policy made from it (its ONNX Runtime sessions are pooled per decision).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::SystemTime;

use serde::Serialize;

use super::ServiceError;
use crate::policy::onnx::read_card;
use crate::policy::{Device, E2anModel, E2anPolicy, ModelError, Policy, PolicyName};

/// A policy as the API lists it.
#[derive(Debug, Clone, Serialize)]
pub struct PolicyInfo {
    pub name: String,
    /// "heuristic" or "model".
    pub kind: &'static str,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub payload_types: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub validation_success_rate: Option<f64>,
}

/// The heuristics and the models folder.
#[derive(Debug)]
pub struct Catalog {
    dir: PathBuf,
    device: Device,
    /// The policy used when a request names none.
    default: String,
    /// The execution provider the default model runs on ("none" without a model).
    provider: &'static str,
    /// Loaded models by name, with the modification time of the file they came from: a
    /// model replaced on disk is loaded again, and policies made earlier keep the old one.
    loaded: Mutex<HashMap<String, (SystemTime, Arc<E2anModel>)>>,
}

fn model_error(name: &str, e: ModelError) -> ServiceError {
    match e {
        ModelError::RuntimeMissing { .. } | ModelError::Runtime(_) | ModelError::CudaUnavailable(_) => {
            ServiceError::Internal(format!("model {name}: {e}"))
        }
        ModelError::Card { .. } | ModelError::SpecVersion { .. } | ModelError::Load { .. } => {
            ServiceError::invalid("policy", format!("model {name} cannot be used: {e}"))
        }
    }
}

impl Catalog {
    /// The catalog over `dir`; the default policy is `default_model` when it loads, else edf.
    pub fn new(dir: &Path, device: Device, default_model: &str) -> Self {
        let mut catalog = Self {
            dir: dir.to_path_buf(),
            device,
            default: "edf".into(),
            provider: "none",
            loaded: Mutex::default(),
        };
        match catalog.load(default_model) {
            Ok(m) => {
                catalog.default = default_model.to_string();
                catalog.provider = m.provider();
            }
            Err(e) => {
                tracing::warn!(model = default_model, error = %e, "default model unavailable; the default policy is edf")
            }
        }
        catalog
    }

    pub fn default_policy(&self) -> &str {
        &self.default
    }

    /// Whether the default policy is a model (it loaded at start).
    pub fn model_loaded(&self) -> bool {
        self.provider != "none"
    }

    pub fn provider(&self) -> &'static str {
        self.provider
    }

    fn model_file(&self, name: &str) -> Option<PathBuf> {
        let ok = !name.is_empty()
            && name.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'));
        let file = self.dir.join(format!("{name}.onnx"));
        (ok && !name.ends_with(".edges") && file.is_file()).then_some(file)
    }

    /// The model `name`, loaded once per version of its file.
    fn load(&self, name: &str) -> Result<Arc<E2anModel>, ServiceError> {
        let file = self
            .model_file(name)
            .ok_or_else(|| ServiceError::NotFound { what: "policy", id: name.to_string() })?;
        let stamp = file.metadata().and_then(|m| m.modified()).unwrap_or(SystemTime::UNIX_EPOCH);
        if let Some((when, model)) = self.loaded.lock().unwrap_or_else(|e| e.into_inner()).get(name)
            && *when == stamp
        {
            return Ok(model.clone());
        }
        let model = E2anModel::load(&file, self.device, false).map_err(|e| model_error(name, e))?;
        self.loaded
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .insert(name.to_string(), (stamp, model.clone()));
        Ok(model)
    }

    /// A policy by name (`None`: the default), fresh for a session of its own.
    pub fn build(&self, name: Option<&str>, seed: u64) -> Result<(String, Box<dyn Policy>), ServiceError> {
        let name = name.unwrap_or(&self.default).to_string();
        if let Some(h) = PolicyName::HEURISTICS.iter().find(|h| h.as_str() == name) {
            let p = h.build(seed).map_err(|e| ServiceError::Internal(e.to_string()))?;
            return Ok((name, p));
        }
        let model = self.load(&name)?;
        Ok((name, Box::new(E2anPolicy::new(model))))
    }

    /// Every policy on offer now.
    pub fn list(&self) -> Vec<PolicyInfo> {
        let mut out: Vec<PolicyInfo> = PolicyName::HEURISTICS
            .iter()
            .map(|h| PolicyInfo {
                name: h.as_str().into(),
                kind: "heuristic",
                payload_types: None,
                validation_success_rate: None,
            })
            .collect();
        let mut files: Vec<PathBuf> =
            std::fs::read_dir(&self.dir).map(|d| d.flatten().map(|e| e.path()).collect()).unwrap_or_default();
        files.sort();
        for file in files {
            let Some(name) = file.file_name().and_then(|n| n.to_str()).and_then(|n| n.strip_suffix(".onnx"))
            else {
                continue;
            };
            if name.ends_with(".edges") {
                continue;
            }
            if let Ok(card) = read_card(&file) {
                out.push(PolicyInfo {
                    name: name.to_string(),
                    kind: "model",
                    payload_types: card.payload_types,
                    validation_success_rate: card.validation_success_rate,
                });
            }
        }
        out
    }
}
