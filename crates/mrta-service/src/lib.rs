//! The allocation service: a map registry, live sessions and one-shot solves behind REST (axum,
//! [`http`]) and gRPC (tonic, [`grpc`]), two thin transports over one [`core`]: a handler
//! decodes (the wire types are [`api`]), calls one core function, and encodes.

pub mod api;
mod config;
pub mod core;
mod error;
mod grpc;
mod http;
mod listen;
pub mod metrics;
mod process_metrics;
pub mod proto;
mod server;
pub mod telemetry;
mod tls;

pub use config::{DEFAULT_STORE, Limits, MAX_BATCH, MAX_BATCH_DELAY_US, MetricsAccess, ServiceConfig};
pub use core::auth;
pub use core::{
    App, Auth, Change, DEFAULT_POLICY, Exec, HISTORY_MAX, InstanceRequest, KeyRing, MapEntry, MapRegistry,
    MapUsage, MemoryBudget, MemoryBytes, MemoryConfig, Note, QuotaConfig, Quotas, Served, SessionCreated,
    Since, Tenant, TenantQuota, Watchers, Weighed, Work, footprint,
};
pub use error::ServiceError;
pub use http::{ROUTES, UI_ROUTES, router};
pub use server::{Listeners, serve};
