//! A session rebuilt from its log: the fleet by its recorded decisions ([`Fleet::restore`]),
//! then the log's position, event ids and clock by following each entry.

use std::sync::Arc;

use super::{LogEntry, Session, SessionLimits};
use crate::fleet::{Assignment, Fleet, Logged};
use crate::map::{DistanceCache, RoutingMap};
use crate::problem::Instance;

/// Why a log cannot be restored.
#[derive(Debug, thiserror::Error)]
pub enum RestoreError {
    #[error(transparent)]
    Fleet(#[from] crate::fleet::RestoreError),
    #[error("entry {index}: numbered {seq}, not {index}")]
    Numbering { index: u64, seq: u64 },
}

impl Session {
    /// The session `instance` became: started on map revision `start` (answering `first`),
    /// then every entry of `log` in order; the log's event ids answer retries as before.
    /// `routing_at` gives each revision the log names.
    pub fn restore(
        instance: Instance,
        limits: SessionLimits,
        (start, first): (u64, &[Assignment]),
        log: &[LogEntry],
        routing_at: &dyn Fn(u64) -> Option<Arc<RoutingMap>>,
        cache: &DistanceCache,
    ) -> Result<Self, RestoreError> {
        for (i, e) in log.iter().enumerate() {
            let index = i as u64 + 1;
            if e.seq != index {
                return Err(RestoreError::Numbering { index, seq: e.seq });
            }
        }
        let logged: Vec<Logged> = (log.iter())
            .map(|e| Logged { event: e.event.clone(), revision: e.map_revision, reply: e.reply.clone() })
            .collect();
        let fleet = Fleet::restore(instance, limits.fleet, (start, first), &logged, routing_at, cache)?;
        let mut session = Self::of(fleet, limits);
        for entry in log {
            session.follow(entry);
        }
        Ok(session)
    }
}
