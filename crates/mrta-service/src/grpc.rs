//! The gRPC API (tonic; proto/mrta/v1/mrta.proto): a thin mirror of the REST handlers over the
//! same [`App`], plus gRPC health checking and server reflection.

use std::pin::Pin;
use std::sync::Arc;
use std::time::Instant;

use tokio_stream::{Stream, StreamExt};
use tonic::{Request, Response, Status, Streaming};

use super::{App, ServiceError, Tenant, Weighed, Work, metrics};
use mrta_core::fleet::{Assignment, Event, Forecast};
use mrta_core::map::{Cell, Connectivity};
use mrta_core::policy::SearchReport;
use mrta_core::problem::{InstanceSpec, Robot, Task};
use mrta_core::sim::Schedule;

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

fn cell(c: Option<pb::Cell>, field: String) -> Result<Cell, ServiceError> {
    c.map(|c| Cell::new(c.x, c.y)).ok_or_else(|| ServiceError::invalid(field, "missing"))
}

fn robot(r: pb::Robot, field: &str) -> Result<Robot, ServiceError> {
    Ok(Robot { id: r.id, cell: cell(r.cell, format!("{field}.cell"))?, capacity: r.capacity })
}

fn task(t: pb::Task, field: &str) -> Result<Task, ServiceError> {
    Ok(Task {
        id: t.id,
        cell: cell(t.cell, format!("{field}.cell"))?,
        workload: t.workload,
        payload: t.payload as usize,
        deadline: t.deadline,
        robots: allowed(t.robots),
        priority: t.priority.unwrap_or(1.0),
    })
}

/// A task's `robots` list as the JSON says it: proto3 cannot tell an empty list from none, and
/// an empty list means any robot.
fn allowed(robots: Vec<String>) -> Option<Vec<String>> {
    (!robots.is_empty()).then_some(robots)
}

/// The request as the instance JSON would say it.
fn spec(r: pb::SolveRequest) -> Result<(String, Option<String>, u64, InstanceSpec), ServiceError> {
    let connectivity = match r.connectivity {
        0 | 8 => Connectivity::Eight,
        4 => Connectivity::Four,
        other => return Err(ServiceError::invalid("connectivity", format!("must be 4 or 8, got {other}"))),
    };
    let robots = (r.robots.into_iter().enumerate())
        .map(|(i, rb)| robot(rb, &format!("robots[{i}]")))
        .collect::<Result<Vec<_>, ServiceError>>()?;
    let tasks = (r.tasks.into_iter().enumerate())
        .map(|(i, t)| task(t, &format!("tasks[{i}]")))
        .collect::<Result<Vec<_>, ServiceError>>()?;
    let spec = InstanceSpec {
        map: r.map_id.clone(),
        connectivity,
        speed: r.speed,
        payload_types: r.payload_types as usize,
        robots,
        tasks,
        distances: None,
    };
    let policy = (!r.policy.is_empty()).then_some(r.policy);
    Ok((r.map_id, policy, r.seed, spec))
}

fn schedule(s: Schedule) -> pb::Schedule {
    pb::Schedule {
        policy: s.policy,
        robots: (s.robots.into_iter())
            .map(|p| pb::RobotPlan {
                id: p.id,
                visits: (p.visits.into_iter())
                    .map(|v| pb::Visit {
                        task: v.task,
                        arrive: v.arrive,
                        start: v.start,
                        finish: v.finish,
                        on_time: v.on_time,
                    })
                    .collect(),
            })
            .collect(),
        unassigned: s.unassigned,
        success: s.success as u64,
        tasks: s.tasks as u64,
        success_rate: s.success_rate,
        weighted_success_rate: s.weighted_success_rate,
        reward: s.reward,
        search: None,
    }
}

fn search(r: SearchReport) -> pb::SearchReport {
    pb::SearchReport {
        budget_ms: r.budget_ms,
        spent_ms: r.spent_ms,
        attempts: (r.attempts.into_iter())
            .map(|a| pb::Attempt {
                method: a.method,
                success: a.success as u64,
                reward: a.reward,
                at_ms: a.at_ms,
                weighted_success_rate: a.weighted_success_rate,
                ms: a.ms,
            })
            .collect(),
        best: r.best as u32,
        cancelled: (r.cancelled.into_iter()).map(|c| pb::Cancelled { method: c.method, ms: c.ms }).collect(),
    }
}

fn forecast(f: Forecast) -> pb::SessionForecast {
    pb::SessionForecast {
        policy: f.policy,
        tasks: (f.tasks.into_iter())
            .map(|t| pb::TaskForecast {
                task: t.task,
                robot: t.robot,
                arrive: t.arrive,
                finish: t.finish,
                deadline: t.deadline,
                on_time: t.on_time,
                slack: t.slack,
            })
            .collect(),
        robots: (f.robots.into_iter())
            .map(|r| pb::RobotForecast {
                robot: r.robot,
                current: r.current,
                sequence: r.sequence,
                free_at: r.free_at,
            })
            .collect(),
        on_time: f.on_time as u64,
        late: f.late as u64,
        unassigned: f.unassigned,
    }
}

fn assignment(a: Assignment) -> pb::Assignment {
    pb::Assignment {
        robot: a.robot,
        task: a.task,
        time: a.time,
        arrive: a.arrive,
        finish: a.finish,
        on_time: a.on_time,
    }
}

/// The event as the REST body would say it.
fn event(e: pb::FleetEvent) -> Result<Received, ServiceError> {
    use pb::fleet_event::Event as E;
    let cells = |cs: Vec<pb::Cell>| cs.into_iter().map(|c| Cell::new(c.x, c.y)).collect();
    let event = match e.event {
        Some(E::Idle(i)) => {
            let cell = i.cell.map(|c| Cell::new(c.x, c.y));
            Event::Idle { robot: i.robot, time: i.time, cell, finished: i.finished }
        }
        Some(E::TaskAdded(a)) => {
            let t = a.task.ok_or_else(|| ServiceError::invalid("task", "missing"))?;
            Event::TaskAdded { time: a.time, task: task(t, "task")? }
        }
        Some(E::TaskCancelled(c)) => Event::TaskCancelled { time: c.time, task: c.task },
        Some(E::RobotJoined(j)) => {
            let r = j.robot.ok_or_else(|| ServiceError::invalid("robot", "missing"))?;
            Event::RobotJoined { time: j.time, robot: robot(r, "robot")? }
        }
        Some(E::RobotLeft(l)) => Event::RobotLeft { time: l.time, robot: l.robot },
        Some(E::CapacityChanged(c)) => {
            Event::CapacityChanged { time: c.time, robot: c.robot, capacity: c.capacity }
        }
        Some(E::CellsChanged(c)) => {
            Event::CellsChanged { time: c.time, blocked: cells(c.blocked), freed: cells(c.freed) }
        }
        Some(E::TaskConstraintsChanged(c)) => Event::TaskConstraintsChanged {
            time: c.time,
            task: c.task,
            robots: allowed(c.robots),
            priority: c.priority.unwrap_or(1.0),
        },
        None => return Err(ServiceError::invalid("event", "missing: one of the FleetEvent kinds")),
    };
    Ok(Received { session_id: e.session_id, event_id: e.event_id, event })
}

/// A streamed event as the core takes it.
struct Received {
    session_id: String,
    event_id: Option<String>,
    event: Event,
}

/// One unit of gRPC work (a call, or one event of a stream) through [`super::Exec::call`]: a
/// slot of limits.concurrency shared with REST, or RESOURCE_EXHAUSTED at once; then the work off
/// the executor within limits.request_timeout_ms (DEADLINE_EXCEEDED past it); counted.
async fn guarded<T: Send + 'static>(
    app: &Arc<App>,
    parsed: Result<impl FnOnce(&App) -> Result<T, ServiceError> + Send + 'static, ServiceError>,
    work: Work,
) -> Result<T, ServiceError> {
    let worker = app.clone();
    let result = match parsed {
        Ok(f) => app.exec.call(work, move || f(&worker)).await,
        Err(e) => Err(e),
    };
    counted(result)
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
        let budget = self.app.config.limits.search_budget(request.get_ref().budget_ms, Instant::now());
        let weigh = budget.and_then(|budget| Ok((budget, spec(request.into_inner())?))).map(
            |(search, (map_id, policy, seed, spec))| {
                move |app: &App| Ok(Weighed { search, ..app.weigh(&tenant, &map_id, policy, seed, spec)? })
            },
        );
        let w = guarded(&self.app, weigh, Work::Decision).await?;
        let (s, report) =
            guarded(&self.app, Ok(move |app: &App| app.solve(app.prepare(w)?)), Work::Bulk).await?;
        Ok(Response::new(pb::Schedule { search: report.map(search), ..schedule(s) }))
    }

    async fn create_session(
        &self,
        request: Request<pb::SolveRequest>,
    ) -> Result<Response<pb::SessionCreated>, Status> {
        let tenant = tenant_of(&request)?;
        if request.get_ref().budget_ms.is_some() {
            let why = "only Solve takes a search budget";
            return Err(ServiceError::invalid("budget_ms", why).into());
        }
        let weigh = spec(request.into_inner()).map(|(map_id, policy, seed, spec)| {
            move |app: &App| {
                app.admit_session(&tenant)?;
                app.weigh(&tenant, &map_id, policy, seed, spec)
            }
        });
        let w = guarded(&self.app, weigh, Work::Decision).await?;
        let c =
            guarded(&self.app, Ok(move |app: &App| app.create_session(app.prepare(w)?)), Work::Bulk).await?;
        Ok(Response::new(pb::SessionCreated {
            id: c.id,
            map_id: c.map_id,
            policy: c.policy,
            assignments: c.assignments.into_iter().map(assignment).collect(),
        }))
    }

    async fn forecast(
        &self,
        request: Request<pb::SessionRef>,
    ) -> Result<Response<pb::SessionForecast>, Status> {
        let tenant = tenant_of(&request)?;
        let id = request.into_inner().session_id;
        let f = guarded(&self.app, Ok(move |app: &App| app.forecast(&tenant, &id)), Work::Bulk).await?;
        Ok(Response::new(forecast(std::sync::Arc::unwrap_or_clone(f))))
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
                        let job = event(e)
                            .map(|r| move |app: &App| app.event(&tenant, &r.session_id, r.event_id, r.event));
                        let result = guarded(&app, job, Work::Decision).await;
                        Ok(match result {
                            Ok(a) => pb::EventReply {
                                session_id: id,
                                assignments: a.into_iter().map(assignment).collect(),
                                error: None,
                            },
                            Err(err) => {
                                let (_, code) = err.status();
                                let field = err.field_name().unwrap_or_default().to_string();
                                let message = err.public_message();
                                let retry_after_s = err.retry_after_s();
                                let current = match err {
                                    ServiceError::Stale { current, .. } => Some(assignment(*current)),
                                    _ => None,
                                };
                                let code = code.to_string();
                                let error = pb::Error { code, message, field, current, retry_after_s };
                                pb::EventReply { session_id: id, assignments: Vec::new(), error: Some(error) }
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
pub async fn routes(
    app: Arc<App>,
    stopping: tokio::sync::watch::Receiver<bool>,
) -> Result<tonic::service::Routes, Box<dyn std::error::Error + Send + Sync>> {
    let (reporter, health) = tonic_health::server::health_reporter();
    let mut ready = app.watch_ready();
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
