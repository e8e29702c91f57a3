//! The deployment files cannot run here (no Docker engine, no cluster). `make test-deploy`
//! validates the manifests and the compose file against their schemas; these tests check that
//! they agree with the service and its image: every variable is one `mrta serve` reads, every
//! port one it listens on, every probe is answered, the server starts with the Deployment's
//! own environment, and the image's build stage copies every file the build reads.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use serde_yaml::Value;

use crate::helpers::{mrta, stderr};
use crate::process::Served;

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn deploy(file: &str) -> PathBuf {
    repo().join("deploy").join(file)
}

fn text(file: &str) -> String {
    std::fs::read_to_string(deploy(file)).unwrap_or_else(|e| panic!("{file}: {e}"))
}

fn yaml(file: &str) -> Value {
    serde_yaml::from_str(&text(file)).unwrap_or_else(|e| panic!("{file}: {e}"))
}

/// A Dockerfile's instructions, continuation lines joined, comments left out.
fn instructions(dockerfile: &str) -> Vec<String> {
    let joined =
        dockerfile.lines().filter(|l| !l.trim_start().starts_with('#')).collect::<Vec<_>>().join("\n");
    joined.replace("\\\n", " ").lines().map(str::trim).filter(|l| !l.is_empty()).map(str::to_string).collect()
}

/// The `ENV` variables a Dockerfile sets.
fn image_env(dockerfile: &str) -> BTreeMap<String, String> {
    let lines = instructions(dockerfile);
    let pairs = lines.iter().filter_map(|l| l.strip_prefix("ENV ")).flat_map(str::split_whitespace);
    pairs.filter_map(|p| p.split_once('=')).map(|(k, v)| (k.to_string(), v.to_string())).collect()
}

/// What the build stage (the first) of a Dockerfile copies from the repository.
fn build_stage_copies(dockerfile: &str) -> Vec<String> {
    let lines = instructions(dockerfile);
    let stage = lines.iter().skip(1).take_while(|l| !l.starts_with("FROM "));
    let copies = stage.filter_map(|l| l.strip_prefix("COPY ")).filter(|l| !l.contains("--from"));
    copies
        .flat_map(|l| {
            let parts: Vec<&str> = l.split_whitespace().collect();
            parts[..parts.len() - 1].iter().map(|s| s.to_string()).collect::<Vec<_>>()
        })
        .collect()
}

fn port(addr: &str) -> u64 {
    addr.rsplit(':').next().unwrap().parse().unwrap_or_else(|_| panic!("{addr}: no port"))
}

/// The container's environment: name to value (a Secret's as `secret:NAME/KEY`).
fn container_env(c: &Value) -> BTreeMap<String, String> {
    let env = c["env"].as_sequence().unwrap();
    env.iter()
        .map(|e| {
            let value = match e["value"].as_str() {
                Some(v) => v.to_string(),
                None => {
                    let r = &e["valueFrom"]["secretKeyRef"];
                    format!("secret:{}/{}", r["name"].as_str().unwrap(), r["key"].as_str().unwrap())
                }
            };
            (e["name"].as_str().unwrap().to_string(), value)
        })
        .collect()
}

fn serve_help() -> String {
    let out = mrta(&["serve", "--help"]);
    assert!(out.status.success(), "{}", stderr(&out));
    String::from_utf8(out.stdout).unwrap()
}

#[test]
fn the_kubernetes_deployment_runs_the_service_as_its_image_and_probes_expect() {
    let d = yaml("k8s/deployment.yaml");
    assert_eq!(d["kind"].as_str(), Some("Deployment"));
    assert_eq!(d["spec"]["replicas"].as_u64(), Some(2));
    let pod = &d["spec"]["template"]["spec"];
    let c = &pod["containers"][0];
    let env = container_env(c);
    let ports: BTreeMap<&str, u64> = (c["ports"].as_sequence().unwrap().iter())
        .map(|p| (p["name"].as_str().unwrap(), p["containerPort"].as_u64().unwrap()))
        .collect();
    // each port is the one the server is told to listen on
    assert_eq!(ports["http"], port(&env["MRTA_HTTP"]));
    assert_eq!(ports["grpc"], port(&env["MRTA_GRPC"]));
    assert_eq!(ports["metrics"], port(&env["MRTA_METRICS_HTTP"]));
    assert_eq!(c["startupProbe"]["grpc"]["port"].as_u64(), Some(ports["grpc"]), "the gRPC health probe");
    assert_eq!(c["readinessProbe"]["httpGet"]["path"].as_str(), Some("/readyz"));
    assert_eq!(c["livenessProbe"]["httpGet"]["path"].as_str(), Some("/healthz"));
    let annotations = &d["spec"]["template"]["metadata"]["annotations"];
    assert_eq!(
        annotations["prometheus.io/port"].as_str().map(|p| p.parse().unwrap()),
        Some(ports["metrics"])
    );
    // the grace period outlasts the preStop pause and the drain
    let pause: u64 = c["lifecycle"]["preStop"]["exec"]["command"][1].as_str().unwrap().parse().unwrap();
    let drain: u64 = env["MRTA_SHUTDOWN_GRACE_S"].parse().unwrap();
    assert!(pod["terminationGracePeriodSeconds"].as_u64().unwrap() > pause + drain);
    // no volume over the image's maps and models
    let image = image_env(&text("Dockerfile"));
    for mount in c["volumeMounts"].as_sequence().unwrap() {
        let at = mount["mountPath"].as_str().unwrap();
        for dir in ["MRTA_MAPS_DIR", "MRTA_MODELS_DIR"] {
            assert!(
                !image[dir].starts_with(at) && !at.starts_with(&image[dir]),
                "{at} covers {}",
                image[dir]
            );
        }
    }
    // the Service carries every port, and any replica serves any session
    let s = yaml("k8s/service.yaml");
    let targets: Vec<&str> =
        s["spec"]["ports"].as_sequence().unwrap().iter().map(|p| p["targetPort"].as_str().unwrap()).collect();
    assert_eq!(targets.len(), ports.len());
    assert!(ports.keys().all(|p| targets.contains(p)), "{targets:?}");
    assert!(s["spec"]["sessionAffinity"].is_null(), "no session affinity");
    // the store's URL and the keys come from Secrets
    let secret = yaml("k8s/store-secret.yaml");
    assert_eq!(env["MRTA_STORE"], format!("secret:{}/url", secret["metadata"]["name"].as_str().unwrap()));
    assert!(secret["stringData"]["url"].as_str().unwrap().starts_with("postgres://"));
    let keys_file = Path::new(&env["MRTA_KEYS"]);
    let keys = yaml("k8s/keys-secret.yaml");
    let volume = (pod["volumes"].as_sequence().unwrap().iter())
        .find(|v| v["secret"]["secretName"] == keys["metadata"]["name"])
        .expect("the keys Secret is a volume");
    let mount =
        (c["volumeMounts"].as_sequence().unwrap().iter()).find(|m| m["name"] == volume["name"]).unwrap();
    assert_eq!(keys_file.parent().unwrap().to_str(), mount["mountPath"].as_str());
    let file_name = keys_file.file_name().unwrap().to_str().unwrap();
    mrta_service::auth::Keys::parse(keys["stringData"][file_name].as_str().unwrap()).unwrap();
    assert_eq!(yaml("k8s/hpa.yaml")["spec"]["scaleTargetRef"]["name"], d["metadata"]["name"]);

    // the server, started with the Deployment's environment (its addresses on free local
    // ports, the store in memory, a keys file of its own, the maps and models of here)
    let dir = tempfile::tempdir().unwrap();
    let keys_toml = dir.path().join("keys.toml");
    let key = mrta(&["keys", "new", "--tenant", "ops", "--file", keys_toml.to_str().unwrap()]);
    assert!(key.status.success(), "{}", stderr(&key));
    let mut serve = Command::new(env!("CARGO_BIN_EXE_mrta"));
    serve.arg("serve").stdout(Stdio::null()).env_remove("RUST_LOG").env_remove("MRTA_CONFIG");
    for (name, value) in &env {
        let here = match name.as_str() {
            "MRTA_HTTP" | "MRTA_GRPC" | "MRTA_METRICS_HTTP" => "127.0.0.1:0".to_string(),
            "MRTA_STORE" => "memory".into(),
            "MRTA_KEYS" => keys_toml.display().to_string(),
            "RUST_LOG" => continue,
            _ => value.clone(),
        };
        serve.env(name, here);
    }
    serve.env("MRTA_MAPS_DIR", repo().join("maps")).env("MRTA_MODELS_DIR", dir.path());
    let served = Served::spawn(serve);
    let get =
        |url: String| ureq::get(&url).config().http_status_as_error(false).build().call().unwrap().status();
    for probe in ["readinessProbe", "livenessProbe"] {
        let path = c[probe]["httpGet"]["path"].as_str().unwrap();
        assert_eq!(get(format!("{}{path}", served.base)), 200, "{probe} {path}");
    }
    assert_eq!(get(format!("{}/v1/policies", served.base)), 401, "keys are on");
    let metrics = served.metrics.clone().expect("a metrics port");
    assert_eq!(get(format!("{metrics}/metrics")), 200, "a scraper needs no key");
    assert_eq!(get(format!("{metrics}/readyz")), 200);
    assert_eq!(get(format!("{metrics}/v1/policies")), 404, "the metrics port serves no API");
    served.kill();
}

#[test]
fn the_training_job_writes_to_a_claim_a_cluster_can_bind_from_an_image_the_repository_builds() {
    let job = yaml("k8s/training-job.yaml");
    assert_eq!(job["kind"].as_str(), Some("Job"));
    let spec = &job["spec"]["template"]["spec"];
    let pvc = yaml("k8s/train-pvc.yaml");
    assert_eq!(spec["volumes"][0]["persistentVolumeClaim"]["claimName"], pvc["metadata"]["name"]);
    // one writer, the cluster's default StorageClass: binds where ReadWriteMany stays Pending
    assert_eq!(pvc["spec"]["accessModes"][0].as_str(), Some("ReadWriteOnce"));
    assert!(pvc["spec"]["storageClassName"].is_null());
    let container = &spec["containers"][0];
    let image = container["image"].as_str().unwrap();
    assert!(
        text("Dockerfile.train").contains(&format!("-f deploy/Dockerfile.train -t {image} .")),
        "{image}"
    );
    let script = container["args"][0].as_str().unwrap();
    for step in ["make data train-cpu", "mrta_train.export", "mv "] {
        assert!(script.contains(step), "the job runs {step}");
    }
    let makefile = std::fs::read_to_string(repo().join("Makefile")).unwrap();
    for target in ["data:", "train-cpu:"] {
        assert!(makefile.contains(&format!("\n{target}")), "the Makefile has {target}");
    }
    assert!(makefile.contains("MRTA_BENCH_MAPS ?="), "make data reads MRTA_BENCH_MAPS");
    assert_eq!(container["env"][0]["name"].as_str(), Some("MRTA_BENCH_MAPS"));
}

#[test]
fn compose_serves_two_replicas_behind_one_port_with_the_keys_as_a_secret() {
    let compose = yaml("docker-compose.yml");
    let services = &compose["services"];
    let replicas = ["mrta-1", "mrta-2"];
    assert_eq!(services["mrta-1"], services["mrta-2"], "the replicas are alike");
    let r = &services["mrta-1"];
    assert_eq!(r["build"]["dockerfile"].as_str(), Some("deploy/Dockerfile"));
    let store = r["environment"]["MRTA_STORE"].as_str().unwrap();
    assert!(store.starts_with("postgres://") && store.contains("@postgres:"), "{store}");
    assert!(services["postgres"]["image"].as_str().unwrap().starts_with("postgres:"));
    assert_eq!(r["environment"]["MRTA_KEYS"].as_str(), Some("/run/secrets/keys"));
    assert_eq!(r["secrets"][0].as_str(), Some("keys"));
    assert!(compose["secrets"]["keys"]["file"].as_str().is_some());
    assert!(r["volumes"].is_null(), "the image's maps and models, no volume over them");
    let check: Vec<&str> =
        r["healthcheck"]["test"].as_sequence().unwrap().iter().map(|v| v.as_str().unwrap()).collect();
    assert_eq!(check, ["CMD", "/usr/local/bin/mrta", "health"]);
    let grace = r["stop_grace_period"].as_str().unwrap().trim_end_matches('s').parse::<u64>().unwrap();
    assert!(grace > mrta_service::ServiceConfig::default().shutdown_grace_s, "longer than the drain");
    // one address in front: both ports, every replica behind each
    let lb = &services["lb"];
    let published: Vec<&str> =
        lb["ports"].as_sequence().unwrap().iter().map(|p| p.as_str().unwrap()).collect();
    assert_eq!(published, ["8080:8080", "50051:50051"]);
    assert!(lb["volumes"][0].as_str().unwrap().starts_with("./haproxy.cfg:"));
    let haproxy = text("haproxy.cfg");
    let image = image_env(&text("Dockerfile"));
    for name in replicas {
        for addr in ["MRTA_HTTP", "MRTA_GRPC"] {
            let line = format!("server {name} {name}:{}", port(&image[addr]));
            assert!(haproxy.contains(&line), "haproxy.cfg lacks {line}");
        }
    }
    assert!(
        yaml("otel-collector.yaml")["service"]["pipelines"]["traces"]["receivers"].as_sequence().is_some()
    );
}

#[test]
fn every_variable_and_port_the_deployment_files_use_is_one_mrta_serve_reads() {
    let help = serve_help();
    let mut names: Vec<String> = Vec::new();
    names.extend(
        container_env(&yaml("k8s/deployment.yaml")["spec"]["template"]["spec"]["containers"][0]).into_keys(),
    );
    let compose = yaml("docker-compose.yml");
    let env = compose["services"]["mrta-1"]["environment"].as_mapping().unwrap();
    names.extend(env.keys().map(|k| k.as_str().unwrap().to_string()));
    for file in ["Dockerfile", "Dockerfile.cuda"] {
        let image = image_env(&text(file));
        names.extend(image.keys().cloned());
        // the ports it exposes are the ones it listens on, and its folders are what it copies
        let lines = instructions(&text(file));
        let exposed = lines.iter().find_map(|l| l.strip_prefix("EXPOSE ")).expect("EXPOSE");
        let exposed: Vec<u64> = exposed.split_whitespace().map(|p| p.parse().unwrap()).collect();
        assert_eq!(exposed, [port(&image["MRTA_HTTP"]), port(&image["MRTA_GRPC"])], "{file}");
        for (dir, copied) in [("MRTA_MAPS_DIR", "maps"), ("MRTA_MODELS_DIR", "models")] {
            let copy = format!("COPY {copied} {}", image[dir]);
            assert!(lines.contains(&copy), "{file} lacks {copy}");
        }
    }
    names.sort();
    names.dedup();
    for name in names.iter().filter(|n| n.starts_with("MRTA_")) {
        assert!(help.contains(&format!("[env: {name}=")), "`mrta serve --help` does not name {name}");
    }
    assert!(names.iter().any(|n| n == "MRTA_KEYS"), "{names:?}");
}

#[test]
fn mrta_health_is_the_images_healthcheck_and_says_ready_or_not_by_its_exit_code() {
    for file in ["Dockerfile", "Dockerfile.cuda"] {
        let text = text(file);
        let check = text.lines().find(|l| l.starts_with("HEALTHCHECK")).unwrap_or_else(|| panic!("{file}"));
        // exec form: no shell in between (dash has no /dev/tcp)
        assert!(check.contains(r#"CMD ["/usr/local/bin/mrta", "health"]"#), "{file}: {check}");
    }
    let s = crate::helpers::spawn(|_| {});
    let addr = s.base.trim_start_matches("http://").to_string();
    let ready = mrta(&["health", "--http", &addr]);
    assert!(ready.status.success(), "{}", stderr(&ready));
    // as the image runs it: the address from MRTA_HTTP, 0.0.0.0 meaning this machine
    let port = addr.rsplit(':').next().unwrap();
    let ready = Command::new(env!("CARGO_BIN_EXE_mrta"))
        .arg("health")
        .env("MRTA_HTTP", format!("0.0.0.0:{port}"))
        .output()
        .unwrap();
    assert!(ready.status.success(), "{}", stderr(&ready));
    s.shutdown();
    let down = mrta(&["health", "--http", &addr, "--timeout-ms", "500"]);
    assert_eq!(down.status.code(), Some(1), "{}", stderr(&down));
    assert!(stderr(&down).contains("not ready"), "{}", stderr(&down));
    // --wait-s asks again until it gives up
    let waited = mrta(&["health", "--http", &addr, "--timeout-ms", "200", "--wait-s", "1"]);
    assert_eq!(waited.status.code(), Some(1), "{}", stderr(&waited));
    let bad = mrta(&["health", "--http", "no-port-here"]);
    assert_eq!(bad.status.code(), Some(2), "{}", stderr(&bad));
}

#[test]
fn a_server_without_maps_is_not_healthy() {
    let empty = tempfile::tempdir().unwrap();
    let s = crate::helpers::spawn(|c| c.maps_dir = empty.path().to_path_buf());
    let addr = s.base.trim_start_matches("http://").to_string();
    let out = mrta(&["health", "--http", &addr]);
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert!(stderr(&out).contains("503"), "{}", stderr(&out));
}

/// The repository's files the build of `mrta` read, from what the compiler and the build
/// scripts told cargo: each workspace crate's dep-info (its sources and what `include_str!`
/// took in) and each build script's `rerun-if-changed` paths.
fn files_the_build_read(root: &Path) -> Vec<PathBuf> {
    let target = Path::new(env!("CARGO_BIN_EXE_mrta")).parent().unwrap();
    let ours = |name: &str| name.split_once('-').is_some_and(|(c, _)| c.starts_with("mrta"));
    let listing =
        |dir: PathBuf| std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().path()).collect::<Vec<_>>();
    let mut read = Vec::new();
    for info in listing(target.join("deps")) {
        let name = info.file_name().unwrap().to_str().unwrap().to_string();
        if !(ours(&name) && name.ends_with(".d")) {
            continue;
        }
        let text = std::fs::read_to_string(&info).unwrap();
        let (_, inputs) = text.lines().next().unwrap().split_once(": ").expect("target: inputs");
        read.extend(inputs.split_whitespace().map(|p| root.join(p)));
    }
    for script in listing(target.join("build")) {
        let name = script.file_name().unwrap().to_str().unwrap().to_string();
        let Ok(output) = std::fs::read_to_string(script.join("output")) else { continue };
        let package = name.rsplit_once('-').unwrap().0;
        let dir =
            Some(root.join("crates").join(package)).filter(|d| d.exists()).unwrap_or(root.to_path_buf());
        let changed =
            output.lines().filter_map(|l| l.split_once("rerun-if-changed=")).map(|(_, p)| dir.join(p));
        if ours(&name) {
            read.extend(changed);
        }
    }
    let mut read: Vec<PathBuf> = read.into_iter().filter_map(|p| p.canonicalize().ok()).collect();
    read.sort();
    read.dedup();
    read
}

#[test]
fn the_images_build_stage_copies_every_file_the_build_reads() {
    let root = repo().canonicalize().unwrap();
    let copies = build_stage_copies(&text("Dockerfile"));
    assert_eq!(copies, build_stage_copies(&text("Dockerfile.cuda")), "both images build from the same files");
    let copied = |p: &Path| copies.iter().any(|c| p.starts_with(root.join(c)));
    let read: Vec<PathBuf> = (files_the_build_read(&root).into_iter())
        .filter(|p| p.starts_with(&root) && !p.starts_with(root.join("target")))
        .collect();
    for dir in ["crates", "src", "proto", "ui"] {
        assert!(read.iter().any(|p| p.starts_with(root.join(dir))), "the dep-info names files of {dir}/");
    }
    let missing: Vec<&PathBuf> = read.iter().filter(|p| !copied(p)).collect();
    assert!(missing.is_empty(), "the build reads files the image does not copy: {missing:?}");
    // cargo reads the workspace from the copied files alone (every manifest and target),
    // offline, with the lock file as it is
    let context = tempfile::tempdir().unwrap();
    for c in &copies {
        let to = context.path().join(c);
        std::fs::create_dir_all(to.parent().unwrap()).unwrap();
        let status = Command::new("cp").arg("-r").arg(root.join(c)).arg(&to).status().unwrap();
        assert!(status.success(), "cp {c}");
    }
    let lines = instructions(&text("Dockerfile"));
    let build = lines
        .iter()
        .find_map(|l| l.strip_prefix("RUN ").and_then(|l| l.split_once("cargo build ")).map(|(_, b)| b))
        .expect("the build stage runs cargo build");
    assert!(build.contains("--locked"), "{build}");
    let rustc = String::from_utf8(Command::new("rustc").arg("-vV").output().unwrap().stdout).unwrap();
    let host = rustc.lines().find_map(|l| l.strip_prefix("host: ")).unwrap();
    let metadata = Command::new(env!("CARGO"))
        .args(["fetch", "--locked", "--offline", "--target", host])
        .current_dir(context.path())
        .output()
        .unwrap();
    assert!(metadata.status.success(), "{}", String::from_utf8_lossy(&metadata.stderr));
}
