//! A session as this service serves it: the library's [`Session`] (what a session is: its
//! fleet, log position, event ids and clock) with what serving it needs beside: its id, its
//! tenant, its map entry, and the policy it was created with, timed.

use std::sync::Arc;

use super::maps::MapEntry;
use super::{Limits, ServiceError, Tenant, metrics};
use crate::api::v1::views::{SessionMap, SessionSummary, SessionView};
use mrta_core::fleet::{Assignment, Fleet, FleetLimits, Forecast, RobotRoute};
use mrta_core::map::{Cell, DistanceCache};
use mrta_core::policy::{Policy, PolicyError};
use mrta_core::problem::Instance;
use mrta_core::session::{Session, SessionLimits};
use mrta_core::sim::SimState;

/// Who a session is and what it runs, beside the session itself.
pub struct Identity {
    pub id: String,
    /// Whose session it is: to anyone else it does not exist.
    pub tenant: Tenant,
    pub map: Arc<MapEntry>,
    pub policy_name: String,
}

pub struct Served {
    /// Its id, tenant, policy and map (the entry of its current revision: it moves with each
    /// event).
    pub who: Identity,
    pub(super) session: Session,
    pub(super) policy: Timed,
    /// The last forecast, with the `seq` it was made at: until the next event it stands.
    pub forecast: Option<(u64, Arc<Forecast>)>,
}

impl Limits {
    /// What a session may hold.
    pub fn session(&self) -> SessionLimits {
        SessionLimits {
            fleet: FleetLimits { robots: self.robots, tasks: self.tasks },
            event_ids: self.event_ids,
        }
    }
}

impl Served {
    /// A session on `instance`; every robot is idle at time 0 and gets its first task (or is
    /// told there is none).
    pub fn start(
        who: Identity,
        instance: Instance,
        policy: Box<dyn Policy>,
        limits: &Limits,
    ) -> Result<(Self, Vec<Assignment>), ServiceError> {
        let mut policy = Timed(policy, None);
        let routing = who.map.routing(instance.connectivity).clone();
        let (session, first) = Session::start(instance, routing, limits.session(), &mut policy)?;
        Ok((Self::new(who, session, policy), first))
    }

    /// A session restored from its log, deciding with `policy` from now on.
    pub fn restored(who: Identity, session: Session, policy: Box<dyn Policy>) -> Self {
        Self::new(who, session, Timed(policy, None))
    }

    fn new(who: Identity, session: Session, policy: Timed) -> Self {
        Self { who, session, policy, forecast: None }
    }

    /// The session, to its tenant; to any other, not found (as if it did not exist).
    pub fn owned_by(&self, tenant: &Tenant) -> Result<(), ServiceError> {
        if self.who.tenant == *tenant {
            Ok(())
        } else {
            Err(ServiceError::NotFound { what: "session", id: self.who.id.clone() })
        }
    }

    /// How many events the session accepted.
    pub fn seq(&self) -> u64 {
        self.session.seq()
    }

    fn fleet(&self) -> &Fleet {
        self.session.fleet()
    }

    /// Every robot's current route (fields from `cache`).
    pub fn routes(&self, cache: &DistanceCache) -> Vec<RobotRoute> {
        self.fleet().routes(cache)
    }

    /// Decides with `policy` from now on: the session's plan, improved on a copy between
    /// events ([`super::Improver`]). The forecast of the old plan is dropped.
    pub fn replace_plan(&mut self, policy: Box<dyn Policy>) {
        self.policy.0 = policy;
        self.forecast = None;
    }

    /// A copy of the fleet now, to read without holding the session (a forecast).
    pub fn fleet_copy(&self) -> Fleet {
        self.fleet().clone()
    }

    /// The state and the schedule so far.
    pub fn view(&self) -> SessionView {
        SessionView {
            id: self.who.id.clone(),
            map_id: self.who.map.public_id().to_string(),
            map_revision: format!("{:016x}", self.fleet().revision()),
            policy: self.who.policy_name.clone(),
            time: self.session.clock(),
            seq: self.seq(),
            last_decision_ms: self.policy.1.map(|d| d.as_secs_f64() * 1e3),
            plan: self.policy.planned(),
            pending_tasks: self.fleet().pending_count(),
            done: self.fleet().is_done(),
            robots: self.fleet().robots().into_iter().map(Into::into).collect(),
            tasks: self.fleet().instance().tasks.clone(),
            schedule: self.fleet().schedule(self.policy.name()),
        }
    }

    /// The session in a list: what it runs and how it goes, without copying its state.
    pub fn summary(&self) -> SessionSummary {
        let (on_time, late) = self.fleet().handed_out();
        SessionSummary {
            id: self.who.id.clone(),
            map_id: self.who.map.public_id().to_string(),
            policy: self.who.policy_name.clone(),
            time: self.session.clock(),
            seq: self.seq(),
            robots: self.fleet().instance().robots.len(),
            tasks: self.fleet().instance().tasks.len(),
            pending: self.fleet().pending_count(),
            on_time,
            late,
        }
    }

    /// The grid the session runs on now.
    pub fn grid(&self) -> SessionMap {
        let grid = self.fleet().grid();
        let row =
            |y| (0..grid.width()).map(|x| if grid.is_free(Cell::new(x, y)) { '.' } else { '@' }).collect();
        SessionMap {
            map_id: self.who.map.public_id().to_string(),
            revision: format!("{:016x}", self.fleet().revision()),
            width: grid.width(),
            height: grid.height(),
            rows: (0..grid.height()).map(row).collect(),
            blocked_by_events: self.session.blocked().collect(),
        }
    }
}

/// The session's policy, each decision timed into the decision-latency histogram; the last
/// one's time is kept for the session's view.
pub(super) struct Timed(Box<dyn Policy>, Option<std::time::Duration>);

impl Policy for Timed {
    fn name(&self) -> &str {
        self.0.name()
    }

    fn fork(&self) -> Option<Box<dyn Policy>> {
        self.0.fork()
    }

    fn planned(&self) -> Option<mrta_core::policy::PlanReport> {
        self.0.planned()
    }

    fn improve(&mut self, state: &SimState<'_>, until: std::time::Instant) -> bool {
        self.0.improve(state, until)
    }

    fn choose(&mut self, state: &SimState<'_>, robot: usize) -> Result<Option<usize>, PolicyError> {
        let started = std::time::Instant::now();
        let choice = self.0.choose(state, robot);
        let took = started.elapsed();
        metrics::observe_decision(self.0.name(), took);
        self.1 = Some(took);
        choice
    }
}

/// A new session id: 128 bits from the operating system's generator, as `s-` and 26 base32
/// characters: unique, and nothing about one id tells another.
pub fn new_id() -> Result<String, ServiceError> {
    let bytes = super::auth::random_bytes::<16>().map_err(ServiceError::Internal)?;
    Ok(format!("s-{}", base32(u128::from_be_bytes(bytes))))
}

/// `v` in 26 characters of lowercase RFC 4648 base32 (5 bits each, the first holding 3).
fn base32(v: u128) -> String {
    const ALPHABET: &[u8; 32] = b"abcdefghijklmnopqrstuvwxyz234567";
    (0..26).rev().map(|i| ALPHABET[((v >> (5 * i)) & 31) as usize] as char).collect()
}

#[cfg(test)]
mod tests {
    #[test]
    fn session_ids_are_128_random_bits() {
        let ids: Vec<String> = (0..2000).map(|_| super::new_id().unwrap()).collect();
        let unique: std::collections::HashSet<&String> = ids.iter().collect();
        assert_eq!(unique.len(), ids.len());
        let alphabet = "abcdefghijklmnopqrstuvwxyz234567";
        let mut ones = [0usize; 128];
        for id in &ids {
            let code = id.strip_prefix("s-").unwrap_or_else(|| panic!("{id}"));
            assert_eq!(code.len(), 26, "{id}");
            let mut v: u128 = 0;
            for c in code.chars() {
                v = (v << 5) | alphabet.find(c).unwrap_or_else(|| panic!("{id}")) as u128;
            }
            (0..128).for_each(|b| ones[b] += (v >> b & 1) as usize);
        }
        // all 128 bits vary: every bit is set in about half of the ids (a 64-bit id, or a clock
        // or counter in plain sight, would leave some constant)
        let n = ids.len();
        assert!(ones.iter().all(|&k| k > n * 4 / 10 && k < n * 6 / 10), "{ones:?}");
    }
}
