//! API keys and tenants (issue 16, parts 1 and 2): a real `mrta serve` with a keys file made
//! by `mrta keys new`, over REST and gRPC.

use std::path::Path;
use std::time::Duration;

use serde_json::{Value, json};

use mrta_service::proto as pb;

use crate::helpers::{Reply, agent, error_of, instance, mrta, reply, stderr, with};
use crate::process::{Serve, Served};

/// `mrta keys new` for `tenant`: the key it prints once (its last line of stdout).
pub(crate) fn new_key(file: &Path, tenant: &str) -> String {
    let out = mrta(&["keys", "new", "--tenant", tenant, "--file", file.to_str().unwrap()]);
    assert!(out.status.success(), "keys new: {}", stderr(&out));
    let stdout = String::from_utf8(out.stdout).unwrap();
    let key = stdout.lines().last().unwrap().to_string();
    assert!(key.starts_with("mrta_") && key.len() > 40, "a key: {key}");
    key
}

fn call(s: &Served, method: &str, path: &str, key: Option<&str>, body: Option<&Value>) -> Reply {
    let url = format!("{}{path}", s.base);
    let auth = key.map(|k| format!("Bearer {k}"));
    let agent = agent();
    let r = match (method, body) {
        ("GET", _) => {
            let mut r = agent.get(&url);
            if let Some(a) = &auth {
                r = r.header("authorization", a);
            }
            r.call()
        }
        ("DELETE", _) => {
            let mut r = agent.delete(&url);
            if let Some(a) = &auth {
                r = r.header("authorization", a);
            }
            r.call()
        }
        (_, body) => {
            let mut r = agent.post(&url).content_type("application/json");
            if let Some(a) = &auth {
                r = r.header("authorization", a);
            }
            r.send(body.map(Value::to_string).unwrap_or_default())
        }
    };
    reply(r)
}

#[test]
fn keys_name_tenants_and_a_tenant_sees_only_its_own_sessions() {
    let dir = tempfile::tempdir().unwrap();
    let keys = dir.path().join("keys.toml");
    let (acme, globex) = (new_key(&keys, "acme"), new_key(&keys, "globex"));
    let text = std::fs::read_to_string(&keys).unwrap();
    assert!(!text.contains(&acme) && !text.contains(&globex), "the keys file keeps hashes only: {text}");
    let store = format!("sqlite://{}/mrta.db", dir.path().display());
    let serve =
        Serve { store, env: vec![("MRTA_KEYS_FILE", keys.display().to_string())], ..Default::default() };
    let s = serve.start();

    // no key, a wrong key, another scheme: 401 naming the scheme
    for key in [None, Some("mrta_wrong")] {
        let r = call(&s, "GET", "/v1/policies", key, None);
        assert_eq!((r.status, error_of(&r).0), (401, "unauthenticated"), "{key:?}: {:?}", r.body);
    }
    let raw = agent().get(&format!("{}/v1/maps", s.base)).header("authorization", &acme).call().unwrap();
    assert_eq!(raw.status(), 401, "a key without `Bearer`");
    assert!(
        raw.headers().get("www-authenticate").is_some_and(|v| v.to_str().unwrap().starts_with("Bearer")),
        "401 says how to authenticate"
    );
    // probes and loopback metrics stay open
    for path in ["/healthz", "/readyz", "/metrics"] {
        assert_eq!(call(&s, "GET", path, None, None).status, 200, "{path} without a key");
    }

    let (body, _) = instance("maze-100-c10", 2, 6, 3);
    let created = call(&s, "POST", "/v1/sessions", Some(&acme), Some(&with(body, "policy", json!("edf"))));
    assert_eq!(created.status, 201, "{:?}", created.body);
    let id = created.body["id"].as_str().unwrap().to_string();
    let robot = created.body["assignments"][0]["robot"].as_str().unwrap().to_string();
    let idle = json!({"type": "idle", "robot": robot, "time": 1.0e6});

    let check_tenancy = |s: &Served| {
        // another tenant gets exactly what an unknown id gets
        let unknown = call(s, "GET", "/v1/sessions/s-aaaaaaaaaaaaaaaaaaaaaaaaaa", Some(&globex), None);
        for (method, path, body) in [
            ("GET", format!("/v1/sessions/{id}"), None),
            ("POST", format!("/v1/sessions/{id}/events"), Some(&idle)),
            ("GET", format!("/v1/sessions/{id}/map"), None),
            ("GET", format!("/v1/sessions/{id}/forecast"), None),
            ("GET", format!("/v1/sessions/{id}/watch"), None),
            ("DELETE", format!("/v1/sessions/{id}"), None),
        ] {
            let r = call(s, method, &path, Some(&globex), body);
            assert_eq!(r.status, 404, "globex {method} {path}: {:?}", r.body);
            assert_eq!(error_of(&r).0, error_of(&unknown).0);
        }
        let own = call(s, "GET", &format!("/v1/sessions/{id}"), Some(&acme), None);
        assert_eq!(own.status, 200, "acme sees its session: {:?}", own.body);
        // each tenant lists its own sessions only (from the store, whichever process holds them)
        let listed = |key: &str| -> Vec<Value> {
            let r = call(s, "GET", "/v1/sessions", Some(key), None);
            assert_eq!(r.status, 200, "{:?}", r.body);
            r.body["sessions"].as_array().unwrap().iter().map(|s| s["id"].clone()).collect()
        };
        assert_eq!(listed(&acme), vec![json!(id)]);
        assert_eq!(listed(&globex), Vec::<Value>::new());
    };
    check_tenancy(&s);

    // a key added while the server runs works within a few seconds, without a restart
    let initech = new_key(&keys, "initech");
    crate::helpers::wait_until("the new key is picked up", || {
        call(&s, "GET", "/v1/policies", Some(&initech), None).status == 200
    });

    // the owner survives a restart with the session
    s.stop(Duration::from_secs(30));
    let s = serve.start();
    check_tenancy(&s);
    assert_eq!(call(&s, "DELETE", &format!("/v1/sessions/{id}"), Some(&acme), None).status, 204);
    s.stop(Duration::from_secs(30));
}

/// `mrta ARGS` that is expected to exit by itself: killed (and failed) past 60 s, so a server
/// that starts where it should have refused cannot hang the suite.
fn refused(args: &[&str]) -> std::process::Output {
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_mrta"))
        .args(args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let started = std::time::Instant::now();
    while child.try_wait().unwrap().is_none() {
        if started.elapsed() > Duration::from_secs(60) {
            let _ = child.kill();
            panic!("mrta {args:?} kept running; it should have refused to start");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    child.wait_with_output().unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn grpc_calls_need_a_key_and_streams_stay_within_their_tenant() {
    let dir = tempfile::tempdir().unwrap();
    let keys = dir.path().join("keys.toml");
    let (acme, globex) = (new_key(&keys, "acme"), new_key(&keys, "globex"));
    let serve = Serve { env: vec![("MRTA_KEYS", keys.display().to_string())], ..Default::default() };
    let s = tokio::task::spawn_blocking(move || serve.start()).await.unwrap();
    let mut client = pb::allocator_client::AllocatorClient::connect(s.grpc.clone()).await.unwrap();
    let (body, _) = instance("maze-100-c10", 2, 6, 5);
    let request = crate::replicas::grpc_request(&body, "edf");
    let keyed = |key: Option<&str>| {
        let mut r = tonic::Request::new(request.clone());
        if let Some(k) = key {
            r.metadata_mut().insert("authorization", format!("Bearer {k}").parse().unwrap());
        }
        r
    };
    for key in [None, Some("mrta_wrong")] {
        let e = client.create_session(keyed(key)).await.unwrap_err();
        assert_eq!(e.code(), tonic::Code::Unauthenticated, "{key:?}: {e}");
    }
    let created = client.create_session(keyed(Some(&acme))).await.unwrap().into_inner();
    let robot = created.assignments[0].robot.clone();
    // health stays open
    let channel = tonic::transport::Channel::from_shared(s.grpc.clone()).unwrap().connect().await.unwrap();
    let mut health = tonic_health::pb::health_client::HealthClient::new(channel);
    health.check(tonic_health::pb::HealthCheckRequest { service: String::new() }).await.unwrap();

    let idle = |id: &str| pb::FleetEvent {
        session_id: id.to_string(),
        event_id: Some("e1".into()),
        event: Some(pb::fleet_event::Event::Idle(pb::Idle {
            robot: robot.clone(),
            time: 1.0e6,
            ..Default::default()
        })),
    };
    let stream_as = |key: &str, events: Vec<pb::FleetEvent>| {
        let mut r = tonic::Request::new(tokio_stream::iter(events));
        r.metadata_mut().insert("authorization", format!("Bearer {key}").parse().unwrap());
        r
    };
    let mut other = client.stream(stream_as(&globex, vec![idle(&created.id)])).await.unwrap().into_inner();
    let refused = other.message().await.unwrap().unwrap();
    assert_eq!(refused.error.map(|e| e.code), Some("not_found".to_string()), "another tenant's session");
    let mut own = client.stream(stream_as(&acme, vec![idle(&created.id)])).await.unwrap().into_inner();
    let answered = own.message().await.unwrap().unwrap();
    assert!(answered.error.is_none(), "{:?}", answered.error);
    tokio::task::spawn_blocking(move || s.stop(Duration::from_secs(30))).await.unwrap();
}

#[test]
fn without_keys_the_server_listens_only_on_loopback_unless_told_otherwise() {
    let out = refused(&["serve", "--http", "0.0.0.0:0", "--grpc", "127.0.0.1:0", "--store", "memory"]);
    assert_eq!(out.status.code(), Some(2), "refused as bad input");
    let e = stderr(&out);
    assert!(
        e.contains("--http 0.0.0.0:0") && e.contains("--keys") && e.contains("--insecure-no-auth"),
        "{e}"
    );
    let out = refused(&["serve", "--http", "127.0.0.1:0", "--grpc", "[::]:0", "--store", "memory"]);
    assert!(stderr(&out).contains("--grpc [::]:0"), "{}", stderr(&out));
    // told otherwise, it serves (and says it is open)
    let serve = Serve { env: vec![("MRTA_INSECURE_NO_AUTH", "true".into())], ..Default::default() };
    let s = serve.start();
    assert_eq!(call(&s, "GET", "/v1/policies", None, None).status, 200);
    let (_, log) = s.stop(Duration::from_secs(30));
    assert!(log.contains("without authentication"), "{log}");
}

#[test]
fn a_bad_keys_file_is_refused_at_start_naming_the_entry() {
    let dir = tempfile::tempdir().unwrap();
    let keys = dir.path().join("keys.toml");
    std::fs::write(&keys, "[[key]]\ntenant = \"acme\"\nsha256 = \"not-hex\"\n").unwrap();
    let out =
        refused(&["serve", "--http", "127.0.0.1:0", "--store", "memory", "--keys", keys.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    let e = stderr(&out);
    assert!(e.contains("keys.toml") && e.contains("key 1") && e.contains("sha256"), "{e}");
    let out = mrta(&["keys", "new", "--tenant", "Not A Name", "--file", keys.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("--tenant"), "{}", stderr(&out));
}

/// A map of `width` x `height` open cells, as MovingAI text.
fn open_map(width: usize, height: usize) -> String {
    let row = ".".repeat(width);
    format!("type octile\nheight {height}\nwidth {width}\nmap\n{}\n", vec![row; height].join("\n"))
}

fn upload(s: &Served, key: &str, id: &str, text: &str) -> Reply {
    let url = format!("{}/v1/maps?id={id}", s.base);
    reply(
        agent()
            .post(&url)
            .header("authorization", &format!("Bearer {key}"))
            .content_type("text/plain")
            .send(text),
    )
}

fn map_ids(s: &Served, key: &str) -> Vec<String> {
    let maps = call(s, "GET", "/v1/maps", Some(key), None).body["maps"].clone();
    maps.as_array().unwrap().iter().map(|m| m["id"].as_str().unwrap().to_string()).collect()
}

#[test]
fn a_tenants_maps_and_map_changes_are_its_own() {
    let dir = tempfile::tempdir().unwrap();
    let keys = dir.path().join("keys.toml");
    let (acme, globex) = (new_key(&keys, "acme"), new_key(&keys, "globex"));
    let store = format!("sqlite://{}/mrta.db", dir.path().display());
    let serve = Serve { store, env: vec![("MRTA_KEYS", keys.display().to_string())], ..Default::default() };
    let s = serve.start();

    // uploads: one id, two tenants, two maps; invisible across; a bundled id stays taken
    assert_eq!(upload(&s, &acme, "yard", &open_map(20, 10)).status, 201);
    assert_eq!(call(&s, "GET", "/v1/maps/yard", Some(&globex), None).status, 404);
    assert!(!map_ids(&s, &globex).contains(&"yard".to_string()));
    assert_eq!(upload(&s, &globex, "yard", &open_map(30, 30)).status, 201, "globex's own yard");
    assert_eq!(call(&s, "GET", "/v1/maps/yard", Some(&acme), None).body["width"], 20);
    assert_eq!(call(&s, "GET", "/v1/maps/yard", Some(&globex), None).body["width"], 30);
    let bundled = std::fs::read_to_string(crate::helpers::maps_dir().join("maze-100-c10.map")).unwrap();
    assert_eq!(upload(&s, &acme, "maze-100-c10", &bundled).status, 200, "the bundled content again");
    assert_eq!(upload(&s, &acme, "maze-100-c10", &open_map(5, 5)).status, 409, "a bundled id is taken");
    let mine = map_ids(&s, &acme);
    assert!(mine.contains(&"yard".to_string()) && mine.contains(&"maze-100-c10".to_string()), "{mine:?}");

    // cells_changed on a bundled map: acme's copy; globex's sessions and solves never see it
    let map = "maze-100-c10";
    let (body, local) = instance(map, 2, 6, 9);
    let rev0 = call(&s, "GET", &format!("/v1/maps/{map}"), Some(&globex), None).body["revision"].clone();
    let create = |key: &str| {
        let r =
            call(&s, "POST", "/v1/sessions", Some(key), Some(&with(body.clone(), "policy", json!("edf"))));
        assert_eq!(r.status, 201, "{:?}", r.body);
        r.body["id"].as_str().unwrap().to_string()
    };
    let (a1, g1) = (create(&acme), create(&globex));
    // every free cell but those of robots and tasks
    let grid = crate::helpers::shipped(&format!("{map}.map"));
    let keep: Vec<_> =
        local.robots.iter().map(|r| r.cell).chain(local.tasks.iter().map(|t| t.cell)).collect();
    let robots = call(&s, "GET", &format!("/v1/sessions/{a1}"), Some(&acme), None).body["robots"].clone();
    let heading: Vec<Value> = robots.as_array().unwrap().iter().map(|r| r["cell"].clone()).collect();
    let blocked: Vec<Value> = (0..grid.height())
        .flat_map(|y| (0..grid.width()).map(move |x| mrta_core::map::Cell::new(x, y)))
        .filter(|&c| grid.is_free(c) && !keep.contains(&c))
        .map(|c| json!([c.x, c.y]))
        .filter(|c| !heading.contains(c))
        .take(300)
        .collect();
    let changed = json!({"type": "cells_changed", "time": 0.5, "blocked": blocked});
    let r = call(&s, "POST", &format!("/v1/sessions/{a1}/events"), Some(&acme), Some(&changed));
    assert_eq!(r.status, 200, "{:?}", r.body);
    let acme_rev = call(&s, "GET", &format!("/v1/maps/{map}"), Some(&acme), None).body["revision"].clone();
    assert_ne!(acme_rev, rev0, "acme sees its changed copy");
    let check_globex = |s: &Served| {
        assert_eq!(call(s, "GET", &format!("/v1/maps/{map}"), Some(&globex), None).body["revision"], rev0);
        let v = call(s, "GET", &format!("/v1/sessions/{g1}"), Some(&globex), None);
        assert_eq!((v.body["map_id"].as_str(), &v.body["map_revision"]), (Some(map), &rev0), "{:?}", v.body);
        let solved =
            call(s, "POST", "/v1/solve", Some(&globex), Some(&with(body.clone(), "policy", json!("edf"))));
        assert_eq!(solved.status, 200, "{:?}", solved.body);
    };
    check_globex(&s);
    // acme's next session on the map starts on its copy
    let a2 = create(&acme);
    let v = call(&s, "GET", &format!("/v1/sessions/{a2}"), Some(&acme), None);
    assert_eq!((v.body["map_id"].as_str(), &v.body["map_revision"]), (Some(map), &acme_rev));

    // and all of it after a restart
    s.stop(Duration::from_secs(30));
    let s = serve.start();
    check_globex(&s);
    let v = call(&s, "GET", &format!("/v1/sessions/{a1}"), Some(&acme), None);
    assert_eq!(v.body["map_revision"], acme_rev, "acme's session is restored on its copy: {:?}", v.body);
    assert_eq!(call(&s, "GET", "/v1/maps/yard", Some(&globex), None).body["width"], 30);
    s.stop(Duration::from_secs(30));
}
