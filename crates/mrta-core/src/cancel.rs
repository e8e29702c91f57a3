//! Stopping work nobody waits for any more: a blocking job runs under a flag that its
//! requester raises when it gives up (a timeout, a client gone, shutdown), and long loops check
//! it between steps (distance fields, one per task; episodes, rollouts' simulated ones and so
//! forecasts, one per decision; the local search, one per move), so the job's CPU and memory
//! are freed at once.

use std::cell::RefCell;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

thread_local! {
    static FLAG: RefCell<Option<Arc<AtomicBool>>> = const { RefCell::new(None) };
}

/// Runs `f` on this thread under `flag` (the previous flag is back afterwards).
pub fn scope<T>(flag: Arc<AtomicBool>, f: impl FnOnce() -> T) -> T {
    under(Some(flag), f)
}

/// Runs `f` on this thread under no flag: work that must finish once begun (applying an
/// accepted event to a live fleet) is not cut short by its request's deadline.
pub fn shielded<T>(f: impl FnOnce() -> T) -> T {
    under(None, f)
}

/// Runs `f` under `flag`, and puts the previous flag back afterwards, even when `f` panics.
fn under<T>(flag: Option<Arc<AtomicBool>>, f: impl FnOnce() -> T) -> T {
    struct Restore(Option<Arc<AtomicBool>>);
    impl Drop for Restore {
        fn drop(&mut self) {
            FLAG.set(self.0.take());
        }
    }
    let _restore = Restore(FLAG.replace(flag));
    f()
}

/// The flag of the scope this thread runs in, to run helper threads under it too.
pub fn current() -> Option<Arc<AtomicBool>> {
    FLAG.with_borrow(|f| f.clone())
}

/// Whether the work running on this thread should stop (false outside any [`scope`]).
pub fn requested() -> bool {
    FLAG.with_borrow(|f| f.as_ref().is_some_and(|f| f.load(Ordering::Relaxed)))
}

/// Raises a flag when dropped before [`Armed::disarm`]: a future that owns one cancels its
/// job when the future itself is dropped (a request past its deadline).
pub struct Armed(Option<Arc<AtomicBool>>);

impl Armed {
    pub fn new(flag: Arc<AtomicBool>) -> Self {
        Self(Some(flag))
    }

    /// The job finished: nothing to cancel.
    pub fn disarm(mut self) {
        self.0 = None;
    }
}

impl Drop for Armed {
    fn drop(&mut self) {
        if let Some(flag) = self.0.take() {
            flag.store(true, Ordering::Relaxed);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_dropped_armed_guard_cancels_the_scope_and_a_disarmed_one_does_not() {
        assert!(!requested());
        let flag = Arc::new(AtomicBool::new(false));
        Armed::new(flag.clone()).disarm();
        assert!(!scope(flag.clone(), requested));
        drop(Armed::new(flag.clone()));
        assert!(scope(flag, requested));
        assert!(!requested(), "the flag is the scope's only");
        let raised = Arc::new(AtomicBool::new(true));
        assert!(scope(raised, || !shielded(requested) && requested()), "shielded work sees no flag");
    }
}
