//! Plans improved between events (`[improve]`): a session whose policy keeps a plan is owed
//! `session_ms` of search after its creation and after each event it accepts, and the
//! improver's workers spend it on time the machine has to spare ([`Exec::spare`]: at the
//! system's idle priority, never while a job is queued, stopped at once when one has to
//! queue, and waiting while requests in flight could use its core), in slices of 200 ms,
//! the tenants in turn and each tenant's sessions in turn, with at most `tenant_cores` slices
//! of one tenant at once.
//! A slice searches a copy of the session's fleet and plan, off its lock; the plan it found
//! replaces the session's only if no event came meanwhile (the next event's decision starts
//! from it, so the log, which records decisions, is unchanged in kind).

use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, Weak};
use std::time::{Duration, Instant};

use serde::Deserialize;

use super::watch::PlanChange;
use super::{App, Exec};
use crate::metrics;
use mrta_core::policy::Policy;

/// How long one slice searches before the improver turns to the next session: long enough
/// for a rollout late in an episode of a scarce fleet (the search's widest step), short
/// enough that tenants take turns several times a second.
const SLICE: Duration = Duration::from_millis(200);
/// How long a worker waits before it tries again for a spare core that was not free.
const BACKOFF: Duration = Duration::from_millis(5);

#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct ImproveConfig {
    /// Spare cores plans are improved on at once (0: none, plans change only at decisions).
    /// By default the bulk share: half the cores, at least one.
    pub cores: usize,
    /// Of those, the most one tenant's sessions may take at once.
    pub tenant_cores: usize,
    /// Search a session's plan is owed after its creation and after each event, in ms.
    pub session_ms: u64,
}

impl Default for ImproveConfig {
    fn default() -> Self {
        Self { cores: (mrta_core::cores::count() / 2).max(1), tenant_cores: 1, session_ms: 1000 }
    }
}

impl ImproveConfig {
    pub fn check(&self) -> Result<(), String> {
        if self.cores > 0 && self.tenant_cores == 0 {
            return Err(
                "improve.tenant_cores must be at least 1 (improve.cores = 0 turns improvement off)".into()
            );
        }
        if self.session_ms > 600_000 {
            return Err(format!("improve.session_ms {} is more than 600000 (10 minutes)", self.session_ms));
        }
        Ok(())
    }
}

/// One session's search still owed.
struct Owed {
    id: String,
    left: Duration,
}

/// What the workers share: the sessions owed search, by tenant in turn, and the slices each
/// tenant has running.
#[derive(Default)]
struct Queue {
    tenants: VecDeque<(String, VecDeque<Owed>)>,
    running: HashMap<String, usize>,
}

/// The sessions owed search and the workers that spend it.
pub struct Improver {
    config: ImproveConfig,
    queue: Mutex<Queue>,
    work: Arc<tokio::sync::Notify>,
    /// Searches begun in this server, and running now (the metrics count every server of
    /// the process).
    begun: AtomicU64,
    running: Arc<AtomicU64>,
}

impl Improver {
    pub fn new(config: ImproveConfig) -> Self {
        let (queue, work, begun, running) =
            (Mutex::default(), Arc::default(), AtomicU64::new(0), Arc::default());
        Self { config, queue, work, begun, running }
    }

    /// Searches begun so far, and running now.
    pub fn searches(&self) -> (u64, u64) {
        (self.begun.load(Ordering::Relaxed), self.running.load(Ordering::Relaxed))
    }

    /// A search begins: counted as running until the guard is dropped.
    fn begin(&self) -> Running {
        self.begun.fetch_add(1, Ordering::Relaxed);
        self.running.fetch_add(1, Ordering::Relaxed);
        Running(self.running.clone())
    }

    fn queue(&self) -> std::sync::MutexGuard<'_, Queue> {
        self.queue.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Session `id` of `tenant` changed (created, or an event accepted): it is owed a whole
    /// `session_ms` again.
    pub fn owe(&self, tenant: &str, id: &str) {
        if self.config.cores == 0 || self.config.session_ms == 0 {
            return;
        }
        let left = Duration::from_millis(self.config.session_ms);
        let mut q = self.queue();
        let sessions = match q.tenants.iter_mut().position(|(t, _)| t == tenant) {
            Some(i) => &mut q.tenants[i].1,
            None => {
                q.tenants.push_back((tenant.to_string(), VecDeque::new()));
                &mut q.tenants.back_mut().expect("just pushed").1
            }
        };
        match sessions.iter_mut().find(|o| o.id == id) {
            Some(owed) => owed.left = left,
            None => sessions.push_back(Owed { id: id.to_string(), left }),
        }
        drop(q);
        self.work.notify_one();
    }

    /// The next slice's session: the first tenant in turn with a session owed and a core to
    /// spare under `tenant_cores` (it goes to the back of the turn, its session too).
    fn next(&self) -> Option<(String, Owed)> {
        let mut q = self.queue();
        q.tenants.retain(|(_, sessions)| !sessions.is_empty());
        for _ in 0..q.tenants.len() {
            let (tenant, mut sessions) = q.tenants.pop_front()?;
            let running = q.running.get(&tenant).copied().unwrap_or(0);
            let owed = (running < self.config.tenant_cores).then(|| sessions.pop_front()).flatten();
            q.tenants.push_back((tenant.clone(), sessions));
            if let Some(owed) = owed {
                *q.running.entry(tenant.clone()).or_default() += 1;
                return Some((tenant, owed));
            }
        }
        None
    }

    /// A slice of `owed` ended having spent `spent` (or found the session gone: `None`).
    fn done(&self, tenant: &str, owed: Owed, spent: Option<Duration>) {
        // a worker that found the tenant's cores taken may go on now
        self.work.notify_one();
        let mut q = self.queue();
        if let Some(n) = q.running.get_mut(tenant) {
            *n -= 1;
            if *n == 0 {
                q.running.remove(tenant);
            }
        }
        let Some(spent) = spent else { return };
        let left = owed.left.saturating_sub(spent);
        let Some((_, sessions)) = q.tenants.iter_mut().find(|(t, _)| t == tenant) else {
            if !left.is_zero() {
                q.tenants.push_back((tenant.to_string(), VecDeque::from([Owed { left, ..owed }])));
            }
            return;
        };
        // an event meanwhile owed it afresh
        if !left.is_zero() && !sessions.iter().any(|o| o.id == owed.id) {
            sessions.push_back(Owed { left, ..owed });
        }
    }

    /// Starts the workers (none with improve.cores = 0); each ends with the app.
    pub fn start(app: &Arc<App>) {
        for _ in 0..app.improver.config.cores {
            tokio::spawn(worker(Arc::downgrade(app)));
        }
    }
}

/// A search running, until dropped.
struct Running(Arc<AtomicU64>);

impl Drop for Running {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::Relaxed);
    }
}

/// One worker: a slice at a time, while sessions are owed search and a spare core is free.
async fn worker(app: Weak<App>) {
    loop {
        let Some(strong) = app.upgrade() else { return };
        let Some((tenant, owed)) = strong.improver.next() else {
            let work = strong.improver.work.clone();
            drop(strong);
            // re-checked now and then: a worker woken for work another took, or an app gone
            let _ = tokio::time::timeout(Duration::from_secs(1), work.notified()).await;
            continue;
        };
        let spent = strong.improve_slice(&owed.id, &strong.exec).await;
        let spare = spent.is_some();
        strong.improver.done(&tenant, owed, spent.unwrap_or(Some(Duration::ZERO)));
        drop(strong);
        if !spare {
            tokio::time::sleep(BACKOFF).await;
        }
    }
}

impl App {
    /// One slice of search on session `id`: `None` when the machine had no core to spare or
    /// the session was busy (the worker pauses), `Some(None)` when the session is gone or
    /// keeps no plan (it leaves the queue), else the time spent. Only the
    /// search runs at idle priority ([`Exec::spare`]); the session is copied and the plan put
    /// back here, so that a thread the system lets wait never holds a session's lock. The
    /// copy (the session's weight) is held in the memory budget of work in flight meanwhile, so
    /// at most `improve.cores` copies exist and none while requests take that budget.
    async fn improve_slice(self: &Arc<Self>, id: &str, exec: &Exec) -> Option<Option<Duration>> {
        let Some(held) = self.sessions.get(id) else { return Some(None) };
        if !exec.can_spare() {
            return None;
        }
        let (copied, _copy) = {
            let session = match held.session.try_lock() {
                Ok(s) => s,
                // busy (an event, a read): tried again after a pause, not at once
                Err(std::sync::TryLockError::WouldBlock) => return None,
                // a decision failed in it: it is dropped at its next request
                Err(std::sync::TryLockError::Poisoned(_)) => return Some(None),
            };
            // the copy searched on is work in flight like a request's: none while the budget is full
            let Ok(hold) = self.budget.reserve("a plan's search between events", held.bytes()) else {
                return None;
            };
            (session.policy.fork().map(|policy| (session.seq(), session.fleet_copy(), policy)), hold)
        };
        let Some((seq, fleet, mut policy)) = copied else { return Some(None) };
        let _running = self.improver.begin();
        let slice = exec.spare(move || {
            let started = Instant::now();
            let changed = fleet.improve(policy.as_mut(), started + SLICE);
            (started.elapsed(), changed, mrta_core::cancel::requested(), policy)
        });
        let (spent, changed, preempted, policy) = match slice.await? {
            Ok(done) => done,
            Err(e) => {
                tracing::warn!(session = %id, error = %e, "improving a plan failed");
                return Some(None);
            }
        };
        // landed only on the state it was searched from, and told to the session's viewers
        let landed = changed.then(|| held.session.try_lock().ok().filter(|s| s.seq() == seq)).flatten().map(
            |mut s| {
                s.replace_plan(policy);
                s.policy.planned()
            },
        );
        if let Some(Some(report)) = landed {
            self.watchers.publish_plan(id, PlanChange { seq, report });
        }
        metrics::observe_plan_search(spent, changed, landed.is_some(), preempted);
        Some(Some(spent))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn improver(tenant_cores: usize) -> Improver {
        Improver::new(ImproveConfig { cores: 4, tenant_cores, session_ms: 100 })
    }

    #[test]
    fn tenants_take_turns_whatever_their_number_of_sessions() {
        let imp = improver(4);
        for id in ["a1", "a2", "a3"] {
            imp.owe("a", id);
        }
        imp.owe("b", "b1");
        let mut order = Vec::new();
        for _ in 0..4 {
            let (tenant, owed) = imp.next().unwrap();
            order.push(owed.id.clone());
            imp.done(&tenant, owed, Some(Duration::from_millis(20)));
        }
        assert_eq!(order, ["a1", "b1", "a2", "b1"]);
    }

    #[test]
    fn a_tenant_holds_at_most_its_cores_and_an_owed_session_rests_once_spent() {
        let imp = improver(1);
        imp.owe("a", "a1");
        imp.owe("a", "a2");
        let (tenant, first) = imp.next().unwrap();
        assert!(imp.next().is_none(), "a's one core is taken");
        imp.done(&tenant, first, Some(Duration::from_millis(100)));
        let (tenant, second) = imp.next().unwrap();
        assert_eq!(second.id, "a2");
        imp.done(&tenant, second, Some(Duration::from_millis(60)));
        let (tenant, again) = imp.next().unwrap();
        assert_eq!((again.id.as_str(), again.left), ("a2", Duration::from_millis(40)));
        // an event during the slice owes it afresh: the slice's remainder is not added again
        imp.owe("a", "a2");
        imp.done(&tenant, again, Some(Duration::from_millis(10)));
        let (_, fresh) = imp.next().unwrap();
        assert_eq!(fresh.left, Duration::from_millis(100));
        assert!(imp.next().is_none(), "a1 spent its 100 ms");
    }

    #[test]
    fn turned_off_it_owes_nothing() {
        let imp = Improver::new(ImproveConfig { cores: 0, ..ImproveConfig::default() });
        imp.owe("a", "a1");
        assert!(imp.next().is_none());
    }
}
