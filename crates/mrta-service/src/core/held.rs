//! The sessions this process holds in memory, weighed by what each keeps (its footprint,
//! `budget.rs`) against memory.sessions_mb. With a store they are a cache of the stored
//! sessions: past the budget the least used leave memory and are restored from their log when
//! next used. Without one they are all there is, and a new session past the budget is refused.

use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use super::budget::kib;
use super::{Served, ServiceError};

/// One held session, with its owner and weight outside its lock (counting and weighing never
/// wait for a decision).
pub struct Held {
    pub tenant: String,
    kib: u32,
    pub session: Mutex<Served>,
}

impl Held {
    pub fn new(session: Served, bytes: u64) -> Arc<Self> {
        let tenant = session.who.tenant.name().to_string();
        Arc::new(Self { tenant, kib: kib(bytes), session: Mutex::new(session) })
    }

    /// What the session keeps, as weighed when it was held: what a copy of it takes.
    pub fn bytes(&self) -> u64 {
        u64::from(self.kib) * 1024
    }
}

pub struct HeldSessions {
    cache: moka::sync::Cache<String, Arc<Held>>,
    capacity_kib: u64,
}

impl HeldSessions {
    /// Sessions idle for `ttl` leave; at most `bytes` are held.
    pub fn new(ttl: Duration, bytes: u64) -> Self {
        let capacity_kib = bytes / 1024;
        let cache = moka::sync::Cache::builder()
            .time_to_idle(ttl)
            .max_capacity(capacity_kib)
            .weigher(|_: &String, held: &Arc<Held>| held.kib)
            .build();
        Self { cache, capacity_kib }
    }

    /// Whether `session` is still the copy of `id` held (it is dropped, under its lock, when
    /// it went stale).
    pub fn holds(&self, id: &str, session: &Arc<Held>) -> bool {
        self.get(id).is_some_and(|held| Arc::ptr_eq(&held, session))
    }

    /// Session `id`'s lock. A decision that panicked (a bug) left its state half-changed: the
    /// session is dropped rather than served wrong.
    pub fn lock<'a>(
        &self,
        id: &str,
        session: &'a Mutex<Served>,
    ) -> Result<MutexGuard<'a, Served>, ServiceError> {
        session.lock().map_err(|_| {
            self.invalidate(id);
            ServiceError::Internal(format!("session {id} was dropped after a failed decision"))
        })
    }

    pub fn get(&self, id: &str) -> Option<Arc<Held>> {
        self.cache.get(id)
    }

    pub fn insert(&self, id: String, held: Arc<Held>) {
        self.cache.insert(id, held);
    }

    /// The held session `id`, else the one `load` makes (once, however many ask at once).
    pub fn get_or_load<E: Send + Sync + 'static>(
        &self,
        id: &str,
        load: impl FnOnce() -> Result<Arc<Held>, E>,
    ) -> Result<Arc<Held>, Arc<E>> {
        self.cache.try_get_with(id.to_string(), load)
    }

    pub fn invalidate(&self, id: &str) {
        self.cache.invalidate(id);
    }

    /// Whether `id` was held.
    pub fn remove(&self, id: &str) -> bool {
        self.cache.remove(id).is_some()
    }

    pub fn count(&self) -> u64 {
        self.cache.run_pending_tasks();
        self.cache.entry_count()
    }

    /// The ids of `tenant`'s sessions held now.
    pub fn ids_of(&self, tenant: &str) -> Vec<String> {
        self.cache.iter().filter(|(_, held)| held.tenant == tenant).map(|(id, _)| id.to_string()).collect()
    }

    /// Sessions of `tenant` held now.
    pub fn count_of(&self, tenant: &str) -> u64 {
        self.cache.iter().filter(|(_, held)| held.tenant == tenant).count() as u64
    }

    /// Whether `bytes` more fit beside those held.
    pub fn fits(&self, bytes: u64) -> bool {
        self.cache.run_pending_tasks();
        self.cache.weighted_size() + bytes.div_ceil(1024) <= self.capacity_kib
    }

    /// Bytes the held sessions keep.
    pub fn bytes(&self) -> u64 {
        self.cache.run_pending_tasks();
        self.cache.weighted_size() * 1024
    }
}
