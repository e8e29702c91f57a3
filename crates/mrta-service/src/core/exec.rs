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

/// Jobs queued for a permit now, by kind of permit, and the cancel flags of the spare jobs
/// running ([`Exec::spare`]), raised when a job has to queue.
#[derive(Default)]
struct Queued {
    bulk: AtomicUsize,
    cpu: AtomicUsize,
    spare: std::sync::Mutex<Vec<Arc<AtomicBool>>>,
}

impl Queued {
    fn any(&self) -> bool {
        self.cpu.load(Ordering::SeqCst) > 0 || self.bulk.load(Ordering::SeqCst) > 0
    }

    /// Stops every spare job at its next check: a job is waiting for a core.
    fn preempt(&self) {
        for flag in self.spare.lock().unwrap_or_else(|e| e.into_inner()).iter() {
            flag.store(true, Ordering::SeqCst);
        }
    }

    /// Registers a spare job's flag while it lives; raised at once if a job is queued already.
    fn spare_job(&self, flag: Arc<AtomicBool>) -> SpareJob<'_> {
        self.spare.lock().unwrap_or_else(|e| e.into_inner()).push(flag.clone());
        if self.any() {
            flag.store(true, Ordering::SeqCst);
        }
        SpareJob(self, flag)
    }
}

/// A spare job's flag, registered until dropped.
struct SpareJob<'a>(&'a Queued, Arc<AtomicBool>);

impl Drop for SpareJob<'_> {
    fn drop(&mut self) {
        self.0.spare.lock().unwrap_or_else(|e| e.into_inner()).retain(|f| !Arc::ptr_eq(f, &self.1));
    }
}

/// Counts one job queued while it lives.
struct InQueue<'a>(&'a AtomicUsize);

impl<'a> InQueue<'a> {
    fn new(count: &'a AtomicUsize) -> Self {
        count.fetch_add(1, Ordering::SeqCst);
        Self(count)
    }
}

impl Drop for InQueue<'_> {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::SeqCst);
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
    /// A job that would wait stops the spare jobs first ([`Exec::spare`]).
    async fn acquire(&self) -> Result<Permits, tokio::sync::AcquireError> {
        let bulk = match &self.bulk {
            Some(bulk) => {
                let _queued = InQueue::new(&self.queued.bulk);
                if bulk.available_permits() == 0 {
                    self.queued.preempt();
                }
                Some(bulk.clone().acquire_owned().await?)
            }
            None => None,
        };
        let _queued = InQueue::new(&self.queued.cpu);
        if self.cpu.available_permits() == 0 {
            self.queued.preempt();
        }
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
        self.bulk.is_some() && self.queued.any()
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

    /// Whether there is time to spare now: no job queued for a core.
    pub fn can_spare(&self) -> bool {
        !self.bulk.queued.any()
    }

    /// Runs `f`, work nobody waits for (a plan improved between events), on time the machine
    /// has to spare: on a thread of its own at the operating system's idle priority, which
    /// runs only when no other thread wants the CPU (the requests' jobs, the transports' I/O,
    /// a client on the same machine), and holding no core of the pool, so no request ever
    /// waits for it. `None` without running it when a job is queued for a core (the machine
    /// is busy); and when one has to queue while `f` runs, its cancel flag is raised, so that
    /// `f` stops at its next check ([`cancel::requested`]). While requests fill the cores, `f`
    /// waits at its checkpoints.
    pub async fn spare<T: Send + 'static>(
        &self,
        f: impl FnOnce() -> T + Send + 'static,
    ) -> Option<Result<T, ServiceError>> {
        if !self.can_spare() {
            return None;
        }
        let queued = self.bulk.queued.clone();
        let busy = self.requests_fill_the_cores();
        let (done, answer) = tokio::sync::oneshot::channel();
        let spawned = std::thread::Builder::new().name("mrta-spare".into()).spawn(move || {
            idle_priority();
            let flag = Arc::new(AtomicBool::new(false));
            let _registered = queued.spare_job(flag.clone());
            let _ = done.send(cancel::scope(flag, || cores::yielding(busy, f)));
        });
        let failed = |e: String| ServiceError::Internal(format!("spare worker failed: {e}"));
        if let Err(e) = spawned {
            return Some(Err(failed(e.to_string())));
        }
        Some(answer.await.map_err(|_| failed("it panicked".into())))
    }

    /// Whether the requests in flight could use every core that spare work does not take by
    /// default (the cores bulk work leaves, at least one): spare work waits at its
    /// checkpoints meanwhile ([`cores::yielding`]). On this project's 2-core machine that is
    /// any request at all.
    fn requests_fill_the_cores(&self) -> cores::Foreground {
        let room = requests_room(cores::count());
        let (inflight, concurrency) = (self.inflight.clone(), self.concurrency);
        Arc::new(move || concurrency - inflight.available_permits() >= room)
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

/// Of `cores`, how many requests in flight make spare work wait: the cores bulk work leaves.
fn requests_room(cores: usize) -> usize {
    (cores - cores / 2).max(1)
}

/// This thread runs only when no other wants the CPU (Linux's SCHED_IDLE, or if refused the
/// lowest nice value, both per thread on Linux: the job's own thread, which ends with it).
/// Elsewhere it runs at the usual priority, yielding its core to requests all the same.
fn idle_priority() {
    #[cfg(target_os = "linux")]
    {
        let param = libc::sched_param { sched_priority: 0 };
        // SAFETY: plain system calls on the calling thread (0), with a valid parameter
        if unsafe { libc::sched_setscheduler(0, libc::SCHED_IDLE, &param) } != 0 {
            // SAFETY: as above
            unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, 19) };
        }
    }
}

#[cfg(test)]
mod tests;
