//! The cache of distance fields: a `moka` cache weighed by bytes, keyed by map id, revision,
//! connectivity and source, shared by every instance and session; and the robot-to-task and
//! task-to-task matrices built from it. Distances are symmetric, so both matrices come from the
//! task fields alone.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use serde::Serialize;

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
}

/// What a [`DistanceCache`] has done so far.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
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
        Self { fields, hits: Arc::default(), misses: Arc::default() }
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
        self.fields.try_get_with(key, || map.field(source).map(Arc::new).ok_or(())).ok()
    }

    /// Robot-to-task and task-to-task matrices. Cells that are not free are unreachable from
    /// everywhere.
    ///
    /// ```
    /// use std::sync::Arc;
    /// use mrta::map::{Cell, Connectivity, DistanceCache, Grid, RoutingMap};
    /// let map = RoutingMap::new("open", Arc::new(Grid::from_fn(4, 4, |_| true)), Connectivity::Four);
    /// let m = DistanceCache::default().matrices(&map, &[Cell::new(0, 0)], &[Cell::new(3, 3), Cell::new(0, 3)]);
    /// assert_eq!(m.robot_task.get(0, 0), Some(6.0));
    /// assert_eq!(m.task_task.get(0, 1), Some(3.0));
    /// ```
    pub fn matrices(&self, map: &RoutingMap, robots: &[Cell], tasks: &[Cell]) -> DistanceMatrices {
        self.matrices_until(map, robots, tasks, || false).expect("never stopped")
    }

    /// [`DistanceCache::matrices`], one task's field at a time (a field is dropped once its row
    /// is filled, unless the cache keeps it), checking `stop` before each; `None` when it said
    /// to stop.
    pub fn matrices_until(
        &self,
        map: &RoutingMap,
        robots: &[Cell],
        tasks: &[Cell],
        stop: impl Fn() -> bool,
    ) -> Option<DistanceMatrices> {
        let mut robot_task = Matrix::from_fn(robots.len(), tasks.len(), |_, _| None);
        let mut task_task = Matrix::from_fn(tasks.len(), tasks.len(), |_, _| None);
        for (t, &cell) in tasks.iter().enumerate() {
            if stop() {
                return None;
            }
            let Some(field) = self.field(map, cell) else { continue };
            task_task.set_row(t, |j| field.get(tasks[j]));
            for (r, &from) in robots.iter().enumerate() {
                robot_task.set(r, t, field.get(from));
            }
        }
        Some(DistanceMatrices { robot_task, task_task })
    }

    /// Bytes held now (moka's count may lag behind the latest inserts).
    pub fn weighted_bytes(&self) -> u64 {
        self.fields.run_pending_tasks();
        self.fields.weighted_size()
    }
}
