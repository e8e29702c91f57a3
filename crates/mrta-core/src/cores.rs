//! A blocking job's core: held while the job computes, lent while it waits (on the store's
//! commit, or on a batch of decisions another job runs), so the jobs queued for a core can
//! join the same commit or the same batch, and shared at checkpoints of long work once its
//! time slice is spent, so that a small job queued behind a long one waits a slice, not the
//! whole job. The pool of cores is the caller's (the service's semaphores); this module only
//! knows that a core can be given back and taken again.

use std::cell::RefCell;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// This machine's cores (the CPUs this process may use).
pub fn count() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// Where a job's core comes from (the service's semaphore). A core is any value whose drop
/// gives it back.
pub trait CorePool: Send + Sync {
    /// A free core, if there is one now (never waits).
    fn try_take(&self) -> Option<Box<dyn Send>>;
    /// Whether a job is queued for a core this pool's could serve.
    fn contended(&self) -> bool;
    /// A core once it is this job's turn (blocking, first come first served); `None` when the
    /// job is cancelled meanwhile ([`crate::cancel`]): it goes on without one to its end.
    fn take(&self) -> Option<Box<dyn Send>>;
}

/// How long a job computes before it gives its core to a job queued for one.
pub const SLICE: Duration = Duration::from_millis(20);

/// A job's core, the pool it came from, and since when it holds it.
struct Taken {
    pool: Arc<dyn CorePool>,
    core: Box<dyn Send>,
    since: Instant,
}

thread_local! {
    /// The core of the blocking job running on this thread.
    static CORE: RefCell<Option<Taken>> = const { RefCell::new(None) };
    /// Whether the job is inside [`unshared`] work.
    static UNSHARED: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
    /// What spare work running on this thread waits on at its checkpoints ([`yielding`]).
    static BUSY: RefCell<Option<Foreground>> = const { RefCell::new(None) };
}

/// Says whether the machine's foreground work could use the core spare work runs on.
pub type Foreground = Arc<dyn Fn() -> bool + Send + Sync>;

/// How long spare work sleeps before it asks [`Foreground`] again.
const PAUSE: Duration = Duration::from_micros(200);

/// A job's core, kept where [`lend_while`] finds it, and freed when the job ends (even by a
/// panic: the pool's thread lives on).
pub struct Held(());

impl Held {
    pub fn new(pool: Arc<dyn CorePool>, core: Box<dyn Send>) -> Self {
        CORE.set(Some(Taken { pool, core, since: Instant::now() }));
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
    let Some(Taken { pool, core, .. }) = CORE.take() else { return wait() };
    drop(core);
    let out = wait();
    if let Some(core) = pool.try_take() {
        CORE.set(Some(Taken { pool, core, since: Instant::now() }));
    }
    out
}

/// Runs `f` keeping this job's core to its end (no sharing at its [`checkpoint`]s): work that others wait
/// for while holding cores of their own (a session's restore, which the requests for that
/// session wait on) must not queue for a core behind them.
pub fn unshared<T>(f: impl FnOnce() -> T) -> T {
    struct Restore(bool);
    impl Drop for Restore {
        fn drop(&mut self) {
            UNSHARED.set(self.0);
        }
    }
    let _restore = Restore(UNSHARED.replace(true));
    f()
}

/// A checkpoint of long CPU work (every decision of an episode, every distance field, every
/// move of the local search): the job shares its core (`share`), then says whether its
/// requester gave up ([`crate::cancel::requested`]), so the work stops.
pub fn checkpoint() -> bool {
    share();
    wait_while_busy();
    crate::cancel::requested()
}

/// Runs `f`, work nobody waits for (a plan improved between events), so that at each of its
/// checkpoints it waits while `busy` says the foreground could use its core: even at the
/// system's idle priority, a search computing beside a request slows it (on a small virtual
/// machine a busy vCPU slows its neighbour), so it steps aside for the request's whole time.
pub fn yielding<T>(busy: Foreground, f: impl FnOnce() -> T) -> T {
    struct Restore(Option<Foreground>);
    impl Drop for Restore {
        fn drop(&mut self) {
            BUSY.set(self.0.take());
        }
    }
    let _restore = Restore(BUSY.replace(Some(busy)));
    f()
}

/// Sleeps while this thread's spare work is told the foreground is busy (until it is
/// cancelled); nothing outside [`yielding`].
fn wait_while_busy() {
    let Some(busy) = BUSY.with_borrow(|b| b.clone()) else { return };
    while busy() && !crate::cancel::requested() {
        std::thread::sleep(PAUSE);
    }
}

/// Once this job has held its core for a [`SLICE`] while another job is queued for one, it
/// gives the core up and queues for one again behind it. Cheap when there is nothing to do (a
/// clock read and an atomic load); outside a job it does nothing.
fn share() {
    if UNSHARED.get() {
        return;
    }
    let due =
        CORE.with_borrow(|c| c.as_ref().is_some_and(|t| t.since.elapsed() >= SLICE && t.pool.contended()));
    if !due {
        return;
    }
    let Some(Taken { pool, core, .. }) = CORE.take() else { return };
    drop(core);
    if let Some(core) = pool.take() {
        CORE.set(Some(Taken { pool, core, since: Instant::now() }));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicUsize, Ordering};

    /// Always contended; counts the cores taken back.
    #[derive(Default)]
    struct Busy(AtomicUsize);

    impl CorePool for Busy {
        fn try_take(&self) -> Option<Box<dyn Send>> {
            Some(Box::new(()))
        }
        fn contended(&self) -> bool {
            true
        }
        fn take(&self) -> Option<Box<dyn Send>> {
            self.0.fetch_add(1, Ordering::Relaxed);
            Some(Box::new(()))
        }
    }

    #[test]
    fn spare_work_waits_while_the_foreground_is_busy_unless_it_is_cancelled() {
        use std::sync::atomic::AtomicBool;
        let busy = Arc::new(AtomicBool::new(true));
        let spare = |cancel: Arc<AtomicBool>| {
            let busy = busy.clone();
            std::thread::spawn(move || {
                let gate: Foreground = Arc::new(move || busy.load(Ordering::Relaxed));
                crate::cancel::scope(cancel, || yielding(gate, checkpoint))
            })
        };
        let (waiting, cancelled) = (Arc::new(AtomicBool::new(false)), Arc::new(AtomicBool::new(false)));
        let (goes_on, stops) = (spare(waiting), spare(cancelled.clone()));
        std::thread::sleep(Duration::from_millis(50));
        assert!(!goes_on.is_finished() && !stops.is_finished(), "both wait at the checkpoint");
        cancelled.store(true, Ordering::Relaxed);
        assert!(stops.join().unwrap(), "cancelled while it waited, it stops");
        assert!(!goes_on.is_finished(), "the other still waits");
        busy.store(false, Ordering::Relaxed);
        assert!(!goes_on.join().unwrap(), "once the foreground is idle it goes on");
        assert!(!BUSY.with_borrow(|b| b.is_some()), "no gate outside yielding");
    }

    #[test]
    fn a_job_shares_its_core_past_its_slice_unless_its_work_is_unshared() {
        let pool = Arc::new(Busy::default());
        let _held = Held::new(pool.clone(), Box::new(()));
        share();
        assert_eq!(pool.0.load(Ordering::Relaxed), 0, "within its slice it keeps the core");
        std::thread::sleep(SLICE);
        unshared(share);
        assert_eq!(pool.0.load(Ordering::Relaxed), 0, "unshared work keeps it");
        share();
        assert_eq!(pool.0.load(Ordering::Relaxed), 1, "past its slice it queued again");
    }
}
