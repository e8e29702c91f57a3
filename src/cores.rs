//! A blocking job's core: held while the job computes, lent while it waits (on the store's
//! commit, or on a batch of decisions another job runs), so the jobs queued for a core can
//! join the same commit or the same batch.

use std::cell::RefCell;

use tokio::sync::OwnedSemaphorePermit;

/// This machine's cores (the CPUs this process may use).
pub fn count() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

thread_local! {
    /// The core permit of the blocking job running on this thread.
    static CORE: RefCell<Option<OwnedSemaphorePermit>> = const { RefCell::new(None) };
}

/// A job's core, kept where [`lend_while`] finds it, and freed when the job ends (even by a
/// panic: the pool's thread lives on).
pub struct Held(());

impl Held {
    pub fn new(core: OwnedSemaphorePermit) -> Self {
        CORE.set(Some(core));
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
    let pool = CORE.take().map(|core| core.semaphore().clone());
    let out = wait();
    if let Some(pool) = pool {
        CORE.set(pool.try_acquire_owned().ok());
    }
    out
}
