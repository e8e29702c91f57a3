//! The cache of distance fields: a `moka` cache weighed by bytes, keyed by map id, revision,
//! connectivity and source, shared by every instance and session; and the robot-to-task and
//! task-to-task matrices built from it. Distances are symmetric, so both matrices come from the
//! task fields alone.

use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

use super::distance::{DistanceField, DistanceMatrices, Matrix, RoutingMap};
use super::grid::{Cell, Connectivity};

/// Cache key of one distance field.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
struct FieldKey {
    map: Arc<str>,
    revision: u64,
    connectivity: Connectivity,
    source: u32,
}

/// Default memory bound of the field cache: 256 MiB.
pub const DEFAULT_CACHE_BYTES: u64 = 256 << 20;

/// A bounded, thread-safe cache of distance fields keyed by (map id, revision, connectivity,
/// source cell).
#[derive(Clone)]
pub struct DistanceCache {
    fields: moka::sync::Cache<FieldKey, Arc<DistanceField>>,
    hits: Arc<AtomicU64>,
    misses: Arc<AtomicU64>,
    /// Threads that compute one instance's fields at once (each holds one field at a time).
    threads: usize,
}

/// What a [`DistanceCache`] has done so far.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CacheStats {
    pub hits: u64,
    pub misses: u64,
    pub entries: u64,
    pub bytes: u64,
}

impl Default for DistanceCache {
    fn default() -> Self {
        Self::new(DEFAULT_CACHE_BYTES)
    }
}

impl std::fmt::Debug for DistanceCache {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DistanceCache")
            .field("entries", &self.fields.entry_count())
            .field("bytes", &self.fields.weighted_size())
            .finish()
    }
}

impl DistanceCache {
    /// A cache holding at most about `max_bytes` of fields.
    pub fn new(max_bytes: u64) -> Self {
        let fields = moka::sync::Cache::builder()
            .max_capacity(max_bytes)
            .weigher(|_k: &FieldKey, v: &Arc<DistanceField>| v.bytes().try_into().unwrap_or(u32::MAX))
            .build();
        Self { fields, hits: Arc::default(), misses: Arc::default(), threads: 1 }
    }

    /// The same cache, computing one instance's fields on `threads` threads at once (1: on the
    /// caller's thread). The service keeps 1, since its bulk jobs already run on several
    /// cores; a lone solve or benchmark of a large map uses every core.
    pub fn with_threads(self, threads: usize) -> Self {
        Self { threads: threads.max(1), ..self }
    }

    /// Hits, misses and size so far (shared by every clone of this cache).
    pub fn stats(&self) -> CacheStats {
        self.fields.run_pending_tasks();
        CacheStats {
            hits: self.hits.load(Ordering::Relaxed),
            misses: self.misses.load(Ordering::Relaxed),
            entries: self.fields.entry_count(),
            bytes: self.fields.weighted_size(),
        }
    }

    /// The field from `source`, computed on a miss; `None` when `source` is not free.
    pub fn field(&self, map: &RoutingMap, source: Cell) -> Option<Arc<DistanceField>> {
        if !map.grid().is_free(source) {
            return None;
        }
        let key = FieldKey {
            map: map.id.clone(),
            revision: map.revision(),
            connectivity: map.connectivity(),
            source: map.grid().index(source) as u32,
        };
        if let Some(hit) = self.fields.get(&key) {
            self.hits.fetch_add(1, Ordering::Relaxed);
            return Some(hit);
        }
        self.misses.fetch_add(1, Ordering::Relaxed);
        // `field` is Some for a free source, checked above.
        let field = self.fields.try_get_with(key, || map.field(source).map(Arc::new).ok_or(())).ok();
        // moka evicts in batches of pending writes; fields are megabytes each, so evict now
        self.fields.run_pending_tasks();
        field
    }

    /// Robot-to-task and task-to-task matrices. Cells that are not free are unreachable from
    /// everywhere.
    ///
    /// ```
    /// use std::sync::Arc;
    /// use mrta_core::map::{Cell, Connectivity, DistanceCache, Grid, RoutingMap};
    /// let map = RoutingMap::new("open", Arc::new(Grid::from_fn(4, 4, |_| true)), Connectivity::Four);
    /// let m = DistanceCache::default().matrices(&map, &[Cell::new(0, 0)], &[Cell::new(3, 3), Cell::new(0, 3)]);
    /// assert_eq!(m.robot_task.get(0, 0), Some(6.0));
    /// assert_eq!(m.task_task.get(0, 1), Some(3.0));
    /// ```
    pub fn matrices(&self, map: &RoutingMap, robots: &[Cell], tasks: &[Cell]) -> DistanceMatrices {
        self.matrices_until(map, robots, tasks, || false).expect("never stopped")
    }

    /// [`DistanceCache::matrices`], one task's field at a time on each of the cache's threads
    /// (a field is dropped once its row is filled, unless the cache keeps it), checking `stop`
    /// before each; `None` when it said to stop. Every thread runs under the caller's
    /// cancellation scope ([`crate::cancel`]).
    pub fn matrices_until(
        &self,
        map: &RoutingMap,
        robots: &[Cell],
        tasks: &[Cell],
        stop: impl Fn() -> bool + Sync,
    ) -> Option<DistanceMatrices> {
        let matrices = Mutex::new(DistanceMatrices {
            robot_task: Matrix::from_fn(robots.len(), tasks.len(), |_, _| None),
            task_task: Matrix::from_fn(tasks.len(), tasks.len(), |_, _| None),
        });
        let (next, stopped) = (AtomicUsize::new(0), AtomicBool::new(false));
        let work = || {
            while !stopped.load(Ordering::Relaxed) {
                let t = next.fetch_add(1, Ordering::Relaxed);
                if t >= tasks.len() {
                    return;
                }
                if stop() {
                    stopped.store(true, Ordering::Relaxed);
                    return;
                }
                let Some(field) = self.field(map, tasks[t]) else { continue };
                let task_row: Vec<_> = tasks.iter().map(|&c| field.get(c)).collect();
                let robot_col: Vec<_> = robots.iter().map(|&c| field.get(c)).collect();
                drop(field);
                let mut m = matrices.lock().unwrap_or_else(|e| e.into_inner());
                m.task_task.set_row(t, |j| task_row[j]);
                for (r, d) in robot_col.into_iter().enumerate() {
                    m.robot_task.set(r, t, d);
                }
            }
        };
        let threads = self.threads.min(tasks.len()).max(1);
        if threads == 1 {
            work();
        } else {
            let scope = crate::cancel::current();
            std::thread::scope(|s| {
                for _ in 0..threads {
                    s.spawn(|| match scope.clone() {
                        Some(flag) => crate::cancel::scope(flag, work),
                        None => work(),
                    });
                }
            });
        }
        if stopped.into_inner() {
            return None;
        }
        Some(matrices.into_inner().unwrap_or_else(|e| e.into_inner()))
    }

    /// Bytes held now (moka's count may lag behind the latest inserts).
    pub fn weighted_bytes(&self) -> u64 {
        self.fields.run_pending_tasks();
        self.fields.weighted_size()
    }
}
