//! A blocking job's core: held while the job computes, lent while it waits (on the store's
//! commit, or on a batch of decisions another job runs), so the jobs queued for a core can
//! join the same commit or the same batch. The pool of cores is the caller's (the service's
//! semaphore); this module only knows that a core can be given back and taken again.

use std::cell::RefCell;
use std::sync::Arc;

/// This machine's cores (the CPUs this process may use).
pub fn count() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// Where a job's core comes from (the service's semaphore). A core is any value whose drop
/// gives it back.
pub trait CorePool: Send + Sync {
    /// A free core, if there is one now (never waits).
    fn try_take(&self) -> Option<Box<dyn Send>>;
}

/// A job's core and the pool it came from.
struct Taken {
    pool: Arc<dyn CorePool>,
    core: Box<dyn Send>,
}

thread_local! {
    /// The core of the blocking job running on this thread.
    static CORE: RefCell<Option<Taken>> = const { RefCell::new(None) };
}

/// A job's core, kept where [`lend_while`] finds it, and freed when the job ends (even by a
/// panic: the pool's thread lives on).
pub struct Held(());

impl Held {
    pub fn new(pool: Arc<dyn CorePool>, core: Box<dyn Send>) -> Self {
        CORE.set(Some(Taken { pool, core }));
        Self(())
    }
}

impl Drop for Held {
    fn drop(&mut self) {
        CORE.take();
    }
}

/// Runs `wait` (no CPU work) with this thread's core given to the jobs waiting for one. The
/// job takes a core back when one is free and otherwise goes on without: what follows a wait
/// is short, and a job back from it must not queue behind a new session's distance fields.
/// Outside a job (the CLI, tests) it only runs `wait`.
pub fn lend_while<T>(wait: impl FnOnce() -> T) -> T {
    let Some(Taken { pool, core }) = CORE.take() else { return wait() };
    drop(core);
    let out = wait();
    if let Some(core) = pool.try_take() {
        CORE.set(Some(Taken { pool, core }));
    }
    out
}
