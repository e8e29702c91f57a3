//! The REST handlers that change things or compute: maps, solves, sessions and their events.
//! Each decodes its request (the wire types are [`crate::api::v1`]), calls one core function
//! ([`calls`], which schedules the work on the cores), and encodes the answer.

use std::sync::Arc;
use std::time::Instant;

use axum::Json;
use axum::body::Bytes;
use axum::extract::rejection::BytesRejection;
use axum::extract::{Extension, Path, Query, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
use serde_json::json;

use super::json::{is_json, parse_json};
use crate::api::v1;
use crate::core::calls::{self, Decode};
use crate::error::path_error;
use crate::{App, ServiceError, Tenant};

type Result<T> = std::result::Result<T, ServiceError>;

type Body = std::result::Result<Bytes, BytesRejection>;

/// A JSON route's body: JSON by its Content-Type (or none), else 415.
fn json_body(headers: &HeaderMap, b: Body) -> Result<Bytes> {
    let content_type = headers.get(header::CONTENT_TYPE).map(|v| v.to_str().unwrap_or("?"));
    if !is_json(content_type) {
        return Err(ServiceError::UnsupportedMediaType { content_type: content_type.unwrap_or("").into() });
    }
    body(b)
}

/// The body, or why it could not be read (too large, cut off).
fn body(b: Body) -> Result<Bytes> {
    b.map_err(|e| {
        if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
            ServiceError::TooLarge { message: "request body too large (limits.body_bytes)".into() }
        } else {
            ServiceError::Invalid { field: None, message: format!("cannot read the body: {e}") }
        }
    })
}

#[derive(Deserialize)]
pub struct UploadQuery {
    id: Option<String>,
}

pub async fn upload_map(
    State(app): State<Arc<App>>,
    Extension(tenant): Extension<Tenant>,
    Query(q): Query<UploadQuery>,
    b: Body,
) -> Result<Response> {
    let text = body(b)?.to_vec();
    let (entry, created) = calls::upload_map(&app, tenant, q.id, text).await?;
    let status = if created { StatusCode::CREATED } else { StatusCode::OK };
    Ok((status, Json(app.maps.registry.info(&entry))).into_response())
}

pub async fn list_maps(
    State(app): State<Arc<App>>,
    Extension(tenant): Extension<Tenant>,
) -> Json<serde_json::Value> {
    Json(json!({"maps": app.maps.registry.list(&tenant)}))
}

pub async fn get_map(
    State(app): State<Arc<App>>,
    Extension(tenant): Extension<Tenant>,
    Path(id): Path<String>,
) -> Result<Json<v1::views::MapInfo>> {
    let entry = calls::map(&app, tenant, id).await?;
    Ok(Json(app.maps.registry.info(&entry)))
}

pub async fn delete_map(
    State(app): State<Arc<App>>,
    Extension(tenant): Extension<Tenant>,
    Path(id): Path<String>,
) -> Result<StatusCode> {
    calls::delete_map(&app, tenant, id).await?;
    Ok(StatusCode::NO_CONTENT)
}

pub async fn list_policies(State(app): State<Arc<App>>) -> Json<serde_json::Value> {
    let policies: Vec<v1::views::PolicyInfo> =
        app.solver.catalog.list().into_iter().map(Into::into).collect();
    let default = app.solver.catalog.default_policy();
    Json(json!({"default": default, "session_default": app.session_policy(), "policies": policies}))
}

/// How an instance body ([`v1::InstanceBody`]) is decoded, on a decision core: the map it
/// names is looked up before its instance is read, and only a solve takes a search budget,
/// which counts from now (the body is in, and the client is waiting).
fn instance(body: Bytes, session: bool) -> impl Decode {
    let arrived = Instant::now();
    move |app: &App, tenant: &Tenant| {
        let body: v1::InstanceBody = parse_json(&body)?;
        let search = match body.budget_ms {
            Some(_) if session => {
                return Err(ServiceError::invalid("budget_ms", "only POST /v1/solve takes a search budget"));
            }
            budget => app.config.limits.search_budget(budget, arrived)?,
        };
        let map_id = body.map_id()?;
        app.maps.find(tenant, &map_id)?;
        body.into_call(map_id, search)
    }
}

pub async fn solve(
    State(app): State<Arc<App>>,
    Extension(tenant): Extension<Tenant>,
    headers: HeaderMap,
    b: Body,
) -> Result<Response> {
    let decode = instance(json_body(&headers, b)?, false);
    let (schedule, search) = calls::solve(&app, tenant, decode).await?;
    let mut body = serde_json::to_value(schedule).map_err(|e| ServiceError::Internal(e.to_string()))?;
    if let Some(search) = search {
        let search = v1::views::SearchReport::from(search);
        body["search"] = serde_json::to_value(search).map_err(|e| ServiceError::Internal(e.to_string()))?;
    }
    Ok(Json(body).into_response())
}

pub async fn create_session(
    State(app): State<Arc<App>>,
    Extension(tenant): Extension<Tenant>,
    headers: HeaderMap,
    b: Body,
) -> Result<Response> {
    let decode = instance(json_body(&headers, b)?, true);
    let created = calls::create_session(&app, tenant, decode).await?;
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

/// The event's id, from the body or the `Idempotency-Key` header (both: they must agree).
fn event_id(body: Option<String>, headers: &HeaderMap) -> Result<Option<String>> {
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

pub async fn post_event(
    State(app): State<Arc<App>>,
    Extension(tenant): Extension<Tenant>,
    Path(id): Path<String>,
    headers: HeaderMap,
    b: Body,
) -> Result<Json<serde_json::Value>> {
    let b = json_body(&headers, b)?;
    let EventBody { event_id: in_body, event } = parse_json(&b)?;
    let event_id = event_id(in_body, &headers)?;
    let event: v1::Event =
        serde_path_to_error::deserialize(serde_json::Value::Object(event)).map_err(path_error)?;
    let answered = calls::event(&app, tenant, id, event_id, event.into()).await?;
    Ok(Json(json!({"assignments": v1::assignments(&answered.assignments), "done": answered.done})))
}

pub async fn delete_session(
    State(app): State<Arc<App>>,
    Extension(tenant): Extension<Tenant>,
    Path(id): Path<String>,
) -> Result<StatusCode> {
    calls::remove_session(&app, tenant, id).await?;
    Ok(StatusCode::NO_CONTENT)
}
