//! The store behind the service ([`mrta_store`]): what [`App`] writes before it answers, and
//! how it rebuilds what it does not hold (a session, a map revision) from there. Without a
//! store (`--store memory`) none of this runs and a session lives only in memory.

use std::collections::HashMap;
use std::sync::Arc;
use std::time::Duration;

use super::maps::{MapKeys, public_id, tenant_key};
use super::{App, Identity, MapEntry, Served, ServiceError, Tenant};
use mrta_core::map::Cell;
use mrta_core::problem::Instance;
use mrta_core::session::{LogEntry, Session};
use mrta_store::{Backend, MapRecord, SessionRecord, Store, StoreError, now_ms};

impl App {
    /// Runs a store call to its end. Only from a blocking job, never on the async executor.
    pub(super) fn wait<T>(
        &self,
        call: impl std::future::Future<Output = Result<T, StoreError>>,
    ) -> Result<T, ServiceError> {
        Ok(mrta_core::cores::lend_while(|| self.runtime.block_on(call))?)
    }

    /// Map `id` as `tenant` sees it: its own (an upload, or its changed copy of a bundled
    /// map), else the bundled one; another tenant's maps do not exist for it.
    pub fn map(&self, tenant: &Tenant, id: &str) -> Result<Arc<MapEntry>, ServiceError> {
        let not_found = || ServiceError::NotFound { what: "map", id: id.to_string() };
        if id.contains('/') {
            return Err(not_found());
        }
        let own = tenant_key(tenant, id);
        if let Some(map) = self.maps.get(&own).or_else(|| self.maps.get(id).filter(|m| m.visible_to(tenant)))
        {
            return Ok(map);
        }
        for key in [own.as_str(), id] {
            if let Some(map) = self.stored_head(key)?.filter(|m| m.visible_to(tenant)) {
                return Ok(map);
            }
        }
        Err(not_found())
    }

    /// The store's head of map `key` (kept by another replica, or before a restart),
    /// registered here.
    fn stored_head(&self, key: &str) -> Result<Option<Arc<MapEntry>>, ServiceError> {
        let Some(store) = &self.store else { return Ok(None) };
        match self.wait(store.map_head(key))? {
            Some(head) => Ok(Some(self.install_map(store, key, head)?)),
            None => Ok(None),
        }
    }

    /// Registers revision `revision` of map `id` from the store as the map's head.
    fn install_map(&self, store: &Store, id: &str, revision: u64) -> Result<Arc<MapEntry>, ServiceError> {
        let entry = self.stored_map(store, id, revision)?;
        Ok(self.maps.insert(entry))
    }

    /// Revision `revision` of the first of `keys` that has it: the registry's head, or the
    /// store's.
    fn revision_of(
        &self,
        store: &Store,
        keys: &[String],
        revision: u64,
    ) -> Result<Arc<MapEntry>, ServiceError> {
        for key in keys {
            if let Some(head) = self.maps.get(key).filter(|m| m.revision() == revision) {
                return Ok(head);
            }
            if let Some(record) = self.wait(store.map(key, revision))? {
                let entry = MapEntry::from_record(&record, self.config.map_limits());
                return entry.map(Arc::new).map_err(ServiceError::Internal);
            }
        }
        Err(ServiceError::Internal(format!("map {} revision {revision:016x} is not in the store", keys[0])))
    }

    fn stored_map(&self, store: &Store, id: &str, revision: u64) -> Result<MapEntry, ServiceError> {
        let record = self.wait(store.map(id, revision))?.ok_or_else(|| {
            ServiceError::Internal(format!("map {id} revision {revision:016x} is not in the store"))
        })?;
        MapEntry::from_record(&record, self.config.map_limits()).map_err(ServiceError::Internal)
    }

    /// Keeps an uploaded map: a map id another replica took for other content is refused.
    pub(super) fn store_upload(&self, entry: &MapEntry) -> Result<(), ServiceError> {
        let Some(store) = &self.store else { return Ok(()) };
        self.wait(store.put_map(&entry.record()))?;
        if self.wait(store.move_head(&entry.id, None, entry.revision()))? {
            return Ok(());
        }
        match self.wait(store.map_head(&entry.id))? {
            Some(head) if head == entry.revision() => Ok(()),
            Some(head) => {
                // taken on another replica meanwhile: this one serves the stored map under it
                self.install_map(store, &entry.id, head)?;
                Err(ServiceError::Duplicate { what: "map", id: entry.id.clone() })
            }
            None => Err(ServiceError::Unavailable(format!("map {}: its head vanished", entry.id))),
        }
    }

    /// Blocks and frees cells of `map` (the head `tenant` saw) for `tenant`: in place when the
    /// map is its own, else (a bundled map) in a copy of its own that only its sessions see.
    /// The new revision is kept and made the head before any session uses it.
    pub(super) fn change_cells(
        &self,
        tenant: &Tenant,
        map: &MapEntry,
        blocked: &[Cell],
        freed: &[Cell],
    ) -> Result<Arc<MapEntry>, ServiceError> {
        let _one_at_a_time = self.map_writes.lock().unwrap_or_else(|e| e.into_inner());
        let into = if map.owned_by(tenant) { map.id.clone() } else { tenant_key(tenant, map.public_id()) };
        if self.maps.get(&into).is_none() {
            self.admit_map(tenant, &map.grid)?;
        }
        let changed = self.maps.update_cells(MapKeys { from: &map.id, into: &into }, blocked, freed)?;
        let Some(store) = &self.store else { return Ok(changed) };
        if changed.revision() != map.revision() || into != map.id {
            self.wait(store.put_map(&changed.record()))?;
            let from = (into == map.id).then(|| map.revision());
            if !self.wait(store.move_head(&into, from, changed.revision()))? {
                // another replica changed the map first: take its head, and let the client retry
                if let Some(head) = self.wait(store.map_head(&into))? {
                    self.install_map(store, &into, head)?;
                }
                return Err(ServiceError::Unavailable(format!("map {} changed meanwhile", map.public_id())));
            }
        }
        Ok(changed)
    }

    /// Keeps a session's start before its id is given out.
    pub(super) fn store_session(&self, record: &SessionRecord) -> Result<(), ServiceError> {
        let Some(store) = &self.store else { return Ok(()) };
        let limit = self.config.limits.sessions;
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
    pub(super) fn store_event(&self, id: &str, record: &LogEntry) -> Result<bool, ServiceError> {
        let Some(store) = &self.store else { return Ok(true) };
        match self.wait(store.append(id, record))? {
            mrta_store::Appended::Done => Ok(true),
            mrta_store::Appended::Conflict => Ok(false),
            mrta_store::Appended::Gone => Err(ServiceError::NotFound { what: "session", id: id.to_string() }),
        }
    }

    /// Whether this copy of a session is the stored one, for replicas on PostgreSQL (a single
    /// server on SQLite is the store's only writer, so its copy always is). A map head that
    /// moved on another replica is registered here on the way.
    pub(super) fn is_current(&self, session: &Served) -> Result<bool, ServiceError> {
        let Some(store) = self.store.as_ref().filter(|s| s.backend() == Backend::Postgres) else {
            return Ok(true);
        };
        // the tenant's own map: its upload, or the copy of a bundled map it changed (perhaps
        // on another replica)
        let key = match session.who.map.is_shared() {
            true => tenant_key(&session.who.tenant, session.who.map.public_id()),
            false => session.who.map.id.clone(),
        };
        let (seq, head) = self.wait(store.latest(&session.who.id, &key))?;
        if let Some(head) = head
            && self.maps.get(&key).is_none_or(|m| m.revision() != head)
        {
            self.install_map(store, &key, head)?;
        }
        Ok(seq == session.seq())
    }

    /// Session `id` rebuilt from the store: its recorded decisions replayed, then decided by a
    /// fresh policy of the same name.
    /// Answers the session and what it keeps, in bytes.
    pub(super) fn restore(&self, id: &str) -> Result<(Served, u64), ServiceError> {
        let not_found = || ServiceError::NotFound { what: "session", id: id.to_string() };
        let store = self.store.as_ref().ok_or_else(not_found)?;
        let (start, log) = self.wait(store.session(id))?.ok_or_else(not_found)?;
        let started = std::time::Instant::now();
        let tenant = Tenant::named(&start.tenant);
        // the map it started on, and the tenant's copy once it changed a bundled map
        let keys = [start.map_id.clone(), tenant_key(&tenant, public_id(&start.map_id))];
        let mut revisions: HashMap<u64, Arc<MapEntry>> = HashMap::new();
        for revision in std::iter::once(start.map_revision).chain(log.iter().map(|e| e.map_revision)) {
            if let std::collections::hash_map::Entry::Vacant(slot) = revisions.entry(revision) {
                slot.insert(self.revision_of(store, &keys, revision)?);
            }
        }
        let connectivity = start.spec.connectivity;
        let routing_at = |revision| revisions.get(&revision).map(|m| m.routing(connectivity).clone());
        let first_map = &revisions[&start.map_revision];
        let (footprint, _memory) = self.reserve(&start.spec, first_map, &start.policy)?;
        let instance = Instance::new(start.spec.clone(), first_map.routing(connectivity), &self.cache)?;
        let session = Session::restore(
            instance,
            self.config.limits.session(),
            (start.map_revision, &start.first),
            &log,
            &routing_at,
            &self.cache,
        )
        .map_err(|e| ServiceError::Internal(format!("session {id}: its log does not replay: {e}")))?;
        // a sampling policy goes on with a stream of its own, not the one before the restart
        let seed = start.seed ^ (log.len() as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15);
        let (name, policy) = self.catalog.build(Some(&start.policy), seed)?;
        let now = self.catalog.model_sha256(&name);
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

    /// Forgets session `id` in the store; false when it was not there.
    pub(super) fn unstore_session(&self, id: &str) -> Result<bool, ServiceError> {
        let Some(store) = &self.store else { return Ok(false) };
        self.wait(store.delete_session(id))
    }
}

/// Brings the registry and the store in line at start: the maps folder's maps are kept; a map
/// the API changed keeps its changes across restarts (unless its file has new content); maps
/// uploaded before are registered again.
pub(super) async fn sync_maps(app: &App, store: &Store) -> Result<usize, StoreError> {
    for entry in app.maps.entries() {
        let record = entry.record();
        let seen = store.has_map(&entry.id, record.revision).await?;
        store.put_map(&record).await?;
        match store.map_head(&entry.id).await? {
            None => {
                store.move_head(&entry.id, None, record.revision).await?;
            }
            Some(head) if head == record.revision => {}
            Some(head) if seen => {
                if let Some(changed) = store.map(&entry.id, head).await? {
                    register(app, &changed)?;
                }
            }
            Some(head) => {
                store.move_head(&entry.id, Some(head), record.revision).await?;
            }
        }
    }
    let mut uploaded = 0;
    for record in store.map_heads().await? {
        if app.maps.get(&record.id).is_none() {
            register(app, &record)?;
            uploaded += 1;
        }
    }
    Ok(uploaded)
}

fn register(app: &App, record: &MapRecord) -> Result<(), StoreError> {
    let entry = MapEntry::from_record(record, app.config.map_limits()).map_err(StoreError::Corrupt)?;
    app.maps.insert(entry);
    Ok(())
}

/// Forgets stored sessions idle for `ttl`, every `ttl / 4` (at most a minute), while the app
/// lives.
pub(super) async fn expire_sessions(app: std::sync::Weak<App>, ttl: Duration) {
    let mut tick =
        tokio::time::interval((ttl / 4).clamp(Duration::from_millis(100), Duration::from_secs(60)));
    loop {
        tick.tick().await;
        let Some(app) = app.upgrade() else { return };
        let Some(store) = &app.store else { return };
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
