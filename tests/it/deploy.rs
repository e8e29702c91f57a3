//! The deployment files cannot run here; this keeps them parseable and consistent with the
//! service (its port, its probe routes, the models folder).

use std::path::PathBuf;

use serde_yaml::Value;

fn deploy(file: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("deploy").join(file)
}

fn yaml(file: &str) -> Value {
    let text = std::fs::read_to_string(deploy(file)).unwrap_or_else(|e| panic!("{file}: {e}"));
    serde_yaml::from_str(&text).unwrap_or_else(|e| panic!("{file}: {e}"))
}

#[test]
fn kubernetes_manifests_parse_and_agree_with_the_service() {
    let d = yaml("k8s/deployment.yaml");
    assert_eq!(d["kind"].as_str(), Some("Deployment"));
    let c = &d["spec"]["template"]["spec"]["containers"][0];
    assert_eq!(c["readinessProbe"]["httpGet"]["path"].as_str(), Some("/readyz"));
    assert_eq!(c["livenessProbe"]["httpGet"]["path"].as_str(), Some("/healthz"));
    assert_eq!(c["ports"][0]["containerPort"].as_u64(), Some(8080));
    // the probes and the port are the running server's
    let server = crate::helpers::spawn(|_| {});
    for probe in ["readinessProbe", "livenessProbe"] {
        let path = c[probe]["httpGet"]["path"].as_str().unwrap();
        assert_eq!(server.get(path).status, 200, "{probe} {path}");
    }
    let default_port = mrta_service::ServiceConfig::default().http.port();
    assert_eq!(c["ports"][0]["containerPort"].as_u64(), Some(u64::from(default_port)));
    let s = yaml("k8s/service.yaml");
    assert_eq!(s["spec"]["ports"][0]["targetPort"].as_str(), c["ports"][0]["name"].as_str());
    // any replica serves any session: no affinity, and the store's URL comes from a Secret
    assert!(s["spec"]["sessionAffinity"].is_null(), "no session affinity");
    let env = c["env"].as_sequence().unwrap();
    let store = env.iter().find(|e| e["name"].as_str() == Some("MRTA_STORE")).expect("MRTA_STORE is set");
    let secret = yaml("k8s/store-secret.yaml");
    assert_eq!(secret["kind"].as_str(), Some("Secret"));
    let key = &store["valueFrom"]["secretKeyRef"];
    assert_eq!(key["name"], secret["metadata"]["name"]);
    let url = secret["stringData"][key["key"].as_str().unwrap()].as_str().unwrap();
    assert!(url.starts_with("postgres://"), "{url}");
    // the keys file is the mounted Secret's, and what it ships parses
    let keys_file = env.iter().find(|e| e["name"].as_str() == Some("MRTA_KEYS_FILE")).expect("keys are on");
    let keys_file = std::path::Path::new(keys_file["value"].as_str().unwrap());
    let keys = yaml("k8s/keys-secret.yaml");
    let volumes = d["spec"]["template"]["spec"]["volumes"].as_sequence().unwrap();
    let volume = volumes.iter().find(|v| v["secret"]["secretName"] == keys["metadata"]["name"]).unwrap();
    let mount =
        c["volumeMounts"].as_sequence().unwrap().iter().find(|m| m["name"] == volume["name"]).unwrap();
    assert_eq!(keys_file.parent().unwrap().to_str(), mount["mountPath"].as_str());
    let file_name = keys_file.file_name().unwrap().to_str().unwrap();
    mrta_service::auth::Keys::parse(keys["stringData"][file_name].as_str().unwrap()).unwrap();
    let hpa = yaml("k8s/hpa.yaml");
    assert_eq!(hpa["spec"]["scaleTargetRef"]["name"], d["metadata"]["name"]);
    let pvc = yaml("k8s/models-pvc.yaml");
    let claim = &pvc["metadata"]["name"];
    assert_eq!(&d["spec"]["template"]["spec"]["volumes"][0]["persistentVolumeClaim"]["claimName"], claim);
    let job = yaml("k8s/training-job.yaml");
    assert_eq!(job["kind"].as_str(), Some("Job"));
    assert_eq!(&job["spec"]["template"]["spec"]["volumes"][0]["persistentVolumeClaim"]["claimName"], claim);
    let script = job["spec"]["template"]["spec"]["containers"][0]["args"][0].as_str().unwrap();
    for step in ["mrta_train.train", "mrta_train.export", "mv "] {
        assert!(script.contains(step), "the job runs {step}");
    }
}

#[test]
fn compose_and_dockerfiles_are_complete() {
    let compose = yaml("docker-compose.yml");
    assert!(compose["services"]["mrta"]["build"]["dockerfile"].as_str().is_some());
    assert!(compose["services"]["otel-collector"]["image"].as_str().is_some());
    let store = compose["services"]["mrta"]["environment"]["MRTA_STORE"].as_str().unwrap();
    let keys = compose["services"]["mrta"]["environment"]["MRTA_KEYS_FILE"].as_str().expect("keys are on");
    let mounted = compose["services"]["mrta"]["volumes"].as_sequence().unwrap();
    assert!(mounted.iter().any(|v| v.as_str().unwrap().contains(&format!(":{keys}"))), "{keys} is mounted");
    assert!(store.starts_with("postgres://") && store.contains("@postgres:"), "{store}");
    assert!(compose["services"]["postgres"]["image"].as_str().unwrap().starts_with("postgres:"));
    let otel = yaml("otel-collector.yaml");
    assert!(otel["service"]["pipelines"]["traces"]["receivers"].as_sequence().is_some());
    for file in ["Dockerfile", "Dockerfile.cuda"] {
        let text = std::fs::read_to_string(deploy(file)).unwrap();
        assert!(
            text.matches("\nFROM ").count() + usize::from(text.starts_with("FROM ")) >= 3,
            "{file}: multi-stage"
        );
        for needle in ["onnxruntime", "ORT_DYLIB_PATH", "mrta serve", "COPY models", "MRTA_STORE=sqlite://"] {
            let found = text.contains(needle) || (needle == "mrta serve" && text.contains("\"serve\""));
            assert!(found, "{file} lacks {needle}");
        }
        // every path it copies from the repository exists
        for line in text.lines().filter(|l| l.starts_with("COPY ") && !l.contains("--from")) {
            let parts: Vec<&str> = line.split_whitespace().collect();
            for src in &parts[1..parts.len() - 1] {
                assert!(
                    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(src).exists(),
                    "{file}: {src} missing"
                );
            }
        }
    }
}

#[test]
fn mrta_health_is_the_images_healthcheck_and_says_ready_or_not_by_its_exit_code() {
    for file in ["Dockerfile", "Dockerfile.cuda"] {
        let text = std::fs::read_to_string(deploy(file)).unwrap();
        let check = text.lines().find(|l| l.starts_with("HEALTHCHECK")).unwrap_or_else(|| panic!("{file}"));
        // exec form: no shell in between (dash has no /dev/tcp)
        assert!(check.contains(r#"CMD ["/usr/local/bin/mrta", "health"]"#), "{file}: {check}");
        assert!(
            text.contains("MRTA_GRPC=0.0.0.0:50051") && text.contains("EXPOSE 8080 50051"),
            "{file}: both ports"
        );
    }
    let s = crate::helpers::spawn(|_| {});
    let addr = s.base.trim_start_matches("http://").to_string();
    let ready = crate::helpers::mrta(&["health", "--http", &addr]);
    assert!(ready.status.success(), "{}", crate::helpers::stderr(&ready));
    // as the image runs it: the address from MRTA_HTTP, 0.0.0.0 meaning this machine
    let port = addr.rsplit(':').next().unwrap();
    let ready = std::process::Command::new(env!("CARGO_BIN_EXE_mrta"))
        .arg("health")
        .env("MRTA_HTTP", format!("0.0.0.0:{port}"))
        .output()
        .unwrap();
    assert!(ready.status.success(), "{}", crate::helpers::stderr(&ready));
    s.shutdown();
    let down = crate::helpers::mrta(&["health", "--http", &addr, "--timeout-ms", "500"]);
    assert_eq!(down.status.code(), Some(1), "{}", crate::helpers::stderr(&down));
    assert!(crate::helpers::stderr(&down).contains("not ready"), "{}", crate::helpers::stderr(&down));
    let bad = crate::helpers::mrta(&["health", "--http", "no-port-here"]);
    assert_eq!(bad.status.code(), Some(2), "{}", crate::helpers::stderr(&bad));
}

#[test]
fn a_server_without_maps_is_not_healthy() {
    let empty = tempfile::tempdir().unwrap();
    let s = crate::helpers::spawn(|c| c.maps_dir = empty.path().to_path_buf());
    let addr = s.base.trim_start_matches("http://").to_string();
    let out = crate::helpers::mrta(&["health", "--http", &addr]);
    assert_eq!(out.status.code(), Some(1), "{}", crate::helpers::stderr(&out));
    assert!(crate::helpers::stderr(&out).contains("503"), "{}", crate::helpers::stderr(&out));
}
