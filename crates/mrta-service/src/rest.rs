//! The REST API (described in openapi.yaml). Handlers parse, hand the work to [`App`] on the
//! blocking pool (distance fields and inference are CPU work), and map errors in one place.
//! Admission and the request timeout come from [`super::Exec`], as for gRPC.

use std::sync::Arc;

use axum::body::Bytes;
use axum::extract::rejection::BytesRejection;
use axum::extract::{Extension, Path, Query, Request, State};
use axum::http::{StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use serde::Deserialize;
use serde_json::json;

use super::config::MetricsAccess;
use super::error::path_error;
use super::json::{is_json, parse_json};
use super::metrics::{self, Gauges};
use super::{App, ServiceError, Tenant, Weighed, Work, views};
use mrta_core::fleet::Event;

use crate::api::v1;
use mrta_core::problem::InstanceSpec;

type Result<T> = std::result::Result<T, ServiceError>;

/// Every route `router` serves, as (method, path); openapi.yaml documents exactly these (a
/// test checks both against each other and against the running server).
pub const ROUTES: [(&str, &str); 17] = [
    ("GET", "/healthz"),
    ("GET", "/readyz"),
    ("GET", "/metrics"),
    ("POST", "/v1/maps"),
    ("GET", "/v1/maps"),
    ("GET", "/v1/maps/{id}"),
    ("GET", "/v1/policies"),
    ("POST", "/v1/solve"),
    ("POST", "/v1/sessions"),
    ("GET", "/v1/sessions"),
    ("GET", "/v1/sessions/{id}"),
    ("DELETE", "/v1/sessions/{id}"),
    ("POST", "/v1/sessions/{id}/events"),
    ("GET", "/v1/sessions/{id}/forecast"),
    ("GET", "/v1/sessions/{id}/routes"),
    ("GET", "/v1/sessions/{id}/map"),
    ("GET", "/v1/sessions/{id}/watch"),
];

/// Every route, with the limits of `app.config`.
pub fn router(app: Arc<App>) -> Router {
    let limits = &app.config.limits;
    let api = Router::new()
        .route("/v1/maps", post(upload_map).get(list_maps))
        .route("/v1/maps/{id}", get(get_map))
        .route("/v1/policies", get(list_policies))
        .route("/v1/solve", post(solve))
        .route("/v1/sessions", post(create_session).get(views::list_sessions))
        .route("/v1/sessions/{id}", get(views::get_session).delete(delete_session))
        .route("/v1/sessions/{id}/events", post(post_event))
        .route("/v1/sessions/{id}/forecast", get(views::get_forecast))
        .route("/v1/sessions/{id}/routes", get(views::get_routes))
        .route("/v1/sessions/{id}/map", get(views::get_session_map))
        .route("/v1/sessions/{id}/watch", get(super::sse::watch))
        .layer(middleware::from_fn_with_state(app.clone(), admitted))
        .layer(middleware::from_fn_with_state(app.clone(), buffered))
        .layer(middleware::from_fn_with_state(app.clone(), authenticated));
    Router::new()
        .route("/healthz", get(healthz))
        .route("/readyz", get(readyz))
        .route("/metrics", get(render_metrics))
        .merge(api)
        .merge(super::ui::routes())
        .fallback(not_found)
        .layer(axum::extract::DefaultBodyLimit::max(limits.body_bytes))
        .layer(middleware::from_fn(method_not_allowed))
        .layer(middleware::from_fn(count_requests))
        .layer(tower_http::trace::TraceLayer::new_for_http().make_span_with(request_span()))
        .with_state(app)
}

/// One span per request at `info`, so it is exported with the rest (tower-http's default is
/// `debug`).
pub(crate) fn request_span() -> tower_http::trace::DefaultMakeSpan {
    tower_http::trace::DefaultMakeSpan::new().level(tracing::Level::INFO)
}

async fn count_requests(req: Request, next: Next) -> Response {
    let response = next.run(req).await;
    metrics::observe_request(response.status().as_u16());
    response
}

/// A 405 says which methods the path takes, as the other errors do: in the JSON error body and
/// in the `Allow` header (axum's own 405 has an empty body).
async fn method_not_allowed(req: Request, next: Next) -> Response {
    let path = req.uri().path().to_string();
    let response = next.run(req).await;
    if response.status() != StatusCode::METHOD_NOT_ALLOWED {
        return response;
    }
    let matches = |template: &str| {
        let (t, p) = (template.split('/'), path.split('/'));
        t.clone().count() == p.clone().count() && t.zip(p).all(|(t, p)| t == p || t.starts_with('{'))
    };
    let allow: Vec<&str> = ROUTES.iter().filter(|(_, t)| matches(t)).map(|(m, _)| *m).collect();
    ServiceError::MethodNotAllowed { allow: allow.join(", ") }.into_response()
}

/// The request's `Authorization` header, when it is text.
fn authorization(req: &Request) -> Option<&str> {
    req.headers().get(header::AUTHORIZATION).and_then(|v| v.to_str().ok())
}

/// Every API request names its tenant by its key (`Authorization: Bearer KEY`), or is refused
/// with 401 before it takes a slot.
async fn authenticated(State(app): State<Arc<App>>, mut req: Request, next: Next) -> Response {
    match app.auth.authenticate(authorization(&req)) {
        Ok(tenant) => {
            req.extensions_mut().insert(tenant);
            next.run(req).await
        }
        Err(e) => e.into_response(),
    }
}

/// The body, read whole within limits.body_timeout_ms and limits.body_bytes before the
/// request takes a slot: a slow or stalled sender holds its own connection, never one of the
/// slots every client shares.
async fn buffered(State(app): State<Arc<App>>, req: Request, next: Next) -> Response {
    let limits = &app.config.limits;
    let (parts, body) = req.into_parts();
    let read = tokio::time::timeout(limits.body_timeout(), axum::body::to_bytes(body, limits.body_bytes));
    let bytes = match read.await {
        Ok(Ok(bytes)) => bytes,
        Ok(Err(e)) => {
            let too_large =
                std::error::Error::source(&e).is_some_and(|s| s.is::<http_body_util::LengthLimitError>());
            let e = match too_large {
                true => {
                    ServiceError::TooLarge { message: "request body too large (limits.body_bytes)".into() }
                }
                false => ServiceError::Invalid { field: None, message: format!("cannot read the body: {e}") },
            };
            return e.into_response();
        }
        Err(_) => {
            let message = format!(
                "the body did not arrive within {} ms (limits.body_timeout_ms)",
                limits.body_timeout_ms
            );
            return ServiceError::SlowBody { message }.into_response();
        }
    };
    next.run(Request::from_parts(parts, axum::body::Body::from(bytes))).await
}

/// Every API request holds a slot of limits.concurrency (shared with gRPC) and answers within
/// limits.request_timeout_ms.
async fn admitted(State(app): State<Arc<App>>, req: Request, next: Next) -> Response {
    let answer = async {
        let _slot = app.exec.admit()?;
        app.exec.deadline(async { Ok(next.run(req).await) }).await
    };
    answer.await.unwrap_or_else(IntoResponse::into_response)
}

async fn not_found() -> ServiceError {
    ServiceError::NotFound { what: "route", id: "this path and method".into() }
}

/// A JSON route's body: JSON by its Content-Type (or none), else 415.
fn json_body(
    headers: &axum::http::HeaderMap,
    b: std::result::Result<Bytes, BytesRejection>,
) -> Result<Bytes> {
    let content_type = headers.get(header::CONTENT_TYPE).map(|v| v.to_str().unwrap_or("?"));
    if !is_json(content_type) {
        return Err(ServiceError::UnsupportedMediaType { content_type: content_type.unwrap_or("").into() });
    }
    body(b)
}

/// The body, or why it could not be read (too large, cut off).
fn body(b: std::result::Result<Bytes, BytesRejection>) -> Result<Bytes> {
    b.map_err(|e| {
        if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
            ServiceError::TooLarge { message: "request body too large (limits.body_bytes)".into() }
        } else {
            ServiceError::Invalid { field: None, message: format!("cannot read the body: {e}") }
        }
    })
}

async fn healthz() -> Json<serde_json::Value> {
    Json(json!({"status": "ok"}))
}

async fn readyz(State(app): State<Arc<App>>) -> Response {
    let model = app.catalog.model_loaded();
    let body = json!({"maps": app.maps.len(), "model_loaded": model, "default_policy": app.catalog.default_policy()});
    let status = if app.ready() { StatusCode::OK } else { StatusCode::SERVICE_UNAVAILABLE };
    (status, Json(body)).into_response()
}

/// The metrics, to whom `metrics_access` allows (on a server with keys).
async fn render_metrics(State(app): State<Arc<App>>, req: Request) -> Result<Response> {
    let from_loopback = (req.extensions().get::<axum::extract::ConnectInfo<std::net::SocketAddr>>())
        .is_some_and(|c| c.0.ip().is_loopback());
    let open = match app.config.metrics_access {
        MetricsAccess::Open => true,
        MetricsAccess::Loopback => from_loopback,
        MetricsAccess::Key => false,
    };
    if !open {
        app.auth.authenticate(authorization(&req))?;
    }
    let gauges = Gauges {
        sessions: app.session_count(),
        in_flight: app.exec.in_flight(),
        maps: app.maps.len(),
        memory_in_flight: app.budget.taken(),
        memory_sessions: app.session_bytes(),
        memory_maps: app.maps.bytes(),
        cache: app.cache.stats(),
        provider: app.catalog.provider(),
        default_policy: app.catalog.default_policy().to_string(),
    };
    Ok(([(header::CONTENT_TYPE, "text/plain; version=0.0.4")], metrics::render(&gauges)).into_response())
}

#[derive(Deserialize)]
struct UploadQuery {
    id: Option<String>,
}

async fn upload_map(
    State(app): State<Arc<App>>,
    Extension(tenant): Extension<Tenant>,
    Query(q): Query<UploadQuery>,
    b: std::result::Result<Bytes, BytesRejection>,
) -> Result<Response> {
    let b = body(b)?;
    // parsing is CPU work, and the store keeps the map before it is acknowledged
    let (entry, created) = app
        .clone()
        .exec
        .blocking(Work::Bulk, move || {
            let text = std::str::from_utf8(&b)
                .map_err(|_| ServiceError::invalid("body", "MovingAI map text must be UTF-8"))?;
            app.upload_map(&tenant, q.id.as_deref(), text)
        })
        .await?;
    let status = if created { StatusCode::CREATED } else { StatusCode::OK };
    Ok((status, Json(entry.info())).into_response())
}

async fn list_maps(
    State(app): State<Arc<App>>,
    Extension(tenant): Extension<Tenant>,
) -> Json<serde_json::Value> {
    Json(json!({"maps": app.maps.list(&tenant)}))
}

async fn get_map(
    State(app): State<Arc<App>>,
    Extension(tenant): Extension<Tenant>,
    Path(id): Path<String>,
) -> Result<Json<super::MapInfo>> {
    // a map another replica keeps is looked up in the store
    Ok(Json(app.clone().exec.blocking(Work::Decision, move || app.map(&tenant, &id)).await?.info()))
}

async fn list_policies(State(app): State<Arc<App>>) -> Json<serde_json::Value> {
    Json(json!({"default": app.catalog.default_policy(), "policies": app.catalog.list()}))
}

/// The body of `POST /v1/solve` and `POST /v1/sessions`: the instance JSON with `map_id` in
/// place of `map`, and optionally the policy and the seed of policies that sample.
#[derive(Deserialize)]
struct InstanceBody {
    map_id: Option<String>,
    policy: Option<String>,
    #[serde(default)]
    seed: u64,
    /// `POST /v1/solve` only: search this long for a better schedule.
    budget_ms: Option<f64>,
    /// The instance's own fields, checked as [`InstanceSpec`] once the map is known.
    #[serde(flatten)]
    instance: serde_json::Map<String, serde_json::Value>,
}

/// The instance's own fields an instance body takes (the instance file's, but `map` and
/// `distances`), beside the request's own ([`InstanceBody`]).
const INSTANCE_FIELDS: [&str; 5] = ["connectivity", "speed", "payload_types", "robots", "tasks"];
const REQUEST_FIELDS: [&str; 4] = ["map_id", "policy", "seed", "budget_ms"];

/// Parses an instance request body and weighs it against its map, the limits, the memory
/// budget and (for a new session) the tenant's sessions quota, on a decision core (cheap),
/// before it queues for a bulk one.
async fn weighed(app: &Arc<App>, tenant: Tenant, body: Bytes, session: bool) -> Result<Weighed> {
    // a search budget counts from here: the body is in, and the client is waiting
    let arrived = std::time::Instant::now();
    let worker = app.clone();
    (app.exec)
        .blocking(Work::Decision, move || {
            if session {
                worker.admit_session(&tenant)?;
            }
            instance_request(&worker, &tenant, &body, (session, arrived))
        })
        .await
}

fn instance_request(
    app: &App,
    tenant: &Tenant,
    body: &[u8],
    (session, arrived): (bool, std::time::Instant),
) -> Result<Weighed> {
    let InstanceBody { map_id, policy, seed, budget_ms, mut instance } = parse_json(body)?;
    let search = match budget_ms {
        Some(_) if session => {
            return Err(ServiceError::invalid("budget_ms", "only POST /v1/solve takes a search budget"));
        }
        budget => app.config.limits.search_budget(budget, arrived)?,
    };
    let map_id =
        map_id.ok_or_else(|| ServiceError::invalid("map_id", "missing: the id of a registered map"))?;
    if let Some(key) = instance.keys().find(|k| !INSTANCE_FIELDS.contains(&k.as_str())) {
        let why = match key.as_str() {
            "map" => "not used here: name the map by `map_id`".to_string(),
            "distances" => "not used here: the service computes exact distances on the map".to_string(),
            _ => {
                let fields = [REQUEST_FIELDS.as_slice(), INSTANCE_FIELDS.as_slice()].concat();
                format!("unknown field, expected one of {}", fields.join(", "))
            }
        };
        return Err(ServiceError::invalid(key.clone(), why));
    }
    app.map(tenant, &map_id)?;
    instance.insert("map".into(), serde_json::Value::String(map_id.clone()));
    let spec: InstanceSpec =
        serde_path_to_error::deserialize(serde_json::Value::Object(instance)).map_err(path_error)?;
    Ok(Weighed { search, ..app.weigh(tenant, &map_id, policy, seed, spec)? })
}

async fn solve(
    State(app): State<Arc<App>>,
    Extension(tenant): Extension<Tenant>,
    headers: axum::http::HeaderMap,
    b: std::result::Result<Bytes, BytesRejection>,
) -> Result<Response> {
    let b = json_body(&headers, b)?;
    let w = weighed(&app, tenant, b, false).await?;
    let (schedule, search) =
        (app.clone().exec).blocking(Work::Bulk, move || app.solve(app.prepare(w)?)).await?;
    let mut body = serde_json::to_value(schedule).map_err(|e| ServiceError::Internal(e.to_string()))?;
    if let Some(search) = search {
        body["search"] = serde_json::to_value(search).map_err(|e| ServiceError::Internal(e.to_string()))?;
    }
    Ok(Json(body).into_response())
}

async fn create_session(
    State(app): State<Arc<App>>,
    Extension(tenant): Extension<Tenant>,
    headers: axum::http::HeaderMap,
    b: std::result::Result<Bytes, BytesRejection>,
) -> Result<Response> {
    let b = json_body(&headers, b)?;
    let w = weighed(&app, tenant, b, true).await?;
    let created =
        (app.clone().exec).blocking(Work::Bulk, move || app.create_session(app.prepare(w)?)).await?;
    Ok((StatusCode::CREATED, Json(v1::SessionCreated::from(created))).into_response())
}

/// The body of `POST /v1/sessions/{id}/events`: an event, and the client's id for it that
/// makes it safe to retry (or the `Idempotency-Key` header).
#[derive(Deserialize)]
struct EventBody {
    event_id: Option<String>,
    #[serde(flatten)]
    event: serde_json::Map<String, serde_json::Value>,
}

/// The event id a request gives, from its body or its `Idempotency-Key` header (both: equal).
fn event_id(body: Option<String>, headers: &axum::http::HeaderMap) -> Result<Option<String>> {
    let header = match headers.get("idempotency-key") {
        Some(v) => Some(
            v.to_str()
                .map_err(|_| ServiceError::invalid("Idempotency-Key", "must be visible ASCII"))?
                .to_string(),
        ),
        None => None,
    };
    match (body, header) {
        (Some(b), Some(h)) if b != h => {
            Err(ServiceError::invalid("event_id", "differs from the Idempotency-Key header"))
        }
        (b, h) => Ok(b.or(h)),
    }
}

async fn post_event(
    State(app): State<Arc<App>>,
    Extension(tenant): Extension<Tenant>,
    Path(id): Path<String>,
    headers: axum::http::HeaderMap,
    b: std::result::Result<Bytes, BytesRejection>,
) -> Result<Json<serde_json::Value>> {
    let b = json_body(&headers, b)?;
    let EventBody { event_id: in_body, event } = parse_json(&b)?;
    let event_id = event_id(in_body, &headers)?;
    let event: v1::Event =
        serde_path_to_error::deserialize(serde_json::Value::Object(event)).map_err(path_error)?;
    let event = Event::from(event);
    let assignments =
        app.clone().exec.blocking(Work::Decision, move || app.event(&tenant, &id, event_id, event)).await?;
    Ok(Json(json!({"assignments": v1::assignments(&assignments)})))
}

async fn delete_session(
    State(app): State<Arc<App>>,
    Extension(tenant): Extension<Tenant>,
    Path(id): Path<String>,
) -> Result<StatusCode> {
    app.clone().exec.blocking(Work::Decision, move || app.remove_session(&tenant, &id)).await?;
    Ok(StatusCode::NO_CONTENT)
}
