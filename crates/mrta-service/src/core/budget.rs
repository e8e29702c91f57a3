//! The memory budget. Every instance request is weighed before any work is done: what it
//! takes while it is built and decided (its distance fields, one at a time, its matrices and
//! the model's tensors) and what its session keeps afterwards. Past memory.request_mb it is
//! refused at once (413); past what work in flight may take together (memory.in_flight_mb),
//! 503 with Retry-After. Held sessions have a budget of their own (see `held.rs`).

use std::sync::Arc;

use tokio::sync::{OwnedSemaphorePermit, Semaphore};

use super::ServiceError;

const MIB: u64 = 1 << 20;

/// Memory for the server's data, in MiB; unset parts are shares of the machine's memory.
#[derive(Debug, Clone, Default, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MemoryConfig {
    /// What one request may take (default: 10% of the machine's memory).
    pub request_mb: Option<u64>,
    /// What all work in flight may take together (default: 50%).
    pub in_flight_mb: Option<u64>,
    /// What the sessions held in memory may keep (default: 25%). With a store, sessions past
    /// it are dropped from memory and restored from the store when next used; without one, a
    /// new session past it is refused with 503.
    pub sessions_mb: Option<u64>,
    /// What the maps held in memory may keep, bundled and uploaded (default: 10%). A new map
    /// past it is refused with 503.
    pub maps_mb: Option<u64>,
}

/// [`MemoryConfig`] resolved, in bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MemoryBytes {
    pub request: u64,
    pub in_flight: u64,
    pub sessions: u64,
    pub maps: u64,
}

impl MemoryConfig {
    /// The budget on a machine of `machine` bytes ([`machine_bytes`]).
    pub fn bytes(&self, machine: u64) -> MemoryBytes {
        let or_share = |mb: Option<u64>, percent: u64| mb.map_or(machine / 100 * percent, |mb| mb * MIB);
        MemoryBytes {
            request: or_share(self.request_mb, 10),
            in_flight: or_share(self.in_flight_mb, 50),
            sessions: or_share(self.sessions_mb, 25),
            maps: or_share(self.maps_mb, 10),
        }
    }
}

/// The machine's memory: the smaller of /proc/meminfo's MemTotal and the cgroup's limit (a
/// container's); 4 GiB where neither can be read.
pub fn machine_bytes() -> u64 {
    let total = std::fs::read_to_string("/proc/meminfo").ok().and_then(|text| {
        let line = text.lines().find(|l| l.starts_with("MemTotal:"))?;
        Some(line.split_whitespace().nth(1)?.parse::<u64>().ok()? * 1024)
    });
    let cgroup =
        std::fs::read_to_string("/sys/fs/cgroup/memory.max").ok().and_then(|s| s.trim().parse::<u64>().ok());
    match (total, cgroup) {
        (Some(t), Some(c)) => t.min(c),
        (Some(t), None) => t,
        (None, Some(c)) => c,
        (None, None) => 4 << 30,
    }
}

/// What one instance takes, in bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Footprint {
    /// While it is built and its first decisions are made.
    pub build: u64,
    /// What its session keeps afterwards.
    pub resident: u64,
}

/// The footprint of `robots` x `tasks` on a map of `cells`, decided by a model or a
/// heuristic. Measured on a release build (docs/BENCHMARKS.md, "Memory"): the matrices are 8
/// bytes a pair; a model's session keeps about five times that in features and caches, and
/// a decision needs about 1 KiB per robot-task edge of model tensors.
pub fn footprint(robots: usize, tasks: usize, cells: usize, model: bool) -> Footprint {
    let (r, t, cells) = (robots as u64, tasks as u64, cells as u64);
    let matrices = (r * t + t * t) * 8;
    let resident = MIB + if model { matrices * 5 } else { matrices };
    // one distance field at a time (8 bytes a cell)
    let field = cells * 8;
    let tensors = if model { r * t * 1024 } else { r * t * 16 };
    Footprint { build: resident + field + tensors, resident }
}

/// The budget of work in flight.
pub struct MemoryBudget {
    limits: MemoryBytes,
    /// Free KiB of `limits.in_flight` (permits are KiB: a u32 count covers terabytes).
    free: Arc<Semaphore>,
}

/// `bytes` in whole KiB (at least one), the unit of the budget's permits and of the held
/// sessions' weights.
pub fn kib(bytes: u64) -> u32 {
    u32::try_from(bytes.div_ceil(1024).max(1)).unwrap_or(u32::MAX)
}

/// Memory taken from the budget, given back when dropped.
pub struct Hold(#[allow(dead_code)] OwnedSemaphorePermit);

impl MemoryBudget {
    pub fn new(limits: MemoryBytes) -> Self {
        let kib = (limits.in_flight / 1024).min(Semaphore::MAX_PERMITS as u64) as usize;
        Self { limits, free: Arc::new(Semaphore::new(kib)) }
    }

    pub fn limits(&self) -> MemoryBytes {
        self.limits
    }

    /// Takes `bytes` for `what` (an instance of N robots and M tasks, say), or says why not:
    /// 413 past the per-request budget, 503 while work in flight holds the rest.
    pub fn reserve(&self, what: &str, bytes: u64) -> Result<Hold, ServiceError> {
        let mib = |b: u64| b.div_ceil(MIB);
        if bytes > self.limits.request {
            return Err(ServiceError::TooLarge {
                message: format!(
                    "{what} needs about {} MiB, more than one request may take ({} MiB, memory.request_mb)",
                    mib(bytes),
                    mib(self.limits.request)
                ),
            });
        }
        self.free.clone().try_acquire_many_owned(kib(bytes)).map(Hold).map_err(|_| ServiceError::Exhausted {
            message: format!(
                "{what} needs about {} MiB; work in flight holds {} of {} MiB (memory.in_flight_mb)",
                mib(bytes),
                mib(self.taken()),
                mib(self.limits.in_flight)
            ),
            retry_after_s: 2,
        })
    }

    /// Refuses a map of `adding` bytes when the maps in memory, `held` bytes now, would pass
    /// memory.maps_mb.
    pub fn admit_map(&self, held: u64, adding: u64) -> Result<(), ServiceError> {
        if held + adding <= self.limits.maps {
            return Ok(());
        }
        let mib = |b: u64| b.div_ceil(MIB);
        Err(ServiceError::Exhausted {
            message: format!(
                "a map of {} MiB: the maps in memory take {} of {} MiB (memory.maps_mb)",
                mib(adding),
                mib(held),
                mib(self.limits.maps)
            ),
            retry_after_s: 60,
        })
    }

    /// Bytes held by work in flight now.
    pub fn taken(&self) -> u64 {
        (self.limits.in_flight / 1024).saturating_sub(self.free.available_permits() as u64) * 1024
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_request_past_its_budget_is_too_large_and_past_the_shared_one_waits() {
        let budget = MemoryBudget::new(MemoryBytes {
            request: 10 * MIB,
            in_flight: 16 * MIB,
            sessions: MIB,
            maps: MIB,
        });
        let e = budget.reserve("an instance", 11 * MIB).err().unwrap();
        assert!(
            matches!(&e, ServiceError::TooLarge { message } if message.contains("11 MiB") && message.contains("10 MiB")),
            "{e}"
        );
        let held = budget.reserve("an instance", 9 * MIB).unwrap();
        assert_eq!(budget.taken(), 9 * MIB);
        let e = budget.reserve("another", 8 * MIB).err().unwrap();
        assert!(matches!(e, ServiceError::Exhausted { retry_after_s: 2, .. }), "{e}");
        drop(held);
        assert_eq!(budget.taken(), 0);
        assert!(budget.reserve("another", 8 * MIB).is_ok());
        assert!(budget.admit_map(0, MIB).is_ok());
        let e = budget.admit_map(MIB / 2, MIB).unwrap_err();
        assert!(
            matches!(&e, ServiceError::Exhausted { message, .. } if message.contains("memory.maps_mb")),
            "{e}"
        );
    }

    #[test]
    fn the_largest_instance_on_the_largest_map_keeps_a_field_at_a_time() {
        // 200 robots, 2,000 tasks, 1024 x 1024: 8 MiB of field, not 16 GiB of them
        let f = footprint(200, 2000, 1 << 20, false);
        assert!(f.build < 64 * MIB, "{f:?}");
        assert!(footprint(200, 2000, 1 << 20, true).build > f.build);
        assert!(machine_bytes() > 64 * MIB);
    }
}
