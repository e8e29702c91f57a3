//! What the transports call: one async function per request, which runs each of its steps on
//! the cores the step needs (checks and decisions on a decision core, distances and whole
//! episodes on a bulk one). Scheduling happens here, once, for REST and gRPC alike; around a
//! call, a transport admits the request and bounds its time ([`super::Exec::answer`]).

use std::sync::Arc;

use mrta_core::fleet::{Event, Forecast};
use mrta_core::policy::{Budget, SearchReport};
use mrta_core::problem::InstanceSpec;
use mrta_core::sim::Schedule;

use super::{Answered, App, HISTORY_MAX, MapEntry, Note, SessionCreated, Since, Tenant, Weighed, Work};
use crate::ServiceError;
use crate::api::v1::views::{Routes, SessionMap, SessionSummary, SessionView};

type Result<T> = std::result::Result<T, ServiceError>;

/// An instance request as a transport decoded it.
pub struct InstanceCall {
    pub map_id: String,
    pub policy: Option<String>,
    pub seed: u64,
    /// The instance, its `map` naming the map id.
    pub spec: InstanceSpec,
    /// A solve's search budget (none: run the policy once).
    pub search: Option<Budget>,
}

/// How a transport decodes an instance request: run on a decision core (a large body is CPU
/// work), with the service at hand to check what decoding depends on (the map exists, the
/// search budget's limits).
pub trait Decode: FnOnce(&App, &Tenant) -> Result<InstanceCall> + Send + 'static {}

impl<F: FnOnce(&App, &Tenant) -> Result<InstanceCall> + Send + 'static> Decode for F {}

/// Decodes and weighs an instance request on a decision core: cheap, so a request the limits
/// or the budget cannot take is refused before it waits for a bulk core.
async fn weighed(app: &Arc<App>, tenant: Tenant, session: bool, decode: impl Decode) -> Result<Weighed> {
    on(app, Work::Decision, move |app| {
        if session {
            app.admit_session(&tenant)?;
        }
        let call = decode(app, &tenant)?;
        let default = match session {
            true => app.session_policy(),
            false => app.solver.catalog.default_policy().to_string(),
        };
        let weighed = app.weigh(&tenant, &call.map_id, call.policy, &default, call.seed, call.spec)?;
        Ok(Weighed { search: call.search, ..weighed })
    })
    .await
}

/// `f` on the pool, as `work`.
async fn on<T: Send + 'static>(
    app: &Arc<App>,
    work: Work,
    f: impl FnOnce(&App) -> Result<T> + Send + 'static,
) -> Result<T> {
    let worker = app.clone();
    app.exec.blocking(work, move || f(&worker)).await
}

/// The schedule of an instance, and with a search budget how the search went.
pub async fn solve(
    app: &Arc<App>,
    tenant: Tenant,
    decode: impl Decode,
) -> Result<(Schedule, Option<SearchReport>)> {
    let w = weighed(app, tenant, false, decode).await?;
    on(app, Work::Bulk, move |app| app.solver.solve(app.solver.prepare(w)?)).await
}

/// A new session, within the tenant's sessions quota, and its first assignments.
pub async fn create_session(app: &Arc<App>, tenant: Tenant, decode: impl Decode) -> Result<SessionCreated> {
    let w = weighed(app, tenant, true, decode).await?;
    on(app, Work::Bulk, move |app| app.create_session(app.solver.prepare(w)?)).await
}

/// What session `id` answers `event` (the client's `event_id` makes it safe to retry).
pub async fn event(
    app: &Arc<App>,
    tenant: Tenant,
    id: String,
    event_id: Option<String>,
    event: Event,
) -> Result<Answered> {
    on(app, Work::Decision, move |app| app.event(&tenant, &id, event_id, event)).await
}

pub async fn remove_session(app: &Arc<App>, tenant: Tenant, id: String) -> Result<()> {
    on(app, Work::Decision, move |app| app.remove_session(&tenant, &id)).await
}

/// Registers a map from its MovingAI text (parsing is CPU work, and the store keeps the map
/// before it is acknowledged); true when it is new.
pub async fn upload_map(
    app: &Arc<App>,
    tenant: Tenant,
    id: Option<String>,
    text: Vec<u8>,
) -> Result<(Arc<MapEntry>, bool)> {
    on(app, Work::Bulk, move |app| {
        let text = std::str::from_utf8(&text)
            .map_err(|_| ServiceError::invalid("body", "MovingAI map text must be UTF-8"))?;
        app.upload_map(&tenant, id.as_deref(), text)
    })
    .await
}

/// Deletes `tenant`'s map `id`, or resets its copy of a bundled one.
pub async fn delete_map(app: &Arc<App>, tenant: Tenant, id: String) -> Result<()> {
    on(app, Work::Decision, move |app| app.delete_map(&tenant, &id)).await
}

/// Map `id` (one another replica keeps is looked up in the store).
pub async fn map(app: &Arc<App>, tenant: Tenant, id: String) -> Result<Arc<MapEntry>> {
    on(app, Work::Decision, move |app| app.maps.find(&tenant, &id)).await
}

pub async fn sessions_of(app: &Arc<App>, tenant: Tenant) -> Result<Vec<SessionSummary>> {
    on(app, Work::Bulk, move |app| app.sessions_of(&tenant)).await
}

// a session's lock is a blocking one: reads take it on the pool, never on the executor

pub async fn view(app: &Arc<App>, tenant: Tenant, id: String) -> Result<SessionView> {
    on(app, Work::Decision, move |app| app.view(&tenant, &id)).await
}

pub async fn forecast(app: &Arc<App>, tenant: Tenant, id: String) -> Result<Arc<Forecast>> {
    on(app, Work::Bulk, move |app| app.forecast(&tenant, &id)).await
}

pub async fn routes(app: &Arc<App>, tenant: Tenant, id: String) -> Result<Routes> {
    on(app, Work::Decision, move |app| app.routes(&tenant, &id)).await
}

pub async fn session_map(app: &Arc<App>, tenant: Tenant, id: String) -> Result<SessionMap> {
    on(app, Work::Decision, move |app| app.session_map(&tenant, &id)).await
}

/// Session `id`'s changes for a viewer, from `since` on ([`Note`]s).
pub async fn watch(
    app: &Arc<App>,
    tenant: Tenant,
    id: String,
    since: Since,
) -> Result<tokio::sync::mpsc::Receiver<Note>> {
    if since.history > HISTORY_MAX {
        let message = format!("must be 0 to {HISTORY_MAX}, not {}", since.history);
        return Err(ServiceError::invalid("history", message));
    }
    let viewer = {
        let (tenant, id) = (tenant.clone(), id.clone());
        on(app, Work::Decision, move |app| app.watch(&tenant, &id)).await?
    };
    Ok(super::follow::start(app.clone(), (tenant, id), viewer, since))
}

/// The number of session `id`'s last accepted event.
pub async fn seq_of(app: &Arc<App>, tenant: Tenant, id: String) -> Result<u64> {
    on(app, Work::Decision, move |app| app.seq_of(&tenant, &id)).await
}
