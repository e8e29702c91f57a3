//! An event for a served session: lock, handle ([`mrta_core::session::Session::handle`] holds the order of its
//! steps), append to the store, publish to viewers.

use std::sync::Arc;

use super::{App, Change, MapEntry, Served, ServiceError, Tenant};
use mrta_core::fleet::{Assignment, Event};
use mrta_core::map::{Cell, Connectivity, RoutingMap};
use mrta_core::policy::Policy;
use mrta_core::session::{Handled, MapHead};

/// A session's map as the [`App`] shares it between sessions: the tenant's current revision,
/// changed through the registry (and the store). Ends holding the entry the event ran on.
struct SharedMap<'a> {
    app: &'a App,
    tenant: &'a Tenant,
    entry: Arc<MapEntry>,
    connectivity: Connectivity,
}

impl MapHead for SharedMap<'_> {
    type Error = ServiceError;

    fn current(&mut self) -> Result<Arc<RoutingMap>, ServiceError> {
        self.entry = self.app.maps.find(self.tenant, self.entry.public_id())?;
        Ok(self.entry.routing(self.connectivity).clone())
    }

    fn change_cells(&mut self, blocked: &[Cell], freed: &[Cell]) -> Result<Arc<RoutingMap>, ServiceError> {
        let head = self.app.maps.find(self.tenant, self.entry.public_id())?;
        let admit = |grid: &mrta_core::map::Grid| self.app.admit_map(self.tenant, grid);
        self.entry = self.app.maps.change_cells(self.tenant, &head, blocked, freed, admit)?;
        Ok(self.entry.routing(self.connectivity).clone())
    }
}

/// What an event is answered: the assignments it brought, and whether the session has
/// nothing left to do now ([`mrta_core::fleet::Fleet::is_done`]).
#[derive(Debug, Clone)]
pub struct Answered {
    pub assignments: Vec<Assignment>,
    pub done: bool,
}

impl App {
    /// Applies `event` to session `id` (blocking). An event carrying an `event_id` the session
    /// has seen gets the recorded reply and changes nothing, the shared map included. With a
    /// store the event is in the session's log before the reply goes out.
    pub fn event(
        &self,
        tenant: &Tenant,
        id: &str,
        event_id: Option<String>,
        event: Event,
    ) -> Result<Answered, ServiceError> {
        self.quotas.admit_event(tenant)?;
        self.on_current(tenant, id, |s| {
            let reply = self.try_event(s, event_id.as_deref(), event.clone())?;
            Ok(reply.map(|assignments| Answered { assignments, done: s.session.fleet().is_done() }))
        })
    }

    /// Runs `f` on session `id` of `tenant` as this process holds it, once that copy is
    /// current: a copy that another replica (or a failed write) left behind is dropped and the
    /// stored one loaded. `f` answers `None` when it found its copy stale after all (and
    /// dropped it): it runs again on the reloaded one.
    pub(super) fn on_current<T>(
        &self,
        tenant: &Tenant,
        id: &str,
        mut f: impl FnMut(&mut Served) -> Result<Option<T>, ServiceError>,
    ) -> Result<T, ServiceError> {
        for _ in 0..4 {
            let session = self.session(id)?;
            let mut s = self.sessions.lock(id, &session.session)?;
            s.owned_by(tenant)?;
            if !self.sessions.holds(id, &session) || !self.is_current(&s)? {
                self.sessions.invalidate(id);
            } else if let Some(done) = f(&mut s)? {
                return Ok(done);
            }
        }
        Err(ServiceError::Unavailable(format!("session {id} kept changing on other replicas")))
    }

    /// One try of [`App::event`] on the current copy `s`; `None` when the store says another
    /// replica went first (the copy is dropped, and the next try loads the stored one).
    fn try_event(
        &self,
        s: &mut Served,
        event_id: Option<&str>,
        event: Event,
    ) -> Result<Option<Vec<Assignment>>, ServiceError> {
        let span = tracing::info_span!("event", session = %s.who.id, policy = %s.who.policy_name);
        let _enter = span.enter();
        let connectivity = s.session.fleet().instance().connectivity;
        let mut map = SharedMap { app: self, tenant: &s.who.tenant, entry: s.who.map.clone(), connectivity };
        // an event is applied wholly or not at all: once begun it is not cut short by its
        // request's deadline (a fleet half changed is no fleet)
        let handled = mrta_core::cancel::shielded(|| {
            s.session.handle(event_id, event, &mut map, &self.solver.cache, &mut s.policy)
        });
        let entry = match handled {
            Ok(Handled::Accepted(entry)) => entry,
            Ok(Handled::Repeat(reply)) => {
                tracing::debug!("a retried event: the recorded reply");
                return Ok(Some(reply));
            }
            Err(e) => {
                if self.durable.store.is_some() && matches!(e, ServiceError::Internal(_)) {
                    // a decision that failed half-way: the stored session is the one to serve
                    self.sessions.invalidate(&s.who.id);
                }
                return Err(e);
            }
        };
        s.who.map = map.entry;
        match self.durable.store_event(&s.who.id, &entry) {
            Ok(true) => {}
            // another replica went first: this copy is stale
            Ok(false) => {
                self.sessions.invalidate(&s.who.id);
                return Ok(None);
            }
            Err(e) => {
                self.sessions.invalidate(&s.who.id);
                return Err(e);
            }
        }
        let (seq, event, reply) = (entry.seq, entry.event, entry.reply);
        self.watchers.publish(&s.who.id, || Change { seq, event, assignments: reply.clone() });
        if s.policy.planned().is_some() {
            self.improver.owe(s.who.tenant.name(), &s.who.id);
        }
        Ok(Some(reply))
    }
}
