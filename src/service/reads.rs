//! Reading a session without changing it: its state, its forecast and its robots' routes.

use serde::Serialize;

use super::{App, ServiceError, SessionView, Tenant, Viewer};
use crate::fleet::{Forecast, RobotRoute};

/// Every robot's current route (`GET /v1/sessions/{id}/routes`): robots on a task only.
#[derive(Debug, Clone, Serialize)]
pub struct Routes {
    pub robots: Vec<RobotRoute>,
}

impl App {
    /// The state of session `id` (blocking: it waits for the session's lock).
    pub fn view(&self, tenant: &Tenant, id: &str) -> Result<SessionView, ServiceError> {
        self.on_current(tenant, id, |s| Ok(Some(s.view())))
    }

    /// The forecast of session `id` (blocking): its own policy, a fresh copy from the catalog,
    /// plays the rest of the episode on a copy of its fleet, made under the session's lock and
    /// played after it, so that events to the session need not wait for a forecast.
    pub fn forecast(&self, tenant: &Tenant, id: &str) -> Result<Forecast, ServiceError> {
        let (fleet, policy) =
            self.on_current(tenant, id, |s| Ok(Some((s.fleet_copy(), s.policy_name.clone()))))?;
        let (_, mut policy) = self.catalog.build(Some(&policy), 0)?;
        Ok(fleet.forecast(policy.as_mut())?)
    }

    /// Every robot's current route in session `id` (blocking; the fields are cached).
    pub fn routes(&self, tenant: &Tenant, id: &str) -> Result<Routes, ServiceError> {
        self.on_current(tenant, id, |s| Ok(Some(Routes { robots: s.routes(&self.cache) })))
    }
}

impl App {
    /// A new viewer of session `id` (blocking): it gets every change this process accepts after
    /// the state it starts from (`viewer.seen`, read after subscribing, so none falls between).
    pub fn watch(&self, tenant: &Tenant, id: &str) -> Result<Viewer, ServiceError> {
        let mut viewer = self.watchers.subscribe(id)?;
        match self.seq_of(tenant, id) {
            Ok(seq) => {
                viewer.seen = seq;
                Ok(viewer)
            }
            Err(e) => {
                drop(viewer);
                self.watchers.unwatched(id);
                Err(e)
            }
        }
    }

    /// How many events session `id` accepted, on whichever replica (blocking).
    pub fn seq_of(&self, tenant: &Tenant, id: &str) -> Result<u64, ServiceError> {
        self.on_current(tenant, id, |s| Ok(Some(s.seq())))
    }
}
