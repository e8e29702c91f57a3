//! A session's semantics without a server or a store: event ids, staleness, the shared map
//! and restore.

use std::sync::Arc;

use super::*;
use crate::fleet::tests::{LIMITS, open_map, small};
use crate::fleet::{FleetError, RobotStatus};
use crate::map::{Connectivity, Grid};
use crate::policy::Edf;

const SESSION_LIMITS: SessionLimits = SessionLimits { fleet: LIMITS, event_ids: 3 };

/// The shared map as the tests keep it: one map, changed in place, counting its changes.
struct OneMap {
    routing: Arc<RoutingMap>,
    changes: usize,
}

impl MapHead for OneMap {
    type Error = SessionError;

    fn current(&mut self) -> Result<Arc<RoutingMap>, SessionError> {
        Ok(self.routing.clone())
    }

    fn change_cells(&mut self, blocked: &[Cell], freed: &[Cell]) -> Result<Arc<RoutingMap>, SessionError> {
        self.changes += 1;
        let grid = self.routing.grid().clone();
        let free = move |c: Cell| freed.contains(&c) || (grid.is_free(c) && !blocked.contains(&c));
        let (w, h) = (self.routing.grid().width(), self.routing.grid().height());
        let grid = Grid::from_fn(w, h, free);
        self.routing = Arc::new(RoutingMap::new("open", Arc::new(grid), Connectivity::Eight));
        Ok(self.routing.clone())
    }
}

struct Started {
    session: Session,
    first: Vec<Assignment>,
    map: OneMap,
    cache: DistanceCache,
    start: u64,
    instance: Instance,
}

fn started() -> Started {
    let (routing, cache) = (open_map(20), DistanceCache::default());
    let instance = small(&routing, &cache);
    let start = routing.revision();
    let (session, first) =
        Session::start(instance.clone(), routing.clone(), SESSION_LIMITS, &mut Edf).unwrap();
    Started { session, first, map: OneMap { routing, changes: 0 }, cache, start, instance }
}

impl Started {
    fn handle(&mut self, id: Option<&str>, event: Event) -> Result<Handled, SessionError> {
        self.session.handle(id, event, &mut self.map, &self.cache, &mut Edf)
    }

    /// The robot told its task first, reporting idle when its task ends.
    fn next_idle(&self) -> Event {
        let robots = self.session.fleet().robots();
        let r = (robots.iter().filter(|r| r.status == RobotStatus::Assigned))
            .min_by(|a, b| a.time.total_cmp(&b.time))
            .expect("a robot on a task");
        Event::idle(r.id.clone(), r.time)
    }
}

fn snapshot(s: &Session) -> String {
    format!("{} {} {:?} {:?}", s.seq(), s.clock(), s.fleet().robots(), s.blocked().collect::<Vec<_>>())
}

fn accepted(h: Handled) -> LogEntry {
    match h {
        Handled::Accepted(entry) => entry,
        Handled::Repeat(reply) => panic!("a repeat ({reply:?}) where a new event was sent"),
    }
}

#[test]
fn an_accepted_event_is_the_next_entry_of_the_log() {
    let mut s = started();
    let event = s.next_idle();
    let entry = accepted(s.handle(Some("e1"), event.clone()).unwrap());
    assert_eq!((entry.seq, entry.event_id.as_deref(), &entry.event), (1, Some("e1"), &event));
    assert_eq!(entry.map_revision, s.start);
    assert_eq!((s.session.seq(), s.session.clock()), (1, event.time()));
    let second = accepted(s.handle(None, s.next_idle()).unwrap());
    assert_eq!((second.seq, second.event_id), (2, None));
}

#[test]
fn a_repeated_event_id_gets_its_recorded_reply_and_changes_nothing() {
    let mut s = started();
    let event = s.next_idle();
    let entry = accepted(s.handle(Some("e1"), event.clone()).unwrap());
    let before = snapshot(&s.session);
    assert_eq!(s.handle(Some("e1"), event).unwrap(), Handled::Repeat(entry.reply));
    assert_eq!(snapshot(&s.session), before);
}

#[test]
fn an_event_id_is_refused_with_another_event_malformed_or_past_the_limit() {
    let mut s = started();
    let first = s.next_idle();
    accepted(s.handle(Some("e1"), first).unwrap());
    let before = snapshot(&s.session);
    let other = s.next_idle();
    assert!(
        matches!(s.handle(Some("e1"), other.clone()), Err(SessionError::EventIdReused(id)) if id == "e1")
    );
    assert!(matches!(s.handle(Some(""), other.clone()), Err(SessionError::EventIdLength)));
    let long = "x".repeat(MAX_EVENT_ID + 1);
    assert!(matches!(s.handle(Some(&long), other.clone()), Err(SessionError::EventIdLength)));
    assert_eq!(snapshot(&s.session), before, "refused: nothing changed");
    // the limit: 3 ids kept, then a fourth is refused (an event without an id still goes)
    for id in ["e2", "e3"] {
        let e = Event::TaskCancelled { time: s.session.clock(), task: "t-none".into() };
        assert!(s.handle(Some(id), e).is_err(), "an unknown task is refused, its id not kept");
        let e = Event::RobotLeft { time: s.session.clock(), robot: "r-none".into() };
        assert!(s.handle(Some(id), e).is_err());
    }
    let time = s.session.clock();
    accepted(
        s.handle(Some("e2"), Event::CapacityChanged { time, robot: "r0".into(), capacity: vec![1.0, 0.0] })
            .unwrap(),
    );
    accepted(
        s.handle(Some("e3"), Event::CapacityChanged { time, robot: "r0".into(), capacity: vec![2.0, 0.0] })
            .unwrap(),
    );
    let fourth = Event::CapacityChanged { time, robot: "r0".into(), capacity: vec![3.0, 0.0] };
    assert!(matches!(
        s.handle(Some("e4"), fourth.clone()),
        Err(SessionError::TooManyEventIds { kept: 3, limit: 3 })
    ));
    accepted(s.handle(None, fourth).unwrap());
}

#[test]
fn a_stale_report_is_refused_and_changes_nothing() {
    let mut s = started();
    let event = s.next_idle();
    accepted(s.handle(None, event.clone()).unwrap());
    let before = snapshot(&s.session);
    // the same report again, without an id: not news
    assert!(matches!(s.handle(None, event), Err(SessionError::Fleet(FleetError::Stale { .. }))));
    assert_eq!(snapshot(&s.session), before);
}

#[test]
fn a_cells_change_the_fleet_refuses_leaves_the_shared_map_as_it_was() {
    let mut s = started();
    let revision = s.map.routing.revision();
    // r0 stands at (0, 0) or heads to its first task
    let r0 = s.session.fleet().robots().into_iter().find(|r| r.id == "r0").unwrap();
    let refused = Event::CellsChanged { time: 1.0, blocked: vec![r0.cell], freed: vec![] };
    assert!(matches!(s.handle(None, refused), Err(SessionError::Fleet(FleetError::Conflict { .. }))));
    assert_eq!((s.map.changes, s.map.routing.revision(), s.session.seq()), (0, revision, 0));
    // one it takes: the map changes once, and the entry names the new revision
    let taken = Event::CellsChanged { time: 1.0, blocked: vec![Cell::new(10, 10)], freed: vec![] };
    let entry = accepted(s.handle(None, taken).unwrap());
    assert_eq!(s.map.changes, 1);
    assert_ne!(entry.map_revision, revision);
    assert_eq!(entry.map_revision, s.map.routing.revision());
    assert_eq!(s.session.blocked().collect::<Vec<_>>(), [Cell::new(10, 10)]);
}

/// Drives a session with ids on some events and a map change, keeping its log.
fn driven() -> (Started, Vec<LogEntry>) {
    let mut s = started();
    let mut log = Vec::new();
    log.push(accepted(s.handle(Some("a"), s.next_idle()).unwrap()));
    let wall =
        Event::CellsChanged { time: s.session.clock(), blocked: vec![Cell::new(10, 10)], freed: vec![] };
    log.push(accepted(s.handle(None, wall).unwrap()));
    while s.session.fleet().robots().iter().any(|r| r.status == RobotStatus::Assigned) {
        let id = format!("i{}", log.len());
        let id = (log.len() % 2 == 0 && log.len() < 4).then_some(id);
        log.push(accepted(s.handle(id.as_deref(), s.next_idle()).unwrap()));
    }
    (s, log)
}

fn restored(s: &Started, log: &[LogEntry]) -> Result<Session, RestoreError> {
    let revisions = [open_map(20), s.map.routing.clone()];
    let routing_at = |rev: u64| revisions.iter().find(|r| r.revision() == rev).cloned();
    Session::restore(s.instance.clone(), SESSION_LIMITS, (s.start, &s.first), log, &routing_at, &s.cache)
}

#[test]
fn a_session_restored_from_its_log_is_the_session_that_was() {
    let (mut s, log) = driven();
    assert!(log.len() >= 4, "{} entries", log.len());
    let mut back = restored(&s, &log).unwrap();
    assert_eq!(snapshot(&back), snapshot(&s.session));
    assert_eq!(back.fleet().schedule("edf").robots, s.session.fleet().schedule("edf").robots);
    // its event ids answer retries as before
    let repeat = back.handle(Some("a"), log[0].event.clone(), &mut s.map, &s.cache, &mut Edf).unwrap();
    assert_eq!(repeat, Handled::Repeat(log[0].reply.clone()));
    // and the next event gets the same answer from both
    let time = s.session.clock() + 1.0;
    let task = crate::problem::Task::new("t9", Cell::new(3, 3), 1.0, 0, time + 50.0);
    let event = Event::TaskAdded { time, task };
    let there = accepted(back.handle(None, event.clone(), &mut s.map, &s.cache, &mut Edf).unwrap());
    assert_eq!(there, accepted(s.handle(None, event).unwrap()));
}

#[test]
fn a_log_with_a_gap_or_another_answer_is_refused() {
    let (s, log) = driven();
    let mut gap = log.clone();
    gap.remove(1);
    assert!(matches!(restored(&s, &gap), Err(RestoreError::Numbering { index: 2, seq: 3 })));
    let mut other = log.clone();
    other[0].reply.clear();
    assert!(matches!(restored(&s, &other), Err(RestoreError::Fleet(_))));
}
