//! The gRPC API (tonic; proto/mrta/v1/mrta.proto): a thin mirror of the REST handlers over the
//! same [`App`], plus gRPC health checking and server reflection.

use std::pin::Pin;
use std::sync::Arc;
use std::time::Instant;

use tokio_stream::{Stream, StreamExt};
use tonic::{Request, Response, Status, Streaming};

use crate::api::v1::Received;
use crate::api::v1::grpc::assignments;
use crate::core::calls::{self, InstanceCall};
use crate::{App, ServiceError, Tenant, metrics};

use crate::proto as pb;
use pb::allocator_server::{Allocator, AllocatorServer};

/// The Allocator service over `app`.
pub struct Grpc {
    app: Arc<App>,
    /// True once the server is shutting down: open streams end then.
    stopping: tokio::sync::watch::Receiver<bool>,
}

impl From<ServiceError> for Status {
    fn from(e: ServiceError) -> Self {
        let message = match e.field_name() {
            Some(field) => format!("{} (field {field})", e.public_message()),
            None => e.public_message(),
        };
        let mut status = Status::new(e.grpc_code(), message);
        if let Some(seconds) = e.retry_after_s() {
            // as REST's Retry-After header: seconds before a retry may succeed
            status.metadata_mut().insert("retry-after", seconds.into());
        }
        status
    }
}

/// Counts a call (or a streamed event) in the request metrics, as REST counts its requests.
fn counted<T>(result: Result<T, ServiceError>) -> Result<T, ServiceError> {
    let status = match &result {
        Ok(_) => 200,
        Err(e) => e.status().0.as_u16(),
    };
    metrics::observe_request(status);
    result
}

/// One unit of gRPC work (a call, or one event of a stream) through [`crate::Exec::answer`]:
/// a slot of limits.concurrency shared with REST, or RESOURCE_EXHAUSTED at once; then the call
/// within limits.request_timeout_ms (DEADLINE_EXCEEDED past it); counted.
async fn answered<T>(
    app: &App,
    call: impl Future<Output = Result<T, ServiceError>>,
) -> Result<T, ServiceError> {
    counted(app.exec.answer(call).await)
}

/// The tenant the interceptor ([`routes`]) found for the call.
fn tenant_of<T>(request: &Request<T>) -> Result<Tenant, Status> {
    request.extensions().get::<Tenant>().cloned().ok_or_else(|| Status::unauthenticated("no tenant"))
}

type ReplyStream = Pin<Box<dyn Stream<Item = Result<pb::EventReply, Status>> + Send>>;

#[tonic::async_trait]
impl Allocator for Grpc {
    async fn solve(&self, request: Request<pb::SolveRequest>) -> Result<Response<pb::Schedule>, Status> {
        let tenant = tenant_of(&request)?;
        let arrived = Instant::now();
        let r = request.into_inner();
        let decode = move |app: &App, _: &Tenant| {
            let search = app.config.limits.search_budget(r.budget_ms, arrived)?;
            Ok(InstanceCall { search, ..InstanceCall::try_from(r)? })
        };
        let (s, report) = answered(&self.app, calls::solve(&self.app, tenant, decode)).await?;
        Ok(Response::new(pb::Schedule { search: report.map(pb::SearchReport::from), ..s.into() }))
    }

    async fn create_session(
        &self,
        request: Request<pb::SolveRequest>,
    ) -> Result<Response<pb::SessionCreated>, Status> {
        let tenant = tenant_of(&request)?;
        let r = request.into_inner();
        let decode = move |_: &App, _: &Tenant| {
            if r.budget_ms.is_some() {
                return Err(ServiceError::invalid("budget_ms", "only Solve takes a search budget"));
            }
            InstanceCall::try_from(r)
        };
        let c = answered(&self.app, calls::create_session(&self.app, tenant, decode)).await?;
        Ok(Response::new(pb::SessionCreated {
            id: c.id,
            map_id: c.map_id,
            policy: c.policy,
            assignments: assignments(&c.assignments),
        }))
    }

    async fn forecast(
        &self,
        request: Request<pb::SessionRef>,
    ) -> Result<Response<pb::SessionForecast>, Status> {
        let tenant = tenant_of(&request)?;
        let id = request.into_inner().session_id;
        let f = answered(&self.app, calls::forecast(&self.app, tenant, id)).await?;
        Ok(Response::new(Arc::unwrap_or_clone(f).into()))
    }

    type StreamStream = ReplyStream;

    async fn stream(
        &self,
        request: Request<Streaming<pb::FleetEvent>>,
    ) -> Result<Response<Self::StreamStream>, Status> {
        let app = self.app.clone();
        let tenant = tenant_of(&request)?;
        let mut inbound = request.into_inner();
        let (tx, rx) = tokio::sync::mpsc::channel(64);
        let mut stopping = self.stopping.clone();
        tokio::spawn(async move {
            loop {
                // on shutdown the stream ends after the event in hand is answered, so a client
                // knows to re-send the rest (with their ids) to another replica
                let next = tokio::select! {
                    next = inbound.next() => Some(next),
                    _ = stopping.wait_for(|&s| s) => None,
                };
                let Some(next) = next else {
                    let _ = tx.send(Err(Status::unavailable("shutting down"))).await;
                    break;
                };
                let Some(next) = next else { break };
                let reply = match next {
                    Ok(e) => {
                        let id = e.session_id.clone();
                        let tenant = tenant.clone();
                        let result = match Received::try_from(e) {
                            Ok(r) => {
                                let call = calls::event(&app, tenant, r.session_id, r.event_id, r.event);
                                answered(&app, call).await
                            }
                            Err(e) => counted(Err(e)),
                        };
                        Ok(match result {
                            Ok(a) => pb::EventReply {
                                session_id: id,
                                assignments: assignments(&a.assignments),
                                error: None,
                                done: a.done,
                            },
                            Err(err) => {
                                let (_, code) = err.status();
                                let field = err.field_name().unwrap_or_default().to_string();
                                let message = err.public_message();
                                let retry_after_s = err.retry_after_s();
                                let current = match err {
                                    ServiceError::Stale { current, .. } => Some(current.as_ref().into()),
                                    _ => None,
                                };
                                let code = code.to_string();
                                let error = pb::Error { code, message, field, current, retry_after_s };
                                let (assignments, error) = (Vec::new(), Some(error));
                                pb::EventReply { session_id: id, assignments, error, done: false }
                            }
                        })
                    }
                    Err(status) => Err(status),
                };
                let broken = reply.is_err();
                if tx.send(reply).await.is_err() || broken {
                    break;
                }
            }
        });
        Ok(Response::new(Box::pin(tokio_stream::wrappers::ReceiverStream::new(rx))))
    }
}

/// The Allocator service, gRPC health and reflection (v1 and v1alpha: older clients such as
/// grpcio-reflection and grpcurl speak only v1alpha), as one router. Health says SERVING
/// exactly when `/readyz` says 200, and follows it.
/// One span per call, as REST's; a failure is logged (at ERROR) only for the codes REST answers
/// with a 5xx: a client's own mistakes are not the server's errors.
pub fn trace_layer() -> tower_http::trace::TraceLayer<
    tower_http::classify::SharedClassifier<tower_http::classify::GrpcErrorsAsFailures>,
> {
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
    tower_http::trace::TraceLayer::new(SharedClassifier::new(classifier))
        .make_span_with(crate::http::request_span())
}

pub async fn routes(
    app: Arc<App>,
    stopping: tokio::sync::watch::Receiver<bool>,
) -> Result<tonic::service::Routes, Box<dyn std::error::Error + Send + Sync>> {
    let (reporter, health) = tonic_health::server::health_reporter();
    let mut ready = app.maps.watch_ready();
    tokio::spawn(async move {
        loop {
            let status = if *ready.borrow_and_update() {
                tonic_health::ServingStatus::Serving
            } else {
                tonic_health::ServingStatus::NotServing
            };
            // the whole server ("", what probes ask without a service name) and the Allocator
            for service in ["", "mrta.v1.Allocator"] {
                reporter.set_service_status(service, status).await;
            }
            if ready.changed().await.is_err() {
                break;
            }
        }
    });
    let reflection = || {
        tonic_reflection::server::Builder::configure().register_encoded_file_descriptor_set(pb::DESCRIPTOR)
    };
    let (v1, v1alpha) = (reflection().build_v1()?, reflection().build_v1alpha()?);
    // every Allocator call names its tenant by its key (`authorization: Bearer KEY`
    // metadata); health and reflection stay open, as /healthz is
    let keys = app.clone();
    let authenticate = move |mut request: Request<()>| {
        let value = request.metadata().get("authorization").and_then(|v| v.to_str().ok());
        let tenant = counted(keys.auth.authenticate(value))?;
        request.extensions_mut().insert(tenant);
        Ok(request)
    };
    let allocator = AllocatorServer::with_interceptor(Grpc { app, stopping }, authenticate);
    let routes = tonic::service::Routes::new(allocator);
    Ok(routes.add_service(health).add_service(v1).add_service(v1alpha))
}
