//! The store behind the service ([`mrta_store`]): what [`App`] writes before it answers, and
//! how it rebuilds what it does not hold (a session, a map revision) from there. Without a
//! store (`--store memory`) none of this runs and a session lives only in memory.

use std::collections::HashMap;
use std::sync::Arc;
use std::time::Duration;

use super::maps::{public_id, tenant_key};
use super::{App, Identity, MapEntry, Served, ServiceError, Tenant};
use mrta_core::problem::Instance;
use mrta_core::session::{LogEntry, Session};
use mrta_store::{Backend, SessionRecord, Store, StoreError, now_ms};

/// The store, when there is one, and the runtime its calls run on.
pub struct Durable {
    pub store: Option<Store>,
    runtime: tokio::runtime::Handle,
}

impl Durable {
    /// On the current runtime.
    pub fn new(store: Option<Store>) -> Self {
        Self { store, runtime: tokio::runtime::Handle::current() }
    }

    /// Runs a store call to its end, lending the job's core meanwhile. Only from a blocking
    /// job, never on the async executor.
    pub fn wait<T>(
        &self,
        call: impl std::future::Future<Output = Result<T, StoreError>>,
    ) -> Result<T, ServiceError> {
        Ok(mrta_core::cores::lend_while(|| self.runtime.block_on(call))?)
    }

    /// Keeps a session's start before its id is given out, unless the store holds `limit`
    /// sessions already.
    pub fn store_session(&self, record: &SessionRecord, limit: u64) -> Result<(), ServiceError> {
        let Some(store) = &self.store else { return Ok(()) };
        if self.wait(store.session_count(None))? >= limit {
            return Err(ServiceError::Exhausted {
                message: format!("{limit} stored sessions, the limit (limits.sessions)"),
                retry_after_s: 5,
            });
        }
        self.wait(store.create_session(record))
    }

    /// Appends an accepted event to its session's log. `Ok(false)`: another replica appended
    /// first, and the caller's copy of the session is out of date.
    pub fn store_event(&self, id: &str, record: &LogEntry) -> Result<bool, ServiceError> {
        let Some(store) = &self.store else { return Ok(true) };
        match self.wait(store.append(id, record))? {
            mrta_store::Appended::Done => Ok(true),
            mrta_store::Appended::Conflict => Ok(false),
            mrta_store::Appended::Gone => Err(ServiceError::NotFound { what: "session", id: id.to_string() }),
        }
    }

    /// Forgets session `id` in the store; false when it was not there.
    pub fn unstore_session(&self, id: &str) -> Result<bool, ServiceError> {
        let Some(store) = &self.store else { return Ok(false) };
        self.wait(store.delete_session(id))
    }
}

impl App {
    /// Whether this copy of a session is the stored one, for replicas on PostgreSQL (a single
    /// server on SQLite is the store's only writer, so its copy always is). A map head that
    /// moved on another replica is registered here on the way.
    pub(super) fn is_current(&self, session: &Served) -> Result<bool, ServiceError> {
        let Some(store) = self.durable.store.as_ref().filter(|s| s.backend() == Backend::Postgres) else {
            return Ok(true);
        };
        // the tenant's own map: its upload, or the copy of a bundled map it changed (perhaps
        // on another replica)
        let key = match session.who.map.is_shared() {
            true => tenant_key(&session.who.tenant, session.who.map.public_id()),
            false => session.who.map.id.clone(),
        };
        let (seq, head) = self.durable.wait(store.latest(&session.who.id, &key))?;
        if let Some(head) = head
            && self.maps.registry.get(&key).is_none_or(|m| m.revision() != head)
        {
            self.maps.install(store, &key, head)?;
        }
        Ok(seq == session.seq())
    }

    /// Session `id` rebuilt from the store: its recorded decisions replayed, then decided by a
    /// fresh policy of the same name.
    /// Answers the session and what it keeps, in bytes.
    pub(super) fn restore(&self, id: &str) -> Result<(Served, u64), ServiceError> {
        let not_found = || ServiceError::NotFound { what: "session", id: id.to_string() };
        let store = self.durable.store.as_ref().ok_or_else(not_found)?;
        let (start, log) = self.durable.wait(store.session(id))?.ok_or_else(not_found)?;
        let started = std::time::Instant::now();
        let tenant = Tenant::named(&start.tenant);
        // the map it started on, and the tenant's copy once it changed a bundled map
        let keys = [start.map_id.clone(), tenant_key(&tenant, public_id(&start.map_id))];
        let mut revisions: HashMap<u64, Arc<MapEntry>> = HashMap::new();
        for revision in std::iter::once(start.map_revision).chain(log.iter().map(|e| e.map_revision)) {
            if let std::collections::hash_map::Entry::Vacant(slot) = revisions.entry(revision) {
                slot.insert(self.maps.revision_of(store, &keys, revision)?);
            }
        }
        let connectivity = start.spec.connectivity;
        let routing_at = |revision| revisions.get(&revision).map(|m| m.routing(connectivity).clone());
        let first_map = &revisions[&start.map_revision];
        let (footprint, _memory) = self.reserve(&start.spec, first_map, &start.policy)?;
        let instance =
            Instance::new(start.spec.clone(), first_map.routing(connectivity), &self.solver.cache)?;
        let session = Session::restore(
            instance,
            self.config.limits.session(),
            (start.map_revision, &start.first),
            &log,
            &routing_at,
            &self.solver.cache,
        )
        .map_err(|e| ServiceError::Internal(format!("session {id}: its log does not replay: {e}")))?;
        // a sampling policy goes on with a stream of its own, not the one before the restart
        let seed = start.seed ^ (log.len() as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15);
        let (name, policy) = self.solver.catalog.build(Some(&start.policy), seed)?;
        let now = self.solver.catalog.model_sha256(&name);
        if now != start.model_sha256 {
            tracing::warn!(session = id, policy = %name, "the model file changed since the session started; past decisions are kept, new ones use the new file");
        }
        let last = log.last().map_or(start.map_revision, |e| e.map_revision);
        let map = revisions[&last].clone();
        tracing::info!(
            session = id,
            events = log.len(),
            ms = started.elapsed().as_millis() as u64,
            "session restored"
        );
        let who = Identity { id: id.to_string(), tenant, map, policy_name: name };
        Ok((Served::restored(who, session, policy), footprint.resident))
    }
}

/// Forgets stored sessions idle for `ttl`, every `ttl / 4` (at most a minute), while the app
/// lives.
pub(super) async fn expire_sessions(app: std::sync::Weak<App>, ttl: Duration) {
    let mut tick =
        tokio::time::interval((ttl / 4).clamp(Duration::from_millis(100), Duration::from_secs(60)));
    loop {
        tick.tick().await;
        let Some(app) = app.upgrade() else { return };
        let Some(store) = &app.durable.store else { return };
        let cutoff = now_ms() - ttl.as_millis() as i64;
        let expired = match store.idle_since(cutoff).await {
            Ok(ids) => ids,
            Err(e) => {
                tracing::warn!(error = %e, "expiring sessions");
                continue;
            }
        };
        for id in expired {
            // the store first, as in `remove_session`: a request in between must not restore
            // the session just before its rows go
            match store.delete_session(&id).await {
                Ok(_) => app.sessions.invalidate(&id),
                Err(e) => tracing::warn!(session = %id, error = %e, "expiring a session"),
            }
        }
    }
}
