//! Where every request's work runs, for both transports: admission (limits.concurrency, shed
//! at once past it), the request timeout, and the blocking pool for CPU work (one job per core,
//! bulk work on at most half of them). A job ends with its request: at the request's deadline,
//! when its client goes away, or at the end of shutdown's drain, its cancel flag is raised
//! ([`mrta_core::cancel`]) and the job stops at its next check.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Duration;

use tokio::sync::{OwnedSemaphorePermit, Semaphore, watch};
use tokio::time::Instant;

use super::{Limits, ServiceError, metrics};
use mrta_core::{cancel, cores};

/// How long a job may hold a core.
#[derive(Clone, Copy, PartialEq, Eq)]
pub enum Work {
    /// One decision (an event), or reading a session: milliseconds.
    Decision,
    /// A whole instance (a solve, a new session's distances): up to seconds.
    Bulk,
}

/// Jobs queued for a permit now, by kind of permit.
#[derive(Default)]
struct Queued {
    bulk: AtomicUsize,
    cpu: AtomicUsize,
}

/// Counts one job queued while it lives.
struct InQueue<'a>(&'a AtomicUsize);

impl<'a> InQueue<'a> {
    fn new(count: &'a AtomicUsize) -> Self {
        count.fetch_add(1, Ordering::Relaxed);
        Self(count)
    }
}

impl Drop for InQueue<'_> {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::Relaxed);
    }
}

/// The permits one kind of job holds (a core, and for bulk work a bulk permit too), as the
/// library's pool a job lends its core to while it waits and shares it from at checkpoints.
struct Pool {
    bulk: Option<Arc<Semaphore>>,
    cpu: Arc<Semaphore>,
    queued: Arc<Queued>,
    runtime: tokio::runtime::Handle,
}

/// A job's permits: held while it computes.
type Permits = (Option<OwnedSemaphorePermit>, OwnedSemaphorePermit);

impl Pool {
    /// The job's permits once it is its turn (fair semaphores: in arrival order).
    async fn acquire(&self) -> Result<Permits, tokio::sync::AcquireError> {
        let bulk = match &self.bulk {
            Some(bulk) => {
                let _queued = InQueue::new(&self.queued.bulk);
                Some(bulk.clone().acquire_owned().await?)
            }
            None => None,
        };
        let _queued = InQueue::new(&self.queued.cpu);
        Ok((bulk, self.cpu.clone().acquire_owned().await?))
    }
}

impl cores::CorePool for Pool {
    fn try_take(&self) -> Option<Box<dyn Send>> {
        let bulk = match &self.bulk {
            Some(bulk) => Some(bulk.clone().try_acquire_owned().ok()?),
            None => None,
        };
        Some(Box::new((bulk, self.cpu.clone().try_acquire_owned().ok()?)))
    }

    /// Only bulk work shares its core. A decision is short, and it holds its session's lock
    /// while it decides: were it to queue for a core again, the jobs waiting for that lock
    /// could hold every core.
    fn contended(&self) -> bool {
        self.bulk.is_some()
            && (self.queued.cpu.load(Ordering::Relaxed) > 0 || self.queued.bulk.load(Ordering::Relaxed) > 0)
    }

    fn take(&self) -> Option<Box<dyn Send>> {
        // on the job's own thread, so the cancel flag it checks is the job's
        self.runtime.block_on(async {
            let acquire = self.acquire();
            tokio::pin!(acquire);
            loop {
                tokio::select! {
                    permits = &mut acquire => return permits.ok().map(|p| Box::new(p) as Box<dyn Send>),
                    () = tokio::time::sleep(Duration::from_millis(10)) => {
                        if cancel::requested() {
                            return None;
                        }
                    }
                }
            }
        })
    }
}

/// The admission slots and the worker permits.
pub struct Exec {
    /// Requests in flight over both protocols (limits.concurrency).
    inflight: Arc<Semaphore>,
    concurrency: usize,
    /// One permit per core for CPU work (solves, session creation, decisions).
    cpu: Arc<Semaphore>,
    /// What a decision holds (a core) and what bulk work holds (a core and one of half the
    /// cores' bulk permits, at least one: solves, session creation, forecasts).
    decisions: Arc<Pool>,
    bulk: Arc<Pool>,
    timeout: Duration,
    /// Raised at the end of shutdown's drain: every job still running is cancelled.
    stopping: watch::Sender<bool>,
}

tokio::task_local! {
    /// When the request this task serves is due: its jobs are cancelled then.
    static DUE: Instant;
}

/// How long past its deadline a request may wait for its job to stop at a check (one decision
/// of a model on a large instance) before the request is dropped regardless.
const STOP_GRACE: Duration = Duration::from_secs(1);

impl Exec {
    pub fn new(limits: &Limits) -> Self {
        let cores = cores::count();
        let concurrency = limits.concurrency.max(1);
        let cpu = Arc::new(Semaphore::new(cores));
        let queued = Arc::new(Queued::default());
        let pool = |bulk: Option<usize>| {
            Arc::new(Pool {
                bulk: bulk.map(|n| Arc::new(Semaphore::new(n))),
                cpu: cpu.clone(),
                queued: queued.clone(),
                runtime: tokio::runtime::Handle::current(),
            })
        };
        Self {
            inflight: Arc::new(Semaphore::new(concurrency)),
            concurrency,
            decisions: pool(None),
            bulk: pool(Some((cores / 2).max(1))),
            cpu,
            timeout: limits.request_timeout(),
            stopping: watch::Sender::new(false),
        }
    }

    /// Cancels every job running now and every one that starts after (the end of shutdown).
    pub fn cancel_all(&self) {
        self.stopping.send_replace(true);
    }

    /// A slot for one request (or one streamed event), or `Exhausted` at once when every slot
    /// is taken: shedding instead of queueing without bound. The slot is held until dropped.
    pub fn admit(&self) -> Result<OwnedSemaphorePermit, ServiceError> {
        self.inflight.clone().try_acquire_owned().map_err(|_| {
            metrics::observe_shed();
            ServiceError::Exhausted {
                message: "too many requests in flight (limits.concurrency)".into(),
                retry_after_s: 1,
            }
        })
    }

    /// `request` within limits.request_timeout_ms, `Timeout` past it. At the deadline the
    /// request's jobs are cancelled and waited for ([`Exec::blocking`]), so a job that has
    /// finished what it began (a session stored) is answered, and one that had not does
    /// nothing more; what does not end within [`STOP_GRACE`] after is dropped.
    pub async fn deadline<T>(
        &self,
        request: impl Future<Output = Result<T, ServiceError>>,
    ) -> Result<T, ServiceError> {
        let due = Instant::now() + self.timeout;
        let request = DUE.scope(due, request);
        tokio::time::timeout_at(due + STOP_GRACE, request)
            .await
            .map_err(|_| ServiceError::request_timeout())?
    }

    /// Runs CPU work off the async executor, at most one job per core at a time; the rest wait
    /// their turn in arrival order (fair semaphores). Bulk work may take only half the cores, so
    /// a burst of new sessions or solves cannot hold up the decisions of running fleets; and a
    /// long bulk job shares its permits at its checkpoints ([`cores::checkpoint`]): once it has held them
    /// for a slice (20 ms) while another job is queued, it queues again behind that one, so a
    /// small request of any tenant waits slices, not whole solves. The permits belong to the
    /// job, not to the waiting future: a request that times out does not free a core its job
    /// still uses.
    pub async fn blocking<T: Send + 'static>(
        &self,
        work: Work,
        f: impl FnOnce() -> Result<T, ServiceError> + Send + 'static,
    ) -> Result<T, ServiceError> {
        let due = DUE.try_with(|due| *due).ok();
        let until_due = async move {
            match due {
                Some(due) => tokio::time::sleep_until(due).await,
                None => std::future::pending().await,
            }
        };
        let mut stopping = self.stopping.subscribe();
        let stop = async move {
            tokio::select! {
                () = until_due => {}
                _ = stopping.wait_for(|&s| s) => {}
            }
        };
        tokio::pin!(stop);
        let pool = match work {
            Work::Bulk => self.bulk.clone(),
            Work::Decision => self.decisions.clone(),
        };
        // waiting for a core ends at the deadline too
        let permits = tokio::select! {
            permits = pool.acquire() => {
                permits.map_err(|e| ServiceError::Internal(format!("worker pool closed: {e}")))?
            }
            () = &mut stop => return Err(ServiceError::request_timeout()),
        };
        // the work's spans stay children of the request's
        let span = tracing::Span::current();
        let flag = Arc::new(AtomicBool::new(false));
        // dropped with this future (a client gone): the job stops at its next check
        let armed = cancel::Armed::new(flag.clone());
        let job_flag = flag.clone();
        let mut job = tokio::task::spawn_blocking(move || {
            let _held = cores::Held::new(pool, Box::new(permits));
            cancel::scope(job_flag, || span.in_scope(f))
        });
        let done = tokio::select! {
            done = &mut job => done,
            () = &mut stop => {
                // due, or shutting down: the job stops at its next check, and what it
                // finished before that (a session stored) is still answered
                flag.store(true, Ordering::Relaxed);
                let stopped = Instant::now();
                let done = job.await;
                metrics::observe_cancelled(stopped.elapsed());
                done
            }
        };
        armed.disarm();
        done.map_err(|e| ServiceError::Internal(format!("worker failed: {e}")))?
    }

    /// A whole request: a slot of limits.concurrency (shared by both transports; `Exhausted`
    /// at once when none is free), then `call` within limits.request_timeout_ms.
    pub async fn answer<T>(
        &self,
        call: impl Future<Output = Result<T, ServiceError>>,
    ) -> Result<T, ServiceError> {
        let _slot = self.admit()?;
        self.deadline(call).await
    }

    /// Requests (and streamed events) admitted and not yet answered.
    pub fn in_flight(&self) -> usize {
        self.concurrency - self.inflight.available_permits()
    }

    /// Cores free for CPU work now.
    pub fn idle_cores(&self) -> usize {
        self.cpu.available_permits()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn exec(timeout_ms: u64, concurrency: usize) -> Exec {
        Exec::new(&Limits { request_timeout_ms: timeout_ms, concurrency, ..Limits::default() })
    }

    #[tokio::test]
    async fn a_timed_out_job_keeps_its_core_until_it_finishes() {
        let exec = exec(20, 8);
        let cores = exec.idle_cores();
        let (tx, rx) = std::sync::mpsc::channel::<()>();
        let slow = exec.answer(exec.blocking(Work::Decision, move || {
            let _ = rx.recv_timeout(Duration::from_secs(10));
            Ok(())
        }));
        assert!(matches!(slow.await, Err(ServiceError::Timeout { .. })));
        // the request is gone, its job is not: the core stays taken
        assert_eq!(exec.idle_cores(), cores - 1);
        tx.send(()).unwrap();
        for _ in 0..1000 {
            if exec.idle_cores() == cores {
                return;
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        panic!("the finished job never gave its core back");
    }

    #[tokio::test]
    async fn past_the_concurrency_limit_requests_are_shed_at_once() {
        let exec = exec(1000, 1);
        let slot = exec.admit().unwrap();
        assert!(matches!(exec.admit(), Err(ServiceError::Exhausted { retry_after_s: 1, .. })));
        assert!(matches!(
            exec.answer(exec.blocking(Work::Decision, || Ok(()))).await,
            Err(ServiceError::Exhausted { .. })
        ));
        drop(slot);
        assert_eq!(exec.answer(exec.blocking(Work::Decision, || Ok(7))).await.unwrap(), 7);
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_job_waiting_on_io_lends_its_core_and_takes_one_back_only_when_free() {
        let exec = Arc::new(exec(5000, 8));
        let cores = exec.idle_cores();
        let (inside, outside) = (exec.clone(), exec.clone());
        let during = exec
            .blocking(Work::Decision, move || {
                let held = inside.idle_cores();
                let lent = cores::lend_while(|| inside.idle_cores());
                Ok((held, lent, inside.idle_cores()))
            })
            .await
            .unwrap();
        assert_eq!(during, (cores - 1, cores, cores - 1), "held, lent during the wait, taken back");
        assert_eq!(exec.idle_cores(), cores, "given back at the end");
        // every core taken while the job waits: it goes on without one, and the count stays true
        let taken: Vec<_> = (1..cores).map(|_| exec.cpu.clone().try_acquire_owned().ok()).collect();
        let (tx, rx) = std::sync::mpsc::channel::<Vec<Option<OwnedSemaphorePermit>>>();
        let inner = outside.clone();
        let (lent_tx, lent) = tokio::sync::oneshot::channel();
        let job = tokio::spawn(async move {
            outside
                .blocking(Work::Decision, move || {
                    let after = cores::lend_while(|| {
                        let _ = lent_tx.send(());
                        rx.recv().unwrap()
                    });
                    Ok((after, inner.idle_cores()))
                })
                .await
        });
        lent.await.unwrap();
        // the first `cores - 1` permits, then the one the waiting job lent
        let mut taken = taken;
        taken.push(exec.cpu.clone().try_acquire_owned().ok());
        assert!(taken.iter().all(Option::is_some), "all {cores} cores were free to take");
        tx.send(taken).unwrap();
        let (taken, free_after) = job.await.unwrap().unwrap();
        assert_eq!(free_after, 0, "no core was free, and none was made up");
        drop(taken);
        assert_eq!(exec.idle_cores(), cores, "the count is whole again");
    }
}
