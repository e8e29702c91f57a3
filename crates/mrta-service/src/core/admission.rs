//! What a request must get past before any work is done for it: its tenant's quotas and the
//! memory budget.

use std::sync::Arc;

use super::budget::{Footprint, Hold, footprint};
use super::held::Held;
use super::maps::map_bytes;
use super::{App, MapEntry, Served, ServiceError, Tenant};
use mrta_core::map::Grid;
use mrta_core::problem::InstanceSpec;
use mrta_store::SessionRecord;

impl App {
    /// The footprint of `spec` on `map` decided by `policy`, its build part reserved from the
    /// budget of work in flight.
    pub(super) fn reserve(
        &self,
        spec: &InstanceSpec,
        map: &Arc<MapEntry>,
        policy: &str,
    ) -> Result<(Footprint, Hold), ServiceError> {
        let grid = map.routing(spec.connectivity).grid();
        let model = self.solver.catalog.model_sha256(policy).is_some();
        let f = footprint(spec.robots.len(), spec.tasks.len(), grid.len(), model);
        let what = format!(
            "{} robots and {} tasks on a {}x{} map with {policy}",
            spec.robots.len(),
            spec.tasks.len(),
            grid.width(),
            grid.height()
        );
        Ok((f, self.budget.reserve(&what, f.build)?))
    }

    /// Refuses a new session past `tenant`'s quota of live sessions.
    pub fn admit_session(&self, tenant: &Tenant) -> Result<(), ServiceError> {
        let have = match &self.durable.store {
            Some(store) => self.durable.wait(store.session_count(Some(tenant.name())))?,
            None => self.sessions.count_of(tenant.name()),
        };
        self.quotas.admit_session(tenant, have)
    }

    /// Refuses a new map of `tenant`'s (an upload, or its copy of a bundled map) past its quota
    /// of maps or of map bytes, or past the memory budget of every map.
    pub(super) fn admit_map(&self, tenant: &Tenant, grid: &Grid) -> Result<(), ServiceError> {
        let adding = map_bytes(grid.len());
        self.quotas.admit_map(tenant, self.maps.registry.usage(tenant), adding)?;
        self.budget.admit_map(self.maps.registry.bytes(), adding)
    }

    /// Keeps a new session that keeps `bytes` (in the store first, when there is one),
    /// unless the sessions limit is reached, or, without a store, the memory for sessions.
    pub fn add_session(
        &self,
        session: Served,
        record: SessionRecord,
        bytes: u64,
    ) -> Result<(), ServiceError> {
        self.durable.store_session(&record, self.config.limits.sessions)?;
        // with a store the held sessions are a cache: one past its budget just leaves memory
        if self.durable.store.is_none() {
            let limit = self.config.limits.sessions;
            let full = if self.sessions.count() >= limit {
                Some(format!("{limit} live sessions, the limit (limits.sessions)"))
            } else if !self.sessions.fits(bytes) {
                let (held, budget) = (self.sessions.bytes() >> 20, self.budget.limits().sessions >> 20);
                let needs = bytes.div_ceil(1 << 20);
                Some(format!(
                    "sessions keep {held} of {budget} MiB (memory.sessions_mb); this one needs {needs} more"
                ))
            } else {
                None
            };
            if let Some(message) = full {
                return Err(ServiceError::Exhausted { message, retry_after_s: 5 });
            }
        }
        self.sessions.insert(session.who.id.clone(), Held::new(session, bytes));
        Ok(())
    }
}
