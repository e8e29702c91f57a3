//! The commands, one file each; each takes its own `Args`. What they share lives here: how a
//! command fails, how it finds a policy, and its output helpers.

pub mod bench;
pub mod eval;
pub mod health;
pub mod keys;
pub mod loadtest;
pub mod maps;
pub mod scenario;
pub mod serve;
pub mod solve;

use std::io::Write;
use std::path::{Path, PathBuf};

use clap::{Args, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use mrta_core::policy::{Catalog, DEFAULT_MODEL, Device, Heuristic, OnnxPolicy, Policy, RolloutSpec};

/// A failed command: bad input exits with 2, anything else with 1.
pub enum Failure {
    BadInput(String),
    Internal(String),
}

impl std::fmt::Display for Failure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Failure::BadInput(m) | Failure::Internal(m) => f.write_str(m),
        }
    }
}

pub fn bad(e: impl std::fmt::Display) -> Failure {
    Failure::BadInput(e.to_string())
}

pub fn internal(e: impl std::fmt::Display) -> Failure {
    Failure::Internal(e.to_string())
}

pub type Result<T = ()> = std::result::Result<T, Failure>;

/// A policy that broke an episode is this program's fault, not the input's.
impl From<mrta_core::policy::EpisodeError> for Failure {
    fn from(e: mrta_core::policy::EpisodeError) -> Self {
        internal(e)
    }
}

/// Where inference runs, as the command line says it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum DeviceArg {
    Cpu,
    /// The CUDA execution provider (a build with `--features cuda`); falls back to the CPU
    /// with a warning unless `--strict`.
    Cuda,
}

impl From<DeviceArg> for Device {
    fn from(d: DeviceArg) -> Self {
        match d {
            DeviceArg::Cpu => Device::Cpu,
            DeviceArg::Cuda => Device::Cuda,
        }
    }
}

/// The help of every `--policy`.
pub const POLICY_HELP: &str = "Policy: random, edf, nearest, bigmrta, a model in --models-dir by name \
(e2an-basic, ffe-payload, ... as GET /v1/policies lists them), e2an for the model file at --model, \
rollout (a lookahead over a base policy; options after a colon, e.g. rollout:guide=e2an-basic,base=edf,k=4,budget_ms=20), \
or plan (a whole schedule searched at the first decision and followed, repaired at each; e.g. \
plan:budget_ms=200,improve_ms=10)";

/// The size and seed of the generated `basic` instance(s) a command runs on.
#[derive(Args, Clone, Copy)]
pub struct InstanceSize {
    #[arg(long, default_value_t = 7)]
    pub robots: usize,
    #[arg(long, default_value_t = 100)]
    pub tasks: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// How a command finds and runs the model a `--policy` names.
#[derive(Args)]
pub struct ModelArgs {
    /// ONNX model for `--policy e2an`, for a file outside --models-dir (its card, NAME.json,
    /// must sit beside it).
    #[arg(long, default_value = DEFAULT_MODEL)]
    pub model: PathBuf,
    /// Folder of the models offered by name.
    #[arg(long, default_value = "models")]
    pub models_dir: PathBuf,
    /// Where models run inference.
    #[arg(long, value_enum, default_value_t = DeviceArg::Cpu)]
    pub device: DeviceArg,
    /// With `--device cuda`: fail instead of falling back to the CPU.
    #[arg(long)]
    pub strict: bool,
}

impl ModelArgs {
    /// The model file `policy` names, or `None` for a heuristic.
    pub fn model_file(&self, policy: &str) -> Option<PathBuf> {
        match policy {
            _ if Heuristic::named(policy).is_some() || RolloutSpec::parse(policy).is_some() => None,
            "e2an" => Some(self.model.clone()),
            name => Some(self.models_dir.join(format!("{name}.onnx"))),
        }
    }

    /// A fresh `policy` for instances with `payload_types` types (a rollout's guide is the
    /// bundled model that fits them unless it names one); `seed` drives the ones that sample.
    pub fn build(&self, policy: &str, seed: u64, payload_types: usize) -> Result<Box<dyn Policy>> {
        self.build_in(&self.catalog(), policy, seed, payload_types)
    }

    /// The catalog of `--models-dir`: [`ModelArgs::build_in`] it to load each model once
    /// for several policies.
    pub fn catalog(&self) -> Catalog {
        Catalog::open(&self.models_dir, self.device.into(), self.strict)
    }

    /// [`ModelArgs::build`] with the models of `catalog`.
    pub fn build_in(
        &self,
        catalog: &Catalog,
        policy: &str,
        seed: u64,
        payload_types: usize,
    ) -> Result<Box<dyn Policy>> {
        if policy == "e2an" {
            let device = self.device.into();
            return Ok(Box::new(OnnxPolicy::load(&self.model, device, self.strict).map_err(bad)?));
        }
        let name = match RolloutSpec::parse(policy) {
            Some(_) => catalog.choose(Some(policy), payload_types).map_err(bad)?,
            None => policy.to_string(),
        };
        Ok(catalog.build(Some(&name), seed).map_err(bad)?.1)
    }
}

pub fn print_json(value: &impl serde::Serialize) -> Result {
    let mut out = std::io::stdout().lock();
    serde_json::to_writer_pretty(&mut out, value).map_err(internal)?;
    writeln!(out).map_err(internal)
}

pub type FileWriter = std::io::BufWriter<std::fs::File>;

/// Creates a file behind a buffer; the error names the file.
pub fn create_file(path: &Path) -> Result<FileWriter> {
    let file =
        std::fs::File::create(path).map_err(|e| bad(format!("{}: cannot create: {e}", path.display())))?;
    Ok(std::io::BufWriter::new(file))
}

/// Writes a whole file through a buffer; errors name the file.
pub fn write_file(path: &Path, f: impl FnOnce(&mut FileWriter) -> std::io::Result<()>) -> Result {
    let mut w = create_file(path)?;
    f(&mut w).and_then(|()| w.flush()).map_err(|e| bad(format!("{}: cannot write: {e}", path.display())))
}

/// Creates a folder and its parents; the error names it.
pub fn create_dir(dir: &Path) -> Result {
    std::fs::create_dir_all(dir).map_err(|e| bad(format!("{}: cannot create: {e}", dir.display())))
}

pub fn progress(len: u64, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(len);
    let style = ProgressStyle::with_template(&format!("{{bar:40}} {{pos}}/{{len}} {what} ({{eta}} left)"));
    if let Ok(style) = style {
        bar.set_style(style);
    }
    bar
}
