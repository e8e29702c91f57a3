//! Reading a session without changing it: its state, its forecast and its robots' routes.

use std::sync::Arc;

use super::{App, ServiceError, Tenant, Viewer};
use crate::api::v1::views::{Routes, SessionMap, SessionSummary, SessionView};
use mrta_core::fleet::Forecast;
use mrta_core::policy::Policy;

impl App {
    /// The sessions of `tenant`, oldest first with a store (blocking: each is read under its
    /// lock, and one this process does not hold is restored).
    pub fn sessions_of(&self, tenant: &Tenant) -> Result<Vec<SessionSummary>, ServiceError> {
        let ids = match &self.durable.store {
            Some(store) => self.durable.wait(store.session_ids(tenant.name()))?,
            None => {
                let mut ids = self.sessions.ids_of(tenant.name());
                ids.sort();
                ids
            }
        };
        let mut out = Vec::with_capacity(ids.len());
        for id in ids {
            match self.on_current(tenant, &id, |s| Ok(Some(s.summary()))) {
                Ok(summary) => out.push(summary),
                // deleted or expired meanwhile
                Err(ServiceError::NotFound { .. }) => {}
                Err(e) => return Err(e),
            }
        }
        Ok(out)
    }

    /// The grid session `id` runs on now (blocking).
    pub fn session_map(&self, tenant: &Tenant, id: &str) -> Result<SessionMap, ServiceError> {
        self.on_current(tenant, id, |s| Ok(Some(s.grid())))
    }

    /// The state of session `id` (blocking: it waits for the session's lock).
    pub fn view(&self, tenant: &Tenant, id: &str) -> Result<SessionView, ServiceError> {
        self.on_current(tenant, id, |s| Ok(Some(s.view())))
    }

    /// The forecast of session `id` (blocking): its own policy plays the rest of the episode on
    /// a copy of its fleet, made under the session's lock and played after it, so that events
    /// to the session need not wait for a forecast. The policy is a copy of the session's when
    /// it keeps something (a plan: the forecast is the plan followed), else a fresh one from
    /// the catalog. It is kept until the session's next event: every viewer of a state shares
    /// one rollout.
    pub fn forecast(&self, tenant: &Tenant, id: &str) -> Result<Arc<Forecast>, ServiceError> {
        let (seq, work) = self.on_current(tenant, id, |s| {
            let kept = s.forecast.as_ref().filter(|(seq, _)| *seq == s.seq()).map(|(_, f)| f.clone());
            let policy = || s.policy.fork().ok_or_else(|| s.who.policy_name.clone());
            Ok(Some((s.seq(), kept.ok_or_else(|| (s.fleet_copy(), policy())))))
        })?;
        let (fleet, policy) = match work {
            Ok(kept) => return Ok(kept),
            Err(work) => work,
        };
        let mut policy = match policy {
            Ok(fork) => fork,
            Err(name) => self.solver.catalog.build(Some(&name), 0)?.1,
        };
        let forecast = Arc::new(fleet.forecast(policy.as_mut())?);
        self.on_current(tenant, id, |s| {
            if s.seq() == seq {
                s.forecast = Some((seq, forecast.clone()));
            }
            Ok(Some(()))
        })?;
        Ok(forecast)
    }

    /// Every robot's current route in session `id` (blocking; the fields are cached).
    pub fn routes(&self, tenant: &Tenant, id: &str) -> Result<Routes, ServiceError> {
        self.on_current(tenant, id, |s| {
            Ok(Some(Routes { robots: s.routes(&self.solver.cache).into_iter().map(Into::into).collect() }))
        })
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
