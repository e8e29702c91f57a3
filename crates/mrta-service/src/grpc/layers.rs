//! What surrounds each Allocator call: its key checked before its message is read, its span
//! (by the RPC conventions, continuing the client's trace), and its count and time in the
//! metrics.

use std::sync::Arc;
use std::time::Instant;

use tonic::{Request, Status};

use super::Grpc;
use crate::proto as pb;
use crate::{App, ServiceError, Tenant, metrics};

type MakeSpan = fn(&axum::http::Request<axum::body::Body>) -> tracing::Span;
type TraceLayer = tower_http::trace::TraceLayer<
    tower_http::classify::SharedClassifier<tower_http::classify::GrpcErrorsAsFailures>,
    MakeSpan,
>;

/// Counts and times a call (or a streamed event) of `method`, as REST counts its requests.
pub(super) fn counted<T>(
    method: &str,
    started: Instant,
    result: Result<T, ServiceError>,
) -> Result<T, ServiceError> {
    let (status, code) = match &result {
        Ok(_) => (200, tonic::Code::Ok),
        Err(e) => (e.status().0.as_u16(), e.grpc_code()),
    };
    metrics::observe_request(status);
    metrics::observe_rpc(method, code, started.elapsed());
    // a unary call's span gets its code (a stream's events share the stream's span)
    if method != "Stream" {
        tracing::Span::current().record("rpc.grpc.status_code", code as i32);
    }
    result
}

/// One call being answered: its method (for the metrics), its tenant, when it began.
pub(super) struct Call {
    method: &'static str,
    pub(super) tenant: Tenant,
    started: Instant,
}

impl Grpc {
    /// The call of `method`, for the tenant [`authenticated`] found.
    pub(super) fn call<T>(&self, method: &'static str, request: &Request<T>) -> Result<Call, Status> {
        let tenant = request
            .extensions()
            .get::<Tenant>()
            .cloned()
            .ok_or_else(|| Status::unauthenticated("no tenant"))?;
        Ok(Call { method, tenant, started: Instant::now() })
    }
}

/// The Allocator's methods, from the proto's own descriptor (for the metrics' labels: a name
/// a client sends is one of them, or "_OTHER").
fn method_label(name: &str) -> &str {
    static METHODS: std::sync::LazyLock<Vec<String>> = std::sync::LazyLock::new(|| {
        let set =
            <prost_types::FileDescriptorSet as prost::Message>::decode(pb::DESCRIPTOR).unwrap_or_default();
        let services = set.file.into_iter().flat_map(|f| f.service);
        services.flat_map(|s| s.method).filter_map(|m| m.name).collect()
    });
    METHODS.iter().find(|m| *m == name).map_or("_OTHER", |m| m.as_str())
}

/// Every Allocator call names its tenant by its key (`authorization: Bearer KEY` metadata),
/// checked before its message is read: without a key, or with an unknown one, the call is
/// UNAUTHENTICATED (counted as its answer). Health and reflection stay open, as /healthz is.
pub(super) async fn authenticated(
    axum::extract::State(app): axum::extract::State<Arc<App>>,
    mut req: axum::extract::Request,
    next: axum::middleware::Next,
) -> axum::response::Response {
    let Some(method) = req.uri().path().strip_prefix("/mrta.v1.Allocator/").map(method_label) else {
        return next.run(req).await;
    };
    let key = req.headers().get("authorization").and_then(|v| v.to_str().ok());
    match app.auth.authenticate(key) {
        Ok(tenant) => {
            req.extensions_mut().insert(tenant);
            next.run(req).await
        }
        Err(e) => {
            let refused = counted::<()>(method, Instant::now(), Err(e));
            Status::from(refused.unwrap_err()).into_http::<axum::body::Body>()
        }
    }
}

impl Call {
    /// The call's work through [`crate::Exec::answer`]: a slot of limits.concurrency shared
    /// with REST, or RESOURCE_EXHAUSTED at once; then the work within
    /// limits.request_timeout_ms (DEADLINE_EXCEEDED past it); counted.
    pub(super) async fn answer<T>(
        &self,
        app: &App,
        work: impl Future<Output = Result<T, ServiceError>>,
    ) -> Result<T, ServiceError> {
        counted(self.method, self.started, app.exec.answer(work).await)
    }
}

/// One SERVER span per call, as REST's, named `service/method` by the conventions and
/// continuing the client's trace (`traceparent` metadata); a failure is logged (at ERROR) only
/// for the codes REST answers with a 5xx: a client's own mistakes are not the server's errors.
pub(super) fn trace_layer() -> TraceLayer {
    use tower_http::classify::{GrpcCode as C, GrpcErrorsAsFailures, SharedClassifier};
    let clients_own = [
        C::Cancelled,
        C::InvalidArgument,
        C::NotFound,
        C::AlreadyExists,
        C::PermissionDenied,
        C::FailedPrecondition,
        C::Aborted,
        C::OutOfRange,
        C::Unimplemented,
        C::Unauthenticated,
    ];
    let classifier =
        clients_own.into_iter().fold(GrpcErrorsAsFailures::new(), |c, code| c.with_success(code));
    let span: MakeSpan = rpc_span;
    tower_http::trace::TraceLayer::new(SharedClassifier::new(classifier)).make_span_with(span)
}

/// A call's span: the Allocator's methods by name, health's and reflection's too; any other
/// path is `_OTHER` (a client's path names no span).
fn rpc_span(req: &axum::http::Request<axum::body::Body>) -> tracing::Span {
    let path = req.uri().path().trim_start_matches('/');
    let (service, method) = match path.split_once('/') {
        Some(("mrta.v1.Allocator", m)) if method_label(m) != "_OTHER" => ("mrta.v1.Allocator", m),
        Some((s, m)) if s.starts_with("grpc.") && m.len() <= 64 => (s, m),
        _ => ("_OTHER", "_OTHER"),
    };
    let span = tracing::info_span!(
        "rpc",
        otel.name = %format!("{service}/{method}"),
        otel.kind = "server",
        rpc.system = "grpc",
        rpc.service = service,
        rpc.method = method,
        rpc.grpc.status_code = tracing::field::Empty,
    );
    crate::telemetry::continue_trace(&span, req.headers());
    span
}
