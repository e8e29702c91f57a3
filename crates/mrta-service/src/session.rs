//! A live session: a [`Fleet`] (the domain: instance, progress, events) with what serving it
//! needs beside: its id, its map entry, and the policy it was created with.

use std::collections::{BTreeSet, HashMap};
use std::sync::Arc;

use serde::Serialize;

use super::maps::MapEntry;
use super::reads::SessionSummary;
use super::{Limits, ServiceError, Tenant, metrics};
use mrta_core::fleet::{Assignment, Event, Fleet, FleetLimits, Forecast, RobotRoute, RobotView};
use mrta_core::map::{Cell, DistanceCache};
use mrta_core::policy::{Policy, PolicyError};
use mrta_core::problem::{Instance, Task};
use mrta_core::sim::{Schedule, SimState};
use mrta_store::EventRecord;

/// The longest event id a client may give, in bytes.
pub const MAX_EVENT_ID: usize = 200;

/// The whole state of a session, as `GET /v1/sessions/{id}` shows it.
#[derive(Debug, Clone, Serialize)]
pub struct SessionView {
    pub id: String,
    pub map_id: String,
    /// The map revision the session's distances come from.
    pub map_revision: String,
    pub policy: String,
    /// The latest time an accepted event carried (the fleet's clock; 0 before any).
    pub time: f64,
    /// How many events the session accepted.
    pub seq: u64,
    /// How long the policy took over its last decision, in this process (none yet: null).
    pub last_decision_ms: Option<f64>,
    pub pending_tasks: usize,
    pub robots: Vec<RobotView>,
    /// Every task of the session (cancelled ones leave).
    pub tasks: Vec<Task>,
    pub schedule: Schedule,
}

/// The grid a session runs on now (`GET /v1/sessions/{id}/map`), for drawing it.
#[derive(Debug, Clone, Serialize)]
pub struct SessionMap {
    pub map_id: String,
    pub revision: String,
    pub width: u32,
    pub height: u32,
    /// One string per row, top to bottom: `.` free, `@` blocked.
    pub rows: Vec<String>,
    /// Cells this session's `cells_changed` events blocked (and did not free since).
    pub blocked_by_events: Vec<Cell>,
}

pub struct Session {
    pub id: String,
    /// Whose session it is: to anyone else it does not exist.
    pub tenant: Tenant,
    pub map: Arc<MapEntry>,
    pub policy_name: String,
    fleet: Fleet,
    policy: Timed,
    /// Accepted events that carried a client id, with the reply they got: a retry is answered
    /// from here and changes nothing. Kept for the session's life, at most limits.event_ids.
    replies: HashMap<String, (Event, Vec<Assignment>)>,
    max_event_ids: usize,
    /// Accepted events so far: the next one is number `seq + 1` of the session's log.
    seq: u64,
    /// The latest time an accepted event carried, and the cells its events blocked.
    clock: f64,
    blocked: BTreeSet<Cell>,
    /// The last forecast, with the `seq` it was made at: until the next event it stands.
    pub forecast: Option<(u64, Arc<Forecast>)>,
}

impl Session {
    /// A session on `instance`; every robot is idle at time 0 and gets its first task (or is
    /// told there is none).
    pub fn start(
        (id, tenant): (String, Tenant),
        map: Arc<MapEntry>,
        policy_name: String,
        instance: Instance,
        policy: Box<dyn Policy>,
        limits: &Limits,
    ) -> Result<(Self, Vec<Assignment>), ServiceError> {
        let mut policy = Timed(policy, None);
        let routing = map.routing(instance.connectivity).clone();
        let fleet_limits = FleetLimits { robots: limits.robots, tasks: limits.tasks };
        let (fleet, first) = Fleet::start(instance, routing, fleet_limits, &mut policy)?;
        // a session with an empty log, its first decisions timed
        let Timed(policy, last) = policy;
        let mut session = Self::restored((id, tenant, map, policy_name), fleet, policy, &[], limits);
        session.policy.1 = last;
        Ok((session, first))
    }

    /// The session a log rebuilt ([`Fleet::restore`]), deciding with `policy` from now on; the
    /// log's event ids answer retries as before.
    pub fn restored(
        (id, tenant, map, policy_name): (String, Tenant, Arc<MapEntry>, String),
        fleet: Fleet,
        policy: Box<dyn Policy>,
        log: &[EventRecord],
        limits: &Limits,
    ) -> Self {
        let replies = (log.iter())
            .filter_map(|e| Some((e.event_id.clone()?, (e.event.clone(), e.reply.clone()))))
            .collect();
        let (policy, max_event_ids, seq) = (Timed(policy, None), limits.event_ids, log.len() as u64);
        let (clock, blocked, forecast) = (0.0, BTreeSet::new(), None);
        let mut session = Self {
            id,
            tenant,
            map,
            policy_name,
            fleet,
            policy,
            replies,
            max_event_ids,
            seq,
            clock,
            blocked,
            forecast,
        };
        for e in log {
            session.observe(&e.event);
        }
        session
    }

    /// Follows an accepted event's clock and cell changes.
    fn observe(&mut self, event: &Event) {
        self.clock = self.clock.max(event.time());
        if let Event::CellsChanged { blocked, freed, .. } = event {
            self.blocked.extend(blocked);
            for c in freed {
                self.blocked.remove(c);
            }
        }
    }

    /// The session, to its tenant; to any other, not found (as if it did not exist).
    pub fn owned_by(&self, tenant: &Tenant) -> Result<(), ServiceError> {
        if self.tenant == *tenant {
            Ok(())
        } else {
            Err(ServiceError::NotFound { what: "session", id: self.id.clone() })
        }
    }

    /// How many events the session accepted.
    pub fn seq(&self) -> u64 {
        self.seq
    }

    /// Checks an event's id before anything changes: the recorded reply when the id was seen
    /// with this very event; `None` when the id is new (or absent) and may be kept; refused when
    /// the id came with another event, is malformed, or would pass limits.event_ids.
    pub fn admit(
        &self,
        event_id: Option<&str>,
        event: &Event,
    ) -> Result<Option<Vec<Assignment>>, ServiceError> {
        let Some(id) = event_id else { return Ok(None) };
        if id.is_empty() || id.len() > MAX_EVENT_ID {
            return Err(ServiceError::invalid("event_id", format!("must be 1 to {MAX_EVENT_ID} bytes")));
        }
        let Some((seen, reply)) = self.replies.get(id) else {
            if self.replies.len() >= self.max_event_ids {
                return Err(ServiceError::TooLarge {
                    message: format!(
                        "event ids: this session keeps {} already, at most {} (limits.event_ids)",
                        self.replies.len(),
                        self.max_event_ids
                    ),
                });
            }
            return Ok(None);
        };
        if seen != event {
            return Err(ServiceError::IdempotencyKeyReused {
                message: format!("event_id {id:?} was already used by another event of this session"),
            });
        }
        Ok(Some(reply.clone()))
    }

    /// Applies `event` on `map` (the registry's current revision of the session's map; the
    /// session moves to it first when it changed), returning the assignments it produced. With
    /// an `event_id` (checked by [`Session::admit`] first) the reply is recorded for retries.
    pub fn apply(
        &mut self,
        event_id: Option<&str>,
        event: &Event,
        map: Arc<MapEntry>,
        cache: &DistanceCache,
    ) -> Result<Vec<Assignment>, ServiceError> {
        let routing = map.routing(self.fleet.instance().connectivity).clone();
        self.map = map;
        // the fleet keeps what the event brings (a task, a robot): the log keeps the event
        let reply = self.fleet.apply(event.clone(), routing, cache, &mut self.policy)?;
        self.observe(event);
        self.seq += 1;
        if let Some(id) = event_id {
            self.replies.insert(id.to_string(), (event.clone(), reply.clone()));
        }
        Ok(reply)
    }

    /// Every robot's current route (fields from `cache`).
    pub fn routes(&self, cache: &DistanceCache) -> Vec<RobotRoute> {
        self.fleet.routes(cache)
    }

    /// A copy of the fleet now, to read without holding the session (a forecast).
    pub fn fleet_copy(&self) -> Fleet {
        self.fleet.clone()
    }

    /// Checks a `cells_changed` event before the shared map changes.
    pub fn check_cells(&self, time: f64, blocked: &[Cell]) -> Result<(), ServiceError> {
        Ok(self.fleet.check_cells(time, blocked)?)
    }

    /// The state and the schedule so far.
    pub fn view(&self) -> SessionView {
        SessionView {
            id: self.id.clone(),
            map_id: self.map.public_id().to_string(),
            map_revision: format!("{:016x}", self.fleet.revision()),
            policy: self.policy_name.clone(),
            time: self.clock,
            seq: self.seq,
            last_decision_ms: self.policy.1.map(|d| d.as_secs_f64() * 1e3),
            pending_tasks: self.fleet.pending_count(),
            robots: self.fleet.robots(),
            tasks: self.fleet.instance().tasks.clone(),
            schedule: self.fleet.schedule(self.policy.name()),
        }
    }

    /// The session in a list: what it runs and how it goes, without copying its state.
    pub fn summary(&self) -> SessionSummary {
        let (on_time, late) = self.fleet.handed_out();
        SessionSummary {
            id: self.id.clone(),
            map_id: self.map.public_id().to_string(),
            policy: self.policy_name.clone(),
            time: self.clock,
            seq: self.seq,
            robots: self.fleet.instance().robots.len(),
            tasks: self.fleet.instance().tasks.len(),
            pending: self.fleet.pending_count(),
            on_time,
            late,
        }
    }

    /// The grid the session runs on now.
    pub fn grid(&self) -> SessionMap {
        let grid = self.fleet.grid();
        let row =
            |y| (0..grid.width()).map(|x| if grid.is_free(Cell::new(x, y)) { '.' } else { '@' }).collect();
        SessionMap {
            map_id: self.map.public_id().to_string(),
            revision: format!("{:016x}", self.fleet.revision()),
            width: grid.width(),
            height: grid.height(),
            rows: (0..grid.height()).map(row).collect(),
            blocked_by_events: self.blocked.iter().copied().collect(),
        }
    }
}

/// The session's policy, each decision timed into the decision-latency histogram; the last
/// one's time is kept for the session's view.
struct Timed(Box<dyn Policy>, Option<std::time::Duration>);

impl Policy for Timed {
    fn name(&self) -> &str {
        self.0.name()
    }

    fn choose(&mut self, state: &SimState<'_>, robot: usize) -> Result<Option<usize>, PolicyError> {
        let started = std::time::Instant::now();
        let choice = self.0.choose(state, robot);
        let took = started.elapsed();
        metrics::observe_decision(took);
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
