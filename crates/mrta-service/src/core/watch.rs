//! Viewers of a session (`GET /v1/sessions/{id}/watch`, server-sent events): every event this
//! process accepts is published, with its assignments, to the session's viewers, and so is
//! every plan a search between events lands (`plan`: what the plan now comes to). Each session
//! has one bounded buffer (limits.watch_buffer) that publishing never waits on: a viewer that
//! falls behind skips ahead and is told to resync, so a slow viewer never slows the fleet.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use tokio::sync::{OwnedSemaphorePermit, Semaphore, broadcast};

use super::ServiceError;
use mrta_core::fleet::{Assignment, Event};
use mrta_core::policy::PlanReport;

/// One accepted event, as viewers are sent it (in [`crate::api::v1::Change`]'s shape).
#[derive(Debug, Clone, PartialEq)]
pub struct Change {
    /// Its number in the session's log.
    pub seq: u64,
    pub event: Event,
    pub assignments: Vec<Assignment>,
}

/// A plan that a search between events landed, as of the session's change `seq`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanChange {
    pub seq: u64,
    pub report: PlanReport,
}

/// What is published to a session's viewers.
#[derive(Debug, Clone)]
enum Published {
    Change(Arc<Change>),
    Plan(PlanChange),
}

/// What a viewer is sent next.
#[derive(Debug, Clone, PartialEq)]
pub enum Message {
    Change(Arc<Change>),
    Plan(PlanChange),
    /// The viewer missed changes (`reason` says why): it should read the session again.
    Resync {
        reason: &'static str,
    },
    /// The session was deleted: the stream ends.
    Gone,
}

/// The viewers of every session, at most limits.viewers at once.
pub struct Watchers {
    channels: Mutex<HashMap<String, broadcast::Sender<Published>>>,
    viewers: Arc<Semaphore>,
    max_viewers: usize,
    buffer: usize,
    /// Set when the server shuts down: every stream ends.
    stopping: tokio::sync::watch::Sender<bool>,
}

impl Watchers {
    pub fn new(max_viewers: usize, buffer: usize) -> Self {
        let (viewers, buffer) = (Arc::new(Semaphore::new(max_viewers)), buffer.max(1));
        let stopping = tokio::sync::watch::Sender::new(false);
        Self { channels: Mutex::default(), viewers, max_viewers, buffer, stopping }
    }

    /// The server is shutting down: every viewer's stream ends (its client reconnects to
    /// whichever server takes over).
    pub fn stop(&self) {
        self.stopping.send_replace(true);
    }

    /// Resolves once [`Watchers::stop`] was called.
    pub fn stopped(&self) -> impl Future<Output = ()> + use<> {
        let mut rx = self.stopping.subscribe();
        async move {
            let _ = rx.wait_for(|&s| s).await;
        }
    }

    /// A new viewer of session `id`, seeing the changes published from now on; refused when
    /// limits.viewers are watching already. The caller checks who may watch.
    pub fn subscribe(&self, id: &str) -> Result<Viewer, ServiceError> {
        let permit = self.viewers.clone().try_acquire_owned().map_err(|_| ServiceError::Exhausted {
            message: format!("{} viewers are watching already (limits.viewers)", self.max_viewers),
            retry_after_s: 5,
        })?;
        let mut channels = self.channels.lock().unwrap_or_else(|e| e.into_inner());
        let sender = channels.entry(id.to_string()).or_insert_with(|| broadcast::channel(self.buffer).0);
        Ok(Viewer { changes: sender.subscribe(), seen: 0, _permit: permit })
    }

    /// Sends the change `change()` makes to session `id`'s viewers, made only if it has any;
    /// never waits.
    pub fn publish(&self, id: &str, change: impl FnOnce() -> Change) {
        self.send(id, || Published::Change(Arc::new(change())));
    }

    /// Tells session `id`'s viewers that a search landed a new plan; never waits.
    pub fn publish_plan(&self, id: &str, plan: PlanChange) {
        self.send(id, || Published::Plan(plan));
    }

    fn send(&self, id: &str, made: impl FnOnce() -> Published) {
        let sender = self.channels.lock().unwrap_or_else(|e| e.into_inner()).get(id).cloned();
        // the message is made outside the lock every session's events share
        if let Some(sender) = sender
            && sender.send(made()).is_err()
        {
            // every viewer left
            self.unwatched(id);
        }
    }

    /// Session `id` is gone: its viewers are told so.
    pub fn close(&self, id: &str) {
        self.channels.lock().unwrap_or_else(|e| e.into_inner()).remove(id);
    }

    /// Forgets session `id`'s channel when no viewer is left (one that was refused, or ended).
    pub fn unwatched(&self, id: &str) {
        let mut channels = self.channels.lock().unwrap_or_else(|e| e.into_inner());
        if channels.get(id).is_some_and(|c| c.receiver_count() == 0) {
            channels.remove(id);
        }
    }

    /// Viewers watching now.
    pub fn count(&self) -> usize {
        self.max_viewers - self.viewers.available_permits()
    }
}

/// One viewer's place in its session's changes.
pub struct Viewer {
    changes: broadcast::Receiver<Published>,
    /// The last change the viewer has (or had when it read the session).
    pub seen: u64,
    _permit: OwnedSemaphorePermit,
}

impl Viewer {
    /// The next message: the next change after `seen`, a plan landed since (not one older than
    /// a change the viewer has), a resync when the viewer fell behind the buffer, or `Gone`
    /// when the session was deleted.
    pub async fn next(&mut self) -> Message {
        loop {
            match self.changes.recv().await {
                Ok(Published::Change(change)) if change.seq <= self.seen => continue,
                Ok(Published::Change(change)) => {
                    self.seen = change.seq;
                    return Message::Change(change);
                }
                Ok(Published::Plan(plan)) if plan.seq < self.seen => continue,
                Ok(Published::Plan(plan)) => return Message::Plan(plan),
                Err(broadcast::error::RecvError::Lagged(_)) => {
                    return Message::Resync { reason: "behind: changes were dropped for this viewer" };
                }
                Err(broadcast::error::RecvError::Closed) => return Message::Gone,
            }
        }
    }

    /// Whether a session now at `seq` has changes this viewer did not get (another replica
    /// accepted them); from then on it counts from `seq`.
    pub fn missed(&mut self, seq: u64) -> bool {
        let missed = seq > self.seen;
        self.seen = self.seen.max(seq);
        missed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn change(seq: u64) -> Change {
        Change { seq, event: Event::idle("r1", seq as f64), assignments: vec![] }
    }

    #[tokio::test]
    async fn a_viewer_gets_each_change_once_in_order() {
        let watchers = Watchers::new(4, 8);
        let mut viewer = watchers.subscribe("s").unwrap();
        viewer.seen = 1;
        for seq in 1..=3 {
            watchers.publish("s", || change(seq));
        }
        // change 1 came before the viewer read the session: skipped
        assert_eq!(viewer.next().await, Message::Change(Arc::new(change(2))));
        assert_eq!(viewer.next().await, Message::Change(Arc::new(change(3))));
        watchers.close("s");
        assert_eq!(viewer.next().await, Message::Gone);
    }

    #[tokio::test]
    async fn a_viewer_behind_the_buffer_is_told_to_resync_and_publishing_never_waits() {
        let watchers = Watchers::new(4, 2);
        let mut slow = watchers.subscribe("s").unwrap();
        let mut fast = watchers.subscribe("s").unwrap();
        watchers.publish("s", || change(1));
        assert_eq!(fast.next().await, Message::Change(Arc::new(change(1))));
        for seq in 2..=10 {
            watchers.publish("s", || change(seq));
        }
        assert!(matches!(slow.next().await, Message::Resync { .. }));
        // after the resync it goes on from the oldest change still buffered
        assert_eq!(slow.next().await, Message::Change(Arc::new(change(9))));
        assert!(matches!(fast.next().await, Message::Resync { .. }));
    }

    #[tokio::test]
    async fn a_viewer_gets_the_plans_landed_since_its_last_change() {
        let watchers = Watchers::new(4, 8);
        let mut viewer = watchers.subscribe("s").unwrap();
        viewer.seen = 2;
        let plan = |seq, improvements| PlanChange {
            seq,
            report: PlanReport {
                predicted_on_time: 0.5,
                tasks: 3,
                improved_at: 0.0,
                searched_ms: 10.0,
                improvements,
            },
        };
        // landed on the state before a change the viewer already has: stale
        watchers.publish_plan("s", plan(1, 2));
        watchers.publish_plan("s", plan(2, 3));
        watchers.publish("s", || change(3));
        watchers.publish_plan("s", plan(3, 4));
        assert_eq!(viewer.next().await, Message::Plan(plan(2, 3)));
        assert_eq!(viewer.next().await, Message::Change(Arc::new(change(3))));
        assert_eq!(viewer.next().await, Message::Plan(plan(3, 4)));
    }

    #[test]
    fn viewers_are_bounded_and_a_session_without_viewers_keeps_no_channel() {
        let watchers = Watchers::new(1, 2);
        let viewer = watchers.subscribe("s").unwrap();
        assert!(matches!(watchers.subscribe("t"), Err(ServiceError::Exhausted { .. })));
        assert_eq!(watchers.count(), 1);
        drop(viewer);
        watchers.publish("s", || change(1));
        assert!(watchers.channels.lock().unwrap().is_empty());
        assert!(watchers.subscribe("t").is_ok());
    }

    #[test]
    fn a_viewer_counts_changes_made_elsewhere() {
        let watchers = Watchers::new(1, 2);
        let mut viewer = watchers.subscribe("s").unwrap();
        viewer.seen = 3;
        assert!(!viewer.missed(3));
        assert!(viewer.missed(5));
        assert_eq!(viewer.seen, 5);
    }
}
