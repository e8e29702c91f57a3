//! The service's one error type, and its mappings to HTTP statuses and gRPC codes (one match
//! each, no catch-all arm: a new variant forces a decision).

use axum::Json;
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Serialize;

/// Why a request was refused. Client mistakes name the field; internal details go to the log.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// Malformed or invalid input.
    #[error("{message}")]
    Invalid { field: Option<String>, message: String },
    #[error("{what} {id:?} not found{}", listed(what))]
    NotFound { what: &'static str, id: String },
    /// A policy name nothing offers, with the offered name nearest to it.
    #[error("policy {name:?} not found{}; GET /v1/policies lists them", nearest.as_ref().map(|n| format!(" (did you mean {n:?}?)")).unwrap_or_default())]
    UnknownPolicy { name: String, nearest: Option<String> },
    #[error("{what} {id:?} already exists with other content")]
    Duplicate { what: &'static str, id: String },
    /// Well-formed, but contradicts the current state (an event out of order, say).
    #[error("{message}")]
    Conflict { field: Option<String>, message: String },
    /// An idle report that is not news (a retry without an event id, a duplicate, one out of
    /// order): `current` is what the robot was last told.
    #[error("{message}")]
    Stale { message: String, current: Box<mrta_core::fleet::Assignment> },
    /// An event id already used by a different event of the same session.
    #[error("{message}")]
    IdempotencyKeyReused { message: String },
    #[error("{message}")]
    TooLarge { message: String },
    /// A bound is reached (sessions, concurrency, time); retrying later may succeed.
    #[error("{message}")]
    Exhausted { message: String, retry_after_s: u64 },
    /// A tenant's quota is used up (sessions, maps, map bytes, events per second).
    #[error("{message}")]
    Quota { message: String, retry_after_s: u64 },
    /// The request ran past limits.request_timeout_ms.
    #[error("{message}")]
    Timeout { message: String },
    /// The request's body did not arrive within limits.body_timeout_ms.
    #[error("{message}")]
    SlowBody { message: String },
    /// The policy asked for cannot serve the instance (its payload types).
    #[error("{message}")]
    PolicyMismatch { message: String },
    /// A JSON route got a body of another media type.
    #[error("Content-Type {content_type:?}: this route takes application/json")]
    UnsupportedMediaType { content_type: String },
    /// A path served with other methods only; `allow` lists them.
    #[error("this path takes {allow}")]
    MethodNotAllowed { allow: String },
    /// No API key, or one the keys file does not hold.
    #[error("{message}")]
    Unauthenticated { message: String },
    /// The store cannot be reached or refused to write: nothing was accepted, retry later.
    #[error("the session store is unavailable; nothing was changed, retry later")]
    Unavailable(String),
    #[error("internal error")]
    Internal(String),
}

/// Where a client finds what exists, after a not-found.
fn listed(what: &str) -> &'static str {
    match what {
        "map" => "; GET /v1/maps lists the maps you can use",
        "session" => "; GET /v1/sessions lists yours",
        "route" => "; openapi.yaml lists every route",
        "task" | "robot" => "; GET /v1/sessions/ID lists the session's robots and tasks",
        _ => "",
    }
}

impl ServiceError {
    pub fn invalid(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self::Invalid { field: Some(field.into()), message: message.into() }
    }

    pub fn conflict(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self::Conflict { field: Some(field.into()), message: message.into() }
    }

    /// A request past limits.request_timeout_ms.
    pub fn request_timeout() -> Self {
        Self::Timeout { message: "the request took too long (limits.request_timeout_ms)".into() }
    }

    /// An error several waiting requests share (one restore answered them all): the one
    /// itself when no other holds it, else the same status and message.
    pub fn shared(e: std::sync::Arc<Self>) -> Self {
        std::sync::Arc::try_unwrap(e).unwrap_or_else(|e| match e.as_ref() {
            Self::NotFound { what, id } => Self::NotFound { what, id: id.clone() },
            Self::Unavailable(m) => Self::Unavailable(m.clone()),
            other => Self::Internal(other.to_string()),
        })
    }

    /// The HTTP status and the stable error code clients can match on.
    pub fn status(&self) -> (StatusCode, &'static str) {
        match self {
            Self::Invalid { .. } => (StatusCode::BAD_REQUEST, "invalid_argument"),
            Self::NotFound { .. } | Self::UnknownPolicy { .. } => (StatusCode::NOT_FOUND, "not_found"),
            Self::Duplicate { .. } => (StatusCode::CONFLICT, "already_exists"),
            Self::Conflict { .. } => (StatusCode::CONFLICT, "failed_precondition"),
            Self::Stale { .. } => (StatusCode::CONFLICT, "stale_event"),
            Self::IdempotencyKeyReused { .. } => (StatusCode::UNPROCESSABLE_ENTITY, "idempotency_key_reused"),
            Self::TooLarge { .. } => (StatusCode::PAYLOAD_TOO_LARGE, "too_large"),
            Self::Exhausted { .. } => (StatusCode::SERVICE_UNAVAILABLE, "resource_exhausted"),
            Self::Quota { .. } => (StatusCode::TOO_MANY_REQUESTS, "quota_exceeded"),
            Self::Unauthenticated { .. } => (StatusCode::UNAUTHORIZED, "unauthenticated"),
            Self::UnsupportedMediaType { .. } => {
                (StatusCode::UNSUPPORTED_MEDIA_TYPE, "unsupported_media_type")
            }
            Self::PolicyMismatch { .. } => (StatusCode::UNPROCESSABLE_ENTITY, "policy_mismatch"),
            Self::MethodNotAllowed { .. } => (StatusCode::METHOD_NOT_ALLOWED, "method_not_allowed"),
            Self::Timeout { .. } => (StatusCode::SERVICE_UNAVAILABLE, "deadline_exceeded"),
            Self::SlowBody { .. } => (StatusCode::REQUEST_TIMEOUT, "request_timeout"),
            Self::Unavailable(_) => (StatusCode::SERVICE_UNAVAILABLE, "unavailable"),
            Self::Internal(_) => (StatusCode::INTERNAL_SERVER_ERROR, "internal"),
        }
    }

    /// The message a client sees: internal details go to the log and stay out of it.
    pub fn public_message(&self) -> String {
        match self {
            Self::Internal(detail) => tracing::error!(%detail, "internal error"),
            Self::Unavailable(detail) => tracing::error!(%detail, "store unavailable"),
            _ => {}
        }
        self.to_string()
    }

    /// The gRPC status code of the same mistake.
    pub fn grpc_code(&self) -> tonic::Code {
        match self {
            Self::Invalid { .. } => tonic::Code::InvalidArgument,
            Self::NotFound { .. } | Self::UnknownPolicy { .. } => tonic::Code::NotFound,
            Self::Duplicate { .. } => tonic::Code::AlreadyExists,
            Self::Conflict { .. } | Self::Stale { .. } => tonic::Code::FailedPrecondition,
            Self::IdempotencyKeyReused { .. } | Self::UnsupportedMediaType { .. } => {
                tonic::Code::InvalidArgument
            }
            Self::PolicyMismatch { .. } => tonic::Code::FailedPrecondition,
            Self::MethodNotAllowed { .. } => tonic::Code::Unimplemented,
            Self::TooLarge { .. } | Self::Exhausted { .. } | Self::Quota { .. } => {
                tonic::Code::ResourceExhausted
            }
            Self::Timeout { .. } | Self::SlowBody { .. } => tonic::Code::DeadlineExceeded,
            Self::Unauthenticated { .. } => tonic::Code::Unauthenticated,
            Self::Unavailable(_) => tonic::Code::Unavailable,
            Self::Internal(_) => tonic::Code::Internal,
        }
    }

    /// Seconds before a retry may succeed, for the errors that say so (Retry-After).
    pub fn retry_after_s(&self) -> Option<u64> {
        match self {
            Self::Exhausted { retry_after_s, .. } | Self::Quota { retry_after_s, .. } => Some(*retry_after_s),
            Self::Timeout { .. } | Self::Unavailable(_) => Some(1),
            _ => None,
        }
    }

    /// The offending field, when there is one.
    pub fn field_name(&self) -> Option<&str> {
        match self {
            Self::Invalid { field, .. } | Self::Conflict { field, .. } => field.as_deref(),
            Self::IdempotencyKeyReused { .. } => Some("event_id"),
            Self::PolicyMismatch { .. } | Self::UnknownPolicy { .. } => Some("policy"),
            Self::Stale { .. }
            | Self::NotFound { .. }
            | Self::Duplicate { .. }
            | Self::TooLarge { .. }
            | Self::Exhausted { .. }
            | Self::Quota { .. }
            | Self::Timeout { .. }
            | Self::SlowBody { .. }
            | Self::UnsupportedMediaType { .. }
            | Self::MethodNotAllowed { .. }
            | Self::Unauthenticated { .. }
            | Self::Unavailable(_)
            | Self::Internal(_) => None,
        }
    }
}

#[derive(Serialize)]
struct Body<'a> {
    error: Detail<'a>,
}

#[derive(Serialize)]
struct Detail<'a> {
    code: &'static str,
    message: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    field: Option<&'a str>,
    /// With `stale_event`: the robot's current assignment.
    #[serde(skip_serializing_if = "Option::is_none")]
    current: Option<crate::api::v1::Assignment>,
}

impl IntoResponse for ServiceError {
    fn into_response(self) -> Response {
        let (status, code) = self.status();
        let current = match &self {
            Self::Stale { current, .. } => Some(current.as_ref().into()),
            _ => None,
        };
        let detail = Detail { code, message: self.public_message(), field: self.field_name(), current };
        let body = Body { error: detail };
        let mut response = (status, Json(body)).into_response();
        if let Some(s) = self.retry_after_s() {
            response.headers_mut().insert(header::RETRY_AFTER, HeaderValue::from(s));
        }
        if let Self::MethodNotAllowed { allow } = &self
            && let Ok(v) = HeaderValue::from_str(allow)
        {
            response.headers_mut().insert(header::ALLOW, v);
        }
        if matches!(self, Self::Unauthenticated { .. }) {
            response
                .headers_mut()
                .insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer realm=\"mrta\""));
        }
        response
    }
}

/// A policy that broke an episode is the server's fault; one cancelled ran out of time.
impl From<mrta_core::policy::EpisodeError> for ServiceError {
    fn from(e: mrta_core::policy::EpisodeError) -> Self {
        match e {
            mrta_core::policy::EpisodeError::Cancelled => Self::request_timeout(),
            e => Self::Internal(format!("episode failed: {e}")),
        }
    }
}

impl From<mrta_core::policy::CatalogError> for ServiceError {
    fn from(e: mrta_core::policy::CatalogError) -> Self {
        use mrta_core::policy::{CatalogError, ModelError as M};
        match e {
            CatalogError::Unknown { name, nearest, .. } => Self::UnknownPolicy { name, nearest },
            CatalogError::Mismatch { .. } => Self::PolicyMismatch { message: e.to_string() },
            CatalogError::Options { .. } => Self::invalid("policy", e.to_string()),
            CatalogError::Model { name, source } => match source {
                M::Runtime(_) | M::CudaUnavailable(_) => Self::Internal(format!("model {name}: {source}")),
                M::Card { .. } | M::SpecVersion { .. } | M::Load { .. } => {
                    Self::invalid("policy", format!("model {name} cannot be used: {source}"))
                }
            },
        }
    }
}

impl From<mrta_core::fleet::FleetError> for ServiceError {
    fn from(e: mrta_core::fleet::FleetError) -> Self {
        use mrta_core::fleet::FleetError as F;
        match e {
            F::Invalid { field, message } => Self::Invalid { field: Some(field), message },
            F::Conflict { field, message } => Self::Conflict { field: Some(field), message },
            F::Stale { message, current } => Self::Stale { message, current: Box::new(current) },
            F::NotFound { what, id } => Self::NotFound { what, id },
            F::Duplicate { what, id } => Self::Duplicate { what, id },
            F::TooLarge { what, count, limit } => Self::TooLarge {
                message: format!("{what}: {count} {what}, at most {limit} per session (limits.{what})"),
            },
            F::Policy(e) => e.into(),
        }
    }
}

impl From<mrta_core::session::SessionError> for ServiceError {
    fn from(e: mrta_core::session::SessionError) -> Self {
        use mrta_core::session::{MAX_EVENT_ID, SessionError as S};
        match e {
            S::Fleet(e) => e.into(),
            S::EventIdLength => Self::invalid("event_id", format!("must be 1 to {MAX_EVENT_ID} bytes")),
            e @ S::TooManyEventIds { .. } => Self::TooLarge { message: e.to_string() },
            e @ S::EventIdReused(_) => Self::IdempotencyKeyReused { message: e.to_string() },
        }
    }
}

impl From<mrta_store::StoreError> for ServiceError {
    fn from(e: mrta_store::StoreError) -> Self {
        use mrta_store::StoreError as S;
        match e {
            S::Open { .. } | S::Db(_) | S::Closed | S::Unreachable(_) => Self::Unavailable(e.to_string()),
            S::Corrupt(_) => Self::Internal(e.to_string()),
        }
    }
}

impl From<mrta_core::problem::InstanceError> for ServiceError {
    fn from(e: mrta_core::problem::InstanceError) -> Self {
        match e {
            mrta_core::problem::InstanceError::Invalid { field, message } => {
                let text = format!("{field}: {message}");
                Self::Invalid { field: Some(field), message: text }
            }
            // its requester is gone; whoever waits still gets what a timeout gets
            mrta_core::problem::InstanceError::Cancelled => Self::request_timeout(),
            other => Self::Internal(other.to_string()),
        }
    }
}

/// A deserialisation error as the field it happened at (none at the top level).
pub fn path_error(e: serde_path_to_error::Error<serde_json::Error>) -> ServiceError {
    let path = e.path().to_string();
    let inner = e.into_inner();
    let malformed =
        matches!(inner.classify(), serde_json::error::Category::Syntax | serde_json::error::Category::Eof);
    let message = inner.to_string();
    if matches!(path.as_str(), "." | "?" | "") {
        let what = if malformed { "malformed JSON body" } else { "body" };
        ServiceError::Invalid { field: None, message: format!("{what}: {message}") }
    } else {
        ServiceError::Invalid { field: Some(path.clone()), message: format!("{path}: {message}") }
    }
}
