//! The REST API (described in openapi.yaml): the router, its middleware (authentication, the
//! body read before a slot is taken, admission and the request timeout from
//! [`crate::Exec::answer`], as for gRPC), and the health and metrics routes. The handlers are
//! [`handlers`] and [`views`]; errors map to statuses in one place ([`ServiceError`]).

mod handlers;
mod json;
mod sse;
mod ui;
mod views;

pub use ui::UI_ROUTES;

use std::sync::Arc;

use axum::extract::{MatchedPath, Request, State};
use axum::http::{StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use serde_json::json;

use crate::config::MetricsAccess;
use crate::metrics::{self, Gauges};
use crate::{App, ServiceError};

type Result<T> = std::result::Result<T, ServiceError>;

/// Every route `router` serves, as (method, path); openapi.yaml documents exactly these (a
/// test checks both against each other and against the running server).
pub const ROUTES: [(&str, &str); 18] = [
    ("GET", "/healthz"),
    ("GET", "/readyz"),
    ("GET", "/metrics"),
    ("POST", "/v1/maps"),
    ("GET", "/v1/maps"),
    ("GET", "/v1/maps/{id}"),
    ("DELETE", "/v1/maps/{id}"),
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
        .route("/v1/maps", post(handlers::upload_map).get(handlers::list_maps))
        .route("/v1/maps/{id}", get(handlers::get_map).delete(handlers::delete_map))
        .route("/v1/policies", get(handlers::list_policies))
        .route("/v1/solve", post(handlers::solve))
        .route("/v1/sessions", post(handlers::create_session).get(views::list_sessions))
        .route("/v1/sessions/{id}", get(views::get_session).delete(handlers::delete_session))
        .route("/v1/sessions/{id}/events", post(handlers::post_event))
        .route("/v1/sessions/{id}/forecast", get(views::get_forecast))
        .route("/v1/sessions/{id}/routes", get(views::get_routes))
        .route("/v1/sessions/{id}/map", get(views::get_session_map))
        .route("/v1/sessions/{id}/watch", get(sse::watch))
        .layer(middleware::from_fn_with_state(app.clone(), admitted))
        .layer(middleware::from_fn_with_state(app.clone(), buffered))
        .layer(middleware::from_fn_with_state(app.clone(), authenticated));
    Router::new()
        .route("/healthz", get(healthz))
        .route("/readyz", get(readyz))
        .route("/metrics", get(render_metrics))
        .merge(api)
        .merge(ui::routes())
        .route_layer(middleware::from_fn(mark_route))
        .fallback(not_found)
        .layer(axum::extract::DefaultBodyLimit::max(limits.body_bytes))
        .layer(middleware::from_fn(method_not_allowed))
        .layer(middleware::from_fn(count_requests))
        .layer(tower_http::trace::TraceLayer::new_for_http().make_span_with(request_span))
        .with_state(app)
}

/// One SERVER span per request at `info` (so it is exported with the rest), continuing the
/// client's trace when it sends a `traceparent`; named `METHOD /route/template` once routed
/// ([`count_requests`]), never by the raw path, which carries session ids.
fn request_span<B>(req: &axum::http::Request<B>) -> tracing::Span {
    let method = req.method().as_str();
    let span = tracing::info_span!(
        "request",
        otel.name = method,
        otel.kind = "server",
        http.request.method = method,
        http.route = tracing::field::Empty,
        http.response.status_code = tracing::field::Empty,
    );
    crate::telemetry::continue_trace(&span, req.headers());
    span
}

/// Counts and times each request by its method, route template and status (a request that
/// matched no route has none: no client's path becomes a label), and names its span so.
async fn count_requests(req: Request, next: Next) -> Response {
    let (method, started) = (req.method().clone(), std::time::Instant::now());
    let response = next.run(req).await;
    let status = response.status().as_u16();
    metrics::observe_request(status);
    let route = response.extensions().get::<MatchedPath>().map_or("", |r| r.as_str());
    metrics::observe_http(method.as_str(), route, status, started.elapsed());
    // the request's span (this runs inside it) gets its name and status
    let span = tracing::Span::current();
    span.record("http.response.status_code", status);
    if !route.is_empty() {
        span.record("http.route", route);
        crate::telemetry::rename(&span, format!("{method} {route}"));
    }
    response
}

/// Hands the route template a request matched out with its response, to [`count_requests`]
/// (which runs before routing, so it cannot see it on the request).
async fn mark_route(req: Request, next: Next) -> Response {
    let route = req.extensions().get::<MatchedPath>().cloned();
    let mut response = next.run(req).await;
    if let Some(route) = route {
        response.extensions_mut().insert(route);
    }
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
    let answer = app.exec.answer(async { Ok(next.run(req).await) });
    answer.await.unwrap_or_else(IntoResponse::into_response)
}

async fn not_found(method: axum::http::Method, uri: axum::http::Uri) -> ServiceError {
    ServiceError::NotFound { what: "route", id: format!("{method} {}", uri.path()) }
}

async fn healthz() -> Json<serde_json::Value> {
    Json(json!({"status": "ok"}))
}

async fn readyz(State(app): State<Arc<App>>) -> Response {
    let model = app.solver.catalog.model_loaded();
    let body = json!({"maps": app.maps.registry.len(), "model_loaded": model, "default_policy": app.solver.catalog.default_policy()});
    let status = if app.maps.ready() { StatusCode::OK } else { StatusCode::SERVICE_UNAVAILABLE };
    (status, Json(body)).into_response()
}

/// The metrics port's routes (`metrics_http`): metrics and probes for whoever reaches it.
pub fn metrics_router(app: Arc<App>) -> Router {
    Router::new()
        .route("/healthz", get(healthz))
        .route("/readyz", get(readyz))
        .route("/metrics", get(|State(app): State<Arc<App>>| async move { metrics_page(&app) }))
        .fallback(not_found)
        .layer(middleware::from_fn(method_not_allowed))
        .with_state(app)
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
    Ok(metrics_page(&app))
}

fn metrics_page(app: &App) -> Response {
    let gauges = Gauges {
        sessions: app.sessions.count(),
        in_flight: app.exec.in_flight(),
        maps: app.maps.registry.len(),
        memory_in_flight: app.budget.taken(),
        memory_sessions: app.sessions.bytes(),
        memory_maps: app.maps.registry.bytes(),
        cache: app.solver.cache.stats(),
        connections: app.connections.open(),
        refused: app.connections.refused(),
        provider: app.solver.catalog.provider(),
        default_policy: app.solver.catalog.default_policy().to_string(),
    };
    ([(header::CONTENT_TYPE, "text/plain; version=0.0.4")], metrics::render(&gauges)).into_response()
}
