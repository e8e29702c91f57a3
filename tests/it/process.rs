//! `mrta serve` as a process of its own: what restarts, `kill -9` and replicas are tested
//! with. Its log is read as it comes, so the server never blocks on a full pipe.

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crate::helpers::maps_dir;

pub struct Served {
    child: Child,
    log: Arc<Mutex<String>>,
    reader: Option<std::thread::JoinHandle<()>>,
    /// The REST base URL, `http://HOST:PORT`.
    pub base: String,
    /// The gRPC URL.
    pub grpc: String,
    /// The metrics port's base URL, when it has one.
    pub metrics: Option<String>,
}

/// What a server is started with.
pub struct Serve<'a> {
    /// The models folder; none: an empty one, so the server starts at once.
    pub models: Option<&'a Path>,
    pub store: String,
    pub env: Vec<(&'a str, String)>,
}

impl Default for Serve<'_> {
    fn default() -> Self {
        Self { models: None, store: "memory".into(), env: Vec::new() }
    }
}

impl Serve<'_> {
    /// Starts the server on ports the OS picks (read from its "listening" log line) and
    /// returns once it answers.
    pub fn start(&self) -> Served {
        let empty = tempfile::tempdir().unwrap();
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_mrta"));
        cmd.args(["serve", "--http", "127.0.0.1:0", "--grpc", "127.0.0.1:0", "--store", &self.store])
            .arg("--maps-dir")
            .arg(maps_dir())
            .arg("--models-dir")
            .arg(self.models.unwrap_or(empty.path()))
            .env_remove("OTEL_EXPORTER_OTLP_ENDPOINT")
            .env_remove("MRTA_CONFIG")
            .env_remove("RUST_LOG")
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        for (k, v) in &self.env {
            cmd.env(k, v);
        }
        Served::spawn(cmd)
    }
}

impl Served {
    /// Starts `cmd`, an `mrta serve` on ports the OS picks, and returns once it answers.
    pub fn spawn(mut cmd: Command) -> Served {
        cmd.env("NO_COLOR", "1").stderr(Stdio::piped());
        let mut child = cmd.spawn().unwrap();
        let stderr = child.stderr.take().unwrap();
        let log = Arc::new(Mutex::new(String::new()));
        let (addr_tx, addr_rx) = std::sync::mpsc::channel();
        let reader = {
            let log = log.clone();
            std::thread::spawn(move || {
                // a field of a log line, text (`key=value`) or JSON (`"fields": {"key": ...}`)
                let after = |line: &str, key: &str| match serde_json::from_str::<serde_json::Value>(line) {
                    Ok(json) => json["fields"][key.trim_end_matches('=')].as_str().map(str::to_string),
                    Err(_) => {
                        line.split(key).nth(1).and_then(|s| s.split_whitespace().next()).map(str::to_string)
                    }
                };
                for line in std::io::BufRead::lines(std::io::BufReader::new(stderr)).map_while(Result::ok) {
                    if line.contains("listening")
                        && let (Some(http), Some(grpc)) = (after(&line, "http="), after(&line, "grpc="))
                    {
                        let _ = addr_tx.send((http, grpc, after(&line, "metrics=")));
                    }
                    log.lock().unwrap().push_str(&(line + "\n"));
                }
            })
        };
        let Ok((http, grpc, metrics)) = addr_rx.recv_timeout(Duration::from_secs(60)) else {
            let _ = child.kill();
            let _ = child.wait();
            panic!("the server did not say where it listens: {}", log.lock().unwrap());
        };
        let base = format!("http://{http}");
        let started = Instant::now();
        while ureq::get(&format!("{base}/healthz")).call().is_err() {
            assert!(started.elapsed() < Duration::from_secs(30), "the server did not come up");
            std::thread::sleep(Duration::from_millis(50));
        }
        let metrics = metrics.filter(|m| m != "off").map(|m| format!("http://{m}"));
        Served { child, log, reader: Some(reader), base, grpc: format!("http://{grpc}"), metrics }
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// SIGTERM, then the exit status and everything logged, within `limit`.
    pub fn stop(mut self, limit: Duration) -> (bool, String) {
        let pid = self.child.id().to_string();
        assert!(Command::new("kill").args(["-TERM", &pid]).status().unwrap().success());
        let started = Instant::now();
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                return (status.success(), self.finish());
            }
            if started.elapsed() > limit {
                let _ = self.child.kill();
                panic!("the server did not stop within {limit:?}");
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// `kill -9`: no chance to finish anything. Returns what it logged.
    pub fn kill(mut self) -> String {
        self.child.kill().unwrap();
        self.child.wait().unwrap();
        self.finish()
    }

    fn finish(&mut self) -> String {
        if let Some(reader) = self.reader.take() {
            reader.join().unwrap();
        }
        self.log.lock().unwrap().clone()
    }
}

impl Drop for Served {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
