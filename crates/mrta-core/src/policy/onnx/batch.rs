//! Dynamic batching across sessions: decisions waiting for the same model at the same time
//! run as one call of its node graph, as Triton's dynamic batcher does.
//!
//! There is no batching thread. A decision queues its inputs; when a session of the node
//! graph is free, the decision takes it and runs every queued decision of its shape with its
//! own, up to `batch.max`; the others wait for their logits, lending their cores
//! ([`crate::cores`]) so more decisions can build their inputs and join the next batch. A lone
//! decision on an idle server finds a free session and runs at once. With
//! `batch.max_delay_us`, a batch short of `max` waits that long for decisions that are still
//! building their inputs, and not at all when none is.

use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use super::inputs::{self, NodeInputs};
use super::model::Sessions;
use crate::histogram::Histogram;
use crate::policy::PolicyError;

/// Decisions per run of the node graph.
pub static BATCH_SIZES: Histogram<8> = Histogram::new([1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0]);
/// Seconds a decision's inputs waited for a run.
pub static BATCH_QUEUE: Histogram<10> =
    Histogram::new([0.00005, 0.0001, 0.00025, 0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.1]);

/// How decisions of different sessions share a run of a model (config `[batch]`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Batching {
    /// Most decisions in one run; 1 runs each alone.
    pub max: usize,
    /// Longest a short batch waits for decisions still building their inputs, in
    /// microseconds; 0 batches only what is already queued.
    pub max_delay_us: u64,
}

/// Off by default: on a 2-core CPU batching bought at most a quarter more events per second at
/// a 25 ms p99, and session creation under that load took seconds at its p99 instead of tens of
/// milliseconds (docs/BENCHMARKS.md, "Dynamic batching across sessions").
impl Default for Batching {
    fn default() -> Self {
        Self { max: 1, max_delay_us: 0 }
    }
}

/// What a queued decision gets back: its inputs (their buffers are reused) and its logits.
pub(super) type Outcome = (NodeInputs, Result<Vec<f32>, PolicyError>);

struct Queued {
    id: u64,
    inputs: NodeInputs,
    since: Instant,
}

#[derive(Default)]
struct Queue {
    next_id: u64,
    waiting: VecDeque<Queued>,
    done: HashMap<u64, Outcome>,
    /// Decisions building their inputs, which a short batch may wait for.
    preparing: usize,
}

impl Queue {
    /// Moves the queued decisions of `shape` into `batch`, oldest first, up to `max`.
    fn take_shape(&mut self, shape: (usize, usize), batch: &mut Vec<Queued>, max: usize) {
        let mut i = 0;
        while i < self.waiting.len() && batch.len() < max {
            if self.waiting[i].inputs.shape == shape {
                batch.extend(self.waiting.remove(i));
            } else {
                i += 1;
            }
        }
    }
}

/// The queue of one model's decisions.
pub(super) struct Batcher {
    config: Batching,
    queue: Mutex<Queue>,
    /// A batch finished (logits to collect, a session free) or, with a delay, a decision
    /// queued.
    changed: Condvar,
    runs: AtomicU64,
    decisions: AtomicU64,
    largest: AtomicU64,
}

/// What a model's batcher did so far.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BatchStats {
    /// Runs of the node graph.
    pub runs: u64,
    /// Decisions they answered.
    pub decisions: u64,
    /// The largest batch.
    pub largest: u64,
}

/// A decision building its inputs, counted until it queues them (or gives up).
pub(super) struct Preparing<'a> {
    batcher: &'a Batcher,
    counted: bool,
}

impl Drop for Preparing<'_> {
    fn drop(&mut self) {
        if self.counted {
            self.batcher.lock().preparing -= 1;
        }
    }
}

impl Batcher {
    pub fn new(config: Batching) -> Self {
        Self {
            config: Batching { max: config.max.max(1), ..config },
            queue: Mutex::default(),
            changed: Condvar::new(),
            runs: AtomicU64::new(0),
            decisions: AtomicU64::new(0),
            largest: AtomicU64::new(0),
        }
    }

    pub fn stats(&self) -> BatchStats {
        BatchStats {
            runs: self.runs.load(Ordering::Relaxed),
            decisions: self.decisions.load(Ordering::Relaxed),
            largest: self.largest.load(Ordering::Relaxed),
        }
    }

    fn lock(&self) -> MutexGuard<'_, Queue> {
        self.queue.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Counts a decision that will queue its inputs, so a delayed batch knows to wait for it.
    pub fn preparing(&self) -> Preparing<'_> {
        let counted = self.config.max_delay_us > 0 && self.config.max > 1;
        if counted {
            self.lock().preparing += 1;
        }
        Preparing { batcher: self, counted }
    }

    /// The logits of `inputs` (packed order), run alone or in a batch on one of `sessions`
    /// (whose inputs are `names`).
    pub fn run(
        &self,
        mut preparing: Preparing<'_>,
        sessions: &Sessions,
        names: &[String],
        inputs: NodeInputs,
    ) -> Outcome {
        let mut q = self.lock();
        if std::mem::take(&mut preparing.counted) {
            q.preparing -= 1;
        }
        let (id, shape) = (q.next_id, inputs.shape);
        q.next_id += 1;
        q.waiting.push_back(Queued { id, inputs, since: Instant::now() });
        if self.config.max_delay_us > 0 {
            self.changed.notify_all();
        }
        loop {
            if let Some(outcome) = q.done.remove(&id) {
                return outcome;
            }
            let queued = q.waiting.iter().any(|w| w.id == id);
            if queued && let Some(slot) = sessions.try_take() {
                let mut batch = Vec::with_capacity(self.config.max);
                let own = q.waiting.iter().position(|w| w.id == id).expect("queued");
                batch.extend(q.waiting.remove(own));
                q.take_shape(shape, &mut batch, self.config.max);
                let q = self.fill(q, shape, &mut batch);
                drop(q);
                return self.lead(sessions, slot, names, batch);
            }
            q = crate::cores::lend_while(|| self.changed.wait(q).unwrap_or_else(|e| e.into_inner()));
        }
    }

    /// With a delay: waits for decisions still building their inputs while the batch is short.
    fn fill<'a>(
        &'a self,
        mut q: MutexGuard<'a, Queue>,
        shape: (usize, usize),
        batch: &mut Vec<Queued>,
    ) -> MutexGuard<'a, Queue> {
        let deadline = Instant::now() + Duration::from_micros(self.config.max_delay_us);
        while batch.len() < self.config.max && q.preparing > 0 {
            let Some(left) = deadline.checked_duration_since(Instant::now()) else { break };
            q = self.changed.wait_timeout(q, left).unwrap_or_else(|e| e.into_inner()).0;
            q.take_shape(shape, batch, self.config.max);
        }
        q
    }

    /// Runs `batch` (its first decision is the caller's) on a session, hands the others their
    /// logits, and gives the caller its own.
    fn lead(
        &self,
        sessions: &Sessions,
        slot: super::model::Slot,
        names: &[String],
        batch: Vec<Queued>,
    ) -> Outcome {
        let now = Instant::now();
        let n = batch.len() as u64;
        self.runs.fetch_add(1, Ordering::Relaxed);
        self.decisions.fetch_add(n, Ordering::Relaxed);
        self.largest.fetch_max(n, Ordering::Relaxed);
        BATCH_SIZES.observe(n as f64);
        for queued in &batch {
            BATCH_QUEUE.observe(now.duration_since(queued.since).as_secs_f64());
        }
        let mut session = sessions.open(slot);
        let results = match &mut session {
            Ok(s) => {
                let views: Vec<&NodeInputs> = batch.iter().map(|w| &w.inputs).collect();
                // a panic must not leave the others waiting for logits that never come
                std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| inputs::run(s, names, &views)))
                    .unwrap_or_else(|_| Err(PolicyError::Inference("the node graph run panicked".into())))
            }
            Err(e) => Err(e.clone()),
        };
        let mut q = self.lock();
        if let Ok(s) = session {
            sessions.put(s);
        }
        let mut own = None;
        let mut results = results.map(Vec::into_iter);
        for queued in batch {
            let logits = match &mut results {
                Ok(each) => each.next().ok_or_else(|| inputs::malformed("a batch lost a decision".into())),
                Err(e) => Err(e.clone()),
            };
            match own {
                None => own = Some((queued.inputs, logits)),
                Some(_) => {
                    q.done.insert(queued.id, (queued.inputs, logits));
                }
            }
        }
        self.changed.notify_all();
        own.expect("the batch holds the caller's decision")
    }
}
