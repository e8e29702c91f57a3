//! The gRPC API (tonic; proto/mrta/v1/mrta.proto): a thin mirror of the REST handlers over the
//! same [`App`], plus gRPC health checking and server reflection.

use std::pin::Pin;
use std::sync::Arc;

use tokio_stream::{Stream, StreamExt};
use tonic::{Request, Response, Status, Streaming};

use super::rest::{Work, blocking};
use super::{App, Assignment, Event, ServiceError};
use crate::map::{Cell, Connectivity};
use crate::problem::{InstanceSpec, Robot, Task};
use crate::sim::Schedule;

/// The generated messages and service traits.
pub mod pb {
    tonic::include_proto!("mrta.v1");
    /// For server reflection.
    pub const DESCRIPTOR: &[u8] = tonic::include_file_descriptor_set!("mrta_descriptor");
}

use pb::allocator_server::{Allocator, AllocatorServer};

/// The Allocator service over `app`.
pub struct Grpc {
    app: Arc<App>,
}

impl From<ServiceError> for Status {
    fn from(e: ServiceError) -> Self {
        let message = match e.field_name() {
            Some(field) => format!("{} (field {field})", e.public_message()),
            None => e.public_message(),
        };
        Status::new(e.grpc_code(), message)
    }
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
    })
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

/// The gRPC request for an instance (its `map` field names the map id).
pub fn request(spec: &InstanceSpec, policy: Option<&str>) -> pb::SolveRequest {
    let cell = |c: Cell| Some(pb::Cell { x: c.x, y: c.y });
    pb::SolveRequest {
        map_id: spec.map.clone(),
        policy: policy.unwrap_or_default().to_string(),
        seed: 0,
        connectivity: u32::from(u8::from(spec.connectivity)),
        speed: spec.speed,
        payload_types: spec.payload_types as u32,
        robots: (spec.robots.iter())
            .map(|r| pb::Robot { id: r.id.clone(), cell: cell(r.cell), capacity: r.capacity.clone() })
            .collect(),
        tasks: (spec.tasks.iter())
            .map(|t| pb::Task {
                id: t.id.clone(),
                cell: cell(t.cell),
                workload: t.workload,
                payload: t.payload as u32,
                deadline: t.deadline,
            })
            .collect(),
    }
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
        reward: s.reward,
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
fn event(e: pb::FleetEvent) -> Result<(String, Event), ServiceError> {
    use pb::fleet_event::Event as E;
    let cells = |cs: Vec<pb::Cell>| cs.into_iter().map(|c| Cell::new(c.x, c.y)).collect();
    let event = match e.event {
        Some(E::Idle(i)) => {
            Event::Idle { robot: i.robot, time: i.time, cell: i.cell.map(|c| Cell::new(c.x, c.y)) }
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
        None => return Err(ServiceError::invalid("event", "missing: one of the FleetEvent kinds")),
    };
    Ok((e.session_id, event))
}

/// One unit of gRPC work (a call, or one event of a stream): a slot of limits.concurrency,
/// shared with REST, or RESOURCE_EXHAUSTED at once; then the work off the executor, within
/// limits.request_timeout_ms (DEADLINE_EXCEEDED past it).
async fn guarded<T: Send + 'static>(
    app: &Arc<App>,
    work: Work,
    f: impl FnOnce(&App) -> Result<T, ServiceError> + Send + 'static,
) -> Result<T, ServiceError> {
    let _slot = app.admit()?;
    let worker = app.clone();
    let job = blocking(app, work, move || f(&worker));
    tokio::time::timeout(app.config.limits.request_timeout(), job).await.map_err(|_| super::too_slow())?
}

type ReplyStream = Pin<Box<dyn Stream<Item = Result<pb::EventReply, Status>> + Send>>;

#[tonic::async_trait]
impl Allocator for Grpc {
    async fn solve(&self, request: Request<pb::SolveRequest>) -> Result<Response<pb::Schedule>, Status> {
        let (map_id, policy, seed, spec) = spec(request.into_inner())?;
        let s =
            guarded(&self.app, Work::Bulk, move |app| app.solve(app.prepare(&map_id, policy, seed, spec)?))
                .await?;
        Ok(Response::new(schedule(s)))
    }

    async fn create_session(
        &self,
        request: Request<pb::SolveRequest>,
    ) -> Result<Response<pb::SessionCreated>, Status> {
        let (map_id, policy, seed, spec) = spec(request.into_inner())?;
        let c = guarded(&self.app, Work::Bulk, move |app| {
            app.create_session(app.prepare(&map_id, policy, seed, spec)?)
        })
        .await?;
        Ok(Response::new(pb::SessionCreated {
            id: c.id,
            map_id: c.map_id,
            policy: c.policy,
            assignments: c.assignments.into_iter().map(assignment).collect(),
        }))
    }

    type StreamStream = ReplyStream;

    async fn stream(
        &self,
        request: Request<Streaming<pb::FleetEvent>>,
    ) -> Result<Response<Self::StreamStream>, Status> {
        let app = self.app.clone();
        let mut inbound = request.into_inner();
        let (tx, rx) = tokio::sync::mpsc::channel(64);
        tokio::spawn(async move {
            while let Some(next) = inbound.next().await {
                let reply = match next {
                    Ok(e) => {
                        let id = e.session_id.clone();
                        let result = match event(e) {
                            Ok((sid, ev)) => {
                                guarded(&app, Work::Decision, move |app| app.event(&sid, ev)).await
                            }
                            Err(err) => Err(err),
                        };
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
                                pb::EventReply {
                                    session_id: id,
                                    assignments: Vec::new(),
                                    error: Some(pb::Error { code: code.to_string(), message, field }),
                                }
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

/// The Allocator service, gRPC health (reporting it serving) and reflection, as one router.
pub async fn routes(
    app: Arc<App>,
) -> Result<tonic::service::Routes, Box<dyn std::error::Error + Send + Sync>> {
    let (reporter, health) = tonic_health::server::health_reporter();
    reporter.set_serving::<AllocatorServer<Grpc>>().await;
    let reflection = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(pb::DESCRIPTOR)
        .build_v1()?;
    let mut routes = tonic::service::Routes::new(AllocatorServer::new(Grpc { app }));
    routes = routes.add_service(health).add_service(reflection);
    Ok(routes)
}
