//! What a request must get past before any work is done for it: its tenant's quotas and the
//! memory budget.

use std::sync::Arc;

use super::budget::{Footprint, Hold, footprint};
use super::{App, MapEntry, ServiceError, Tenant};
use crate::map::Grid;
use crate::problem::InstanceSpec;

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
        let model = self.catalog.model_sha256(policy).is_some();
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
        let have = match &self.store {
            Some(store) => self.wait(store.session_count(Some(tenant.name())))?,
            None => self.sessions.count_of(tenant.name()),
        };
        self.quotas.admit_count(tenant, "sessions", have)
    }

    /// Refuses a new map of `tenant`'s (an upload, or its copy of a bundled map) past its quota
    /// of maps or of map bytes.
    pub(super) fn admit_map(&self, tenant: &Tenant, grid: &Grid) -> Result<(), ServiceError> {
        let (maps, bytes) = self.maps.usage(tenant);
        self.quotas.admit_count(tenant, "maps", maps)?;
        self.quotas.admit_map_bytes(tenant, bytes, grid.len() as u64)
    }
}
