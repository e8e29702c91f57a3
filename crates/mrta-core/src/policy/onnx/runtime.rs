//! Finding and loading the ONNX Runtime shared library (`ort`'s `load-dynamic`), once per
//! process.
//!
//! Searched in order: `ORT_DYLIB_PATH` when set (and only it); else `libonnxruntime.so*` in
//! the working directory and beside the executable, and in the virtual environments
//! `make test` and `make run` install (`training/.venv` or `.ort-venv`,
//! `.../site-packages/onnxruntime/capi/`) under the working directory or any folder above the
//! executable (`target/release/mrta` finds the checkout it was built in).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// Why no runtime is available.
#[derive(Debug, Clone, thiserror::Error)]
pub enum RuntimeError {
    #[error(
        "ONNX Runtime library not found ({tried}). Set ORT_DYLIB_PATH to libonnxruntime.so.1.31.1 \
         (`pip install onnxruntime==1.31.1` puts it in site-packages/onnxruntime/capi/), or run \
         `make test` once, which installs it in training/.venv"
    )]
    Missing { tried: String },
    #[error("ONNX Runtime {library}: {message}")]
    Init { library: PathBuf, message: String },
}

static ENVIRONMENT: OnceLock<Result<ort::environment::Environment, RuntimeError>> = OnceLock::new();

const VENVS: [&str; 2] = ["training/.venv", ".ort-venv"];

/// `libonnxruntime.so*` files in `dir`, sorted.
fn libraries_in(dir: &Path) -> Vec<PathBuf> {
    let Ok(files) = std::fs::read_dir(dir) else { return Vec::new() };
    let mut libs: Vec<PathBuf> = (files.flatten().map(|f| f.path()))
        .filter(|p| p.file_name().is_some_and(|n| n.to_string_lossy().starts_with("libonnxruntime.so")))
        .collect();
    libs.sort();
    libs
}

/// The onnxruntime wheel's libraries in the virtual environments under `root`.
fn venv_libraries(root: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for venv in VENVS {
        let Ok(pythons) = std::fs::read_dir(root.join(venv).join("lib")) else { continue };
        for py in pythons.flatten() {
            out.extend(libraries_in(&py.path().join("site-packages/onnxruntime/capi")));
        }
    }
    out
}

/// Candidate paths of the library, in the order they are tried.
pub fn candidates() -> Vec<PathBuf> {
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH") {
        return vec![PathBuf::from(p)];
    }
    let cwd = std::env::current_dir().ok();
    let exe_dir = std::env::current_exe().ok().and_then(|e| e.parent().map(Path::to_path_buf));
    let mut out = Vec::new();
    for dir in cwd.iter().chain(&exe_dir) {
        out.extend(libraries_in(dir));
    }
    if let Some(cwd) = &cwd {
        out.extend(venv_libraries(cwd));
    }
    for dir in exe_dir.iter().flat_map(|d| d.ancestors()) {
        if cwd.as_deref() != Some(dir) {
            out.extend(venv_libraries(dir));
        }
    }
    out
}

/// The process's ONNX Runtime environment, loading the library at the first call.
pub fn environment() -> Result<&'static ort::environment::Environment, RuntimeError> {
    let env = ENVIRONMENT.get_or_init(|| {
        let candidates = candidates();
        let Some(library) = candidates.iter().find(|p| p.is_file()) else {
            let tried = if candidates.is_empty() {
                "ORT_DYLIB_PATH is unset and no onnxruntime was found in the working directory, \
                 beside the executable, or in a training/.venv or .ort-venv above either"
                    .to_string()
            } else {
                candidates.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
            };
            return Err(RuntimeError::Missing { tried });
        };
        tracing::info!(library = %library.display(), "loading ONNX Runtime");
        let init = |e: &dyn std::fmt::Display| RuntimeError::Init {
            library: library.clone(),
            message: e.to_string(),
        };
        let builder = ort::init_from(library).map_err(|e| init(&e))?;
        builder.with_name("mrta").build().map_err(|e| init(&e))
    });
    env.as_ref().map_err(Clone::clone)
}
