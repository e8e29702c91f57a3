//! The README runs as written. Its Quickstart and Service API shell blocks are executed by bash
//! from a folder laid out as the repository's root after `make run` (the bundled maps and
//! models, `target/release/mrta`), against a server started with `make run`'s own command
//! line. Only the ports differ (the OS picks free ones), and `curl` reports each status code.

use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use crate::process::Served;

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn read(file: &str) -> String {
    std::fs::read_to_string(repo().join(file)).unwrap_or_else(|e| panic!("{file}: {e}"))
}

/// The ```sh blocks of the README's section `title`.
fn shell_blocks(readme: &str, title: &str) -> Vec<String> {
    let start =
        readme.find(&format!("\n## {title}\n")).unwrap_or_else(|| panic!("README: no section {title}"));
    let section = &readme[start + 1..];
    let end = section[3..].find("\n## ").map_or(section.len(), |e| e + 3);
    let blocks = section[..end].split("```sh\n").skip(1);
    blocks.map(|b| b.split("\n```").next().unwrap().to_string()).collect()
}

/// The commands of a shell block, without comments and blank lines.
fn commands(block: &str) -> Vec<String> {
    let uncommented = block.lines().map(|l| l.split(" #").next().unwrap().trim());
    uncommented.filter(|l| !l.is_empty() && !l.starts_with('#')).map(str::to_string).collect()
}

/// The line of a Makefile target's recipe that starts with `prefix`.
fn recipe_line(makefile: &str, target: &str, prefix: &str) -> String {
    let recipe =
        makefile.split(&format!("\n{target}:")).nth(1).unwrap_or_else(|| panic!("no target {target}"));
    let mut lines = recipe.lines().skip(1).take_while(|l| l.starts_with('\t')).map(str::trim);
    lines.find(|l| l.starts_with(prefix)).unwrap_or_else(|| panic!("{target}: no line {prefix}")).to_string()
}

#[test]
fn the_quickstart_is_make_run_and_make_test_and_ci_runs_make_test() {
    let blocks = shell_blocks(&read("README.md"), "Quickstart");
    assert_eq!(blocks.len(), 1, "one block of set-up commands");
    assert_eq!(commands(&blocks[0]), ["make run", "make test"]);
    let makefile = read("Makefile");
    assert_eq!(recipe_line(&makefile, "run", "$(CARGO) build"), "$(CARGO) build --release");
    recipe_line(&makefile, "run", "./target/release/mrta serve");
    recipe_line(&makefile, "test", "$(MAKE)");
    assert!(read(".ci/run").lines().any(|l| l.trim().ends_with("make test")), ".ci/run runs make test");
}

/// A free port on this machine, for the README's second server: below the kernel's ephemeral
/// range (32768 and up here), so that no other test's connection takes it between this check
/// and the server's bind (a port the kernel handed out could be handed out again).
fn free_port() -> u16 {
    use std::sync::atomic::{AtomicU16, Ordering};
    static NEXT: AtomicU16 = AtomicU16::new(0);
    let start = 20_000 + (std::process::id() % 10_000) as u16;
    loop {
        let port = start + NEXT.fetch_add(1, Ordering::Relaxed) % 2_000;
        if std::net::TcpListener::bind(("0.0.0.0", port)).is_ok() {
            return port;
        }
    }
}

/// The repository's root as `make run` leaves it: maps, models and the release binary.
fn root_after_make_run(dir: &Path) {
    for d in ["maps", "models"] {
        std::os::unix::fs::symlink(repo().join(d), dir.join(d)).unwrap();
    }
    std::fs::create_dir_all(dir.join("target/release")).unwrap();
    std::os::unix::fs::symlink(env!("CARGO_BIN_EXE_mrta"), dir.join("target/release/mrta")).unwrap();
}

/// A `curl` first on the PATH that is the real one, saying each answer's status on stderr. A
/// stream read for a set time (`-m`) ends with curl's exit code 28, which is what it asks for.
fn curl_that_reports(bin: &Path) {
    let real = String::from_utf8(Command::new("sh").args(["-c", "command -v curl"]).output().unwrap().stdout)
        .unwrap();
    let script = format!(
        "#!/bin/bash\n\"{}\" -w '%{{stderr}}curl-status %{{http_code}} %{{method}} %{{url_effective}}\\n' \"$@\"\n\
         rc=$?\nif [ $rc = 28 ]; then for a in \"$@\"; do [ \"$a\" = -m ] && exit 0; done; fi\nexit $rc\n",
        real.trim()
    );
    std::fs::create_dir_all(bin).unwrap();
    std::fs::write(bin.join("curl"), script).unwrap();
    let mut p = std::fs::metadata(bin.join("curl")).unwrap().permissions();
    std::os::unix::fs::PermissionsExt::set_mode(&mut p, 0o755);
    std::fs::set_permissions(bin.join("curl"), p).unwrap();
}

#[test]
fn the_service_api_examples_run_as_written() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("mrta");
    std::fs::create_dir(&root).unwrap();
    root_after_make_run(&root);
    let bin = dir.path().join("bin");
    curl_that_reports(&bin);

    // the server as `make run` starts it, on ports the OS picks
    let line = recipe_line(&read("Makefile"), "run", "./target/release/mrta serve");
    let mut args: Vec<String> =
        line.split_whitespace().map(|a| a.replace("127.0.0.1:8080", "127.0.0.1:0")).collect();
    args.extend(["--grpc".into(), "127.0.0.1:0".into()]);
    let mut serve = Command::new(root.join(&args[0]));
    serve.args(&args[1..]).current_dir(&root).stdout(Stdio::null());
    for v in [
        "RUST_LOG",
        "MRTA_CONFIG",
        "MRTA_STORE",
        "MRTA_KEYS",
        "MRTA_KEYS_FILE",
        "OTEL_EXPORTER_OTLP_ENDPOINT",
    ] {
        serve.env_remove(v);
    }
    let served = Served::spawn(serve);
    let port = served.base.rsplit(':').next().unwrap().to_string();

    let blocks = shell_blocks(&read("README.md"), "Service API");
    assert!(blocks.len() >= 2, "the API examples and the keys example");
    let (second, second_grpc) = (free_port().to_string(), free_port().to_string());
    let script =
        blocks.join("\n").replace(":8080", &format!(":{port}")).replace(":8081", &format!(":{second}"));
    let script = script.replace(":50052", &format!(":{second_grpc}"));
    let calls: usize = script
        .lines()
        .filter(|l| !l.trim_start().starts_with('#'))
        .map(|l| l.matches("curl -").count())
        .sum();
    let path = format!("{}:{}", bin.display(), std::env::var("PATH").unwrap());
    let mut bash = Command::new("bash");
    bash.args(["-c", &format!("set -euo pipefail\n{script}")]).current_dir(&root).env("PATH", path);
    bash.env_remove("RUST_LOG").env_remove("MRTA_STORE").process_group(0);
    let child = bash.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
    let pgid = child.id();
    let out = child.wait_with_output().unwrap();
    // whatever the script left running (its second server, were it to fail before `kill`)
    let _ = Command::new("kill").args(["-TERM", "--", &format!("-{pgid}")]).status();
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    // the answers are long (whole schedules and grids): their ends say enough
    let tail = &stdout[stdout.floor_char_boundary(stdout.len().saturating_sub(4000))..];
    let log = served.kill();
    assert!(out.status.success(), "the README's commands failed:\n{stderr}\nstdout:\n{tail}\nserver:\n{log}");

    let answers: Vec<&str> = stderr.lines().filter(|l| l.starts_with("curl-status ")).collect();
    assert_eq!(answers.len(), calls, "every curl answered:\n{stderr}");
    for a in &answers {
        let code: u16 = a.split_whitespace().nth(1).unwrap().parse().unwrap();
        assert!((200..300).contains(&code), "{a}\n{stderr}\nstdout:\n{tail}");
    }
    for says in [
        r#""search""#,
        r#""assignments""#,
        "event: hello",
        r#""blocked_by_events":[[30,31],[30,32]]"#,
        "e2an-basic",
    ] {
        assert!(stdout.contains(says), "the answers say {says}:\n{tail}");
    }
}
