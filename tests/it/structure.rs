//! The layout docs/ARCHITECTURE.md promises, where Cargo cannot check it: between crates the
//! workspace's dependency graph enforces the data flow; inside mrta-core, data flows one way
//! through its modules; and files stay small enough to read.

use std::path::{Path, PathBuf};

/// mrta-core's data flow: a module may use those before it, never one after it.
const FLOW: [&str; 8] = ["cancel", "map", "problem", "sim", "graph", "policy", "fleet", "session"];

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn core_src() -> PathBuf {
    root().join("crates/mrta-core/src")
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap().flatten() {
        let path = entry.path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// The `crate::NAME` paths in the code of `file` (comments left out).
fn crate_paths(file: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(file).unwrap();
    let mut out = Vec::new();
    for line in text.lines().filter(|l| !l.trim_start().starts_with("//")) {
        for (at, _) in line.match_indices("crate::") {
            let rest = &line[at + 7..];
            // `crate::{a::X, b}` names several modules at once
            let names = match rest.strip_prefix('{') {
                Some(group) => group.split([',', '}']).map(str::trim).collect(),
                None => vec![rest],
            };
            for name in names {
                out.push(name.chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect());
            }
        }
    }
    out
}

#[test]
fn no_module_imports_from_a_later_one() {
    let mut broken = Vec::new();
    for (rank, module) in FLOW.iter().enumerate() {
        // a module is `NAME.rs`, its folder `NAME/`, or both
        let mut files = Vec::new();
        let dir = core_src().join(module);
        if dir.is_dir() {
            rust_files(&dir, &mut files);
        }
        let file = core_src().join(format!("{module}.rs"));
        if file.is_file() {
            files.push(file);
        }
        for file in files {
            for used in crate_paths(&file) {
                if FLOW.iter().position(|m| *m == used).is_some_and(|r| r > rank) {
                    broken.push(format!("{} uses crate::{used}", file.display()));
                }
            }
        }
    }
    assert!(broken.is_empty(), "data flows {}: {broken:#?}", FLOW.join(" -> "));
}

#[test]
fn source_files_stay_small() {
    let mut files = Vec::new();
    rust_files(&root().join("src"), &mut files);
    rust_files(&root().join("crates"), &mut files);
    let lines = |f: &Path| std::fs::read_to_string(f).unwrap().lines().count();
    let long: Vec<String> = (files.iter())
        .filter(|f| lines(f) > 450)
        .map(|f| format!("{}: {} lines", f.display(), lines(f)))
        .collect();
    assert!(long.is_empty(), "split these by concern: {long:?}");
    assert!(lines(&root().join("src/main.rs")) < 150, "main.rs only dispatches");
}

/// mrta-core is what a robot or another service embeds: nothing of a server may reach it, not
/// even through a dependency's dependency.
#[test]
fn the_core_crate_links_no_server() {
    let out = std::process::Command::new(env!("CARGO"))
        .args([
            "tree",
            "--offline",
            "-p",
            "mrta-core",
            "-e",
            "normal",
            "--prefix",
            "none",
            "--format",
            "{lib}",
        ])
        .current_dir(root())
        .output()
        .expect("cargo tree runs");
    assert!(out.status.success(), "cargo tree: {}", String::from_utf8_lossy(&out.stderr));
    let tree = String::from_utf8(out.stdout).unwrap();
    // `NAME`, or `NAME (*)` where the tree met it before
    let linked: Vec<&str> = tree.lines().filter_map(|l| l.split_whitespace().next()).collect();
    assert!(linked.contains(&"ort"), "the tree lists mrta-core's dependencies: {linked:?}");
    for server in ["tokio", "axum", "hyper", "tonic", "sqlx", "opentelemetry"] {
        let found: Vec<_> = linked.iter().filter(|l| l.starts_with(server)).collect();
        assert!(found.is_empty(), "mrta-core links {found:?}");
    }
}
