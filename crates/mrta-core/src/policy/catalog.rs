//! Policies by name: the heuristics, and every model in a models folder with a valid card
//! (`NAME.onnx` + `NAME.json`). The service and the CLI offer the same names through it. The
//! folder is read at each lookup, so a model the trainer publishes (write, then rename) is
//! offered without a restart; a policy keeps the model it was made with, loaded into memory. A
//! model is loaded once per version of its file and shared by every policy made from it (its
//! ONNX Runtime sessions are pooled per decision).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::SystemTime;

use super::onnx::read_card;
use super::{
    Batching, Device, Heuristic, ModelError, OnnxModel, OnnxPolicy, PLAN, Plan, PlanSpec, Policy, ROLLOUT,
    Rollout, RolloutSpec,
};

/// A policy as the catalog lists it.
#[derive(Debug, Clone)]
pub struct PolicyInfo {
    pub name: String,
    /// "heuristic", "model", "rollout" or "plan".
    pub kind: &'static str,
    pub payload_types: Option<usize>,
    pub validation_success_rate: Option<f64>,
    /// The options a name may add after a colon, with their defaults and what each does (the
    /// rollout policy).
    pub options: Option<serde_json::Value>,
}

/// The heuristics and the models folder.
#[derive(Debug)]
pub struct Catalog {
    dir: PathBuf,
    device: Device,
    /// With `Device::Cuda`: fail instead of falling back to the CPU.
    strict: bool,
    /// How each model batches its decisions.
    batching: Batching,
    /// The policy used when a request names none.
    default: String,
    /// The execution provider the default model runs on ("none" without a model).
    provider: &'static str,
    /// Loaded models by name, with the modification time and the SHA-256 of the file they
    /// came from: a model replaced on disk is loaded again, and policies made earlier keep the
    /// old one.
    loaded: Mutex<HashMap<String, Loaded>>,
}

/// A loaded model: its file's modification time and SHA-256, and the model.
type Loaded = (SystemTime, String, Arc<OnnxModel>);

/// Why a name gave no policy.
#[derive(Debug, thiserror::Error)]
pub enum CatalogError {
    #[error("policy {name:?} not found: not a heuristic ({}) nor a model in {}{}", heuristics(), dir.display(), nearest.as_ref().map(|n| format!(" (did you mean {n:?}?)")).unwrap_or_default())]
    Unknown { name: String, dir: PathBuf, nearest: Option<String> },
    #[error("model {name}: {source}")]
    Model { name: String, source: ModelError },
    #[error("policy {name} was trained for {trained} payload type(s); the instance has {instance}")]
    Mismatch { name: String, trained: usize, instance: usize },
    #[error("policy {name:?}: {message}")]
    Options { name: String, message: String },
}

/// The bundled model for one payload type, a rollout's guide when nothing else is said.
const DEFAULT_GUIDE: &str = "e2an-basic";

/// The bundled model for instances with several payload types, the default for them.
pub const PAYLOAD_MODEL: &str = "e2an-payload";

/// `Some` when `name` names the rollout policy: its options, or the error naming what is wrong.
fn rollout_spec(name: &str) -> Option<Result<RolloutSpec, CatalogError>> {
    let options = |message| CatalogError::Options { name: name.to_string(), message };
    RolloutSpec::parse(name).map(|spec| spec.map_err(options))
}

/// `Some` when `name` names the plan policy: its options, or the error naming what is wrong.
fn plan_spec(name: &str) -> Option<Result<PlanSpec, CatalogError>> {
    let options = |message| CatalogError::Options { name: name.to_string(), message };
    PlanSpec::parse(name).map(|spec| spec.map_err(options))
}

fn heuristics() -> String {
    Heuristic::ALL.map(Heuristic::as_str).join(", ")
}

/// The edits (insertions, deletions, substitutions) from `a` to `b`.
fn edits(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut row: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut diagonal = row[0];
        row[0] = i + 1;
        for (j, &cb) in b.iter().enumerate() {
            let substituted = diagonal + usize::from(ca != cb);
            diagonal = row[j + 1];
            row[j + 1] = substituted.min(row[j] + 1).min(row[j + 1] + 1);
        }
    }
    row[b.len()]
}

impl Catalog {
    /// The catalog over `dir`, loading nothing yet; the default policy is edf.
    pub fn open(dir: &Path, device: Device, strict: bool) -> Self {
        Self {
            dir: dir.to_path_buf(),
            device,
            strict,
            batching: Batching::default(),
            default: "edf".into(),
            provider: "none",
            loaded: Mutex::default(),
        }
    }

    /// The catalog over `dir`, its models batching as `batching` says; the default policy is
    /// `default_model` when it loads, else edf.
    pub fn new(dir: &Path, device: Device, batching: Batching, default_model: &str) -> Self {
        let mut catalog = Self { batching, ..Self::open(dir, device, false) };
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

    /// The policy of a session whose request names none: a plan, searched at its creation and
    /// improved between events (it finishes at least as many tasks as the greedy model on
    /// every cell of the suite, and decides faster; the default model stays the default of a
    /// solve and a rollout's guide).
    pub fn session_default(&self) -> String {
        PlanSpec::default().name()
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
    fn load(&self, name: &str) -> Result<Arc<OnnxModel>, CatalogError> {
        let file = (self.model_file(name)).ok_or_else(|| CatalogError::Unknown {
            name: name.to_string(),
            dir: self.dir.clone(),
            nearest: self.nearest(name),
        })?;
        let stamp = file.metadata().and_then(|m| m.modified()).unwrap_or(SystemTime::UNIX_EPOCH);
        if let Some((when, _, model)) = self.loaded.lock().unwrap_or_else(|e| e.into_inner()).get(name)
            && *when == stamp
        {
            return Ok(model.clone());
        }
        let failed = |source| CatalogError::Model { name: name.to_string(), source };
        let model = OnnxModel::load(&file, self.device, self.strict, self.batching).map_err(failed)?;
        let bytes =
            std::fs::read(&file).map_err(|e| failed(ModelError::Load { file, message: e.to_string() }))?;
        let sha256 = hex::encode(<sha2::Sha256 as sha2::Digest>::digest(&bytes));
        self.loaded
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .insert(name.to_string(), (stamp, sha256, model.clone()));
        Ok(model)
    }

    /// The SHA-256 of the file model `name` was last loaded from (none for a heuristic, or a
    /// model not loaded yet): what a session records it started with.
    pub fn model_sha256(&self, name: &str) -> Option<String> {
        let loaded = self.loaded.lock().unwrap_or_else(|e| e.into_inner());
        loaded.get(name).map(|(_, sha256, _)| sha256.clone())
    }

    /// A policy by name (`None`: the default), fresh for a session of its own; `seed` drives
    /// the ones that sample.
    pub fn build(&self, name: Option<&str>, seed: u64) -> Result<(String, Box<dyn Policy>), CatalogError> {
        let name = name.unwrap_or(&self.default).to_string();
        if let Some(h) = Heuristic::named(&name) {
            return Ok((name, h.build(seed)));
        }
        if let Some(spec) = plan_spec(&name) {
            return Ok((name, Box::new(Plan::new(spec?, seed))));
        }
        if let Some(spec) = rollout_spec(&name) {
            let spec = spec?;
            let guide = spec.guide.clone().unwrap_or_else(|| self.guide_for(1));
            let (_, guide) = self.build(Some(&guide), seed)?;
            let (_, base) = self.build(Some(&spec.base), seed)?;
            let rollout = Rollout::new(name.clone(), guide, base, &spec);
            return Ok((name, Box::new(rollout)));
        }
        let model = self.load(&name)?;
        Ok((name, Box::new(OnnxPolicy::new(model))))
    }

    /// The payload types model `name` was trained for when they are not `payload_types`
    /// (`None`: it fits).
    fn trained(&self, name: &str, payload_types: usize) -> Result<Option<usize>, CatalogError> {
        Ok(self.load(name)?.card().payload_types.filter(|&t| t != payload_types))
    }

    /// The guide of a rollout that names none, for an instance with `payload_types` types:
    /// the first model of the default policy, the bundled one-type model and the bundled
    /// payload model that was trained for that many, else edf.
    fn guide_for(&self, payload_types: usize) -> String {
        let fits = |name: &str| {
            Heuristic::named(name).is_none() && matches!(self.trained(name, payload_types), Ok(None))
        };
        let models = [self.default.as_str(), DEFAULT_GUIDE, PAYLOAD_MODEL];
        models.into_iter().find(|&name| fits(name)).unwrap_or(Heuristic::Edf.as_str()).to_string()
    }

    /// The policy for an instance with `payload_types` types: `name` when it can serve them
    /// (a heuristic always can; a model when it was trained for that many), refused when it
    /// cannot; without a name, the default model when it fits, else [`PAYLOAD_MODEL`] when it
    /// fits, else edf.
    pub fn choose(&self, name: Option<&str>, payload_types: usize) -> Result<String, CatalogError> {
        self.choose_or(name, &self.default, payload_types)
    }

    /// As [`Catalog::choose`], with `default` in place of the default model: a plan or a
    /// rollout as it is named, a model when it fits, else the fallbacks.
    pub fn choose_or(
        &self,
        name: Option<&str>,
        default: &str,
        payload_types: usize,
    ) -> Result<String, CatalogError> {
        if name.is_none() && (plan_spec(default).is_some() || rollout_spec(default).is_some()) {
            return self.choose(Some(default), payload_types);
        }
        let trained = |name: &str| self.trained(name, payload_types);
        if let Some(spec) = name.and_then(plan_spec) {
            return Ok(spec?.name());
        }
        if let Some(spec) = name.and_then(rollout_spec) {
            // the guide resolved as a policy of its own, and every option spelled out
            let mut spec = spec?;
            spec.guide = Some(match spec.guide.as_deref() {
                Some(guide) => self.choose(Some(guide), payload_types)?,
                None => self.guide_for(payload_types),
            });
            spec.base = self.choose(Some(&spec.base), payload_types)?;
            return Ok(spec.name());
        }
        if let Some(name) = name {
            if Heuristic::named(name).is_none()
                && let Some(trained) = trained(name)?
            {
                return Err(CatalogError::Mismatch { name: name.into(), trained, instance: payload_types });
            }
            return Ok(name.to_string());
        }
        for candidate in [default, PAYLOAD_MODEL] {
            if Heuristic::named(candidate).is_some() || matches!(trained(candidate), Ok(None)) {
                return Ok(candidate.to_string());
            }
        }
        Ok(Heuristic::Edf.as_str().to_string())
    }

    /// Every policy on offer now.
    /// The offered policy name nearest to `name`, when it is near enough to be a typo of it.
    fn nearest(&self, name: &str) -> Option<String> {
        let names =
            self.list().into_iter().map(|p| p.name).chain([super::ROLLOUT.to_string(), PLAN.to_string()]);
        let (d, best) = names.map(|n| (edits(name, &n), n)).min()?;
        (d > 0 && d <= (name.chars().count() / 3).max(2)).then_some(best)
    }

    pub fn list(&self) -> Vec<PolicyInfo> {
        let mut out: Vec<PolicyInfo> = Heuristic::ALL
            .iter()
            .map(|h| PolicyInfo {
                name: h.as_str().into(),
                kind: "heuristic",
                payload_types: None,
                validation_success_rate: None,
                options: None,
            })
            .collect();
        let defaults = RolloutSpec::default();
        out.push(PolicyInfo {
            name: ROLLOUT.into(),
            kind: "rollout",
            payload_types: None,
            validation_success_rate: None,
            options: Some(serde_json::json!({
                "guide": {"default": null, "help": "a heuristic or model ranking the candidates (default: the bundled model that fits the instance)"},
                "base": {"default": defaults.base, "help": "edf, nearest, bigmrta or a model: plays each simulated episode to its end (a model costs a decision per simulated step)"},
                "k": {"default": defaults.k, "help": "candidates per decision, the base policy's choice included"},
                "budget_ms": {"default": null, "help": "milliseconds one decision may take before it tries no further candidate; the base policy's choice is always tried (default: no limit but k)"},
            })),
        });
        let plan = PlanSpec::default();
        out.push(PolicyInfo {
            name: PLAN.into(),
            kind: "plan",
            payload_types: None,
            validation_success_rate: None,
            options: Some(serde_json::json!({
                "budget_ms": {"default": plan.budget_ms, "help": "milliseconds the first search may take (a session's creation, or its first decision after a restore): episodes of edf, nearest, bigmrta and a rollout from the state, then local search on the best"},
                "improve_ms": {"default": plan.improve_ms, "help": "milliseconds of local search on the plan before each later decision (0: none)"},
            })),
        });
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
                    options: None,
                });
            }
        }
        out
    }
}
