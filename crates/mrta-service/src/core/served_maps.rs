//! The maps as the service serves them: the registry of what this process holds, kept in line
//! with the store (a map another replica uploaded or changed is registered on first use), its
//! changes one at a time, and whether the service is ready (a map is registered).

use std::sync::{Arc, Mutex};

use tokio::sync::watch;

use super::durable::Durable;
use super::maps::{MapKeys, tenant_key};
use super::{MapEntry, MapRegistry, ServiceError, Tenant};
use mrta_core::map::{Cell, Grid, MapLimits};
use mrta_store::{MapRecord, Store, StoreError};

pub struct Maps {
    /// What this process holds.
    pub registry: MapRegistry,
    durable: Arc<Durable>,
    limits: MapLimits,
    /// Map changes one at a time, so the store's head follows the registry's.
    writes: Mutex<()>,
    /// Whether the service is ready, for gRPC health to follow.
    ready: watch::Sender<bool>,
}

impl Maps {
    pub fn new(registry: MapRegistry, durable: Arc<Durable>, limits: MapLimits) -> Self {
        let ready = watch::Sender::new(!registry.is_empty());
        Self { registry, durable, limits, writes: Mutex::default(), ready }
    }

    /// Ready to serve: at least one map is registered (`/readyz` 200, gRPC health SERVING).
    pub fn ready(&self) -> bool {
        !self.registry.is_empty()
    }

    /// Readiness as it changes.
    pub fn watch_ready(&self) -> watch::Receiver<bool> {
        self.ready.subscribe()
    }

    /// Map `id` as `tenant` sees it: its own (an upload, or its changed copy of a bundled
    /// map), else the bundled one; another tenant's maps do not exist for it. With replicas
    /// (PostgreSQL) the tenant's own map is the store's head, as sessions are the store's log:
    /// another replica may have changed, reset or deleted it.
    pub fn find(&self, tenant: &Tenant, id: &str) -> Result<Arc<MapEntry>, ServiceError> {
        let not_found = || ServiceError::NotFound { what: "map", id: id.to_string() };
        if id.contains('/') {
            return Err(not_found());
        }
        let own = tenant_key(tenant, id);
        if let Some(store) = self.replicated() {
            match self.durable.wait(store.map_head(&own))? {
                Some(head) => {
                    return match self.registry.get(&own).filter(|m| m.revision() == head) {
                        Some(held) => Ok(held),
                        None => self.install(store, &own, head),
                    };
                }
                None => {
                    self.registry.remove(&own);
                }
            }
        }
        let held = self.registry.get(&own).or_else(|| self.registry.get(id).filter(|m| m.visible_to(tenant)));
        if let Some(map) = held {
            return Ok(map);
        }
        for key in [own.as_str(), id] {
            if let Some(map) = self.stored_head(key)?.filter(|m| m.visible_to(tenant)) {
                return Ok(map);
            }
        }
        Err(not_found())
    }

    /// The store, when replicas share it (PostgreSQL): a single server on SQLite is its only
    /// writer, so what it holds is the store's head.
    fn replicated(&self) -> Option<&Store> {
        self.durable.store.as_ref().filter(|s| s.backend() == mrta_store::Backend::Postgres)
    }

    /// Takes `tenant`'s map `id` away: its upload is deleted, or its changed copy of a bundled
    /// map reset (it sees the bundled one again); new requests do not find it ([`super::App::delete_map`]
    /// first makes sure no session runs on it). A bundled map itself is read-only (`Conflict`).
    pub fn delete(&self, tenant: &Tenant, id: &str) -> Result<(), ServiceError> {
        let _one_at_a_time = self.writes.lock().unwrap_or_else(|e| e.into_inner());
        let own = self.find(tenant, id)?;
        if !own.owned_by(tenant) {
            return Err(ServiceError::Conflict {
                field: Some("id".into()),
                message: format!("{id} is a bundled map, read-only: there is no change of yours to reset"),
            });
        }
        // the store first: a request meanwhile on another replica finds no head
        if let Some(store) = &self.durable.store {
            self.durable.wait(store.delete_head(&own.id))?;
        }
        self.registry.remove(&own.id);
        self.ready.send_replace(self.ready());
        tracing::info!(map = %own.id, "map deleted");
        Ok(())
    }

    /// The store's head of map `key` (kept by another replica, or before a restart),
    /// registered here.
    fn stored_head(&self, key: &str) -> Result<Option<Arc<MapEntry>>, ServiceError> {
        let Some(store) = &self.durable.store else { return Ok(None) };
        match self.durable.wait(store.map_head(key))? {
            Some(head) => Ok(Some(self.install(store, key, head)?)),
            None => Ok(None),
        }
    }

    /// Registers revision `revision` of map `id` from the store as the map's head.
    pub(super) fn install(
        &self,
        store: &Store,
        id: &str,
        revision: u64,
    ) -> Result<Arc<MapEntry>, ServiceError> {
        let record = self.durable.wait(store.map(id, revision))?.ok_or_else(|| {
            ServiceError::Internal(format!("map {id} revision {revision:016x} is not in the store"))
        })?;
        let entry = MapEntry::from_record(&record, self.limits).map_err(ServiceError::Internal)?;
        Ok(self.registry.insert(entry))
    }

    /// Revision `revision` of the first of `keys` that has it: the registry's head, or the
    /// store's.
    pub(super) fn revision_of(
        &self,
        store: &Store,
        keys: &[String],
        revision: u64,
    ) -> Result<Arc<MapEntry>, ServiceError> {
        for key in keys {
            if let Some(head) = self.registry.get(key).filter(|m| m.revision() == revision) {
                return Ok(head);
            }
            if let Some(record) = self.durable.wait(store.map(key, revision))? {
                let entry = MapEntry::from_record(&record, self.limits);
                return entry.map(Arc::new).map_err(ServiceError::Internal);
            }
        }
        Err(ServiceError::Internal(format!("map {} revision {revision:016x} is not in the store", keys[0])))
    }

    /// Registers an uploaded map (see [`MapRegistry::upload`]; `admit` refuses one past the
    /// quotas or the memory budget) and keeps it in the store before it is acknowledged; the
    /// service may become ready.
    pub fn upload(
        &self,
        tenant: &Tenant,
        id: Option<&str>,
        text: &str,
        admit: impl FnOnce(&Grid) -> Result<(), ServiceError>,
    ) -> Result<(Arc<MapEntry>, bool), ServiceError> {
        let (entry, created) = self.registry.upload(tenant, id, text, self.limits, admit)?;
        self.store_upload(&entry)?;
        self.ready.send_replace(self.ready());
        Ok((entry, created))
    }

    /// Keeps an uploaded map: a map id another replica took for other content is refused.
    fn store_upload(&self, entry: &MapEntry) -> Result<(), ServiceError> {
        let Some(store) = &self.durable.store else { return Ok(()) };
        self.durable.wait(store.put_map(&entry.record()))?;
        if self.durable.wait(store.move_head(&entry.id, None, entry.revision()))? {
            return Ok(());
        }
        match self.durable.wait(store.map_head(&entry.id))? {
            Some(head) if head == entry.revision() => Ok(()),
            Some(head) => {
                // taken on another replica meanwhile: this one serves the stored map under it
                self.install(store, &entry.id, head)?;
                Err(ServiceError::Duplicate { what: "map", id: entry.id.clone() })
            }
            None => Err(ServiceError::Unavailable(format!("map {}: its head vanished", entry.id))),
        }
    }

    /// Blocks and frees cells of `map` (the head `tenant` saw) for `tenant`: in place when the
    /// map is its own, else (a bundled map) in a copy of its own that only its sessions see
    /// (`admit` refuses a copy past the quotas or the budget). The new revision is kept and
    /// made the head before any session uses it.
    pub fn change_cells(
        &self,
        tenant: &Tenant,
        map: &MapEntry,
        blocked: &[Cell],
        freed: &[Cell],
        admit: impl FnOnce(&Grid) -> Result<(), ServiceError>,
    ) -> Result<Arc<MapEntry>, ServiceError> {
        let _one_at_a_time = self.writes.lock().unwrap_or_else(|e| e.into_inner());
        let into = if map.owned_by(tenant) { map.id.clone() } else { tenant_key(tenant, map.public_id()) };
        if self.registry.get(&into).is_none() {
            admit(&map.grid)?;
        }
        let changed = self.registry.update_cells(MapKeys { from: &map.id, into: &into }, blocked, freed)?;
        let Some(store) = &self.durable.store else { return Ok(changed) };
        if changed.revision() != map.revision() || into != map.id {
            self.durable.wait(store.put_map(&changed.record()))?;
            let from = (into == map.id).then(|| map.revision());
            if !self.durable.wait(store.move_head(&into, from, changed.revision()))? {
                // another replica changed the map first: take its head, and let the client retry
                if let Some(head) = self.durable.wait(store.map_head(&into))? {
                    self.install(store, &into, head)?;
                }
                return Err(ServiceError::Unavailable(format!("map {} changed meanwhile", map.public_id())));
            }
        }
        Ok(changed)
    }

    /// Brings the registry and the store in line at start: the maps folder's maps are kept; a
    /// map the API changed keeps its changes across restarts (unless its file has new
    /// content); maps uploaded before are registered again. Answers how many of those.
    pub async fn sync(&self, store: &Store) -> Result<usize, StoreError> {
        for entry in self.registry.entries() {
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
                        self.register(&changed)?;
                    }
                }
                Some(head) => {
                    store.move_head(&entry.id, Some(head), record.revision).await?;
                }
            }
        }
        let mut uploaded = 0;
        for record in store.map_heads().await? {
            if self.registry.get(&record.id).is_none() {
                self.register(&record)?;
                uploaded += 1;
            }
        }
        self.ready.send_replace(self.ready());
        Ok(uploaded)
    }

    fn register(&self, record: &MapRecord) -> Result<(), StoreError> {
        let entry = MapEntry::from_record(record, self.limits).map_err(StoreError::Corrupt)?;
        self.registry.insert(entry);
        Ok(())
    }
}
