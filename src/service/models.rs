//! Policies the service offers by name: the heuristics, and every model in the models folder
//! with a valid card (`NAME.onnx` + `NAME.json`). The folder is read at each lookup, so a model
//! the trainer publishes (write, then rename) is offered without a restart; a session keeps the
//! model it was created with, loaded into memory.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::SystemTime;

use serde::Serialize;

use super::ServiceError;
use crate::policy::onnx::read_card;
use crate::policy::{Device, E2anPolicy, ModelError, Policy, PolicyName};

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
    /// Loaded models not in use, by (name, file modification time): `solve` borrows one
    /// instead of loading the model for every request.
    idle: Mutex<HashMap<(String, SystemTime), Vec<E2anPolicy>>>,
}

/// A policy checked out of the catalog; a model goes back to the pool when the lease drops.
pub struct Lease<'a> {
    catalog: &'a Catalog,
    inner: Leased,
}

enum Leased {
    Heuristic(Box<dyn Policy>),
    Model { key: (String, SystemTime), model: Box<E2anPolicy> },
}

impl Lease<'_> {
    pub fn policy(&mut self) -> &mut dyn Policy {
        match &mut self.inner {
            Leased::Heuristic(p) => p.as_mut(),
            Leased::Model { model, .. } => model.as_mut(),
        }
    }
}

impl Drop for Lease<'_> {
    fn drop(&mut self) {
        // EDF is a unit struct: a free placeholder for what the lease gives back
        if let Leased::Model { key, mut model } =
            std::mem::replace(&mut self.inner, Leased::Heuristic(Box::new(crate::policy::Edf)))
        {
            model.reset();
            self.catalog.idle.lock().unwrap_or_else(|e| e.into_inner()).entry(key).or_default().push(*model);
        }
    }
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
            idle: Mutex::default(),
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

    fn load(&self, name: &str) -> Result<E2anPolicy, ServiceError> {
        let file = self
            .model_file(name)
            .ok_or_else(|| ServiceError::NotFound { what: "policy", id: name.to_string() })?;
        E2anPolicy::load(&file, self.device, false).map_err(|e| model_error(name, e))
    }

    /// A policy by name (`None`: the default), fresh for a session of its own.
    pub fn build(&self, name: Option<&str>, seed: u64) -> Result<(String, Box<dyn Policy>), ServiceError> {
        let name = name.unwrap_or(&self.default).to_string();
        if let Some(h) = PolicyName::HEURISTICS.iter().find(|h| h.as_str() == name) {
            let p = h.build(seed).map_err(|e| ServiceError::Internal(e.to_string()))?;
            return Ok((name, p));
        }
        let model = self.load(&name)?;
        Ok((name, Box::new(model)))
    }

    /// A policy by name for one run (`solve`): models come from the idle pool when one is there.
    pub fn lease(&self, name: Option<&str>, seed: u64) -> Result<(String, Lease<'_>), ServiceError> {
        let name = name.unwrap_or(&self.default).to_string();
        let stamp = self.model_file(&name).and_then(|f| f.metadata().ok()).and_then(|m| m.modified().ok());
        let Some(stamp) = stamp else {
            let (name, policy) = self.build(Some(&name), seed)?;
            return Ok((name, Lease { catalog: self, inner: Leased::Heuristic(policy) }));
        };
        let key = (name.clone(), stamp);
        let pooled = self.idle.lock().unwrap_or_else(|e| e.into_inner()).get_mut(&key).and_then(Vec::pop);
        let model = match pooled {
            Some(m) => m,
            None => self.load(&name)?,
        };
        Ok((name, Lease { catalog: self, inner: Leased::Model { key, model: Box::new(model) } }))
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
