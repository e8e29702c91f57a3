//! A live session: a [`Fleet`] (what an event does) with what makes it a session: its position
//! in its log, the event ids it accepted with the replies they got, and its clock. One entry
//! point, [`Session::handle`], holds the order of an event's steps (its id, the shared map,
//! the fleet, the log entry); [`Session::restore`] rebuilds a session from its log. No
//! transport, store or clock of its own: the caller appends the entry and answers.

mod restore;
#[cfg(test)]
mod tests;

use std::collections::{BTreeSet, HashMap};
use std::sync::Arc;

use crate::fleet::{Assignment, Event, Fleet, FleetError, FleetLimits};
use crate::map::{Cell, DistanceCache, RoutingMap};
use crate::policy::Policy;
use crate::problem::Instance;

pub use restore::RestoreError;

/// The longest event id a client may give, in bytes.
pub const MAX_EVENT_ID: usize = 200;

/// How much a session may hold.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SessionLimits {
    pub fleet: FleetLimits,
    /// Event ids (with their replies) kept for retries over the session's life.
    pub event_ids: usize,
}

/// One accepted event of a session's log: what a store keeps and a restore replays.
#[derive(Debug, Clone, PartialEq)]
pub struct LogEntry {
    /// 1 for the session's first event, then one more each.
    pub seq: u64,
    pub event_id: Option<String>,
    pub event: Event,
    /// The map revision the event was applied on.
    pub map_revision: u64,
    pub reply: Vec<Assignment>,
}

/// What handling an event came to.
#[derive(Debug, Clone, PartialEq)]
pub enum Handled {
    /// The event id was seen with this very event: its recorded reply, and nothing changed.
    Repeat(Vec<Assignment>),
    /// The event changed the session: the entry to append to its log (with the reply).
    Accepted(LogEntry),
}

/// Why a session refused an event; nothing changed.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    #[error(transparent)]
    Fleet(#[from] FleetError),
    #[error("event_id: must be 1 to {MAX_EVENT_ID} bytes")]
    EventIdLength,
    #[error("event ids: this session keeps {kept} already, at most {limit} (limits.event_ids)")]
    TooManyEventIds { kept: usize, limit: usize },
    #[error("event_id {0:?} was already used by another event of this session")]
    EventIdReused(String),
}

/// The map a session runs on, as its owner shares it between sessions: the session asks for
/// the current revision before an event, and changes cells through it. Errors are the
/// owner's (a map gone, a concurrent change), so it names the error type.
pub trait MapHead {
    type Error: From<SessionError>;
    /// The map's current revision: the session moves to it with its next event.
    fn current(&mut self) -> Result<Arc<RoutingMap>, Self::Error>;
    /// Blocks and frees cells (the session checked the change first), answering the new
    /// revision.
    fn change_cells(&mut self, blocked: &[Cell], freed: &[Cell]) -> Result<Arc<RoutingMap>, Self::Error>;
}

#[derive(Clone)]
pub struct Session {
    fleet: Fleet,
    /// Accepted events that carried a client id, with the reply they got: a retry is answered
    /// from here and changes nothing.
    replies: HashMap<String, (Event, Vec<Assignment>)>,
    max_event_ids: usize,
    /// Accepted events so far: the next one is number `seq + 1` of the log.
    seq: u64,
    /// The latest time an accepted event carried (0 before any).
    clock: f64,
    /// Cells this session's `cells_changed` events blocked (and did not free since).
    blocked: BTreeSet<Cell>,
}

impl Session {
    /// A session on `instance`; every robot is idle at time 0 and gets its first task (or is
    /// told there is none). The log is empty.
    pub fn start(
        instance: Instance,
        routing: Arc<RoutingMap>,
        limits: SessionLimits,
        policy: &mut dyn Policy,
    ) -> Result<(Self, Vec<Assignment>), FleetError> {
        let (fleet, first) = Fleet::start(instance, routing, limits.fleet, policy)?;
        Ok((Self::of(fleet, limits), first))
    }

    fn of(fleet: Fleet, limits: SessionLimits) -> Self {
        let (replies, seq, clock, blocked) = (HashMap::new(), 0, 0.0, BTreeSet::new());
        Self { fleet, replies, max_event_ids: limits.event_ids, seq, clock, blocked }
    }

    /// Handles one event: a repeat of an event id gets the recorded reply and changes nothing;
    /// otherwise the event is checked, the shared map changed (`cells_changed`, only once the
    /// fleet would take the change), and the fleet moved to the map's current revision and
    /// changed, deciding with `policy`. The caller appends the entry to the log before it
    /// answers. Refused: nothing changed, in the session or the map.
    pub fn handle<M: MapHead>(
        &mut self,
        event_id: Option<&str>,
        event: Event,
        map: &mut M,
        cache: &DistanceCache,
        policy: &mut dyn Policy,
    ) -> Result<Handled, M::Error> {
        if let Some(reply) = self.repeat(event_id, &event)? {
            return Ok(Handled::Repeat(reply));
        }
        let routing = match &event {
            Event::CellsChanged { time, blocked, freed } => {
                self.fleet.check_cells(*time, blocked).map_err(SessionError::from)?;
                map.change_cells(blocked, freed)?
            }
            _ => map.current()?,
        };
        let map_revision = routing.revision();
        // the fleet keeps what the event brings (a task, a robot): the log keeps the event
        let reply = self.fleet.apply(event.clone(), routing, cache, policy).map_err(SessionError::from)?;
        let entry = LogEntry {
            seq: self.seq + 1,
            event_id: event_id.map(str::to_string),
            event,
            map_revision,
            reply,
        };
        self.follow(&entry);
        Ok(Handled::Accepted(entry))
    }

    /// The recorded reply when `event_id` was seen with this very event; `None` when the id is
    /// new (or absent) and may be kept; refused when it came with another event, is
    /// malformed, or would pass the limit.
    fn repeat(&self, event_id: Option<&str>, event: &Event) -> Result<Option<Vec<Assignment>>, SessionError> {
        let Some(id) = event_id else { return Ok(None) };
        if id.is_empty() || id.len() > MAX_EVENT_ID {
            return Err(SessionError::EventIdLength);
        }
        match self.replies.get(id) {
            Some((seen, reply)) if seen == event => Ok(Some(reply.clone())),
            Some(_) => Err(SessionError::EventIdReused(id.to_string())),
            None if self.replies.len() >= self.max_event_ids => {
                Err(SessionError::TooManyEventIds { kept: self.replies.len(), limit: self.max_event_ids })
            }
            None => Ok(None),
        }
    }

    /// Takes an accepted entry's place in the log, its clock, its cells and its event id.
    fn follow(&mut self, entry: &LogEntry) {
        self.seq = entry.seq;
        self.clock = self.clock.max(entry.event.time());
        if let Event::CellsChanged { blocked, freed, .. } = &entry.event {
            self.blocked.extend(blocked);
            for c in freed {
                self.blocked.remove(c);
            }
        }
        if let Some(id) = &entry.event_id {
            self.replies.insert(id.clone(), (entry.event.clone(), entry.reply.clone()));
        }
    }

    /// The fleet, to read (views, routes, a forecast's copy).
    pub fn fleet(&self) -> &Fleet {
        &self.fleet
    }

    /// How many events the session accepted: the last entry's number in its log.
    pub fn seq(&self) -> u64 {
        self.seq
    }

    /// The latest time an accepted event carried (0 before any).
    pub fn clock(&self) -> f64 {
        self.clock
    }

    /// Cells this session's `cells_changed` events blocked and did not free since.
    pub fn blocked(&self) -> impl Iterator<Item = Cell> + '_ {
        self.blocked.iter().copied()
    }
}
