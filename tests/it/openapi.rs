//! openapi.yaml against the server: the same routes, and every success response of a real
//! request has the documented shape.

use std::collections::BTreeSet;

use mrta_service::ROUTES;
use serde_json::{Value, json};

use crate::helpers::{Server, instance, spawn, with};

fn spec() -> Value {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/openapi.yaml")).unwrap();
    serde_yaml::from_str(&text).expect("openapi.yaml parses")
}

fn resolve<'a>(spec: &'a Value, schema: &'a Value) -> &'a Value {
    match schema["$ref"].as_str() {
        Some(r) => {
            let name = r.trim_start_matches("#/components/schemas/");
            resolve(spec, &spec["components"]["schemas"][name])
        }
        None => schema,
    }
}

/// A small JSON-schema check (type, required, properties, items, enum, nullable): enough to
/// catch a renamed, missing or retyped field. Errors name the path.
fn check(spec: &Value, schema: &Value, v: &Value, path: &str) -> Result<(), String> {
    let schema = resolve(spec, schema);
    if v.is_null() && schema["nullable"] == true {
        return Ok(());
    }
    for part in schema["allOf"].as_array().into_iter().flatten() {
        check(spec, part, v, path)?;
    }
    if let Some(options) = schema["oneOf"].as_array() {
        let fits = options.iter().filter(|o| check(spec, o, v, path).is_ok()).count();
        return if fits == 1 { Ok(()) } else { Err(format!("{path}: {v} fits {fits} of the oneOf options")) };
    }
    let ok = match schema["type"].as_str() {
        Some("object") => v.is_object(),
        Some("array") => v.is_array(),
        Some("string") => v.is_string(),
        Some("integer") => v.is_u64() || v.is_i64(),
        Some("number") => v.is_number(),
        Some("boolean") => v.is_boolean(),
        _ => true,
    };
    if !ok {
        return Err(format!("{path}: expected {}, got {v}", schema["type"]));
    }
    if let Some(options) = schema["enum"].as_array()
        && !options.contains(v)
    {
        return Err(format!("{path}: {v} is not one of {options:?}"));
    }
    if let Some(required) = schema["required"].as_array() {
        for key in required {
            let key = key.as_str().unwrap();
            if v.get(key).is_none() {
                return Err(format!("{path}: missing {key}"));
            }
        }
    }
    if let (Some(props), Some(obj)) = (schema["properties"].as_object(), v.as_object()) {
        for (key, value) in obj {
            let Some(s) = props.get(key) else {
                return Err(format!("{path}: {key} is not documented"));
            };
            check(spec, s, value, &format!("{path}.{key}"))?;
        }
    }
    if let (Some(items), Some(arr)) = (schema.get("items"), v.as_array()) {
        for (i, item) in arr.iter().enumerate() {
            check(spec, items, item, &format!("{path}[{i}]"))?;
        }
    }
    Ok(())
}

#[test]
fn the_spec_documents_exactly_the_served_routes() {
    let spec = spec();
    let documented: BTreeSet<(String, String)> = spec["paths"]
        .as_object()
        .unwrap()
        .iter()
        .flat_map(|(path, ops)| {
            ops.as_object().unwrap().keys().map(move |m| (m.to_uppercase(), path.clone()))
        })
        .collect();
    let served: BTreeSet<(String, String)> =
        ROUTES.iter().map(|(m, p)| (m.to_string(), p.to_string())).collect();
    assert_eq!(documented, served);
    // and the server has them: no route-level 404, and other methods on those paths are 405
    let s = spawn(|_| {});
    for (method, path) in ROUTES {
        let url = format!("{}{}", s.base, path.replace("{id}", "x"));
        let r =
            s.agent.run(ureq::http::Request::builder().method(method).uri(&url).body(()).unwrap()).unwrap();
        assert_ne!(r.status().as_u16(), 405, "{method} {path}");
        let body: Value = serde_json::from_reader(r.into_body().into_reader()).unwrap_or(Value::Null);
        let message = body["error"]["message"].as_str().unwrap_or_default();
        assert!(!message.starts_with("route "), "{method} {path}: {message}");
    }
    let r = s.agent.run(
        ureq::http::Request::builder().method("PUT").uri(format!("{}/v1/solve", s.base)).body(()).unwrap(),
    );
    assert_eq!(r.unwrap().status().as_u16(), 405);
}

fn documented_response<'a>(spec: &'a Value, method: &str, path: &str, status: u16) -> &'a Value {
    let op = &spec["paths"][path][method.to_lowercase()];
    let resp = &op["responses"][status.to_string()];
    assert!(!resp.is_null(), "{method} {path}: status {status} is not documented");
    &resp["content"]["application/json"]["schema"]
}

fn conforms(spec: &Value, s: &Server, method: &str, path: &str, real: &str, body: Option<&Value>) -> Value {
    let r = match (method, body) {
        ("GET", _) => s.get(real),
        ("DELETE", _) => s.delete(real),
        (_, Some(b)) => s.post(real, b),
        (_, None) => panic!("{method} {path} needs a body"),
    };
    let schema = documented_response(spec, method, path, r.status);
    if !schema.is_null() {
        check(spec, schema, &r.body, "$").unwrap_or_else(|e| panic!("{method} {real} ({}): {e}", r.status));
    }
    r.body
}

#[test]
fn every_response_has_the_documented_shape() {
    let spec = spec();
    let s = spawn(|_| {});
    for path in ["/healthz", "/readyz", "/v1/maps", "/v1/maps/maze-100-c10", "/v1/policies", "/v1/maps/nope"]
    {
        let template = if path.starts_with("/v1/maps/") { "/v1/maps/{id}" } else { path };
        conforms(&spec, &s, "GET", template, path, None);
    }
    let up = s.post_text("/v1/maps?id=tiny", "type octile\nheight 1\nwidth 2\nmap\n..\n");
    check(&spec, documented_response(&spec, "POST", "/v1/maps", up.status), &up.body, "$").unwrap();
    let (body, _) = instance("maze-100-c10", 3, 12, 1);
    conforms(&spec, &s, "POST", "/v1/solve", "/v1/solve", Some(&with(body.clone(), "policy", json!("edf"))));
    let searched = with(with(body.clone(), "policy", json!("edf")), "budget_ms", json!(50));
    let reply = conforms(&spec, &s, "POST", "/v1/solve", "/v1/solve", Some(&searched));
    assert!(reply["search"]["attempts"].as_array().is_some_and(|a| !a.is_empty()), "{reply}");
    conforms(&spec, &s, "POST", "/v1/solve", "/v1/solve", Some(&json!({"map_id": 3})));
    let created = conforms(&spec, &s, "POST", "/v1/sessions", "/v1/sessions", Some(&body));
    let id = created["id"].as_str().unwrap();
    let a = &created["assignments"][0];
    let event = json!({"type": "idle", "robot": a["robot"], "time": a["finish"]});
    let events = format!("/v1/sessions/{id}/events");
    conforms(&spec, &s, "POST", "/v1/sessions/{id}/events", &events, Some(&event));
    conforms(
        &spec,
        &s,
        "POST",
        "/v1/sessions/{id}/events",
        &events,
        Some(&json!({"type": "idle", "robot": "x", "time": 0})),
    );
    // every kind of event as documented is one the server takes
    let free = [body["tasks"][0]["cell"].clone(), body["tasks"][1]["cell"].clone()];
    let kinds = [
        json!({"type": "task_added", "time": 1.0, "task": {"id": "new", "cell": free[0], "workload": 5.0, "payload": 0, "deadline": 900.0}}),
        json!({"type": "task_constraints_changed", "time": 1.0, "task": "new", "robots": [body["robots"][0]["id"]], "priority": 2.0}),
        json!({"type": "task_cancelled", "time": 1.0, "task": "new"}),
        json!({"type": "robot_joined", "time": 1.0, "robot": {"id": "r-new", "cell": free[1], "capacity": [1.0]}}),
        json!({"type": "capacity_changed", "time": 2.0, "robot": "r-new", "capacity": [2.0]}),
        json!({"type": "robot_left", "time": 3.0, "robot": "r-new"}),
        json!({"type": "cells_changed", "time": 3.0, "blocked": [], "freed": []}),
    ];
    let schema = json!({"$ref": "#/components/schemas/Event"});
    for e in kinds.iter().chain([&event]) {
        check(&spec, &schema, e, "$").unwrap_or_else(|err| panic!("{e}: {err}"));
    }
    for e in &kinds {
        let r = conforms(&spec, &s, "POST", "/v1/sessions/{id}/events", &events, Some(e));
        assert!(r["assignments"].is_array(), "{e}: {r}");
    }
    assert!(check(&spec, &schema, &json!({"type": "robot_left", "robot": "x"}), "$").is_err());
    conforms(&spec, &s, "GET", "/v1/sessions/{id}", &format!("/v1/sessions/{id}"), None);
    conforms(&spec, &s, "DELETE", "/v1/sessions/{id}", &format!("/v1/sessions/{id}"), None);
    conforms(&spec, &s, "GET", "/v1/sessions/{id}", &format!("/v1/sessions/{id}"), None);
    // the checker itself notices a missing, an extra and a retyped field
    let map = json!({"$ref": "#/components/schemas/Map"});
    let good =
        json!({"id": "m", "revision": "0", "width": 1, "height": 1, "free_cells": 1, "source": "uploaded"});
    assert!(check(&spec, &map, &good, "$").is_ok());
    assert!(check(&spec, &map, &json!({"id": "m"}), "$").is_err());
    assert!(check(&spec, &map, &with(good.clone(), "colour", json!(1)), "$").is_err());
    assert!(check(&spec, &map, &with(good, "width", json!("wide")), "$").is_err());
}

#[test]
fn with_keys_every_api_route_needs_one_as_documented() {
    let spec = spec();
    let dir = tempfile::tempdir().unwrap();
    let keys = dir.path().join("keys.toml");
    std::fs::write(&keys, "").unwrap();
    let s = spawn(|c| c.keys_file = Some(keys.clone()));
    for (method, path) in ROUTES {
        let url = format!("{}{}", s.base, path.replace("{id}", "x"));
        let r =
            s.agent.run(ureq::http::Request::builder().method(method).uri(&url).body(()).unwrap()).unwrap();
        let status = r.status().as_u16();
        // `security: []` (no key at all) or a list with `{}` (a key is optional)
        let security = &spec["paths"][path][method.to_lowercase()]["security"];
        let open = security.as_array().is_some_and(|s| s.is_empty() || s.iter().any(|r| r == &json!({})));
        if path.starts_with("/v1") {
            assert_eq!(status, 401, "{method} {path} without a key");
            assert!(r.headers().contains_key("www-authenticate"), "{method} {path}");
            documented_response(&spec, method, path, 401);
        } else {
            assert!(open, "{method} {path} is documented as open");
            assert_ne!(status, 401, "{method} {path} needs no key");
        }
    }
}

#[test]
fn the_links_from_session_creation_reach_its_get_delete_and_events() {
    let spec = spec();
    let s = spawn(|_| {});
    let (body, _) = instance("maze-100-c10", 2, 6, 8);
    let created = s.post("/v1/sessions", &body);
    assert_eq!(created.status, 201);
    let links = spec["paths"]["/v1/sessions"]["post"]["responses"]["201"]["links"].as_object().unwrap();
    let mut followed = Vec::new();
    // the delete last: it ends the session the others need
    let mut links: Vec<_> = links.iter().collect();
    links.sort_by_key(|(_, l)| l["operationId"] == "deleteSession");
    for (name, link) in links {
        let op_id = link["operationId"].as_str().unwrap();
        let (path, method) = (spec["paths"].as_object().unwrap().iter())
            .find_map(|(path, ops)| {
                let ops = ops.as_object()?;
                ops.iter().find(|(_, op)| op["operationId"] == op_id).map(|(m, _)| (path.clone(), m.clone()))
            })
            .unwrap_or_else(|| panic!("link {name}: no operation {op_id}"));
        let expr = link["parameters"]["id"].as_str().unwrap();
        let pointer = expr.strip_prefix("$response.body#").unwrap();
        let id = created.body.pointer(pointer).and_then(Value::as_str).unwrap();
        let real = path.replace("{id}", id);
        let r = match method.as_str() {
            "get" => s.get(&real),
            "delete" => s.delete(&real),
            _ => s.post(
                &real,
                &json!({"type": "idle", "robot": created.body["assignments"][0]["robot"], "time": 1.0e6}),
            ),
        };
        assert!(r.status < 300, "link {name}: {method} {real}: {} {:?}", r.status, r.body);
        followed.push(op_id.to_string());
    }
    followed.sort();
    assert_eq!(followed, ["deleteSession", "getSession", "postEvent"]);
}

#[test]
fn numbers_in_the_spec_read_as_numbers_to_a_yaml_1_1_reader() {
    // PyYAML (YAML 1.1) reads `1.0e9` as a string: an exponent needs its sign, `1.0e+9`
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/openapi.yaml")).unwrap();
    let unsigned: Vec<(usize, &str)> = (text.lines().enumerate())
        .filter(|(_, line)| {
            let b = line.as_bytes();
            (1..b.len().saturating_sub(1)).any(|i| {
                (b[i] == b'e' || b[i] == b'E') && b[i - 1].is_ascii_digit() && b[i + 1].is_ascii_digit()
            })
        })
        .map(|(i, line)| (i + 1, line.trim()))
        .collect();
    assert!(unsigned.is_empty(), "exponents without a sign: {unsigned:?}");
}
