//! The gRPC API (tonic; proto/mrta/v1/mrta.proto): a call for each REST route (the pairs are
//! tested against openapi.yaml), each the same [`calls`] function as REST's handler, plus gRPC
//! health checking and server reflection (which lists health too).

use std::pin::Pin;
use std::sync::Arc;
use std::time::Instant;

use tokio_stream::{Stream, StreamExt};
use tonic::{Request, Response, Status, Streaming};

use crate::api::v1::grpc::assignments;
use crate::api::v1::{Received, views};
use crate::core::calls::{self, InstanceCall};
use crate::{App, ServiceError, Tenant};

use crate::proto as pb;
use pb::allocator_server::{Allocator, AllocatorServer};

mod layers;
use layers::{authenticated, counted, trace_layer};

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

type ReplyStream = Pin<Box<dyn Stream<Item = Result<pb::EventReply, Status>> + Send>>;

#[tonic::async_trait]
impl Allocator for Grpc {
    async fn solve(&self, request: Request<pb::SolveRequest>) -> Result<Response<pb::Schedule>, Status> {
        let call = self.call("Solve", &request)?;
        let tenant = call.tenant.clone();
        let arrived = Instant::now();
        let r = request.into_inner();
        let decode = move |app: &App, _: &Tenant| {
            let search = app.config.limits.search_budget(r.budget_ms, arrived)?;
            Ok(InstanceCall { search, ..InstanceCall::try_from(r)? })
        };
        let (s, report) = call.answer(&self.app, calls::solve(&self.app, tenant, decode)).await?;
        Ok(Response::new(pb::Schedule { search: report.map(pb::SearchReport::from), ..s.into() }))
    }

    async fn create_session(
        &self,
        request: Request<pb::SolveRequest>,
    ) -> Result<Response<pb::SessionCreated>, Status> {
        let call = self.call("CreateSession", &request)?;
        let tenant = call.tenant.clone();
        let r = request.into_inner();
        let decode = move |_: &App, _: &Tenant| {
            if r.budget_ms.is_some() {
                return Err(ServiceError::invalid("budget_ms", "only Solve takes a search budget"));
            }
            InstanceCall::try_from(r)
        };
        let c = call.answer(&self.app, calls::create_session(&self.app, tenant, decode)).await?;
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
        let call = self.call("Forecast", &request)?;
        let tenant = call.tenant.clone();
        let id = request.into_inner().session_id;
        let f = call.answer(&self.app, calls::forecast(&self.app, tenant, id)).await?;
        Ok(Response::new(Arc::unwrap_or_clone(f).into()))
    }

    async fn list_maps(
        &self,
        request: Request<pb::ListMapsRequest>,
    ) -> Result<Response<pb::MapList>, Status> {
        let call = self.call("ListMaps", &request)?;
        let tenant = call.tenant.clone();
        let maps = call.answer(&self.app, async { Ok(self.app.maps.registry.list(&tenant)) }).await?;
        Ok(Response::new(pb::MapList { maps: maps.into_iter().map(Into::into).collect() }))
    }

    async fn upload_map(
        &self,
        request: Request<pb::UploadMapRequest>,
    ) -> Result<Response<pb::MapUploaded>, Status> {
        let call = self.call("UploadMap", &request)?;
        let tenant = call.tenant.clone();
        let r = request.into_inner();
        let (entry, created) =
            call.answer(&self.app, calls::upload_map(&self.app, tenant, r.map_id, r.text)).await?;
        let map = Some(self.app.maps.registry.info(&entry).into());
        Ok(Response::new(pb::MapUploaded { map, created }))
    }

    async fn get_map(&self, request: Request<pb::MapRef>) -> Result<Response<pb::MapInfo>, Status> {
        let call = self.call("GetMap", &request)?;
        let tenant = call.tenant.clone();
        let id = request.into_inner().map_id;
        let entry = call.answer(&self.app, calls::map(&self.app, tenant, id)).await?;
        Ok(Response::new(self.app.maps.registry.info(&entry).into()))
    }

    async fn delete_map(&self, request: Request<pb::MapRef>) -> Result<Response<pb::Deleted>, Status> {
        let call = self.call("DeleteMap", &request)?;
        let tenant = call.tenant.clone();
        let id = request.into_inner().map_id;
        call.answer(&self.app, calls::delete_map(&self.app, tenant, id)).await?;
        Ok(Response::new(pb::Deleted {}))
    }

    async fn list_policies(
        &self,
        request: Request<pb::ListPoliciesRequest>,
    ) -> Result<Response<pb::PolicyList>, Status> {
        let call = self.call("ListPolicies", &request)?;
        let catalog = &self.app.solver.catalog;
        let policies = call.answer(&self.app, async { Ok(catalog.list()) }).await?;
        let policies = policies.into_iter().map(|p| pb::Policy::from(views::PolicyInfo::from(p))).collect();
        let (default, session_default) = (catalog.default_policy().to_string(), self.app.session_policy());
        Ok(Response::new(pb::PolicyList { default, policies, session_default }))
    }

    async fn list_sessions(
        &self,
        request: Request<pb::ListSessionsRequest>,
    ) -> Result<Response<pb::SessionList>, Status> {
        let call = self.call("ListSessions", &request)?;
        let tenant = call.tenant.clone();
        let sessions = call.answer(&self.app, calls::sessions_of(&self.app, tenant)).await?;
        Ok(Response::new(pb::SessionList { sessions: sessions.into_iter().map(Into::into).collect() }))
    }

    async fn get_session(
        &self,
        request: Request<pb::SessionRef>,
    ) -> Result<Response<pb::SessionState>, Status> {
        let call = self.call("GetSession", &request)?;
        let tenant = call.tenant.clone();
        let id = request.into_inner().session_id;
        let view = call.answer(&self.app, calls::view(&self.app, tenant, id)).await?;
        Ok(Response::new(view.into()))
    }

    async fn delete_session(
        &self,
        request: Request<pb::SessionRef>,
    ) -> Result<Response<pb::Deleted>, Status> {
        let call = self.call("DeleteSession", &request)?;
        let tenant = call.tenant.clone();
        let id = request.into_inner().session_id;
        call.answer(&self.app, calls::remove_session(&self.app, tenant, id)).await?;
        Ok(Response::new(pb::Deleted {}))
    }

    async fn get_routes(
        &self,
        request: Request<pb::SessionRef>,
    ) -> Result<Response<pb::SessionRoutes>, Status> {
        let call = self.call("GetRoutes", &request)?;
        let tenant = call.tenant.clone();
        let id = request.into_inner().session_id;
        let routes = call.answer(&self.app, calls::routes(&self.app, tenant, id)).await?;
        Ok(Response::new(routes.into()))
    }

    async fn get_session_map(
        &self,
        request: Request<pb::SessionRef>,
    ) -> Result<Response<pb::SessionGrid>, Status> {
        let call = self.call("GetSessionMap", &request)?;
        let tenant = call.tenant.clone();
        let id = request.into_inner().session_id;
        let grid = call.answer(&self.app, calls::session_map(&self.app, tenant, id)).await?;
        Ok(Response::new(grid.into()))
    }

    type WatchStream = Pin<Box<dyn Stream<Item = Result<pb::SessionChange, Status>> + Send>>;

    async fn watch(&self, request: Request<pb::WatchRequest>) -> Result<Response<Self::WatchStream>, Status> {
        let call = self.call("Watch", &request)?;
        let tenant = call.tenant.clone();
        let r = request.into_inner();
        let id = r.session_id.clone();
        let since = crate::Since { seen: r.last_seq, history: r.history.into() };
        let notes = call.answer(&self.app, calls::watch(&self.app, tenant, r.session_id, since)).await?;
        let changes = tokio_stream::wrappers::ReceiverStream::new(notes)
            .map(move |note| Ok(crate::api::v1::grpc::session_change(&id, note)));
        Ok(Response::new(Box::pin(changes)))
    }

    type StreamStream = ReplyStream;

    async fn stream(
        &self,
        request: Request<Streaming<pb::FleetEvent>>,
    ) -> Result<Response<Self::StreamStream>, Status> {
        let app = self.app.clone();
        let tenant = self.call("Stream", &request)?.tenant;
        let mut inbound = request.into_inner();
        let (tx, rx) = tokio::sync::mpsc::channel(64);
        let mut stopping = self.stopping.clone();
        // each event's spans (the event, its decisions) are children of the stream's
        let stream_span = tracing::Span::current();
        let feed = async move {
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
                        let started = Instant::now();
                        let result = match Received::try_from(e) {
                            Ok(r) => {
                                app.exec
                                    .answer(calls::event(&app, tenant, r.session_id, r.event_id, r.event))
                                    .await
                            }
                            Err(e) => Err(e),
                        };
                        let result = counted("Stream", started, result);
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
        };
        tokio::spawn(tracing::Instrument::instrument(feed, stream_span));
        Ok(Response::new(Box::pin(tokio_stream::wrappers::ReceiverStream::new(rx))))
    }
}

/// gRPC health for the whole server ("", what probes ask without a service name) and the
/// Allocator: SERVING when `ready`.
async fn report_health(reporter: &tonic_health::server::HealthReporter, ready: bool) {
    let status =
        if ready { tonic_health::ServingStatus::Serving } else { tonic_health::ServingStatus::NotServing };
    for service in ["", "mrta.v1.Allocator"] {
        reporter.set_service_status(service, status).await;
    }
}

/// The Allocator service, gRPC health and reflection (v1 and v1alpha: older clients such as
/// grpcio-reflection and grpcurl speak only v1alpha), as one router. Health says SERVING
/// exactly when `/readyz` says 200, and follows it.
pub async fn router(
    app: Arc<App>,
    stopping: tokio::sync::watch::Receiver<bool>,
) -> Result<axum::Router, Box<dyn std::error::Error + Send + Sync>> {
    let (reporter, health) = tonic_health::server::health_reporter();
    let mut ready = app.maps.watch_ready();
    // the first status is in place before the router serves: a probe that comes at once gets
    // NOT_SERVING, never "service not registered"
    let now = *ready.borrow_and_update();
    report_health(&reporter, now).await;
    tokio::spawn(async move {
        while ready.changed().await.is_ok() {
            let now = *ready.borrow_and_update();
            report_health(&reporter, now).await;
        }
    });
    let reflection = || {
        tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(pb::DESCRIPTOR)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
    };
    let (v1, v1alpha) = (reflection().build_v1()?, reflection().build_v1alpha()?);
    let allocator = AllocatorServer::new(Grpc { app: app.clone(), stopping });
    let routes =
        tonic::service::Routes::new(allocator).add_service(health).add_service(v1).add_service(v1alpha);
    Ok(routes
        .prepare()
        .into_axum_router()
        .layer(axum::middleware::from_fn_with_state(app, authenticated))
        .layer(trace_layer()))
}
